//! `steadytip bench …`: algorithm benchmarks on real recordings and on the simulator, printed
//! beside the source documents' anchor figures (docs/architecture.md, principle 5).

pub mod control;
pub mod estimation;
pub mod experiments;
pub mod hysteresis;
pub mod tremor;

use super::{Execute, Outcome};
use crate::CliError;
use clap::Subcommand;
use steadytip_contract::RATE_HZ;
use steadytip_evaluate::tip::WARMUP_SAMPLES;
use steadytip_models::hysteresis::ModelKind;

/// The simulated span a closed-loop bench scores (`bench control`, `bench estimation`).
#[derive(clap::Args, Debug, Clone)]
pub struct SimSpan {
    /// Seconds simulated per run at 2 kHz, warm-up included.
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Seconds excluded from scoring at the start (the filters converge; the tremor stage's
    /// warm-up is 2 s). The default is the run summary's warm-up, so that the figures compare.
    #[arg(long, default_value_t = WARMUP_SAMPLES as f64 / RATE_HZ)]
    pub warmup: f64,
    /// Seed of the simulator (hand motion, noise), the same for every row.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// The hysteresis model a bench identifies on the simulated stack.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum IdentifiedModel {
    /// Modified Prandtl–Ishlinskii (rate-independent).
    Mpi,
    /// Rate-dependent Prandtl–Ishlinskii (the simulated stack's own structure).
    Rdpi,
}

/// What a bench's pipeline senses the hand with (`estimation.control_sensor`).
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SensingChoice {
    /// The optical tracker ([Micron]'s instrument).
    Tracker,
    /// The all-accelerometer IMU alone ([NTU]'s instrument), the stacks driven open loop.
    Imu,
}

impl std::fmt::Display for SensingChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Every variant has a value (none is skipped).
        match clap::ValueEnum::to_possible_value(self) {
            Some(v) => f.write_str(v.get_name()),
            None => Err(std::fmt::Error),
        }
    }
}

impl From<SensingChoice> for steadytip_models::estimation::ControlSensor {
    fn from(s: SensingChoice) -> Self {
        match s {
            SensingChoice::Tracker => Self::Tracker,
            SensingChoice::Imu => Self::Imu,
        }
    }
}

impl From<steadytip_models::estimation::ControlSensor> for SensingChoice {
    fn from(s: steadytip_models::estimation::ControlSensor) -> Self {
        use steadytip_models::estimation::ControlSensor;
        match s {
            ControlSensor::Tracker => Self::Tracker,
            ControlSensor::Imu => Self::Imu,
        }
    }
}

impl From<IdentifiedModel> for ModelKind {
    fn from(m: IdentifiedModel) -> Self {
        match m {
            IdentifiedModel::Mpi => ModelKind::Mpi,
            IdentifiedModel::Rdpi => ModelKind::Rdpi,
        }
    }
}

impl std::fmt::Display for IdentifiedModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            IdentifiedModel::Mpi => "mpi",
            IdentifiedModel::Rdpi => "rdpi",
        })
    }
}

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
    /// Every experiment of [Micron] and [NTU] with a published figure, run in the simulator
    /// beside it: the document's set-up, ours, published, unit, `better`, and the simulator
    /// defaults each depends on (`--list` shows them, `--only NAME` runs some).
    Experiments(experiments::ExperimentsArgs),
}

/// The tremor and estimation benches report a message for the user (bad input, unreadable
/// file: exit 2); control and hysteresis tell usage from failed work.
impl Execute for BenchCmd {
    fn run(self) -> Result<Outcome, CliError> {
        match self {
            BenchCmd::Tremor(a) => a.run(),
            BenchCmd::Control(a) => a.run(),
            BenchCmd::Estimation(a) => a.run(),
            BenchCmd::Hysteresis(a) => a.run(),
            BenchCmd::Experiments(a) => a.run(),
        }
    }
}

/// The least and the greatest of `v` ((∞, −∞) when empty).
pub(crate) fn min_max(v: impl IntoIterator<Item = f64>) -> (f64, f64) {
    v.into_iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        })
}
