//! Configuration of the simulated instrument, with validation that names the offending field.
//!
//! The defaults describe a Micron-class instrument held by a healthy surgeon: physiological
//! tremor of 20 µm RMS per axis around 10 Hz, ADXL-203 accelerometers read out at 2.5 V ± 1 V/g,
//! a 50 µT Earth field, an ASAP-like optical tracker and the NTU 3-DOF piezo manipulator
//! (12.5 µm stroke per stack, 9.4× amplification) with [NTU]'s rate-dependent hysteresis, creep,
//! resonance and delay (see [`crate::piezo`]). Every sensor error effect of [NTU] and [Micron] is
//! on by default with magnitudes of the order they report (`[sim.imu.*]`, `[sim.tracker.*]`),
//! each with an `enabled` switch. The sensing stage of the pipeline keeps the nominal
//! calibration numbers (`imu.accel_bias_v`, `imu.accel_scale_v_per_g`, …) and is never told
//! about the effects, so it sees a mis-calibrated, drifting sensor, as it would on hardware.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::drive::DriveConfig;
pub use crate::imu::ImuConfig;
use crate::manipulator::ManipulatorConfig;
use crate::motion_limit::MotionLimitConfig;
pub use crate::replay::ReplayConfig;
pub use crate::tracker::TrackerConfig;
pub use crate::validate::SimError;
use crate::validate::{bad, in_range, positive, vec_in_range};

/// What the simulated surgeon (or fixture) does with the instrument.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// Hold the tip still at the home position (only tremor, jerks and drift move it).
    #[default]
    Hold,
    /// Point at a new target ~1 mm away every 2 s with a minimum-jerk move.
    Pointing,
    /// Trace a Ø 200 µm circle in the world x-y plane at 0.25 Hz (the NTU tracking test).
    /// `tracing` is accepted as another name.
    #[serde(alias = "tracing")]
    Circle,
    /// The instrument on a calibration fixture, not in a hand: the six-position static
    /// sequence (each body axis up, then down, held still) followed by slow rolls about the
    /// tool axis at fixed tilts ([NTU]'s α/β experiment); see [`CalibrationConfig`]. No
    /// tremor, jerks, drift or wander.
    Calibration,
    /// The handle clamped in a vise (the CMU "clamped" floor): no hand motion at all, only
    /// sensor noise and whatever the actuators do.
    Clamped,
}

/// Aperiodic myoclonic jerks: short involuntary excursions of the whole hand ([NTU]:
/// "aperiodic, may be in the same frequency band as voluntary motion, > 100 µm").
///
/// Arrivals are a Poisson process; each jerk is a smooth out-and-back excursion
/// `A·sin⁴(π·τ/D)` along a random direction, peak `A` at `τ = D/2`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct JerkConfig {
    /// Jerks happen at all.
    pub enabled: bool,
    /// Mean number of jerks per second (Poisson rate), 1/s.
    pub rate_per_s: f64,
    /// Smallest peak excursion at the tip, m ([NTU]: > 100 µm).
    pub amp_min_m: f64,
    /// Largest peak excursion at the tip, m (uniform between min and max).
    pub amp_max_m: f64,
    /// Duration of one jerk (out and back), s.
    pub duration_s: f64,
}

impl Default for JerkConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_per_s: 0.1,
            amp_min_m: 120e-6,
            amp_max_m: 300e-6,
            duration_s: 0.15,
        }
    }
}

/// Timing of the `calibration` scenario. The sequence is: hold body +z up, then +x, −z, −x,
/// +y, −y up (each reached by a minimum-jerk rotation of `transition_s` and held still for
/// `hold_s`), then for each tilt α of `sweep_tilts_deg`: rotate to `Rx(α)·Rz(−180°)` and roll
/// about the tool (body z) axis from β = −180° to +180° in `sweep_s` (minimum-jerk in β), i.e.
/// [NTU]'s "α = 90°, β = −180° to 180°" and "α = 30° & 150°" experiments. After the last
/// sweep the orientation is held. The tip stays at `tip_home_m` throughout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// Time each of the six static orientations is held still, s.
    pub hold_s: f64,
    /// Duration of each rotation between two orientations, s.
    pub transition_s: f64,
    /// Duration of each 360° roll about the tool axis, s.
    pub sweep_s: f64,
    /// Tilt α of the tool axis from vertical for each roll, degrees.
    pub sweep_tilts_deg: Vec<f64>,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            hold_s: 4.0,
            transition_s: 2.0,
            sweep_s: 20.0,
            sweep_tilts_deg: vec![90.0, 30.0, 150.0],
        }
    }
}

