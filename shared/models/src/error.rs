//! The one error type of the crate, and the range checks every config shares.
//!
//! Configuration is refused at start with a message naming the field (docs/architecture.md,
//! principle 4), so every check takes the dotted path of the field it guards.

/// Why a stage could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A config value is out of range or non-finite; `field` is its dotted path in the config
    /// file (e.g. `tremor.cutoff_hz`) so the operator can find it.
    #[error("{field}: {reason}")]
    InvalidConfig { field: String, reason: String },
    /// An input sample cannot be used by an algorithm (e.g. TRIAD with collinear vectors);
    /// `what` names the algorithm or input.
    #[error("{what}: {reason}")]
    InvalidInput { what: String, reason: String },
    /// Data given to an identification is unusable (too short, non-finite, constant drive).
    #[error("{0}")]
    InvalidData(String),
}

impl ModelError {
    pub(crate) fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ModelError::InvalidConfig {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl ModelError {
    pub(crate) fn input(what: impl Into<String>, reason: impl Into<String>) -> Self {
        ModelError::InvalidInput {
            what: what.into(),
            reason: reason.into(),
        }
    }
}

/// Joins a section and a field into the dotted path used in messages.
pub(crate) fn path(section: &str, field: &str) -> String {
    if section.is_empty() {
        field.to_string()
    } else {
        format!("{section}.{field}")
    }
}

pub(crate) fn finite(field: &str, v: f64) -> Result<(), ModelError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ModelError::invalid(
            field,
            format!("must be finite (got {v})"),
        ))
    }
}

pub(crate) fn positive(field: &str, v: f64) -> Result<(), ModelError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ModelError::invalid(
            field,
            format!("must be finite and > 0 (got {v})"),
        ))
    }
}

pub(crate) fn non_negative(field: &str, v: f64) -> Result<(), ModelError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ModelError::invalid(
            field,
            format!("must be finite and >= 0 (got {v})"),
        ))
    }
}

pub(crate) fn non_zero(field: &str, v: f64) -> Result<(), ModelError> {
    if v.is_finite() && v != 0.0 {
        Ok(())
    } else {
        Err(ModelError::invalid(
            field,
            format!("must be finite and non-zero (got {v})"),
        ))
    }
}

/// A filter corner must sit strictly between 0 and half the sample rate, or the bilinear
/// prewarp `tan(π f / fs)` is meaningless.
pub(crate) fn below_nyquist(field: &str, f_hz: f64, rate_hz: f64) -> Result<(), ModelError> {
    if f_hz.is_finite() && f_hz > 0.0 && f_hz < rate_hz / 2.0 {
        Ok(())
    } else {
        Err(ModelError::invalid(
            field,
            format!("must be > 0 and below the Nyquist rate (got {f_hz})"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_names_the_field() {
        let e = below_nyquist("tremor.cutoff_hz", -1.0, 2000.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "tremor.cutoff_hz: must be > 0 and below the Nyquist rate (got -1)"
        );
    }
}
