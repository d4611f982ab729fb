//! Scoring a run from its log. The log is the source of truth: a restarted process loses
//! nothing of the figures, and any recording — a live run, an in-process run, a bench
//! recording — is scored by the same code. [`evaluate`] is the whole verdict a run gets;
//! [`tip::TipError`] is the one tip-error definition the bench and the device emulator share.

pub mod compare;
mod error;
pub mod faults;
pub mod latency;
pub mod loss;
pub mod safety;
pub mod segments;
pub mod summary;
pub mod tip;

pub use error::EvalError;
pub use summary::{Death, Summary};

use std::path::PathBuf;
use steadytip_runtime::ClockMode;

/// The run's own limits, from its config, that the log is judged against.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub clock: ClockMode,
    /// Actuator drive range, `0..=max_v` V.
    pub max_v: f64,
    /// Fastest commanded tip motion on the wall clock, m/s.
    pub max_slew_m_per_s: f64,
    /// How far the instrument may fall behind real time before the run counts as degraded, s.
    pub max_behind_s: f64,
}

/// Everything the log says of a run: [`summary::analyze`], the outcome of each fault the
/// launcher carried out (`faults`; empty for a log read afterwards), the unsafe commands and
/// the logger's losses. The caller adds what only it knows (wall time, deaths, the pids it
/// started: [`Summary::count_rogue`]) and then calls [`Summary::judge`].
pub fn evaluate(
    segments: &[PathBuf],
    limits: &Limits,
    faults: Vec<faults::FaultEvent>,
) -> Result<Summary, EvalError> {
    let mut s = summary::analyze(segments)?;
    s.clock = limits.clock.as_str().into();
    s.faults = faults;
    faults::outcomes(segments, &mut s.faults)?;
    s.unsafe_commands = safety::unsafe_commands(
        segments,
        limits.max_v,
        limits.max_slew_m_per_s,
        limits.clock,
    )?;
    s.logger_loss = loss::logger_loss(segments)?;
    s.logger_samples_lost = s.logger_loss.total();
    Ok(s)
}
