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
//! the workspace and the drive range (property test below).

use crate::error::{non_negative, path, positive, ModelError};
use crate::filters::Butterworth2;
use crate::hysteresis::{Hysteresis, HysteresisModelFile, InverseHysteresis};
use crate::manipulator::{Manipulator, ManipulatorConfig};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use steadytip_contract::{flags, CommandSample, Header, IntentSample, StateSample};

/// Which control law drives the manipulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerKind {
    /// Uncompensated: neutral command.
    None,
    /// PID feedback on the tip error ([Micron], eq. 14).
    Feedback,
    /// PID feedback + Kalman feedforward on the hand velocity ([Micron], eqs. 17–18).
    FeedbackFf,
    /// Feedforward of the predicted tremor with latency and actuator-dynamics compensation,
    /// plus integral feedback.
    #[default]
    #[serde(alias = "ours")]
    Predictive,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 4] = [
        ControllerKind::None,
        ControllerKind::Feedback,
        ControllerKind::FeedbackFf,
        ControllerKind::Predictive,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::None => "none",
            ControllerKind::Feedback => "feedback",
            ControllerKind::FeedbackFf => "feedback_ff",
            ControllerKind::Predictive => "predictive",
        }
    }
}

/// Gains of the PID on the world-frame tip error ([Micron], eq. 14). The output is a tip
/// displacement, so `kp` is dimensionless, `ki_per_s` in 1/s, `kd_s` in s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidConfig {
    pub kp: f64,
    pub ki_per_s: f64,
    pub kd_s: f64,
}

impl Default for PidConfig {
    fn default() -> Self {
        // Chosen on the simulator's 120 Hz, ζ = 0.2 stacks and ~1.5 ms loop delay: an integral
        // crossover near 25 Hz keeps the resonance peak below unity loop gain.
        Self {
            kp: 0.2,
            ki_per_s: 150.0,
            kd_s: 0.0,
        }
    }
}

impl PidConfig {
    fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        non_negative(&path(s, "kp"), self.kp)?;
        non_negative(&path(s, "ki_per_s"), self.ki_per_s)?;
        non_negative(&path(s, "kd_s"), self.kd_s)
    }
}

/// The Kalman feedforward of [Micron] (eqs. 16–18): a PID on the hand-velocity error
/// `ṗ_h − ṗ_s`, with the set-point velocity taken as the voluntary band of the hand velocity
/// (below `split_hz`), so `v` is the Kalman null-tip velocity high-passed at `split_hz`.
/// `∫v` is leaky (corner `leak_hz`) so a velocity bias cannot wind it up. `ki` is
/// dimensionless (∫v is a displacement), `kp_s` in s (a lead), `kd_s2` in s².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedforwardConfig {
    pub kp_s: f64,
    pub ki: f64,
    pub kd_s2: f64,
    /// Aggressiveness α of eq. 18: `d = d_fb + α·d_ff`. The seed leaves it to the operator;
    /// default 0.75: on `steadytip bench control` the feedback + feedforward error is lowest
    /// at α = 0.7–0.8 on every seed (1–3) and task (hold, pointing, tracing) tried, 15–20 %
    /// below α = 1 (the feedback already answers part of what the feedforward cancels).
    pub aggressiveness: f64,
    pub split_hz: f64,
    pub leak_hz: f64,
}

impl Default for FeedforwardConfig {
    fn default() -> Self {
        Self {
            kp_s: 0.001,
            ki: 1.0,
            kd_s2: 0.0,
            aggressiveness: 0.75,
            split_hz: 1.0,
            leak_hz: 0.5,
        }
    }
}

impl FeedforwardConfig {
    fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        crate::error::finite(&path(s, "kp_s"), self.kp_s)?;
        crate::error::finite(&path(s, "ki"), self.ki)?;
        crate::error::finite(&path(s, "kd_s2"), self.kd_s2)?;
        non_negative(&path(s, "aggressiveness"), self.aggressiveness)?;
        crate::error::below_nyquist(&path(s, "split_hz"), self.split_hz, rate_hz)?;
        non_negative(&path(s, "leak_hz"), self.leak_hz)?;
        if self.leak_hz * 2.0 * PI / rate_hz >= 1.0 {
            return Err(ModelError::invalid(
                path(s, "leak_hz"),
                format!("must be well below the sample rate (got {})", self.leak_hz),
            ));
        }
        Ok(())
    }
}

/// What `predictive` knows about the actuator between command and tip (identified once).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictiveConfig {
    /// Latency from the state's sample to the tip response, s: tracker age, the hold of the
    /// command over a period (half a period on average), command latency, pure drive delay.
    pub latency_s: f64,
    /// Natural frequency of the stacks' mechanical mode, Hz (0 = no resonance model).
    pub natural_freq_hz: f64,
    pub damping_ratio: f64,
    /// First-order lag of the amplifier, s.
    pub amplifier_lag_s: f64,
}

impl Default for PredictiveConfig {
    fn default() -> Self {
        Self {
            // The tracker's reading is one sample old, which neither the estimation nor the
            // tremor stage knows; the rest of the loop (the command held over a period, the
            // stacks' lag) is the actuator's phase lag added in `null_advance`. Checked with
            // `bench control --breakdown` (hold, replay): the tip's lag behind the tremor is
            // within ±0.1 ms, and 0.3–0.7 ms move the predictive controller's figures by < 1 %.
            latency_s: 0.0005,
            natural_freq_hz: 120.0,
            damping_ratio: 0.2,
            amplifier_lag_s: 1e-4,
        }
    }
}

