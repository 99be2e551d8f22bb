//! Opening input files: the one place every reader of the board and the desktop tools goes
//! through, so a hostile or damaged input is refused the same way everywhere.
//!
//! Guarantees:
//! * Only regular files are read ([`open_regular`]): a FIFO, a device, a socket or a
//!   directory where an input should be is an immediate error, never a read that blocks
//!   forever (the file is opened with `O_NONBLOCK`, so even opening a FIFO does not wait for
//!   a writer, then `fstat` decides).
//! * Every read is bounded: a text input larger than [`MAX_TEXT_BYTES`] and an image file
//!   larger than [`MAX_IMAGE_FILE_BYTES`] are refused before they are read, and the read
//!   itself stops at the cap (a file that grows while it is read cannot run past it).
//! * Image sizes are checked against [`MAX_IMAGE_SIDE`], [`MAX_IMAGE_PIXELS`] and the
//!   decode [`IMAGE_MEMORY_BUDGET`] *before* anything is allocated for them
//!   ([`check_image_size`]), with checked arithmetic: a header claiming 40000 × 30000 or
//!   `u32::MAX` × `u32::MAX` is an error, not an allocation failure or an overflow.
//! * Paths named inside an input (a manifest's frame files, a photometric set's
//!   `filenames.txt`) stay inside their directory ([`resolve_inside`]): relative, no `..`,
//!   and no symlinked directory on the way.

use std::fmt;
use std::fs::File;
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// Largest text input read (manifest, times file, config, calibration, light tables), bytes.
pub const MAX_TEXT_BYTES: u64 = 16 << 20;
/// Largest image file read (PNG, EXR), bytes.
pub const MAX_IMAGE_FILE_BYTES: u64 = 2 << 30;
/// Largest image width or height, pixels.
pub const MAX_IMAGE_SIDE: u32 = 1 << 15;
/// Largest image, pixels (64 Mpx: 8192 × 8192; a 50 Mpx camera fits).
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;
/// Memory one decoded image may take, bytes: the decoder's buffer and the samples kept.
pub const IMAGE_MEMORY_BUDGET: u64 = 2 << 30;

/// Why an input file was not read.
#[derive(Debug)]
#[non_exhaustive]
pub enum InputError {
    /// The operating system refused (missing, permissions, …).
    Io(std::io::Error),
    /// Not a regular file: what it is instead (`a FIFO`, `a directory`, …).
    NotRegular(&'static str),
    /// Larger than the cap for its kind.
    TooLarge {
        /// Its size, bytes (at least; a read stops at the cap).
        bytes: u64,
        /// The cap, bytes.
        cap: u64,
    },
    /// Not UTF-8 text.
    NotText,
}

impl InputError {
    /// Whether the OS refused (as opposed to the file being unfit as an input).
    pub fn is_io(&self) -> bool {
        matches!(self, InputError::Io(_))
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputError::Io(e) => write!(f, "cannot read: {e}"),
            InputError::NotRegular(what) => {
                write!(f, "is {what}, not a regular file; refused as an input")
            }
            InputError::TooLarge { bytes, cap } => write!(
                f,
                "is {bytes} bytes, larger than the {cap}-byte limit for this kind of input"
            ),
            InputError::NotText => write!(f, "is not UTF-8 text"),
        }
    }
}

impl std::error::Error for InputError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            InputError::Io(e) => Some(e),
            _ => None,
        }
    }
}

impl From<std::io::Error> for InputError {
    fn from(e: std::io::Error) -> Self {
        InputError::Io(e)
    }
}

/// An input file opened for reading, known to be a regular file of `len` bytes ≤ its cap.
#[derive(Debug)]
pub struct Input {
    /// The open file (blocking reads; a regular file never blocks for long).
    pub file: File,
    /// Its size when opened, bytes.
    pub len: u64,
    /// The cap it was opened with.
    pub cap: u64,
}

impl Input {
    /// The file as a reader that stops at the cap.
    pub fn bounded(self) -> std::io::Take<File> {
        self.file.take(self.cap)
    }
}

fn file_type_name(ft: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

/// Opens `path` for reading if it is a regular file no larger than `cap` bytes (symlinks to
/// one are followed). Never blocks: a FIFO is opened non-blocking and refused.
pub fn open_regular(path: &Path, cap: u64) -> Result<Input, InputError> {
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // O_NONBLOCK: opening a FIFO with no writer returns at once instead of waiting;
        // O_NOCTTY: a terminal never becomes our controlling one. Both are harmless on a
        // regular file (reads of a regular file ignore O_NONBLOCK).
        opts.custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY);
    }
    let file = opts.open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(InputError::NotRegular(file_type_name(meta.file_type())));
    }
    if meta.len() > cap {
        return Err(InputError::TooLarge {
            bytes: meta.len(),
            cap,
        });
    }
    Ok(Input {
        file,
        len: meta.len(),
        cap,
    })
}

/// Reads a whole regular file of at most `cap` bytes.
pub fn read_bytes(path: &Path, cap: u64) -> Result<Vec<u8>, InputError> {
    let input = open_regular(path, cap)?;
    let mut buf = Vec::with_capacity(input.len as usize);
    // One byte past the cap tells a file that grew after the fstat.
    input.file.take(cap + 1).read_to_end(&mut buf)?;
    if buf.len() as u64 > cap {
        return Err(InputError::TooLarge {
            bytes: buf.len() as u64,
            cap,
        });
    }
    Ok(buf)
}

