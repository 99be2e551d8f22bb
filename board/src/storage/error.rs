//! What a caller can decide about a storage error: the kind shared by the image files and
//! the recording (as embedded-hal's `ErrorKind` is shared by its drivers).

use core::fmt;

/// What went wrong, as far as the caller's next step goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The operating system refused (missing file, permissions, disk full): fix the
    /// environment and retry; the data may be fine.
    Io,
    /// The data is not valid: a malformed file, a field out of range, sizes or files that
    /// disagree with the manifest, or calls in the wrong order. Fix or replace the data.
    Invalid,
    /// Valid, but not something this build handles (a PNG bit depth, a manifest version):
    /// convert it, or use a build that reads it.
    Unsupported,
    /// Refused to protect recorded data: a recording already exists where a new one was to
    /// be created. Continue it (`--resume`) or choose another directory.
    Exists,
}

impl ErrorKind {
    /// Lower-case name (`io`, `invalid`, `unsupported`, `exists`).
    pub fn name(self) -> &'static str {
        match self {
            ErrorKind::Io => "io",
            ErrorKind::Invalid => "invalid",
            ErrorKind::Unsupported => "unsupported",
            ErrorKind::Exists => "exists",
        }
    }
}

impl fmt::Display for ErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The error a storage error was caused by (an OS error, a decoder's or a parser's).
pub type Source = Box<dyn std::error::Error + Send + Sync + 'static>;