impl PredictiveConfig {
    fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        non_negative(&path(s, "latency_s"), self.latency_s)?;
        if self.latency_s > 0.05 {
            return Err(ModelError::invalid(
                path(s, "latency_s"),
                format!("must be <= 0.05 s (got {})", self.latency_s),
            ));
        }
        non_negative(&path(s, "natural_freq_hz"), self.natural_freq_hz)?;
        non_negative(&path(s, "damping_ratio"), self.damping_ratio)?;
        non_negative(&path(s, "amplifier_lag_s"), self.amplifier_lag_s)
    }

    /// Gain and phase lag (rad, ≥ 0 for a lag) of amplifier + resonance at `f_hz`.
    pub fn response(&self, f_hz: f64) -> (f64, f64) {
        let w = 2.0 * PI * f_hz;
        let (mut g, mut lag) = (1.0, (w * self.amplifier_lag_s).atan());
        g /= (1.0 + (w * self.amplifier_lag_s).powi(2)).sqrt();
        if self.natural_freq_hz > 0.0 {
            let r = f_hz / self.natural_freq_hz;
            let (re, im) = (1.0 - r * r, 2.0 * self.damping_ratio * r);
            g /= (re * re + im * im).sqrt();
            lag += im.atan2(re);
        }
        (g, lag)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub rate_hz: f64,
    /// `none` | `feedback` | `feedback_ff` | `predictive`.
    pub controller: ControllerKind,
    pub manipulator: ManipulatorConfig,
    /// `predictive` without a tremor prediction (`prediction_horizon_ns = 0`): how far ahead the
    /// null tip is extrapolated by its velocity, s.
    pub lead_s: f64,
    /// Integral gain of `predictive` on the world-frame tip error, 1/s: removes slow offsets
    /// (tip-offset calibration, piezo gain error) that feedforward alone leaves.
    pub ki_per_s: f64,
    /// Largest change of the commanded tip displacement per second, per body axis, m/s: keeps
    /// the piezos and the tissue safe from steps (start-up, tracker re-acquisition).
    pub max_slew_m_per_s: f64,
    /// Periods the last command is held when inputs are stale, before ramping to neutral:
    /// rides through a single late or lost sample without moving the tip.
    pub hold_periods: u32,
    /// Duration of the ramp from the held displacement to neutral, s.
    pub ramp_s: f64,
    /// Feedback of `feedback` and `feedback_ff`.
    pub pid: PidConfig,
    /// Feedforward of `feedback_ff`.
    pub feedforward: FeedforwardConfig,
    #[serde(alias = "ours")]
    pub predictive: PredictiveConfig,
    /// Hysteresis model of one stack (`HysteresisModelFile` TOML, µm and V), whose exact
    /// inverse turns extensions into drive voltages. Loaded by the shell (the stage does no
    /// I/O): build with [`Controller::with_actuator_model`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hysteresis_file: Option<String>,
    /// The file's drive range that corresponds to this instrument's `0..volts_per_stroke`,
    /// V. Unset: the file is of this instrument's stacks (its V are our V, its µm our
    /// extension). Set (e.g. `config/actuator.toml`, a 45 µm stack fitted at 0–3.6 V): the
    /// drive is mapped linearly onto the range and the displacement scaled so that the file's
    /// major loop over the range spans `manipulator.stroke_m`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hysteresis_input_range_v: Option<[f64; 2]>,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2000.0,
            controller: ControllerKind::default(),
            manipulator: ManipulatorConfig::default(),
            lead_s: 0.0005,
            // The integral integrates the tip tracker's noise too: what it passes grows as
            // √ki (a first-order loop's noise bandwidth is ki/4 Hz), and at 20/s it was most of
            // the clamped floor (bench control --breakdown: 1.9 µm of 2.1). 5/s (τ = 0.2 s)
            // still removes offsets and the creep's 1 s and 10 s modes; measured with the simulator's seed 1, predictive:
            // hold 3.34 → 3.20 µm, clamped 1.15 → 0.85, replay 9.98 → 9.92, seed 2 hold
            // 8.23 → 8.18.
            ki_per_s: 5.0,
            max_slew_m_per_s: 0.05,
            hold_periods: 2,
            ramp_s: 0.05,
            pid: PidConfig::default(),
            feedforward: FeedforwardConfig::default(),
            predictive: PredictiveConfig::default(),
            hysteresis_file: None,
            hysteresis_input_range_v: None,
        }
    }
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("actuation")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "rate_hz"), self.rate_hz)?;
        self.manipulator.validate_in(&path(s, "manipulator"))?;
        non_negative(&path(s, "lead_s"), self.lead_s)?;
        non_negative(&path(s, "ki_per_s"), self.ki_per_s)?;
        positive(&path(s, "max_slew_m_per_s"), self.max_slew_m_per_s)?;
        non_negative(&path(s, "ramp_s"), self.ramp_s)?;
        self.pid.validate_in(&path(s, "pid"))?;
        self.feedforward
            .validate_in(&path(s, "feedforward"), self.rate_hz)?;
        self.predictive.validate_in(&path(s, "predictive"))?;
        if let Some([lo, hi]) = self.hysteresis_input_range_v {
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(ModelError::invalid(
                    path(s, "hysteresis_input_range_v"),
                    format!("must be two finite voltages, ascending (got [{lo}, {hi}])"),
                ));
            }
        }
        Ok(())
    }
}

/// The inverse hysteresis of the three stacks, with the unit mapping between the model file
/// (µm, V of the fitted stack) and this instrument (m from neutral, `0..volts_per_stroke`).
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorModel {
    inv: [InverseHysteresis; 3],
    /// File drive = `u_lo + v·u_per_v`.
    u_lo: f64,
    u_per_v: f64,
    /// File displacement at our neutral (demagnetised there), µm.
    z_neutral_um: f64,
    /// File µm per metre of our extension.
    um_per_m: f64,
    full_v: f64,
    dt_s: f64,
    /// Pure delay of the fitted model, s (a feed-forward leads by it).
    pub delay_s: f64,
}

impl ActuatorModel {
    pub fn new(
        m: &HysteresisModelFile,
        range_v: Option<[f64; 2]>,
        manip: &ManipulatorConfig,
        rate_hz: f64,
    ) -> Result<Self, ModelError> {
        m.validate()?;
        let full = manip.volts_per_stroke;
        let (u_lo, u_per_v, um_per_m) = match range_v {
            None => (0.0, 1.0, 1e6),
            Some([lo, hi]) => {
                // Major loop of the file's model over its range: up, then down.
                let mut fwd = Hysteresis::new(m)?;
                fwd.reset(lo);
                let dt = 1.0 / m.sample_rate_hz;
                let n = 400;
                let mut z_hi = 0.0;
                for k in 0..=n {
                    z_hi = fwd.step(lo + (hi - lo) * k as f64 / n as f64, dt);
                }
                let mut z_lo = 0.0;
                for k in 0..=n {
                    z_lo = fwd.step(hi - (hi - lo) * k as f64 / n as f64, dt);
                }
                let span_um = z_hi - z_lo;
                if !(span_um.is_finite() && span_um > 0.0) {
                    return Err(ModelError::invalid(
                        "actuation.hysteresis_input_range_v",
                        format!("the model's loop over this range has no span ({span_um} µm)"),
                    ));
                }
                (lo, (hi - lo) / full, span_um / manip.stroke_m)
            }
        };
        let u_neutral = u_lo + 0.5 * full * u_per_v;
        let mut fwd = Hysteresis::new(m)?;
        fwd.reset(u_neutral);
        let dt_s = 1.0 / rate_hz;
        let z_neutral_um = fwd.step(u_neutral, dt_s);
        let mut one = InverseHysteresis::new(m)?;
        one.reset(u_neutral);
        Ok(Self {
            inv: [one.clone(), one.clone(), one],
            u_lo,
            u_per_v,
            z_neutral_um,
            um_per_m,
            full_v: full,
            dt_s,
            delay_s: m.delay_s,
        })
    }

    /// Drive voltages for extensions from neutral (m); always finite and in `0..=full`.
    pub fn volts(&mut self, ext_from_neutral_m: &[f64; 3]) -> [f64; 3] {
        let (lo, hi) = (self.u_lo, self.u_lo + self.full_v * self.u_per_v);
        std::array::from_fn(|i| {
            let z = self.z_neutral_um + ext_from_neutral_m[i] * self.um_per_m;
            let u = self.inv[i].step_clamped(z, self.dt_s, lo, hi);
            let v = (u - self.u_lo) / self.u_per_v;
            if v.is_finite() {
                v.clamp(0.0, self.full_v)
            } else {
                0.5 * self.full_v
            }
        })
    }
}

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

/// Two periods: an input whose age (publish time − its instrument sample time) is more than
/// this is stale, whatever the moment it arrived (the README's deadline). The sample time,
/// not the arrival: a queue that held a sample for a second delivers it "just now".
pub const STALE_PERIODS: u64 = 2;

/// Where the controller stands on the clock: the sample time of the last input it acted on,
/// and how many safe-state steps it took since that input went stale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Freshness {
    /// `t_sample_ns` of the last input acted on (None: none yet, or the run ended: silence is
    /// not a fault then).
    last_sample_ns: Option<u64>,
    /// Safe-state steps taken since it went stale.
    steps: u64,
}