/// Reads a UTF-8 text input (at most [`MAX_TEXT_BYTES`]).
pub fn read_text(path: &Path) -> Result<String, InputError> {
    String::from_utf8(read_bytes(path, MAX_TEXT_BYTES)?).map_err(|_| InputError::NotText)
}

/// Whether a `width` × `height` image of `channels` samples of `bytes_per_sample` bytes,
/// decoded through a buffer of `decode_bytes`, is within the documented limits. The
/// message says which limit; nothing is allocated before this passes.
pub fn check_image_size(
    width: u64,
    height: u64,
    channels: u64,
    bytes_per_sample: u64,
    decode_bytes: u64,
) -> Result<(), String> {
    if width == 0 || height == 0 {
        return Err(format!("{width}x{height}: zero width or height"));
    }
    if width > MAX_IMAGE_SIDE as u64 || height > MAX_IMAGE_SIDE as u64 {
        return Err(format!(
            "{width}x{height}: a side is larger than the {MAX_IMAGE_SIDE}-pixel limit"
        ));
    }
    let pixels = width.checked_mul(height);
    if pixels.is_none_or(|p| p > MAX_IMAGE_PIXELS) {
        return Err(format!(
            "{width}x{height}: more than the {MAX_IMAGE_PIXELS}-pixel limit"
        ));
    }
    let kept = pixels
        .and_then(|p| p.checked_mul(channels))
        .and_then(|s| s.checked_mul(bytes_per_sample));
    match kept.and_then(|k| k.checked_add(decode_bytes)) {
        Some(total) if total <= IMAGE_MEMORY_BUDGET => Ok(()),
        _ => Err(format!(
            "{width}x{height}: decoding needs more than the {IMAGE_MEMORY_BUDGET}-byte image memory budget"
        )),
    }
}

/// `root/rel` for a path `rel` named inside an input: refused unless relative with only
/// plain components (no `..`, no root, no `.`), and unless every directory on the way from
/// `root` is a real directory, not a symlink (so a recording cannot reach outside itself
/// through a link). The file itself is opened later (by [`open_regular`]).
pub fn resolve_inside(root: &Path, rel: &str) -> Result<PathBuf, String> {
    let p = Path::new(rel);
    if rel.is_empty()
        || p.is_absolute()
        || p.components().any(|c| !matches!(c, Component::Normal(_)))
    {
        return Err(format!(
            "{rel:?} must be a relative path inside {} (no `..`, not absolute)",
            root.display()
        ));
    }
    let mut at = root.to_path_buf();
    let comps: Vec<_> = p.components().collect();
    for c in &comps[..comps.len() - 1] {
        at.push(c);
        match std::fs::symlink_metadata(&at) {
            Ok(m) if m.file_type().is_symlink() => {
                return Err(format!(
                    "{rel:?}: {} is a symbolic link; directories inside {} are not followed",
                    at.display(),
                    root.display()
                ))
            }
            // Missing or not a directory: the open reports it, naming the file.
            _ => {}
        }
    }
    Ok(root.join(p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifos_directories_and_big_files_are_refused_at_once() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        let st = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(st.success());
        let t0 = std::time::Instant::now();
        let e = read_text(&fifo).unwrap_err();
        assert!(matches!(e, InputError::NotRegular("a FIFO")), "{e}");
        assert!(t0.elapsed() < std::time::Duration::from_secs(5));
        let e = read_text(dir.path()).unwrap_err();
        assert!(matches!(e, InputError::NotRegular("a directory")), "{e}");
        let big = dir.path().join("big");
        std::fs::write(&big, vec![b'x'; 100]).unwrap();
        let e = read_bytes(&big, 99).unwrap_err();
        assert!(
            matches!(
                e,
                InputError::TooLarge {
                    bytes: 100,
                    cap: 99
                }
            ),
            "{e}"
        );
        assert_eq!(read_bytes(&big, 100).unwrap().len(), 100);
        std::fs::write(&big, [0xff, 0xfe]).unwrap();
        assert!(matches!(read_text(&big), Err(InputError::NotText)));
    }

    #[test]
    fn image_sizes_are_checked_without_overflow() {
        check_image_size(640, 480, 3, 2, 640 * 480 * 6).unwrap();
        for (w, h) in [(40000, 30000), (100000, 100000), (0, 4), (20000, 20000)] {
            assert!(check_image_size(w, h, 3, 2, 0).is_err(), "{w}x{h}");
        }
        let m = u32::MAX as u64;
        assert!(check_image_size(m, m, u64::MAX, u64::MAX, u64::MAX).is_err());
        assert!(check_image_size(8192, 8192, 3, 2, u64::MAX).is_err());
    }

    #[test]
    fn paths_inside_stay_inside() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("real")).unwrap();
        std::os::unix::fs::symlink("/tmp", dir.path().join("link")).unwrap();
        assert_eq!(
            resolve_inside(dir.path(), "real/a.png").unwrap(),
            dir.path().join("real/a.png")
        );
        for bad in [
            "../a.png",
            "/etc/passwd",
            "real/../../a",
            "./a",
            "",
            "link/a.png",
        ] {
            assert!(resolve_inside(dir.path(), bad).is_err(), "{bad}");
        }
    }
}
