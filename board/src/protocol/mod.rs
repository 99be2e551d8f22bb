//! Wire protocols, pure: encoders, parsers and flow-control state machines with no I/O and
//! no clock (the drivers in [`crate::device`] own the transport and the timing).
//!
//! Imports nothing else of this crate.

pub mod gcode;