/// Parameters of the simulated instrument. Units are in the field names.
///
/// World frame: z up (gravity is −z), x points to magnetic north. Body frame: z along the tool
/// from the handle marker toward the tip.
///
/// Sections: the hand motion is flat in `[sim]`; `[sim.jerks]`, `[sim.calibration]`, the replay
/// of a recorded hand `[sim.replay]`, the IMU
/// `[sim.imu]` (with one sub-table per sensor error effect) and the optical tracker
/// `[sim.tracker]`, the piezo manipulator `[sim.manipulator]` and the open-loop drive
/// `[sim.drive]` are tables of their own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random draw (motion parameters and measurement noise).
    pub seed: u64,
    /// What the hand (or fixture) does: hold, pointing, circle (= tracing), calibration,
    /// clamped.
    pub scenario: Scenario,
    /// Where the null tip starts (and returns to in `hold`), world frame, m.
    pub tip_home_m: [f64; 3],

    /// Centre frequency of the physiological tremor, Hz (8–12 Hz in healthy hands).
    pub tremor_freq_hz: f64,
    /// The instantaneous tremor frequency of each axis wanders slowly (periods 5–10 s) by up
    /// to ± this around the centre, Hz.
    pub tremor_freq_spread_hz: f64,
    /// RMS tremor amplitude per axis at the tip, m (≤ 50 µm in healthy hands; 0 = none).
    pub tremor_amp_m: f64,
    /// Depth of the slow (periods 3–8 s) amplitude modulation of each axis' tremor, fraction
    /// (0 = constant envelope). The RMS is kept at `tremor_amp_m` whatever the depth.
    pub tremor_amp_modulation: f64,
    /// RMS angular tremor of the handle per axis, at the tremor frequency, rad.
    pub angular_tremor_rad: f64,
    /// Peak amplitude of the slow (≤ 0.2 Hz) translational drift per axis at the tip, m.
    pub drift_m: f64,
    /// Constant tilt of the handle about the world x axis (how the tool is held), degrees.
    pub tilt_deg: f64,
    /// Peak amplitude of the slow (≤ 0.2 Hz) orientation wander per axis, rad.
    pub orientation_wander_rad: f64,
    /// Handle marker → neutral tip, body frame, m.
    pub tip_offset_body_m: [f64; 3],
    /// Myoclonic jerks.
    pub jerks: JerkConfig,
    /// Timing of the `calibration` scenario.
    pub calibration: CalibrationConfig,
    /// Replay of a real recorded hand motion (`[sim.replay]`) in place of the synthetic one.
    pub replay: ReplayConfig,

    /// The all-accelerometer IMU, magnetometer and temperature sensor, with their error effects.
    pub imu: ImuConfig,
    /// The ASAP-like optical tracker.
    pub tracker: TrackerConfig,

    /// Piezo stacks, amplifier and parallel manipulator (`[sim.manipulator]` and its effect
    /// sub-tables).
    pub manipulator: ManipulatorConfig,
    /// Open-loop drive of the piezos (`[sim.drive]`), for actuator identification.
    pub drive: DriveConfig,
    /// The instrument's own limit on the tip's speed and acceleration (`[sim.motion_limit]`),
    /// applied by the instrument process to every command on its own clock.
    pub motion_limit: MotionLimitConfig,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            scenario: Scenario::Hold,
            tip_home_m: [0.0, 0.0, 0.0],
            tremor_freq_hz: 10.0,
            tremor_freq_spread_hz: 1.0,
            tremor_amp_m: 20e-6,
            tremor_amp_modulation: 0.3,
            angular_tremor_rad: 2e-4,
            drift_m: 30e-6,
            tilt_deg: 10.0,
            orientation_wander_rad: 5e-3,
            tip_offset_body_m: [0.0, 0.0, 0.18],
            jerks: JerkConfig::default(),
            calibration: CalibrationConfig::default(),
            replay: ReplayConfig::default(),
            imu: ImuConfig::default(),
            tracker: TrackerConfig::default(),
            manipulator: ManipulatorConfig::default(),
            drive: DriveConfig::default(),
            motion_limit: MotionLimitConfig::default(),
        }
    }
}

