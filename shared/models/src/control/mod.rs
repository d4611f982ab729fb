//! Actuation stage: the controllers behind one safety layer.
//!
//! | `[actuation] controller` | law |
//! |---|---|
//! | `none`        | uncompensated: the manipulator stays at neutral |
//! | `feedback`    | PID on the tip error, [Micron] eq. 14: `d = Kp·e + Ki∫e + Kd·ė`, `e = set point − tip` |
//! | `feedback_ff` | PID + Kalman feedforward on the estimated hand velocity, eqs. 17–18: `d = d_fb + α·d_ff`, `d_ff = −(Kp_ff·v + Ki_ff∫v + Kd_ff·a)` with `v` the Kalman null-tip velocity above the voluntary band |
//! | `predictive` (default) | feedforward of the tremor stage's *predicted* tremor over the loop latency plus the actuator's phase lag at the tremor frequency, divided by the actuator's gain there, plus slow integral feedback on the tip error |
//!
//! All controllers compute a world-frame tip displacement, rotate it into the body frame and
//! pass it to the shared safety layer: workspace clamp (scaling toward neutral, see
//! [`Manipulator::clamp_to_workspace`]), slew limit, hold then ramp to neutral on stale,
//! invalid or non-finite input. The closed-form inverse kinematics then gives the stack
//! extensions and, for every controller that drives the piezos, the inverse hysteresis model
//! (optional, [`ActuatorModel`]) the drive voltages; without a model the linear map of
//! [`Manipulator::volts_from_ext`] is used. Whatever the inputs, the command is finite, inside
//! the workspace and the drive range (property test in `tests.rs`).
//!
//! | file | what |
//! |---|---|
//! | `config.rs` | the `[actuation]` section: which law, its gains, the safety layer's limits |
//! | `actuator.rs` | the inverse hysteresis of the three stacks |
//! | `laws.rs` | the control laws (feedback, feedforward, predictive) |
//! | `safety.rs` | freshness, the wall-clock slew budget, hold then ramp to neutral |

mod actuator;
mod config;
mod laws;
mod safety;
#[cfg(test)]
mod tests;

pub use actuator::ActuatorModel;
pub use config::{
    ControllerConfig, ControllerKind, FeedforwardConfig, PidConfig, PredictiveConfig,
};
pub use safety::STALE_PERIODS;
use safety::{usable_pose, Freshness};

use crate::error::ModelError;
use crate::filters::Butterworth2;
use crate::hysteresis::HysteresisModelFile;
use crate::kinematics::manipulator::Manipulator;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::f64::consts::PI;
use steadytip_contract::{flags, CommandSample, Header, IntentSample, StateSample};

/// Per-law state.
#[derive(Debug, Clone, PartialEq)]
struct LawState {
    /// PID integral (feedback) or slow integral (predictive), world frame, m.
    integral_m: [f64; 3],
    /// Voluntary-band low-pass of the null-tip velocity (feedforward).
    vel_lp: [Butterworth2; 3],
    vel_lp_started: bool,
    /// Leaky ∫v, m.
    ff_int_m: [f64; 3],
}

/// The controller remembers the displacement it last commanded: every new command, whether
/// tracking, holding or ramping, starts from there under the slew limit, so the tip never
/// jumps when the mode changes.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    kind: ControllerKind,
    manip: Manipulator,
    actuator: Option<ActuatorModel>,
    dt_s: f64,
    lead_s: f64,
    ki_per_s: f64,
    pid: PidConfig,
    ff: FeedforwardConfig,
    predictive: PredictiveConfig,
    max_step_m: f64,
    hold_periods: u32,
    ramp_periods: u32,
    /// Bound on each integral axis, m: more than the manipulator can ever reach is useless.
    integral_limit_m: f64,
    law: LawState,
    fresh_law: LawState,
    disp_body_m: [f64; 3],
    last_header: Header,
    stale_periods: u32,
    ramp_from_m: [f64; 3],
    /// A period of the configured rate, ns: the unit of the deadline and of the safe-state
    /// steps.
    period_ns: u64,
    /// The clock of the safe state ([`Self::step_at`], [`Self::tick`]).
    fresh: Freshness,
    /// Travel the slew limit still allows on the wall clock, m, and when it was last
    /// refilled (realtime calls only: `None` until the first).
    wall_budget: Option<(u64, f64)>,
    /// `CORRUPT_INPUT` when an input refused since the last one acted on failed its guard:
    /// the safe state's commands then say why they are safe-state ([`Self::refuse`]).
    refused_cause: u32,
    /// The most one command may move now, m: `max_step_m`, or less while the wall-clock
    /// budget is short (commands published faster than the sample rate).
    step_cap_m: f64,
}

impl Controller {
    /// Without a hysteresis model (linear drive). Refuses a config naming a
    /// `hysteresis_file`: the shell must load it and call [`Self::with_actuator_model`].
    pub fn new(cfg: &ControllerConfig) -> Result<Self, ModelError> {
        if let Some(f) = &cfg.hysteresis_file {
            return Err(ModelError::invalid(
                "actuation.hysteresis_file",
                format!(
                    "{f}: the model must be loaded by the caller (Controller::with_actuator_model)"
                ),
            ));
        }
        Self::with_actuator_model(cfg, None)
    }

