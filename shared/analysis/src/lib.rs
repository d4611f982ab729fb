//! `steadytip-analysis`: offline signal analysis for the bench (no clock, no IPC).
//!
//! * [`allan`]: overlapping Allan deviation (same estimator as Python `allantools.oadev`,
//!   `data_type='freq'`), its confidence (equivalent degrees of freedom) and the IEEE-952
//!   noise terms read off the log-log curve;
//! * [`plot`]: the log-log Allan plot as SVG;
//! * [`identify`]: residual diagnosis and greedy selection of the effect a model lacks.

pub mod allan;
pub mod identify;
pub mod plot;

use thiserror::Error;

/// Errors of every analysis in this crate.
#[derive(Debug, Error)]
pub enum AnalysisError {
    /// The input series cannot be analysed as given (too short, non-finite values, bad rate).
    #[error("{what}: {reason}")]
    Input { what: String, reason: String },
    /// Writing a plot failed.
    #[error("plot {path}: {reason}")]
    Plot {
        path: std::path::PathBuf,
        reason: String,
    },
}

impl AnalysisError {
    pub fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        AnalysisError::Input {
            what: what.into(),
            reason: reason.into(),
        }
    }
}
