//! The desktop tools' side of [`spherefit_board::storage::input`]: text inputs read as
//! regular, bounded files with the path in the error, and the rule that no command writes
//! onto one of its own inputs.

use anyhow::{bail, Result};
use spherefit_board::storage::input;
use std::path::{Path, PathBuf};

/// Reads a UTF-8 text input (regular file, at most [`input::MAX_TEXT_BYTES`]); the error
/// names the file.
pub fn read_text(path: &Path) -> Result<String> {
    input::read_text(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// The file `path` would be, for comparing: canonical when it exists, else its canonical
/// parent joined with its name (an output not written yet).
fn identity(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Some(std::fs::canonicalize(parent).ok()?.join(name))
}

/// Whether `a` and `b` are one file (same device and inode when both exist: hard links
/// count; else the same canonical path).
fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(ma), Ok(mb)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            return ma.dev() == mb.dev() && ma.ino() == mb.ino();
        }
    }
    matches!((identity(a), identity(b)), (Some(x), Some(y)) if x == y)
}

/// Refuses, before anything is written, an output that is one of the inputs (`what` names
/// the option, e.g. `--out`).
pub fn refuse_overwriting_inputs<'a>(
    outputs: impl IntoIterator<Item = (&'a str, &'a Path)>,
    inputs: &[&Path],
) -> Result<()> {
    for (what, out) in outputs {
        if let Some(i) = inputs.iter().find(|i| same_file(out, i)) {
            bail!(
                "{what} {}: is the input {}; refusing to write onto an input",
                out.display(),
                i.display()
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_output_naming_an_input_is_refused_however_it_is_spelt() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.png");
        std::fs::write(&a, b"x").unwrap();
        let link = dir.path().join("hard.png");
        std::fs::hard_link(&a, &link).unwrap();
        let dotted = dir.path().join(".").join("a.png");
        for out in [&a, &link, &dotted] {
            assert!(refuse_overwriting_inputs([("--out", out.as_path())], &[&a]).is_err());
        }
        let new = dir.path().join("b.exr");
        refuse_overwriting_inputs([("--out", new.as_path())], &[&a]).unwrap();
    }
}