    /// With the hysteresis model of the stacks (the parsed `hysteresis_file`), if any.
    pub fn with_actuator_model(
        cfg: &ControllerConfig,
        model: Option<&HysteresisModelFile>,
    ) -> Result<Self, ModelError> {
        cfg.validate()?;
        let manip = Manipulator::new(&cfg.manipulator)?;
        let actuator = model
            .map(|m| {
                ActuatorModel::new(
                    m,
                    cfg.hysteresis_input_range_v,
                    &cfg.manipulator,
                    cfg.rate_hz,
                )
            })
            .transpose()
            .map_err(|e| match e {
                ModelError::InvalidConfig { field, reason } if !field.starts_with("actuation") => {
                    ModelError::invalid("actuation.hysteresis_file", format!("{field}: {reason}"))
                }
                other => other,
            })?;
        let dt_s = 1.0 / cfg.rate_hz;
        let ramp_periods = (cfg.ramp_s * cfg.rate_hz).ceil().min(f64::from(u32::MAX)) as u32;
        let lp = Butterworth2::new(cfg.feedforward.split_hz, cfg.rate_hz)?;
        let law = LawState {
            integral_m: [0.0; 3],
            vel_lp: [lp.clone(), lp.clone(), lp],
            vel_lp_started: false,
            ff_int_m: [0.0; 3],
        };
        Ok(Self {
            kind: cfg.controller,
            integral_limit_m: manip.reach_bound_m(),
            manip,
            actuator,
            dt_s,
            lead_s: cfg.lead_s,
            ki_per_s: cfg.ki_per_s,
            pid: cfg.pid.clone(),
            ff: cfg.feedforward.clone(),
            predictive: cfg.predictive.clone(),
            max_step_m: cfg.max_slew_m_per_s * dt_s,
            hold_periods: cfg.hold_periods,
            ramp_periods,
            fresh_law: law.clone(),
            law,
            disp_body_m: [0.0; 3],
            last_header: Header::default(),
            stale_periods: 0,
            ramp_from_m: [0.0; 3],
            period_ns: (1e9 / cfg.rate_hz).round().max(1.0) as u64,
            fresh: Freshness::default(),
            wall_budget: None,
            step_cap_m: f64::INFINITY,
            refused_cause: 0,
        })
    }

    pub fn manipulator(&self) -> &Manipulator {
        &self.manip
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// The integral term of the law (world frame, m): for evaluation tools that split the
    /// command into its parts.
    pub fn integral_m(&self) -> [f64; 3] {
        self.law.integral_m
    }

    /// Whether drive voltages go through the inverse hysteresis model.
    pub fn has_actuator_model(&self) -> bool {
        self.actuator.is_some()
    }

    /// One control period for a fresh pair of inputs of the same sample.
    /// (Lockstep: no clock; on a realtime clock, [`Self::step_at`] decides whether the inputs
    /// are fresh enough for it.) The safe state's clock ([`Self::tick`]) starts over from
    /// this input's sample time.
    pub fn step(&mut self, intent: &IntentSample, state: &StateSample) -> CommandSample {
        self.last_header = intent.header;
        self.refused_cause = 0;
        // After the end of the run, silence is not a fault.
        self.fresh = Freshness {
            last_sample_ns: (intent.header.flags & flags::END_OF_RUN == 0)
                .then_some(intent.header.t_sample_ns),
            steps: 0,
        };
        let Some(q) = usable_pose(intent, state) else {
            // Say why: a refused (corrupt) input, or merely an unusable pose.
            let corrupt = (intent.header.flags | state.header.flags) & flags::CORRUPT_INPUT;
            return self.degrade(intent.header, flags::INVALID_INPUT | corrupt);
        };
        let (d_world, candidate) = self.law(intent, state);
        let d_body = q.inverse() * d_world;

        let (clamped, sat_ws) = self
            .manip
            .clamp_to_workspace(&[d_body.x, d_body.y, d_body.z]);
        let (disp, sat_slew) = self.slew_from_last(&clamped);
        let saturated = sat_ws || sat_slew;
        if !saturated {
            // Anti-windup: integrate only while the command is what was asked for.
            self.law.integral_m = candidate;
        }
        self.stale_periods = 0;
        self.disp_body_m = disp;
        let mut header = intent.header;
        if saturated {
            header.flags |= flags::SATURATED;
        }
        self.command(header)
    }

    fn command(&mut self, header: Header) -> CommandSample {
        let ext = self.manip.inverse(&self.disp_body_m);
        let piezo_v = match (&mut self.actuator, self.kind) {
            (Some(a), k) if k != ControllerKind::None => a.volts(&ext),
            _ => self.manip.volts_from_ext(&ext),
        };
        CommandSample {
            header,
            piezo_v,
            tip_offset_m: self.disp_body_m,
        }
    }
}
