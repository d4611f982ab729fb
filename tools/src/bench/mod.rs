//! `steadytip bench …`: algorithm benchmarks on real recordings and on the simulator, printed
//! beside the source documents' anchor figures (docs/architecture.md, principle 5).

pub mod control;
pub mod estimation;
pub mod hysteresis;
pub mod tremor;

use crate::CliError;
use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Every tremor filter on every recording (M2S2 layout CSV files or folders of them) and on
    /// simulated scenarios: % of tremor RMS removed at 0 ms and at the actuation latency,
    /// delay, voluntary distortion, cost; beside the published anchors.
    Tremor(tremor::TremorArgs),
    /// Closed-loop tremor cancellation in the simulator, lockstep in-process, for every
    /// controller (none, feedback, feedback_ff, predictive) on hold, pointing, tracing, the
    /// M2S2 replay and the clamped floor: tip RMS / max error, reductions, attenuation at 10 Hz.
    Control(control::ControlArgs),
    /// Estimation in the simulator against truth: orientation error of every filter
    /// (quaternion KF on differential or 3-gyro rate, TRIAD, pure integration, tracker), body
    /// rate per source, [NTU]'s angular-resolution table (6A vs 3G-3A), tip displacement.
    Estimation(estimation::EstimationArgs),
    /// [NTU]'s hysteresis tracking table on the simulator's piezo stack: identify a
    /// rate-independent (mpi) and a rate-dependent (rdpi) model open loop, then track
    /// multi-frequency non-stationary sinusoids with no model, each inverse; rmse and max
    /// error in µm and % of p-p beside [NTU]'s.
    Hysteresis(hysteresis::HysteresisArgs),
}

/// Runs a bench. The tremor and estimation benches report a message for the user (bad input,
/// unreadable file: exit 2); control and hysteresis tell usage from failed work.
pub fn run(cmd: BenchCmd) -> Result<(), CliError> {
    match cmd {
        BenchCmd::Tremor(a) => tremor::run(&a).map_err(CliError::Input),
        BenchCmd::Control(a) => control::run(&a),
        BenchCmd::Estimation(a) => estimation::run(&a).map_err(CliError::Input),
        BenchCmd::Hysteresis(a) => hysteresis::run(&a),
    }
}
