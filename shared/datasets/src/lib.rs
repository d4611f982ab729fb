//! `steadytip-datasets`: readers for recorded data.
//!
//! One module per dataset format; every reader returns [`DataError`] with the file and line of
//! the first bad row, never panics on outside input.

pub mod mpu6050;
pub mod piezo;
pub mod repoimu;
pub mod table;

use std::path::{Path, PathBuf};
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

/// Where a folder of the shared recordings is: `$STEADYTIP_DATA/<sub>` if that variable is set,
/// else the first `shared/data/<sub>` found walking up from `start` (the data folder sits beside
/// the project root, and a git worktree may sit deeper than the main checkout). `sub = ""` is the
/// data folder itself.
pub fn find_data_dir(start: &Path, sub: &str) -> Option<PathBuf> {
    if let Some(d) = std::env::var_os("STEADYTIP_DATA") {
        return Some(PathBuf::from(d).join(sub));
    }
    start
        .ancestors()
        .map(|a| a.join("shared/data").join(sub))
        .find(|d| d.is_dir())
}
