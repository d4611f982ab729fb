//! The `[actuation]` section: which control law, its gains and the safety layer's limits.

use crate::error::{non_negative, path, positive, ModelError};
use crate::kinematics::manipulator::ManipulatorConfig;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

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
    /// Aggressiveness α of eq. 18: `d = d_fb + α·d_ff`. [Micron] leaves it to the operator;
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