/// At most this many safe-state steps are taken for one late tick (a stall of the process
/// itself): the ramp is then long over (0.05 s = 100 steps at 2 kHz), the loop bounded.
const MAX_CATCH_UP_STEPS: u64 = 1000;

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

    /// Age beyond which an input is stale, ns ([`STALE_PERIODS`] periods).
    pub fn stale_after_ns(&self) -> u64 {
        STALE_PERIODS * self.period_ns
    }

    /// Continue from the displacement another life of this stage last commanded (a restarted
    /// actuation: the stacks still hold it). Every later command starts from there under the
    /// slew limit, so the hand-over is no jump; without it the first command would move from
    /// neutral. A non-finite displacement is ignored; one outside the workspace is clamped.
    pub fn resume_from(&mut self, tip_offset_m: [f64; 3]) {
        if tip_offset_m.iter().all(|v| v.is_finite()) {
            self.disp_body_m = self.manip.clamp_to_workspace(&tip_offset_m).0;
        }
    }

    /// Whether an input of sample time `t_sample_ns` (and these flags) may still be acted on
    /// by a command published at `now_ns`: not older than the deadline, and not already
    /// flagged stale by an upstream stage (which saw it too old: it is older still here).
    pub fn is_fresh(&self, header: &Header, now_ns: u64) -> bool {
        header.flags & flags::STALE_INPUT == 0
            && now_ns.saturating_sub(header.t_sample_ns) <= self.stale_after_ns()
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

    /// The control law: the world-frame displacement wanted and the integral it would commit.
    fn law(&mut self, intent: &IntentSample, state: &StateSample) -> (Vector3<f64>, [f64; 3]) {
        let v3 = Vector3::from;
        let target = v3(intent.intent_pos_m);
        let error = target - v3(state.tip_pos_m);
        let lim = self.integral_limit_m;
        let integrate =
            |ki: f64, i: [f64; 3]| (v3(i) + error * (ki * self.dt_s)).map(|v| v.clamp(-lim, lim));
        match self.kind {
            ControllerKind::None => (Vector3::zeros(), [0.0; 3]),
            ControllerKind::Predictive => {
                let cand = integrate(self.ki_per_s, self.law.integral_m);
                let null = v3(state.null_tip_pos_m);
                let null_pred = null + self.null_advance(intent, state);
                (target - null_pred + cand, cand.into())
            }
            ControllerKind::Feedback | ControllerKind::FeedbackFf => {
                let cand = integrate(self.pid.ki_per_s, self.law.integral_m);
                // ė = ṗ_s − ṗ_tip; the set point moves at voluntary speed, neglected (eq. 16).
                let de = -v3(state.tip_vel_mps);
                let mut d = error * self.pid.kp + cand + de * self.pid.kd_s;
                if self.kind == ControllerKind::FeedbackFf {
                    d += self.feedforward(state) * self.ff.aggressiveness;
                }
                (d, cand.into())
            }
        }
    }

    /// Eq. 17 on the hand-velocity error (the null-tip velocity above the voluntary band).
    fn feedforward(&mut self, state: &StateSample) -> Vector3<f64> {
        let v = state.null_tip_vel_mps;
        let l = &mut self.law;
        if !l.vel_lp_started {
            for i in 0..3 {
                l.vel_lp[i].reset(v[i]);
            }
            l.vel_lp_started = true;
        }
        let leak = 1.0 - 2.0 * PI * self.ff.leak_hz * self.dt_s;
        let lim = self.integral_limit_m;
        let mut d = Vector3::zeros();
        for i in 0..3 {
            let v_hp = v[i] - l.vel_lp[i].step(v[i]);
            l.ff_int_m[i] = (l.ff_int_m[i] * leak + v_hp * self.dt_s).clamp(-lim, lim);
            d[i] = -(self.ff.kp_s * v_hp
                + self.ff.ki * l.ff_int_m[i]
                + self.ff.kd_s2 * state.null_tip_acc_mps2[i]);
        }
        d
    }

    /// How far the null tip moves between the state's sample and the moment the command
    /// takes effect, as `predictive` predicts it (world frame).
    ///
    /// With a tremor prediction (`tremor_pred_m` at `H = prediction_horizon_ns`) the tremor
    /// is taken as a sinusoid at the estimated frequency `f` through the current estimate
    /// `x₀` and the prediction `x_H`, and evaluated at `h` = latency + the actuator's phase
    /// lag at `f` (as time). (Not plus the hysteresis model's fitted delay: the fit picks a
    /// whole number of samples for the same amplifier and resonance lag that
    /// [`PredictiveConfig::response`] models, so adding both led the tremor by the rounding — with
    /// the 32-operator fit's 1 ms, 0.37 ms too early by `bench control --breakdown`.)
    /// `x_h = x₀ cos ωh + (x_H − x₀ cos ωH)·sin ωh / sin ωH`, divided by the actuator's gain
    /// at `f`. (Linear in `h` when `f` is unknown.) The voluntary part needs no prediction:
    /// the hand carries the tip along it. Without a prediction: the velocity over `lead_s`.
    fn null_advance(&self, intent: &IntentSample, state: &StateSample) -> Vector3<f64> {
        if intent.prediction_horizon_ns == 0 {
            return Vector3::from(state.null_tip_vel_mps) * self.lead_s;
        }
        let big_h = intent.prediction_horizon_ns as f64 * 1e-9;
        Vector3::from_fn(|i, _| {
            let (x0, xh) = (intent.tremor_m[i], intent.tremor_pred_m[i]);
            let f = intent.freq_hz[i];
            let (x, g) = if f.is_finite() && f > 0.5 && f < 0.25 / big_h {
                let w = 2.0 * PI * f;
                let (g, lag) = self.predictive.response(f);
                let h = self.predictive.latency_s + lag / w;
                let a_cos = (xh - x0 * (w * big_h).cos()) / (w * big_h).sin();
                (x0 * (w * h).cos() + a_cos * (w * h).sin(), g)
            } else {
                let h = self.predictive.latency_s;
                (x0 + (xh - x0) * h / big_h, 1.0)
            };
            let x = x / g.max(0.1);
            if x.is_finite() {
                x - x0
            } else {
                0.0
            }
        })
    }

    /// One control period without fresh inputs: hold, then ramp to neutral, then stay there.
    pub fn on_stale(&mut self) -> CommandSample {
        self.degrade(self.last_header, flags::STALE_INPUT | self.refused_cause)
    }

    /// An input the caller does not act on (stale, or refused by its guard): nothing is
    /// computed from it, but a corrupt one marks the safe state's commands `CORRUPT_INPUT`
    /// until an input is acted on again, so the log says the safe state answered corruption.
    pub fn refuse(&mut self, header: &Header) {
        self.refused_cause |= header.flags & flags::CORRUPT_INPUT;
    }

    /// A pair of inputs on a realtime clock, for a command published at `now_ns` (the same
    /// clock as the inputs' `t_sample_ns`): the command of [`Self::step`] if the inputs are
    /// fresh ([`Self::is_fresh`], both of them: a state older than its intent is paired when
    /// the intent's own was lost), else `None` — the inputs are refused, nothing is computed
    /// from them, and the safe state goes on at [`Self::tick`]'s pace.
    pub fn step_at(
        &mut self,
        intent: &IntentSample,
        state: &StateSample,
        now_ns: u64,
    ) -> Option<CommandSample> {
        if !(self.is_fresh(&intent.header, now_ns) && self.is_fresh(&state.header, now_ns)) {
            self.refuse(&intent.header);
            self.refuse(&state.header);
            return None;
        }
        self.open_wall_budget(now_ns);
        let before = self.disp_body_m;
        let cmd = self.step(intent, state);
        self.spend(before);
        self.close_wall_budget();
        Some(cmd)
    }

    /// The slew limit on the wall clock as well as per sample: a budget of one period's
    /// travel that refills at `max_slew_m_per_s`. Two commands published microseconds apart
    /// (a short backlog of fresh inputs, the first commands of a restarted stage) share one
    /// period's travel instead of moving a period's worth each; at 2 kHz the budget is always
    /// full and nothing changes.
    fn open_wall_budget(&mut self, now_ns: u64) {
        let budget = match self.wall_budget {
            None => self.max_step_m,
            Some((last_ns, b)) => {
                let refill =
                    self.max_step_m * now_ns.saturating_sub(last_ns) as f64 / self.period_ns as f64;
                (b + refill).min(self.max_step_m)
            }
        };
        self.wall_budget = Some((now_ns, budget));
        self.step_cap_m = budget;
    }

    /// Take what the command moved (largest axis, as the slew limit scales) from the budget.
    fn spend(&mut self, before_m: [f64; 3]) {
        let moved = (0..3).fold(0.0_f64, |a, i| {
            a.max((self.disp_body_m[i] - before_m[i]).abs())
        });
        self.step_cap_m = (self.step_cap_m - moved).max(0.0);
    }

    fn close_wall_budget(&mut self) {
        if let Some((t, _)) = self.wall_budget {
            self.wall_budget = Some((t, self.step_cap_m));
        }
        self.step_cap_m = f64::INFINITY;
    }

    /// The safe state's clock at `now_ns`: once the last input acted on is stale, one
    /// safe-state step ([`Self::on_stale`]: hold, then ramp to neutral) per period, the first
    /// when that input's age passes the deadline. Returns the command to publish if a step
    /// fell due since the last call; after a late call (a stall of the caller) the missed
    /// steps are taken at once and one command returned for them, so the ramp follows the
    /// clock, not the number of wake-ups. `None` before any input, after the end of the run,
    /// and while fresh.
    pub fn tick(&mut self, now_ns: u64) -> Option<CommandSample> {
        let last = self.fresh.last_sample_ns?;
        let due = now_ns
            .saturating_sub(last + self.stale_after_ns())
            .div_ceil(self.period_ns);
        if due <= self.fresh.steps {
            return None;
        }
        let missed = (due - self.fresh.steps).min(MAX_CATCH_UP_STEPS);
        self.open_wall_budget(now_ns);
        let mut cmd = CommandSample::default();
        for _ in 0..missed {
            let before = self.disp_body_m;
            cmd = self.on_stale();
            self.spend(before);
        }
        self.close_wall_budget();
        self.fresh.steps = due;
        Some(cmd)
    }

    /// The first moment [`Self::tick`] has a step to take (ns, the clock of `now_ns`): the
    /// caller's timer. `None` when nothing is pending.
    pub fn next_tick_ns(&self) -> Option<u64> {
        let last = self.fresh.last_sample_ns?;
        Some(last + self.stale_after_ns() + self.fresh.steps * self.period_ns + 1)
    }

    /// Shared by stale and invalid inputs; `cause` says which it was.
    fn degrade(&mut self, mut header: Header, cause: u32) -> CommandSample {
        // The integral was built against a tip we can no longer see; starting afresh is safer
        // than resuming with a stale correction.
        self.law = self.fresh_law.clone();
        self.stale_periods = self.stale_periods.saturating_add(1);
        if self.stale_periods <= self.hold_periods {
            header.flags |= flags::HOLD | cause;
        } else {
            let k = self.stale_periods - self.hold_periods;
            if k == 1 {
                self.ramp_from_m = self.disp_body_m;
            }
            let remaining = if self.ramp_periods == 0 {
                0.0
            } else {
                1.0 - (f64::from(k) / f64::from(self.ramp_periods)).min(1.0)
            };
            let goal = self.ramp_from_m.map(|v| v * remaining);
            // A ramp shorter than the slew limit allows is stretched, never a jump.
            let (disp, _) = self.slew_from_last(&goal);
            self.disp_body_m = disp;
            header.flags |= flags::RAMP_TO_NEUTRAL | cause;
        }
        self.command(header)
    }

    /// Moves from the last commanded displacement toward `goal` by at most one period's slew
    /// on every axis. The step is scaled as a whole, so the result lies on the segment between
    /// two workspace points and therefore inside the (convex) workspace.
    fn slew_from_last(&self, goal: &[f64; 3]) -> ([f64; 3], bool) {
        let from = self.disp_body_m;
        let delta = [0, 1, 2].map(|i| goal[i] - from[i]);
        let m = delta.iter().fold(0.0_f64, |a, d| a.max(d.abs()));
        let max_step = self.max_step_m.min(self.step_cap_m);
        if m <= max_step {
            return (*goal, false);
        }
        let s = max_step / m;
        let out = [0, 1, 2].map(|i| from[i] + delta[i] * s);
        if self.manip.in_workspace(&out) {
            (out, true)
        } else {
            // Rounding put a boundary point a hair outside.
            (self.manip.clamp_to_workspace(&out).0, true)
        }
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

/// The handle orientation if the inputs can be acted on: all used values finite, a
/// quaternion that is plausibly a rotation, and a tracked tip (without it the feedback would
/// act on an extrapolation).
fn usable_pose(intent: &IntentSample, state: &StateSample) -> Option<UnitQuaternion<f64>> {
    // A corrupt input (refused by a stage shell's guard) is never acted on.
    let lost = (intent.header.flags | state.header.flags)
        & (flags::TRACKER_LOST | flags::CORRUPT_INPUT)
        != 0;
    let finite = intent
        .intent_pos_m
        .iter()
        .chain(&intent.tremor_m)
        .chain(&intent.tremor_pred_m)
        .chain(&state.tip_pos_m)
        .chain(&state.tip_vel_mps)
        .chain(&state.null_tip_pos_m)
        .chain(&state.null_tip_vel_mps)
        .chain(&state.null_tip_acc_mps2)
        .chain(&state.handle_quat)
        .all(|v| v.is_finite());
    if lost || !finite {
        return None;
    }
    let [w, x, y, z] = state.handle_quat;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    (0.5..=2.0)
        .contains(&n)
        .then(|| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const FS: f64 = 2000.0;

    fn intent(k: u64, pos: [f64; 3]) -> IntentSample {
        IntentSample {
            header: Header {
                seq: k,
                t_sample_ns: k * 500_000,
                ..Default::default()
            },
            intent_pos_m: pos,
            ..Default::default()
        }
    }

    fn quat_arr(q: &UnitQuaternion<f64>) -> [f64; 4] {
        let c = q.quaternion();
        [c.w, c.i, c.j, c.k]
    }

    fn rms(v: &[f64]) -> f64 {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }

    /// A restarted stage resumes from the displacement the stacks still hold: its first
    /// commands move from there at most one period's slew, where a fresh controller would
    /// send the tip back toward neutral in one jump.
    #[test]
    fn a_resumed_controller_hands_over_without_a_jump() {
        let cfg = ControllerConfig {
            controller: ControllerKind::None,
            ..Default::default()
        };
        let held = [40e-6, -30e-6, 0.0];
        let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
        let mut c = Controller::new(&cfg).unwrap();
        c.resume_from(held);
        let state = StateSample {
            header: intent(0, [0.0; 3]).header,
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let first = c.step(&intent(0, [0.0; 3]), &state);
        for a in 0..3 {
            let moved = (first.tip_offset_m[a] - held[a]).abs();
            assert!(
                moved <= max_step + 1e-12,
                "axis {a} moved {moved} m in one period"
            );
        }
        assert!(
            first.tip_offset_m[0] > 0.0,
            "it starts where the stacks are, not at neutral"
        );
        // The check can fail: without the hand-over the same command is the full jump.
        let fresh = Controller::new(&cfg)
            .unwrap()
            .step(&intent(0, [0.0; 3]), &state);
        assert!((fresh.tip_offset_m[0] - held[0]).abs() > max_step);
        // Garbage is ignored: a non-finite hand-over leaves the controller at neutral.
        let mut g = Controller::new(&cfg).unwrap();
        g.resume_from([f64::NAN, 0.0, 0.0]);
        assert_eq!(
            g.step(&intent(0, [0.0; 3]), &state).tip_offset_m,
            fresh.tip_offset_m
        );
    }

    /// The slew limit holds on the wall clock too: two commands published 9 µs apart share
    /// one period's travel; a period later the budget is full again. Lockstep (`step`) keeps
    /// its per-sample limit untouched.
    #[test]
    fn commands_published_faster_than_the_sample_rate_share_one_periods_travel() {
        let cfg = ControllerConfig {
            controller: ControllerKind::None,
            ..Default::default()
        };
        let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
        let v = cfg.max_slew_m_per_s;
        let state = |k: u64| StateSample {
            header: intent(k, [0.0; 3]).header,
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        c.resume_from([100e-6, 0.0, 0.0]);
        let t = |k: u64| k * 500_000 + 100_000;
        let a = c.step_at(&intent(0, [0.0; 3]), &state(0), t(0)).unwrap();
        let b = c
            .step_at(&intent(1, [0.0; 3]), &state(1), t(0) + 9_000)
            .unwrap();
        let first = 100e-6 - a.tip_offset_m[0];
        let second = a.tip_offset_m[0] - b.tip_offset_m[0];
        assert!((first - max_step).abs() < 1e-12, "{first}");
        assert!(second <= v * 9e-6 + 1e-12, "{second} m in 9 µs");
        let later = c
            .step_at(&intent(2, [0.0; 3]), &state(2), t(0) + 9_000 + 500_000)
            .unwrap();
        let third = b.tip_offset_m[0] - later.tip_offset_m[0];
        assert!((third - max_step).abs() < 1e-9, "a period later: {third}");
        // The same inputs through `step` (lockstep): a period's travel each, as before.
        let mut l = Controller::new(&cfg).unwrap();
        l.resume_from([100e-6, 0.0, 0.0]);
        let la = l.step(&intent(0, [0.0; 3]), &state(0));
        let lb = l.step(&intent(1, [0.0; 3]), &state(1));
        assert!(((la.tip_offset_m[0] - lb.tip_offset_m[0]) - max_step).abs() < 1e-12);
    }

    /// Closed loop with a one-period actuation delay: the tip at k+1 is the null tip at k+1
    /// plus the displacement commanded at k (piezos reproduce `volts` exactly). Returns
    /// (tip error RMS, null-tip tremor RMS) over the last second, norms over the 3 axes.
    fn simulate(cfg: &ControllerConfig) -> (f64, f64) {
        let mut c = Controller::new(cfg).unwrap();
        let manip = c.manipulator().clone();
        let q = UnitQuaternion::from_euler_angles(0.2, -0.3, 0.5);
        let target = [0.01, 0.02, 0.2];
        let (f, amp) = (10.0, 30e-6);
        let dir = [1.0 / 3f64.sqrt(); 3];
        let mut ext = [0.0; 3];
        let (mut err, mut trem) = (Vec::new(), Vec::new());
        for k in 0..4000u64 {
            let t = k as f64 / FS;
            let w = 2.0 * PI * f;
            let null = [0, 1, 2].map(|i| target[i] + dir[i] * amp * (w * t).sin());
            let null_vel = [0, 1, 2].map(|i| dir[i] * amp * w * (w * t).cos());
            let d_b = manip.forward(&ext);
            let d_w = q * Vector3::from(d_b);
            let tip = [0, 1, 2].map(|i| null[i] + d_w[i]);
            let state = StateSample {
                header: intent(k, target).header,
                tip_pos_m: tip,
                null_tip_pos_m: null,
                null_tip_vel_mps: null_vel,
                handle_quat: quat_arr(&q),
                ..Default::default()
            };
            let cmd = c.step(&intent(k, target), &state);
            assert_eq!(cmd.header.seq, k);
            ext = manip.ext_from_volts(&cmd.piezo_v);
            if k >= 2000 {
                let e = [0, 1, 2].map(|i| tip[i] - target[i]);
                err.push((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
                trem.push(amp * (w * t).sin());
            }
        }
        (rms(&err), rms(&trem))
    }

    #[test]
    fn cancels_tremor_with_one_period_latency() {
        // Tip error at k+1 = null(k+1) − null(k) − v(k)·lead ≈ tremor·[ωT(1 − lead/T)] in
        // phase quadrature plus ½(ωT)² from curvature; the integral term adds O(ki·T) of it.
        let t_s = 1.0 / FS;
        let wt = 2.0 * PI * 10.0 * t_s;
        for lead_s in [0.0, 0.5 * t_s, t_s] {
            let cfg = ControllerConfig {
                lead_s,
                ..Default::default()
            };
            let (e, tremor) = simulate(&cfg);
            let bound = tremor * (wt * (1.0 - lead_s / t_s) + 0.5 * wt * wt) * 1.2 + 1e-9;
            assert!(
                e < bound,
                "lead {lead_s}: err {e} tremor {tremor} bound {bound}"
            );
            assert!(e < 0.05 * tremor);
        }
    }

    #[test]
    fn integral_removes_offset() {
        // The tip is off by a constant the feedforward does not know about (wrong tip offset):
        // the integral must remove it.
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let manip = c.manipulator().clone();
        let bias = [5e-6, -3e-6, 2e-6];
        let mut ext = [0.0; 3];
        let mut e = [0.0; 3];
        let cfg = ControllerConfig::default();
        let n = 8000;
        for k in 0..n {
            let d = manip.forward(&ext);
            let tip = [0, 1, 2].map(|i| bias[i] + d[i]);
            e = tip;
            let state = StateSample {
                tip_pos_m: tip,
                handle_quat: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            let cmd = c.step(&intent(k, [0.0; 3]), &state);
            ext = manip.ext_from_volts(&cmd.piezo_v);
        }
        // Integral loop with gain ki: the error decays as exp(−ki·t) (ki·T ≪ 1).
        let decay = (-cfg.ki_per_s * n as f64 / FS).exp();
        for (got, b) in e.iter().zip(bias) {
            assert!(
                got.abs() <= 2.0 * b.abs() * decay + 1e-15,
                "{e:?} vs {decay}"
            );
        }
    }

    fn tracking_state() -> StateSample {
        StateSample {
            tip_pos_m: [0.0; 3],
            null_tip_pos_m: [-20e-6, 0.0, 0.0],
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn stale_holds_then_ramps_then_resumes_without_jump() {
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        let mut last = CommandSample::default();
        for k in 0..10 {
            last = c.step(&intent(k, [0.0; 3]), &tracking_state());
        }
        assert!((last.tip_offset_m[0] - 20e-6).abs() < 1e-15);
        assert_eq!(last.header.flags, 0);

        for _ in 0..2 {
            let h = c.on_stale();
            assert_eq!(h.piezo_v, last.piezo_v);
            assert_eq!(h.tip_offset_m, last.tip_offset_m);
            assert_eq!(h.header.seq, 9);
            assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
        }
        let ramp_periods = 100; // 0.05 s at 2 kHz
        let mut prev = last.tip_offset_m[0];
        for j in 1..=ramp_periods {
            let r = c.on_stale();
            assert_eq!(r.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
            assert_eq!(r.header.seq, 9);
            let want = 20e-6 * (1.0 - j as f64 / ramp_periods as f64);
            assert!((r.tip_offset_m[0] - want).abs() < 1e-15, "{j}");
            assert!(r.tip_offset_m[0] <= prev);
            prev = r.tip_offset_m[0];
        }
        let n = c.on_stale();
        assert_eq!(n.tip_offset_m, [0.0; 3]);
        assert_eq!(n.piezo_v, [50.0; 3]);

        // Resume: 20 µm requested, 25 µm per period allowed → one step; with a tighter slew it
        // must take several.
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            max_slew_m_per_s: 0.004, // 2 µm per period
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        for _ in 0..200 {
            c.on_stale();
        }
        let r = c.step(&intent(300, [0.0; 3]), &tracking_state());
        assert!((r.tip_offset_m[0] - 2e-6).abs() < 1e-15);
        assert_ne!(r.header.flags & flags::SATURATED, 0);
        assert_eq!(r.header.seq, 300);
    }

    /// Intent and state of sample `k` (sample time `k` periods) that `predictive` can act on.
    fn pair(k: u64) -> (IntentSample, StateSample) {
        let i = intent(k, [0.0; 3]);
        let s = StateSample {
            header: i.header,
            ..tracking_state()
        };
        (i, s)
    }

    const P: u64 = 500_000;

    #[test]
    fn an_input_is_acted_on_up_to_two_periods_after_its_sample_time_and_never_after() {
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        assert_eq!(c.stale_after_ns(), 2 * P);
        let (i, s) = pair(10);
        let t = i.header.t_sample_ns;
        // Exactly at the deadline: still fresh, and the same command as the lockstep step.
        let mut lockstep = c.clone();
        let cmd = c.step_at(&i, &s, t + 2 * P).expect("fresh at 2 periods");
        assert_eq!(cmd, lockstep.step(&i, &s));
        assert_eq!(cmd.header.flags & flags::STALE_INPUT, 0);
        // One nanosecond over, whichever input is the old one: refused, nothing computed.
        let (i, s) = pair(11);
        let t = i.header.t_sample_ns;
        let before = c.clone();
        assert_eq!(c.step_at(&i, &s, t + 2 * P + 1), None);
        let old_state = pair(8).1;
        assert_eq!(c.step_at(&i, &old_state, t + P), None);
        assert_eq!(c, before, "a refused input leaves the controller as it was");
        // An input an upstream stage flagged stale is refused however young it looks here.
        let mut flagged = i;
        flagged.header.flags |= flags::STALE_INPUT;
        assert_eq!(c.step_at(&flagged, &s, t), None);
        // Just under the deadline: acted on.
        assert!(c.step_at(&i, &s, t + 2 * P - 1).is_some());
    }

    #[test]
    fn a_stall_holds_then_ramps_one_step_per_period_and_fresh_input_resumes_tracking() {
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        assert_eq!(c.tick(0), None, "nothing to hold before the first input");
        assert_eq!(c.next_tick_ns(), None);
        let mut last = CommandSample::default();
        for k in 0..10 {
            let (i, s) = pair(k);
            last = c.step_at(&i, &s, k * P + 100_000).unwrap();
            assert_eq!(c.tick(k * P + 200_000), None, "fresh: no safe-state step");
        }
        let t9 = 9 * P;
        // Sample 10 never comes (a stage upstream is stopped). The deadline of sample 9 is
        // t9 + 2 periods: nothing due at it, the first hold one nanosecond after.
        assert_eq!(c.next_tick_ns(), Some(t9 + 2 * P + 1));
        assert_eq!(c.tick(t9 + 2 * P), None);
        let h = c.tick(t9 + 2 * P + 1).expect("first hold");
        assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
        assert_eq!(h.header.seq, 9);
        assert_eq!(h.piezo_v, last.piezo_v);
        assert_eq!(c.tick(t9 + 3 * P), None, "one step per period");
        assert_eq!(c.next_tick_ns(), Some(t9 + 3 * P + 1));
        let h = c.tick(t9 + 3 * P + 1).unwrap();
        assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
        let r = c.tick(t9 + 4 * P + 1).unwrap();
        assert_eq!(r.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
        // A late wake-up (the caller was stopped 10 periods): the ramp is where the clock
        // says, 11 ramp steps in, not 2.
        let r = c.tick(t9 + 14 * P + 1).unwrap();
        let ramp_periods = 100.0; // 0.05 s at 2 kHz
        let want = 20e-6 * (1.0 - 11.0 / ramp_periods);
        assert!((r.tip_offset_m[0] - want).abs() < 1e-15, "{r:?}");
        // The backlog that a stall leaves in the queues arrives now: every sample of it older
        // than two periods is refused, and the safe state goes on.
        let now = t9 + 14 * P + 2;
        for k in 10..=20 {
            let (i, s) = pair(k);
            assert_eq!(c.step_at(&i, &s, now), None, "sample {k}");
        }
        // A whole second of stall: the ramp is over, the tip at neutral.
        let n = c.tick(t9 + 2000 * P).unwrap();
        assert_eq!(n.tip_offset_m, [0.0; 3]);
        assert_eq!(n.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
        // Fresh input again: tracking resumes at once, and the clock starts over from it.
        let k = 2010;
        let (i, s) = pair(k);
        let cmd = c.step_at(&i, &s, k * P + 50_000).expect("fresh again");
        assert_eq!(cmd.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL), 0);
        assert!((cmd.tip_offset_m[0] - 20e-6).abs() < 1e-15);
        assert_eq!(c.tick(k * P + 2 * P), None);
        assert_eq!(c.next_tick_ns(), Some(k * P + 2 * P + 1));
    }

    #[test]
    fn silence_after_the_end_of_the_run_is_not_a_stall() {
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let (mut i, s) = pair(5);
        i.header.flags |= flags::END_OF_RUN;
        assert!(c.step_at(&i, &s, 5 * P).is_some());
        assert_eq!(c.tick(5 * P + 1_000 * P), None);
        assert_eq!(c.next_tick_ns(), None);
    }

    #[test]
    fn invalid_input_degrades_like_stale() {
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let good = c.step(&intent(0, [0.0; 3]), &tracking_state());
        let mut bad = tracking_state();
        bad.null_tip_vel_mps[2] = f64::NAN;
        let h = c.step(&intent(1, [0.0; 3]), &bad);
        assert_eq!(h.header.seq, 1);
        assert_eq!(h.header.flags, flags::HOLD | flags::INVALID_INPUT);
        assert_eq!(h.piezo_v, good.piezo_v);
        let mut lost = tracking_state();
        lost.header.flags = flags::TRACKER_LOST;
        let h = c.step(&intent(2, [0.0; 3]), &lost);
        assert_ne!(h.header.flags & flags::HOLD, 0);
        let mut zero_q = tracking_state();
        zero_q.handle_quat = [0.0; 4];
        let r = c.step(&intent(3, [0.0; 3]), &zero_q);
        assert_ne!(r.header.flags & flags::RAMP_TO_NEUTRAL, 0);
        // An input a shell's guard refused is never acted on, though its values look fine.
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let good = c.step(&intent(0, [0.0; 3]), &tracking_state());
        let mut refused = intent(1, [30e-6, 0.0, 0.0]);
        refused.header.flags |= flags::CORRUPT_INPUT;
        let h = c.step(&refused, &tracking_state());
        assert_ne!(h.header.flags & flags::HOLD, 0);
        assert_ne!(h.header.flags & flags::CORRUPT_INPUT, 0);
        assert_eq!(h.piezo_v, good.piezo_v);
        let mut refused_state = tracking_state();
        refused_state.header.flags |= flags::CORRUPT_INPUT;
        let h = c.step(&intent(2, [30e-6, 0.0, 0.0]), &refused_state);
        assert_ne!(h.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL), 0);
        assert_ne!(h.header.flags & flags::CORRUPT_INPUT, 0);
    }

    #[test]
    fn rejects_bad_config() {
        let mut cfg = ControllerConfig::default();
        cfg.manipulator.amplification = f64::NAN;
        let e = Controller::new(&cfg).unwrap_err().to_string();
        assert!(e.starts_with("actuation.manipulator.amplification:"), "{e}");
        let cfg = ControllerConfig {
            max_slew_m_per_s: 0.0,
            ..Default::default()
        };
        assert!(cfg.validate().is_err());
    }

    fn real_stack() -> HysteresisModelFile {
        HysteresisModelFile::from_toml_str(include_str!("../../../config/actuator.toml")).unwrap()
    }

    /// A linear "stack" of this instrument: 12.5 µm over 0–100 V, 0 µm at 0 V.
    fn linear_stack() -> HysteresisModelFile {
        HysteresisModelFile::from_toml_str(
            "format = 1\nmodel = \"linear\"\nsample_rate_hz = 2000.0\ninput_offset_v = 0.0\n\
             output_offset_um = 0.0\n[play]\nthresholds_v = [0.0]\nweights_um_per_v = [0.125]\n\
             rate_coeffs_um_s_per_v2 = []\nmax_rate_v_per_s = 0.0\n",
        )
        .unwrap()
    }

    /// Sinusoidal null-tip motion along x on a plant whose tip at k+1 is the null tip plus
    /// the displacement commanded at k; returns the tip error RMS over the last second divided
    /// by the disturbance RMS.
    fn residual_ratio(cfg: &ControllerConfig, f: f64, oracle_tremor: Option<f64>) -> f64 {
        let mut c = Controller::new(cfg).unwrap();
        let manip = c.manipulator().clone();
        let amp = 20e-6;
        let w = 2.0 * PI * f;
        let n_at = |k: u64| amp * (w * k as f64 / FS).sin();
        let mut d = [0.0; 3];
        let (mut err, mut dist) = (Vec::new(), Vec::new());
        for k in 0..6000u64 {
            let t = k as f64 / FS;
            let null = [n_at(k), 0.0, 0.0];
            let tip = [null[0] + d[0], d[1], d[2]];
            let mut i = intent(k, [0.0; 3]);
            if let Some(h) = oracle_tremor {
                i.tremor_m = null;
                i.tremor_pred_m = [amp * (w * (t + h)).sin(), 0.0, 0.0];
                i.freq_hz = [f; 3];
                i.prediction_horizon_ns = (h * 1e9).round() as u64;
            }
            let state = StateSample {
                tip_pos_m: tip,
                tip_vel_mps: [0.0; 3],
                null_tip_pos_m: null,
                null_tip_vel_mps: [amp * w * (w * t).cos(), 0.0, 0.0],
                handle_quat: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            let cmd = c.step(&i, &state);
            d = manip.forward(&manip.ext_from_volts(&cmd.piezo_v));
            if k >= 4000 {
                err.push(tip[0]);
                dist.push(null[0]);
            }
        }
        rms(&err) / rms(&dist)
    }

    /// Complex helpers for the frequency responses below.
    fn cmul(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
        (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
    }
    fn cdiv(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
        let n = b.0 * b.0 + b.1 * b.1;
        ((a.0 * b.0 + a.1 * b.1) / n, (a.1 * b.0 - a.0 * b.1) / n)
    }
    fn cabs(a: (f64, f64)) -> f64 {
        a.0.hypot(a.1)
    }

    #[test]
    fn feedback_integral_matches_the_sensitivity_of_the_loop() {
        // d[k] = d[k−1] + Ki·T·e[k], e[k] = −tip[k], tip[k] = n[k] + d[k−1]:
        // tip = S·n with S(z) = (1 − z⁻¹)/(1 − z⁻¹ + Ki·T·z⁻¹), at z = e^{jωT}.
        let t_s = 1.0 / FS;
        for (ki, f) in [(150.0, 10.0), (300.0, 5.0), (60.0, 12.0)] {
            let cfg = ControllerConfig {
                controller: ControllerKind::Feedback,
                pid: PidConfig {
                    kp: 0.0,
                    ki_per_s: ki,
                    kd_s: 0.0,
                },
                ..Default::default()
            };
            let wt = 2.0 * PI * f * t_s;
            let zi = (wt.cos(), -wt.sin());
            let one_minus = (1.0 - zi.0, -zi.1);
            let s = cabs(one_minus)
                / cabs((one_minus.0 + ki * t_s * zi.0, one_minus.1 + ki * t_s * zi.1));
            let got = residual_ratio(&cfg, f, None);
            assert!(
                (got - s).abs() < 0.03 * s,
                "ki {ki} f {f}: {got} vs |S| {s}"
            );
        }
    }

    #[test]
    fn feedforward_matches_its_frequency_response() {
        // Feedforward only: tip = n + z⁻¹·α·d_ff, d_ff = −(kp_s·v_hp + ∫leaky v_hp),
        // v = jω·n, v_hp = (1 − LP₂(split))·v, ∫leaky = 1/(jω + ω_l): residual
        // |1 − α·e^{−jωT}·HP·(kp_s·jω + jω/(jω + ω_l))| (the low-pass in continuous time: ±10 %).
        // α = 1 is the law alone: it then nearly cancels the hand.
        let t_s = 1.0 / FS;
        for (kp_s, f, alpha) in [
            (0.0, 10.0, 1.0),
            (0.0005, 10.0, 1.0),
            (0.001, 8.0, 1.0),
            (0.001, 10.0, FeedforwardConfig::default().aggressiveness),
        ] {
            let ff = FeedforwardConfig {
                kp_s,
                aggressiveness: alpha,
                ..Default::default()
            };
            let cfg = ControllerConfig {
                controller: ControllerKind::FeedbackFf,
                pid: PidConfig {
                    kp: 0.0,
                    ki_per_s: 0.0,
                    kd_s: 0.0,
                },
                feedforward: ff.clone(),
                ..Default::default()
            };
            let w = 2.0 * PI * f;
            let wc = 2.0 * PI * ff.split_hz;
            let wl = 2.0 * PI * ff.leak_hz;
            let jw = (0.0, w);
            let s2 = cmul(jw, jw);
            // v_hp = v − LP₂(v): the complement of the Butterworth low-pass.
            let lp = cdiv(
                (wc * wc, 0.0),
                (s2.0 + wc * wc, s2.1 + 2f64.sqrt() * wc * w),
            );
            let hp = (1.0 - lp.0, -lp.1);
            // The leaky sum T·Σ leakʲ v[k−j] = T/(1 − leak·z⁻¹) (the discrete form: its half
            // sample of lead matters at this precision).
            let leak = 1.0 - wl * t_s;
            let zi = ((w * t_s).cos(), -(w * t_s).sin());
            let integ = cmul(jw, cdiv((t_s, 0.0), (1.0 - leak * zi.0, -leak * zi.1)));
            let g = cmul(hp, (integ.0, integ.1 + kp_s * w));
            let g = cmul(g, ((w * t_s).cos() * alpha, -(w * t_s).sin() * alpha));
            let want = cabs((1.0 - g.0, -g.1));
            let got = residual_ratio(&cfg, f, None);
            assert!(
                (got - want).abs() < 0.1 * want + 0.005,
                "kp_s {kp_s} f {f} α {alpha}: {got} vs {want}"
            );
            assert!(got < 0.25 + (1.0 - alpha), "α {alpha}: {got}");
        }
    }

    #[test]
    fn ours_cancels_a_predicted_tremor_exactly() {
        // The tremor stage predicts x(t + H) exactly; with the latency set to the plant's one
        // period and no actuator dynamics, the sinusoid through x(t), x(t + H) evaluated at
        // t + T is the tremor at the moment the command acts: no residual but rounding.
        let t_s = 1.0 / FS;
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            predictive: PredictiveConfig {
                latency_s: t_s,
                natural_freq_hz: 0.0,
                damping_ratio: 0.0,
                amplifier_lag_s: 0.0,
            },
            ..Default::default()
        };
        for (f, h) in [(10.0, 0.002), (8.0, 0.004), (12.0, 0.0005)] {
            let r = residual_ratio(&cfg, f, Some(h));
            assert!(r < 1e-6, "f {f} H {h}: {r}");
        }
        // With the actuator model on, the command is the tremor over the longer horizon,
        // divided by the gain: on this ideal plant, the residual is the model's own phase
        // and gain, |1 − e^{−jωΔ}/|G||, Δ = lag/ω.
        let mut cfg2 = cfg.clone();
        cfg2.predictive.natural_freq_hz = 120.0;
        cfg2.predictive.damping_ratio = 0.2;
        let (g, lag) = cfg2.predictive.response(10.0);
        let want = cabs((1.0 - lag.cos() / g, lag.sin() / g));
        let got = residual_ratio(&cfg2, 10.0, Some(0.002));
        assert!((got - want).abs() < 1e-3 * want, "{got} vs {want}");
    }

    #[test]
    fn none_stays_at_neutral() {
        let cfg = ControllerConfig {
            controller: ControllerKind::None,
            ..Default::default()
        };
        assert!((residual_ratio(&cfg, 10.0, None) - 1.0).abs() < 1e-12);
        let mut c = Controller::with_actuator_model(&cfg, Some(&linear_stack())).unwrap();
        let cmd = c.step(&intent(0, [0.0; 3]), &tracking_state());
        assert_eq!(cmd.piezo_v, [50.0; 3]);
        assert_eq!(cmd.tip_offset_m, [0.0; 3]);
    }

    #[test]
    fn actuator_model_inverts_the_scaled_stack() {
        // A linear model of this instrument's stack gives the linear drive.
        let cfg = ControllerConfig::default();
        let lin = linear_stack();
        let mut a = ActuatorModel::new(&lin, None, &cfg.manipulator, 2000.0).unwrap();
        let manip = Manipulator::new(&cfg.manipulator).unwrap();
        for e in [[0.0; 3], [1e-6, -2e-6, 3e-6], [6.25e-6, -6.25e-6, 0.0]] {
            let v = a.volts(&e);
            let want = manip.volts_from_ext(&e);
            for i in 0..3 {
                assert!((v[i] - want[i]).abs() < 1e-9, "{e:?}: {v:?} vs {want:?}");
            }
        }
        // The real stack (µm/V of a 45 µm, 0–3.6 V actuator) scaled to this stroke: the
        // forward model fed the inverse's drive reproduces the wanted extension.
        let real = real_stack();
        let mut a = ActuatorModel::new(&real, Some([0.0, 3.6]), &cfg.manipulator, 2000.0).unwrap();
        assert!((a.um_per_m * 12.5e-6 - 45.0).abs() < 10.0, "{}", a.um_per_m);
        let mut fwd = Hysteresis::new(&real).unwrap();
        fwd.reset(1.8);
        for k in 0..2000 {
            let t = k as f64 / FS;
            let e = 4e-6 * (2.0 * PI * 3.0 * t).sin() + 1e-6 * (2.0 * PI * 11.0 * t).sin();
            let v = a.volts(&[e, 0.0, 0.0])[0];
            let z = fwd.step(a.u_lo + v * a.u_per_v, 1.0 / FS);
            let back = (z - a.z_neutral_um) / a.um_per_m;
            assert!((back - e).abs() < 1e-12, "k {k}: {back} vs {e}");
        }
    }

    #[test]
    fn controller_names_and_config() {
        let cfg: ControllerConfig =
            toml::from_str("controller = \"feedback_ff\"\n[pid]\nki_per_s = 100.0\n").unwrap();
        assert_eq!(cfg.controller, ControllerKind::FeedbackFf);
        assert!(toml::from_str::<ControllerConfig>("controller = \"pid\"\n").is_err());
        let bad = ControllerConfig {
            pid: PidConfig {
                kp: -1.0,
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .starts_with("actuation.pid.kp:"));
        let bad = ControllerConfig {
            hysteresis_file: Some("x.toml".into()),
            ..Default::default()
        };
        assert!(Controller::new(&bad)
            .unwrap_err()
            .to_string()
            .starts_with("actuation.hysteresis_file:"));
        let bad = ControllerConfig {
            hysteresis_input_range_v: Some([1.0, 1.0]),
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .starts_with("actuation.hysteresis_input_range_v:"));
        for k in ControllerKind::ALL {
            let s = serde_json::to_string(&k).unwrap();
            assert_eq!(s, format!("\"{}\"", k.name()));
        }
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => -1e-4..1e-4f64,
            2 => 0.15..0.25f64,
            2 => proptest::num::f64::ANY,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(f64::MAX),
            1 => Just(1e300),
        ]
    }

    fn arr3() -> impl Strategy<Value = [f64; 3]> {
        prop::array::uniform3(any_f64())
    }

    fn quat() -> impl Strategy<Value = [f64; 4]> {
        prop_oneof![
            3 => (-PI..PI, -1.5..1.5f64, -PI..PI).prop_map(|(r, p, y)| {
                quat_arr(&UnitQuaternion::from_euler_angles(r, p, y))
            }),
            1 => prop::array::uniform4(any_f64()),
        ]
    }

    #[derive(Debug, Clone)]
    enum Input {
        Step(Box<(IntentSample, StateSample)>),
        Stale,
    }

    fn input() -> impl Strategy<Value = Input> {
        let step = (
            arr3(),
            arr3(),
            arr3(),
            arr3(),
            quat(),
            any::<u32>(),
            any::<u64>(),
        )
            .prop_map(|(ip, tp, np, nv, q, fl, seq)| {
                let mut i = intent(seq, ip);
                i.header.flags = fl & 0x1ff;
                let s = StateSample {
                    header: i.header,
                    tip_pos_m: tp,
                    tip_vel_mps: nv,
                    null_tip_pos_m: np,
                    null_tip_vel_mps: nv,
                    null_tip_acc_mps2: ip,
                    handle_quat: q,
                    ..Default::default()
                };
                i.tremor_m = np;
                i.tremor_pred_m = tp;
                i.freq_hz = [10.0, f64::from(fl % 40), f64::NAN];
                i.prediction_horizon_ns = u64::from(fl % 3) * 1_000_000;
                Input::Step(Box::new((i, s)))
            });
        prop_oneof![4 => step, 1 => Just(Input::Stale)]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        #[test]
        fn outputs_are_always_safe(
            inputs in prop::collection::vec(input(), 1..60),
            kind in prop::sample::select(ControllerKind::ALL.to_vec()),
            with_model in any::<bool>(),
        ) {
            let cfg = ControllerConfig {
                controller: kind,
                hysteresis_input_range_v: with_model.then_some([0.0, 3.6]),
                ..Default::default()
            };
            let model = with_model.then(real_stack);
            let mut c = Controller::with_actuator_model(&cfg, model.as_ref()).unwrap();
            let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
            let mut prev = [0.0; 3];
            for inp in &inputs {
                let cmd = match inp {
                    Input::Step(b) => {
                        let (i, s) = &**b;
                        let cmd = c.step(i, s);
                        prop_assert_eq!(cmd.header.seq, i.header.seq);
                        cmd
                    }
                    Input::Stale => c.on_stale(),
                };
                prop_assert!(cmd.piezo_v.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v)),
                    "{:?}", cmd);
                prop_assert!(c.manipulator().in_workspace(&cmd.tip_offset_m), "{:?}", cmd);
                for i in 0..3 {
                    prop_assert!((cmd.tip_offset_m[i] - prev[i]).abs() <= max_step * (1.0 + 1e-9),
                        "slew {:?} → {:?}", prev, cmd.tip_offset_m);
                }
                prev = cmd.tip_offset_m;
            }
        }
    }
}
