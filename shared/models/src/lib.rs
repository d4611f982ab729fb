//! Pure pipeline stages of steadytip and the models they are built from.
//!
//! Every stage is a state machine with `step(&input) -> output`: no clock, no I/O, no
//! randomness (docs/architecture.md, principle 1). The service binaries only wire config and bus
//! around them, so the whole pipeline also runs in one process ([`Pipeline`]) and a lockstep
//! multi-process run reproduces it bit for bit. Each stage copies the input header and only
//! ORs in its own [`steadytip_contract::flags`]; publish times are the shell's business.
//!
//! Rooms by role: the stages ([`sensing`], [`estimation`], [`tremor`], [`control`], the last a
//! folder with the control laws, the actuator model and the safety layer); the filters and
//! estimators they are built from ([`filters`]: Butterworth, Kalman filters, the orientation
//! KF, the 15-state pose KF, the augmented-state KF and the inertial chain); [`kinematics`]
//! (the IMU's differential kinematics and the manipulator); [`hysteresis`] models and their
//! inverses; the sensing [`calibration`]. Model files are read only through [`files`]; fitting
//! lives in `steadytip-fit`, which no realtime service links.

// Per-axis code indexes several parallel `[f64; 3]` arrays (measurement, filter, output
// fields) with one index; zipping four iterators would be harder to read.
#![allow(clippy::needless_range_loop)]

// The four stages: sensing → estimation → tremor → control (actuation).
pub mod control;
pub mod estimation;
pub mod sensing;
pub mod tremor;

// The models they are built from.
pub mod calibration;
pub mod filters;
pub mod hysteresis;
pub mod kinematics;

pub mod error;
pub mod files;

#[cfg(test)]
mod testutil;

pub use control::{ActuatorModel, Controller, ControllerConfig, ControllerKind};
pub use error::ModelError;
pub use estimation::{Estimator, EstimatorConfig};
pub use files::ModelFiles;
pub use filters::kalman::CaKalman1;
pub use filters::orientation::{ImuSample, OrientationKf, OrientationKfConfig, OrientationOutput};
pub use filters::Butterworth2;
pub use kinematics::manipulator::{Manipulator, ManipulatorConfig};
pub use sensing::{Sensing, SensingConfig};
pub use tremor::{AxisFilter, FilterKind, TremorBank, TremorConfig, TremorFilter};

use serde::{Deserialize, Serialize};
use steadytip_contract::{CalibratedSample, CommandSample, IntentSample, RawSample, StateSample};

/// Configuration of the whole control path; the section names are the ones used in field
/// paths of [`ModelError`] messages.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub sensing: SensingConfig,
    pub estimation: EstimatorConfig,
    pub tremor: TremorConfig,
    pub actuation: ControllerConfig,
}

impl PipelineConfig {
    /// Checks every section, and that the stages agree on the sample rate: a filter designed
    /// for another rate would silently have other corners and gains.
    pub fn validate(&self) -> Result<(), ModelError> {
        self.sensing.validate_in("sensing")?;
        self.estimation.validate_in("estimation")?;
        self.tremor.validate_in("tremor")?;
        self.actuation.validate_in("actuation")?;
        let rate = self.estimation.rate_hz;
        for (field, r) in [
            ("tremor.rate_hz", self.tremor.rate_hz),
            ("actuation.rate_hz", self.actuation.rate_hz),
        ] {
            if r != rate {
                return Err(ModelError::invalid(
                    field,
                    format!("must equal estimation.rate_hz ({rate}) (got {r})"),
                ));
            }
        }
        Ok(())
    }
}

/// The four stages in process-graph order: the core of the in-process runner.
#[derive(Debug, Clone, PartialEq)]
pub struct Pipeline {
    pub sensing: Sensing,
    pub estimator: Estimator,
    pub tremor: TremorFilter,
    pub controller: Controller,
}

impl Pipeline {
    /// With the models of the files `cfg` names, parsed by the caller
    /// ([`ModelFiles::load`]; `ModelFiles::default()` for a config that names none).
    pub fn new(cfg: &PipelineConfig, models: &ModelFiles) -> Result<Self, ModelError> {
        cfg.validate()?;
        Ok(Self {
            sensing: Sensing::with_calibration(&cfg.sensing, models.calibration.clone())?,
            estimator: Estimator::new(&cfg.estimation)?,
            tremor: TremorFilter::new(&cfg.tremor)?,
            controller: Controller::with_actuator_model(
                &cfg.actuation,
                models.hysteresis.as_ref(),
            )?,
        })
    }

    /// Runs sample k through all four stages; the command is for sample k.
    pub fn step(&mut self, raw: &RawSample) -> StageOutputs {
        self.step_timed(raw, || 0).0
    }

