//! Configuration of the simulated instrument, with validation that names the offending field.
//!
//! The defaults describe a Micron-class instrument held by a healthy surgeon: physiological
//! tremor of 20 µm RMS per axis around 10 Hz, ADXL-203 accelerometers read out at 2.5 V ± 1 V/g,
//! a 50 µT Earth field, an ASAP-like optical tracker and the NTU 3-DOF piezo manipulator
//! (12.5 µm stroke per stack, 9.4× amplification)
//! with the seed's rate-dependent hysteresis, creep, resonance and delay (see [`crate::piezo`]). The sensing stage of the pipeline uses the same
//! nominal calibration numbers, so changing a sensor default here means the pipeline will see a
//! mis-calibrated sensor — which is sometimes exactly what a test wants.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::drive::DriveConfig;
use crate::manipulator::ManipulatorConfig;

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
}

/// The voluntary motion the simulated surgeon performs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Scenario {
    /// Hold the tip still at the home position (only tremor and drift move it).
    #[default]
    Hold,
    /// Point at a new target ~1 mm away every 2 s with a minimum-jerk move.
    Pointing,
    /// Trace a Ø 200 µm circle in the world x-y plane at 0.25 Hz (the NTU tracking test).
    Circle,
}

/// Parameters of the simulated instrument. Units are in the field names.
///
/// World frame: z up (gravity is −z), x points to magnetic north. Body frame: z along the tool
/// from the handle marker toward the tip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random draw (motion parameters and measurement noise).
    pub seed: u64,
    /// Voluntary motion.
    pub scenario: Scenario,
    /// Where the null tip starts (and returns to in `hold`), world frame, m.
    pub tip_home_m: [f64; 3],

    /// Centre frequency of the physiological tremor (8–12 Hz in healthy hands).
    pub tremor_freq_hz: f64,
    /// The instantaneous tremor frequency wanders slowly by up to ± this around the centre.
    pub tremor_freq_spread_hz: f64,
    /// RMS tremor amplitude per axis at the tip (≤ 50 µm in healthy hands).
    pub tremor_amp_m: f64,
    /// Depth of the slow amplitude modulation of the tremor (0 = constant envelope). The RMS is
    /// kept at `tremor_amp_m` whatever the depth.
    pub tremor_amp_modulation: f64,
    /// RMS angular tremor of the handle per axis, at the tremor frequency.
    pub angular_tremor_rad: f64,
    /// Peak amplitude of the slow (≤ 0.2 Hz) translational drift per axis at the tip.
    pub drift_m: f64,
    /// Constant tilt of the handle about the world x axis (how the tool is held).
    pub tilt_deg: f64,
    /// Peak amplitude of the slow (≤ 0.2 Hz) orientation wander per axis.
    pub orientation_wander_rad: f64,
    /// Handle marker → neutral tip, body frame.
    pub tip_offset_body_m: [f64; 3],

    /// Position of each dual-axis accelerometer relative to the handle marker, body frame.
    pub accel_pos_body_m: [[f64; 3]; 3],
    /// Accelerometer output at 0 g.
    pub accel_bias_v: f64,
    /// Accelerometer sensitivity.
    pub accel_scale_v_per_g: f64,
    /// White noise per accelerometer channel, RMS (ADXL-203: 22.1 mm/s²).
    pub accel_noise_mps2: f64,
    /// Output rails `[low, high]`: the output saturates there.
    pub accel_rail_v: [f64; 2],

    /// Magnitude of the Earth's magnetic field.
    pub mag_field_ut: f64,
    /// Inclination (dip) of the field below the horizontal, toward north.
    pub mag_inclination_deg: f64,
    /// Magnetometer output at 0 µT.
    pub mag_bias_v: f64,
    /// Magnetometer sensitivity.
    pub mag_scale_v_per_ut: f64,
    /// White noise per magnetometer axis, RMS.
    pub mag_noise_ut: f64,

    /// Sensor temperature (constant in this model).
    pub temp_c: f64,
    /// Temperature sensor output at 0 °C.
    pub temp_offset_v: f64,
    /// Temperature sensor sensitivity.
    pub temp_scale_v_per_c: f64,

    /// Optical tracker position noise per axis, RMS.
    pub tracker_noise_m: f64,
    /// Optical tracker orientation noise per axis (small rotation), RMS.
    pub tracker_quat_noise_rad: f64,

    /// Piezo stacks, amplifier and parallel manipulator (`[sim.manipulator]` and its effect
    /// sub-tables).
    pub manipulator: ManipulatorConfig,
    /// Open-loop drive of the piezos (`[sim.drive]`), for actuator identification.
    pub drive: DriveConfig,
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
            accel_pos_body_m: [[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.01, 0.0, 0.02]],
            accel_bias_v: 2.5,
            accel_scale_v_per_g: 1.0,
            accel_noise_mps2: 0.0221,
            accel_rail_v: [0.0, 5.0],
            mag_field_ut: 50.0,
            mag_inclination_deg: 60.0,
            mag_bias_v: 2.5,
            mag_scale_v_per_ut: 0.01,
            mag_noise_ut: 0.1,
            temp_c: 25.0,
            temp_offset_v: 0.5,
            temp_scale_v_per_c: 0.01,
            tracker_noise_m: 10e-6,
            tracker_quat_noise_rad: 1e-5,
            manipulator: ManipulatorConfig::default(),
            drive: DriveConfig::default(),
        }
    }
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

fn finite(field: &str, v: f64) -> Result<(), SimError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(bad(field, "must be finite", v))
    }
}

fn vec_in_range(field: &str, v: &[f64], lo: f64, hi: f64) -> Result<(), SimError> {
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
        for (i, p) in self.accel_pos_body_m.iter().enumerate() {
            vec_in_range(&format!("accel_pos_body_m[{i}]"), p, -1.0, 1.0)?;
        }
        finite("accel_bias_v", self.accel_bias_v)?;
        positive("accel_scale_v_per_g", self.accel_scale_v_per_g, 1e3)?;
        in_range("accel_noise_mps2", self.accel_noise_mps2, 0.0, 100.0)?;
        let [lo, hi] = self.accel_rail_v;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(bad(
                "accel_rail_v",
                "must be finite with low < high",
                self.accel_rail_v,
            ));
        }
        in_range("mag_field_ut", self.mag_field_ut, 0.0, 1e3)?;
        in_range("mag_inclination_deg", self.mag_inclination_deg, -90.0, 90.0)?;
        finite("mag_bias_v", self.mag_bias_v)?;
        positive("mag_scale_v_per_ut", self.mag_scale_v_per_ut, 1e3)?;
        in_range("mag_noise_ut", self.mag_noise_ut, 0.0, 1e3)?;
        in_range("temp_c", self.temp_c, -100.0, 200.0)?;
        finite("temp_offset_v", self.temp_offset_v)?;
        finite("temp_scale_v_per_c", self.temp_scale_v_per_c)?;
        in_range("tracker_noise_m", self.tracker_noise_m, 0.0, 0.1)?;
        in_range(
            "tracker_quat_noise_rad",
            self.tracker_quat_noise_rad,
            0.0,
            0.1,
        )?;
        self.manipulator.validate()?;
        self.drive.validate(
            self.manipulator.amplifier.min_v,
            self.manipulator.amplifier.max_v,
        )?;
        Ok(())
    }
}
