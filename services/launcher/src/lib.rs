//! The launcher behind `steadytip run`: reads the run config, starts the processes, supervises
//! them under their restart policies, stops them in pipeline order, and writes the summary,
//! which it reads from the log (the log is the source of truth). Also the in-process runner:
//! the same stages, one process, no IPC, deterministic.

pub mod compare;
pub mod config;
pub mod error;
pub mod faults;
pub mod inprocess;
pub mod standby;
pub mod summary;
pub mod supervise;

pub use config::{Restart, RunConfig};
pub use error::LaunchError;
pub use summary::Summary;