    /// As [`Self::step`], with the time each part took by `clock` (ns), in the order of
    /// [`PIPELINE_PARTS`]: the estimation's inertial chain is a part of its own, as the
    /// estimation process runs it after publishing `state` (off the control path).
    pub fn step_timed(
        &mut self,
        raw: &RawSample,
        clock: impl Fn() -> u64,
    ) -> (StageOutputs, [u64; 5]) {
        let mut cost_ns = [0; 5];
        let mut t = clock();
        let mut lap = |i: usize| {
            let now = clock();
            cost_ns[i] = now.saturating_sub(t);
            t = now;
        };
        let cal = self.sensing.step(raw);
        lap(0);
        let state = self.estimator.step(&cal);
        lap(1);
        self.estimator.step_inertial(&cal);
        lap(2);
        let intent = self.tremor.step(&state);
        lap(3);
        let cmd = self.controller.step(&intent, &state);
        // The estimation process reads the commands before its next sample (tip fusion).
        self.estimator.observe_command(&cmd);
        lap(4);
        ((cal, state, intent, cmd), cost_ns)
    }
}

/// What the four stages publish for one sample.
pub type StageOutputs = (CalibratedSample, StateSample, IntentSample, CommandSample);

/// The parts [`Pipeline::step_timed`] times, in order.
pub const PIPELINE_PARTS: [&str; 5] = [
    "sensing",
    "estimation",
    "inertial (off path)",
    "tremor",
    "actuation",
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
    use steadytip_contract::{flags, Header};

    fn raw(k: u64) -> RawSample {
        let t = k as f64 / 2000.0;
        let tremor = 30e-6 * (2.0 * PI * 10.0 * t).sin();
        RawSample {
            header: Header {
                seq: k,
                t_sample_ns: k * 500_000,
                ..Default::default()
            },
            accel_v: [2.5; 6],
            mag_v: [2.5; 3],
            temp_v: 0.75,
            tracker_tip_pos_m: [tremor, 0.0, 0.18],
            tracker_handle_pos_m: [tremor, 0.0, 0.0],
            tracker_handle_quat: [1.0, 0.0, 0.0, 0.0],
            tracker_valid: u32::from(k % 500 != 250),
            gyro_valid: 0,
            gyro_rad_s: [0.0; 3],
        }
    }

    #[test]
    fn pipeline_runs_and_is_deterministic() {
        let cfg = PipelineConfig::default();
        let mut a = Pipeline::new(&cfg, &ModelFiles::default()).unwrap();
        let mut b = Pipeline::new(&cfg, &ModelFiles::default()).unwrap();
        for k in 0..3000 {
            let r = raw(k);
            let (ca, sa, ia, ma) = a.step(&r);
            let (cb, sb, ib, mb) = b.step(&r);
            // Bit-identical, NaN-safe comparison through the bit patterns.
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&ma.piezo_v), bits(&mb.piezo_v));
            assert_eq!((ca, sa, ia), (cb, sb, ib));
            assert_eq!(ma.header.seq, k);
            assert!(ma.piezo_v.iter().all(|v| (0.0..=100.0).contains(v)));
            if k % 500 == 250 {
                assert_ne!(ma.header.flags & flags::HOLD, 0);
                assert_ne!(ma.header.flags & flags::TRACKER_LOST, 0);
            }
        }
    }

    #[test]
    fn config_from_toml_names_fields() {
        let cfg: PipelineConfig = toml::from_str("[tremor]\ncutoff_hz = 3.0\n").unwrap();
        assert_eq!(cfg.tremor.cutoff_hz, 3.0);
        assert_eq!(cfg.actuation, ControllerConfig::default());
        assert!(toml::from_str::<PipelineConfig>("[tremor]\ncutof_hz = 3.0\n").is_err());
        let cfg: PipelineConfig = toml::from_str("[tremor]\ncutoff_hz = -1.0\n").unwrap();
        assert_eq!(
            Pipeline::new(&cfg, &ModelFiles::default())
                .unwrap_err()
                .to_string(),
            "tremor.cutoff_hz: must be > 0 and below the Nyquist rate (got -1)"
        );
        let cfg: PipelineConfig =
            toml::from_str("[actuation.manipulator]\nstroke_m = -1.0\n").unwrap();
        assert!(Pipeline::new(&cfg, &ModelFiles::default())
            .unwrap_err()
            .to_string()
            .starts_with("actuation.manipulator.stroke_m:"));
        let cfg: PipelineConfig = toml::from_str("[tremor]\nrate_hz = 1000.0\n").unwrap();
        assert!(Pipeline::new(&cfg, &ModelFiles::default())
            .unwrap_err()
            .to_string()
            .starts_with("tremor.rate_hz:"));
        let json = serde_json::to_string(&PipelineConfig::default()).unwrap();
        let back: PipelineConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, PipelineConfig::default());
    }
}
