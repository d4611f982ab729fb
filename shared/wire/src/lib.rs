//! The steadytip instrument protocol: framed, versioned, little-endian packets between an
//! instrument front end (a microcontroller or DAQ) and the host's bridge service.
//!
//! - [`frame`]: the byte layout of sensor-sample and actuator-command frames, CRC-32C on
//!   every frame (`docs/wire-protocol.md` is the firmware engineer's version of it).
//! - [`decoder`]: one frame per datagram (UDP), or frames out of a byte stream (serial,
//!   USB-CDC, pty) with magic resync; every rejected byte counted by kind.
//! - [`seq`]: 32-bit device sequence numbers unwrapped; lost, reordered, duplicate frames.
//! - [`clock`]: device clock → host CLOCK_MONOTONIC (windowed minimum-delay line fit).
//! - [`transport`]: UDP sockets, ttys, pseudo-terminals, poll.
//!
//! Nothing here panics on bytes from outside (property-tested in `tests/frames.rs`).

pub mod clock;
pub mod decoder;
pub mod frame;
pub mod seq;
pub mod transport;

pub use clock::{ClockEstimate, ClockSync, ClockSyncConfig};
pub use decoder::{receive_datagram, RxCounters, StreamDecoder};
pub use frame::{CommandFrame, Frame, FrameError, SensorFrame};
pub use seq::{SeqCounters, SeqTracker, SeqVerdict};
pub use transport::{poll_readable, Link, Pty, Sent};

/// The one error type of this crate: bad configuration of a link, or an I/O failure.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Io(String),
}
