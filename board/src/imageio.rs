//! Frame and HDR file I/O.
