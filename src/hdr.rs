//! (hdr: filled in by its stage; see docs/ARCHITECTURE.md.)
