//! What every steadytip process shares besides the contract: the bus with its single QoS
//! policy, the 2 kHz clock, signal handling, realtime setup, config loading, the common
//! service arguments and the latency histogram.

pub mod args;
pub mod bus;
pub mod clock;
pub mod config;
pub mod error;
pub mod guard;
pub mod hist;
pub mod owners;
pub mod pipe;
pub mod rt;
pub mod shell;
pub mod signals;
pub mod timer;

pub use args::{ClockMode, InstrumentArgs, ServiceArgs};
pub use bus::{wait_loop, Bus, Input, Output, Received, Role, Wake};
pub use error::RuntimeError;
pub use shell::{exit_on_error, stderr_line, Shell};
pub use timer::{wait_loop_with_timer, DeadlineTimer};
