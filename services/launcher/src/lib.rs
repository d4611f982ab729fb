//! The launcher behind `steadytip run`: reads the run config, starts the processes, supervises
//! them under their restart policies, stops them in pipeline order, and scores the run from
//! its log (`steadytip_evaluate`). Also the in-process runner: the same stages, one process, no
//! IPC, deterministic.

pub mod config;
pub mod error;
pub mod faults;
pub mod inprocess;
pub mod standby;
pub mod supervise;

pub use config::{Restart, RunConfig};
pub use error::LaunchError;
