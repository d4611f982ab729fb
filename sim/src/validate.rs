//! The simulator's one error type and the checks every `[sim.*]` section validates with: each
//! error names the field as `sim.<field>`.

use thiserror::Error;

/// Errors of the simulator. Configuration errors name the field as `sim.<field>` so a user can
/// find it in the TOML file.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// A configuration value is out of its physical or numerical range.
    #[error("{field}: {reason} (got {got})")]
    InvalidConfig {
        /// Dotted path of the field, e.g. `sim.tremor_amp_m`.
        field: String,
        /// What the value must be.
        reason: String,
        /// The offending value, formatted.
        got: String,
    },
    /// The replay recording (`sim.replay.file`) cannot be used: unreadable, malformed or too
    /// short. `path` is the file actually tried (after [`crate::replay::resolve_file`]).
    #[error("sim.replay.file {}: {reason}", path.display())]
    Replay {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong with it (with the line of the first bad row when it is malformed).
        reason: String,
    },
}

pub(crate) fn bad(field: &str, reason: &str, got: impl std::fmt::Debug) -> SimError {
    SimError::InvalidConfig {
        field: format!("sim.{field}"),
        reason: reason.to_string(),
        got: format!("{got:?}"),
    }
}

/// `lo <= v <= hi` and finite.
pub(crate) fn in_range(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), SimError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(bad(
            field,
            &format!("must be finite and in {lo:e}..={hi:e}"),
            v,
        ))
    }
}

/// `0 < v <= hi` and finite (a divisor or a scale that must not vanish).
pub(crate) fn positive(field: &str, v: f64, hi: f64) -> Result<(), SimError> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(bad(field, &format!("must be finite, > 0 and <= {hi:e}"), v))
    }
}

pub(crate) fn vec_in_range(field: &str, v: &[f64], lo: f64, hi: f64) -> Result<(), SimError> {
    if v.iter().all(|x| x.is_finite() && *x >= lo && *x <= hi) {
        Ok(())
    } else {
        Err(bad(
            field,
            &format!("every component must be finite and in {lo:e}..={hi:e}"),
            v,
        ))
    }
}