impl SimConfig {
    /// Check every field; the error names the first bad one.
    ///
    /// The ranges are generous physical bounds: they exist to refuse typos (a tremor of 20 m,
    /// a negative noise level, NaN) before they turn into a simulation that silently makes no
    /// sense, not to restrict experiments.
    pub fn validate(&self) -> Result<(), SimError> {
        vec_in_range("tip_home_m", &self.tip_home_m, -10.0, 10.0)?;
        positive("tremor_freq_hz", self.tremor_freq_hz, 100.0)?;
        if !(self.tremor_freq_spread_hz.is_finite()
            && self.tremor_freq_spread_hz >= 0.0
            && self.tremor_freq_spread_hz < self.tremor_freq_hz)
        {
            return Err(bad(
                "tremor_freq_spread_hz",
                &format!(
                    "must be finite, >= 0 and < tremor_freq_hz ({})",
                    self.tremor_freq_hz
                ),
                self.tremor_freq_spread_hz,
            ));
        }
        in_range("tremor_amp_m", self.tremor_amp_m, 0.0, 1e-3)?;
        if !(self.tremor_amp_modulation.is_finite()
            && self.tremor_amp_modulation >= 0.0
            && self.tremor_amp_modulation < 1.0)
        {
            return Err(bad(
                "tremor_amp_modulation",
                "must be finite and in 0..1 (1 would make the envelope vanish)",
                self.tremor_amp_modulation,
            ));
        }
        in_range("angular_tremor_rad", self.angular_tremor_rad, 0.0, 0.05)?;
        in_range("drift_m", self.drift_m, 0.0, 1e-2)?;
        in_range("tilt_deg", self.tilt_deg, -180.0, 180.0)?;
        in_range(
            "orientation_wander_rad",
            self.orientation_wander_rad,
            0.0,
            0.2,
        )?;
        vec_in_range("tip_offset_body_m", &self.tip_offset_body_m, -1.0, 1.0)?;
        let j = &self.jerks;
        in_range("jerks.rate_per_s", j.rate_per_s, 0.0, 100.0)?;
        in_range("jerks.amp_min_m", j.amp_min_m, 0.0, 1e-2)?;
        in_range("jerks.amp_max_m", j.amp_max_m, j.amp_min_m, 1e-2)?;
        positive(
            "jerks.duration_s",
            j.duration_s,
            crate::motion::JERK_MAX_DURATION_S,
        )?;
        let cal = &self.calibration;
        in_range("calibration.hold_s", cal.hold_s, 0.0, 3600.0)?;
        in_range("calibration.transition_s", cal.transition_s, 0.0, 3600.0)?;
        in_range("calibration.sweep_s", cal.sweep_s, 0.0, 3600.0)?;
        if cal.sweep_tilts_deg.len() > 64 {
            return Err(bad(
                "calibration.sweep_tilts_deg",
                "at most 64 tilts",
                cal.sweep_tilts_deg.len(),
            ));
        }
        vec_in_range(
            "calibration.sweep_tilts_deg",
            &cal.sweep_tilts_deg,
            -180.0,
            180.0,
        )?;
        self.replay.validate()?;
        if self.replay.enabled && matches!(self.scenario, Scenario::Calibration | Scenario::Clamped)
        {
            return Err(bad(
                "replay.enabled",
                "needs a hand-held scenario (hold, pointing, circle): the calibration fixture and \
                 the vise have no hand to replay",
                self.scenario,
            ));
        }
        self.imu.validate()?;
        self.tracker.validate()?;
        self.manipulator.validate()?;
        self.drive.validate(
            self.manipulator.amplifier.min_v,
            self.manipulator.amplifier.max_v,
        )?;
        self.motion_limit.validate()?;
        Ok(())
    }
}
