//! `steadytip-datasets`: readers for recorded data.
//!
//! One module per dataset format; every reader returns [`DataError`] with the file and line of
//! the first bad row, never panics on outside input.

pub mod mpu6050;
pub mod piezo;
pub mod repoimu;

use std::path::PathBuf;
use thiserror::Error;

/// Errors of every reader in this crate.
#[derive(Debug, Error)]
pub enum DataError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file was read but its content is not what the format says.
    #[error("{path}: line {line}: {reason}")]
    Format {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}

pub mod m2s2;
