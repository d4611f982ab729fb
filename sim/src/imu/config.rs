//! `[sim.imu]`: every sensor error effect of the IMU, each in its own switchable sub-table,
//! and the checks on them.

use super::MIN_BIAS_TAU_S;
use crate::validate::{bad, in_range, positive, vec_in_range, SimError};
use nalgebra::{Matrix3, Vector3};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Per-channel bias and scale-factor error: what a linear (six-position) calibration measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct BiasScaleConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Zero-g output minus the nominal `accel_bias_v`, per channel, V (ADXL-203: ±0.1 V).
    pub bias_offset_v: [f64; 6],
    /// Relative sensitivity error per channel, fraction (ADXL-203: ±4 %).
    pub scale_error: [f64; 6],
}

impl Default for BiasScaleConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            bias_offset_v: [0.031, -0.018, 0.024, -0.027, 0.012, 0.02],
            scale_error: [0.008, -0.006, 0.011, -0.004, 0.007, -0.009],
        }
    }
}

/// [NTU]'s phenomenological cross-axis model (slides "Experimental observations",
/// "Phenomenological modeling"): each channel's bias depends on the other in-plane axis and on
/// the chip normal, and its scale factor is quadratic in the normal axis. Coefficients are per
/// channel, in volts per g of the other axis ([NTU] writes them in the other axes' volts,
/// which at 1 V/g is the same number).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CrossAxisConfig {
    /// The effect is on.
    pub enabled: bool,
    /// `g(u_o)` linear term: bias per g along the chip's other in-plane axis, V/g.
    pub inplane_v_per_g: [f64; 6],
    /// `g(u_o)` quadratic term, V/g².
    pub inplane_v_per_g2: [f64; 6],
    /// `h(u_n)` linear term: bias per g along the chip normal, V/g.
    pub normal_v_per_g: [f64; 6],
    /// `h(u_n)` quadratic term, V/g².
    pub normal_v_per_g2: [f64; 6],
    /// Relative scale-factor change per g along the chip normal (`r1/r0`), 1/g.
    pub scale_normal_per_g: [f64; 6],
    /// Relative scale-factor change per g² along the chip normal (`r2/r0`), 1/g².
    pub scale_normal_per_g2: [f64; 6],
}

impl Default for CrossAxisConfig {
    fn default() -> Self {
        // Chosen so that a six-position linear calibration of the default `calibration`
        // scenario leaves ≈ 300 mm/s² RMS error and the fitted phenomenological model ≈ 31
        // mm/s² ([NTU]: 300 and 31 mm/s², rated noise 22.1 mm/s²); see tests/calibration.rs.
        // Magnitudes ~1–4 % of 1 g: the ADXL-203 cross-axis sensitivity is ±1.5 % typical.
        Self {
            enabled: true,
            inplane_v_per_g: [0.0228, -0.0285, 0.019, 0.0266, -0.0209, 0.0247],
            inplane_v_per_g2: [0.0342, 0.0228, -0.0304, 0.0266, 0.0285, -0.0247],
            normal_v_per_g: [-0.0247, 0.0209, 0.0285, -0.0228, 0.019, 0.0266],
            normal_v_per_g2: [0.038, -0.0323, 0.0285, 0.0361, -0.0304, 0.0342],
            scale_normal_per_g: [0.0114, -0.0095, 0.0133, 0.0076, -0.0114, 0.0095],
            scale_normal_per_g2: [0.0228, 0.019, -0.0209, 0.0171, 0.0247, -0.019],
        }
    }
}

/// Cubic non-linearity of each channel's own axis, `u·(1 + k3·u²)`: not in [NTU]'s linear or
/// phenomenological model, so it is what a fitted model cannot remove (ADXL-203 non-linearity:
/// ±0.2 % of full scale typical, ±1.25 % max).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NonlinearityConfig {
    /// The effect is on.
    pub enabled: bool,
    /// `k3` per channel, 1/g².
    pub cubic_per_g2: [f64; 6],
}

impl Default for NonlinearityConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            cubic_per_g2: [0.0184, -0.0161, 0.0207, -0.0184, 0.0161, -0.0207],
        }
    }
}

/// Allan-variance noise model ([NTU]: "velocity random walk, acceleration random walk, trend /
/// bias instability"), in the standard Allan units, plus white noise of the magnetometer and
/// the temperature sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Velocity random walk N (white noise on acceleration), m/s²/√Hz = m/s/√s: Allan
    /// deviation `N/√τ`; per-sample σ is `N·√(2 kHz)`. Default: 22.1 mm/s² per sample (the
    /// ADXL-203 rated RMS noise quoted by [NTU]).
    pub vrw_mps2_per_sqrt_hz: f64,
    /// Acceleration random walk K (white noise on jerk), m/s²·/√s = m/s³/√Hz: Allan
    /// deviation `K·√(τ/3)`.
    pub arw_mps2_per_sqrt_s: f64,
    /// Bias instability B, m/s²: the Allan deviation is flat at `0.664·B` between the
    /// correlation times below.
    pub bias_instability_mps2: f64,
    /// Shortest correlation time of the Gauss–Markov bank that makes the bias instability, s
    /// (≥ 0.1 s).
    pub bias_instability_tau_min_s: f64,
    /// Longest correlation time of the bank, s.
    pub bias_instability_tau_max_s: f64,
    /// White noise per magnetometer axis, RMS per sample, µT.
    pub mag_white_ut: f64,
    /// White noise of the temperature sensor, RMS per sample, °C.
    pub temp_white_c: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            vrw_mps2_per_sqrt_hz: 0.0221 / 2000f64.sqrt(),
            arw_mps2_per_sqrt_s: 2e-4,
            bias_instability_mps2: 1.5e-3,
            bias_instability_tau_min_s: 0.3,
            bias_instability_tau_max_s: 300.0,
            mag_white_ut: 0.1,
            temp_white_c: 0.02,
        }
    }
}

/// Temperature drift with warm-up ([NTU]: "time varying zero bias: heating up of internal
/// circuitry, steady state 2–12 hours"). The sensor temperature is
/// `T(t) = ambient + rise·(1 − exp(−t·time_scale/τ))`; bias and scale factor depend linearly on
/// `T − reference_c`. Disabled: the sensor sits at `ambient_c` and nothing depends on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TemperatureConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Temperature at power-on, °C.
    pub ambient_c: f64,
    /// Warm-up rise above ambient in steady state, °C.
    pub warmup_rise_c: f64,
    /// Time constant of the warm-up, s (hours: steady state after ~3τ).
    pub warmup_tau_s: f64,
    /// Multiplies time in the warm-up law, so tests can compress hours into seconds, factor.
    pub time_scale: f64,
    /// Temperature at which bias and scale factor are the configured ones, °C.
    pub reference_c: f64,
    /// Bias change per channel, V/°C (ADXL-203: ±0.1 mg/°C typ., ±0.8 max, at 1 V/g).
    pub bias_tempco_v_per_c: [f64; 6],
    /// Relative scale-factor change per channel, 1/°C (ADXL-203: ±0.3 % over −40..105 °C).
    pub scale_tempco_per_c: [f64; 6],
}

impl Default for TemperatureConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            ambient_c: 25.0,
            warmup_rise_c: 8.0,
            warmup_tau_s: 5400.0,
            time_scale: 1.0,
            reference_c: 25.0,
            bias_tempco_v_per_c: [3e-4, -2e-4, 2.5e-4, -3e-4, 2e-4, 3e-4],
            scale_tempco_per_c: [-1e-4, 8e-5, -6e-5, 1e-4, -8e-5, 6e-5],
        }
    }
}

/// Misalignment of each channel's sensing axis (package and mounting, ADXL-203: ±1° alignment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MisalignmentConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Small rotation (rotation vector, body frame) applied to each channel's nominal axis,
    /// rad. The component along the axis has no effect.
    pub axis_rotation_rad: [[f64; 3]; 6],
}

impl Default for MisalignmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            axis_rotation_rad: [
                [0.0, 4e-3, -3e-3],
                [2e-3, -5e-3, 0.0],
                [-3e-3, 0.0, 4e-3],
                [5e-3, 2e-3, 0.0],
                [0.0, -4e-3, 3e-3],
                [3e-3, 0.0, -5e-3],
            ],
        }
    }
}

/// Quantisation by the data-acquisition ADC (all analog outputs: accelerometers, magnetometer,
/// temperature).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct QuantisationConfig {
    /// The effect is on.
    pub enabled: bool,
    /// ADC resolution, bits (1..=32).
    pub bits: u32,
    /// ADC input range `[low, high]`, V; inputs outside read as the end codes.
    pub range_v: [f64; 2],
}

impl Default for QuantisationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            bits: 16,
            range_v: [0.0, 5.0],
        }
    }
}

/// Output rails: the sensor output cannot leave them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SaturationConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Accelerometer output rails `[low, high]`, V (ADXL-203 at 5 V supply: 0.05..4.95 V,
    /// which the sensing stage treats as saturated).
    pub accel_rail_v: [f64; 2],
    /// Magnetometer output rails `[low, high]`, V.
    pub mag_rail_v: [f64; 2],
}

impl Default for SaturationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            accel_rail_v: [0.05, 4.95],
            mag_rail_v: [0.05, 4.95],
        }
    }
}

/// Magnetometer hard and soft iron: `B_meas = S·B_body + h` (the instrument's own steel and
/// piezo leads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MagIronConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Hard-iron offset `h`, body frame, µT.
    pub hard_iron_ut: [f64; 3],
    /// Soft-iron matrix `S` (rows), dimensionless (identity = none).
    pub soft_iron: [[f64; 3]; 3],
}

impl Default for MagIronConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            hard_iron_ut: [2.0, -1.5, 0.8],
            soft_iron: [[1.02, 0.01, 0.0], [0.01, 0.98, 0.005], [0.0, 0.005, 1.01]],
        }
    }
}

/// A ferrous tool (forceps, a steel speculum) carried past the handle: its induced field adds
/// to the Earth's at the magnetometer for a while, changing the field's size and direction
/// together. The added field is `field_ut` (world frame) under a raised-cosine envelope from
/// `start_s` for `duration_s`; outside that window it is zero.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct FerrousPassConfig {
    /// The effect is on.
    pub enabled: bool,
    /// When the tool starts to approach, s.
    pub start_s: f64,
    /// How long it stays near (envelope 0 → 1 → 0), s.
    pub duration_s: f64,
    /// Added field at closest approach, world frame (x north, z up), µT.
    pub field_ut: [f64; 3],
}

impl Default for FerrousPassConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            start_s: 5.0,
            duration_s: 4.0,
            // 25 µT, half the Earth's 50 µT (60° dip): a steel instrument a few cm from the
            // sensor. At closest approach the field is 1.33× its size and north turns by 39°.
            field_ut: [0.0, 20.0, -15.0],
        }
    }
}

impl FerrousPassConfig {
    /// The tool's field at `t_s`, world frame, µT.
    pub fn field_at_ut(&self, t_s: f64) -> Vector3<f64> {
        let u = (t_s - self.start_s) / self.duration_s;
        if !self.enabled || !(0.0..=1.0).contains(&u) {
            return Vector3::zeros();
        }
        let envelope = 0.5 * (1.0 - (2.0 * std::f64::consts::PI * u).cos());
        Vector3::from(self.field_ut) * envelope
    }
}

/// A three-axis rate gyroscope beside the accelerometers (the conventional 3G-3A IMU [NTU]
/// compares against: Tokin CG-L43D). Its reading is `ω_body + bias + white`, clipped at the
/// range; [NTU]'s all-accelerometer instrument does not read it unless
/// `estimation.inertial.rate_source = "gyro"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GyroConfig {
    /// The instrument has the gyroscope (else `raw.gyro_valid` = 0).
    pub enabled: bool,
    /// White rate noise (angle random walk), °/s/√Hz: per-sample σ is this times √(2 kHz).
    /// Default: 1.41 °/s per 2 kHz sample, [NTU]'s figure for the CG-L43D.
    pub white_deg_s_per_sqrt_hz: f64,
    /// Constant bias per axis, °/s (the orientation filter estimates it).
    pub bias_deg_s: [f64; 3],
    /// Measuring range ±, °/s: the reading clips there.
    pub range_deg_s: f64,
}

impl Default for GyroConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            white_deg_s_per_sqrt_hz: 1.41 / 2000f64.sqrt(),
            bias_deg_s: [0.3, -0.2, 0.25],
            range_deg_s: 300.0,
        }
    }
}

/// The IMU: where the sensors are, their nominal read-out (the numbers the pipeline's sensing
/// stage uses) and one sub-table per error effect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ImuConfig {
    /// Position of each dual-axis accelerometer relative to the handle marker, body frame, m.
    pub accel_pos_body_m: [[f64; 3]; 3],
    /// Nominal accelerometer output at 0 g, V.
    pub accel_bias_v: f64,
    /// Nominal accelerometer sensitivity, V/g.
    pub accel_scale_v_per_g: f64,
    /// Magnitude of the Earth's magnetic field, µT.
    pub mag_field_ut: f64,
    /// Inclination (dip) of the field below the horizontal, toward north, degrees.
    pub mag_inclination_deg: f64,
    /// Nominal magnetometer output at 0 µT, V.
    pub mag_bias_v: f64,
    /// Nominal magnetometer sensitivity, V/µT.
    pub mag_scale_v_per_ut: f64,
    /// Temperature sensor output at 0 °C, V.
    pub temp_offset_v: f64,
    /// Temperature sensor sensitivity, V/°C.
    pub temp_scale_v_per_c: f64,
    /// Per-channel bias and scale-factor error.
    pub bias_scale: BiasScaleConfig,
    /// [NTU]'s phenomenological cross-axis bias and scale factor.
    pub cross_axis: CrossAxisConfig,
    /// Cubic non-linearity of the own axis.
    pub nonlinearity: NonlinearityConfig,
    /// Allan-variance noise.
    pub noise: NoiseConfig,
    /// Temperature drift with warm-up.
    pub temperature: TemperatureConfig,
    /// Sensing-axis misalignment.
    pub misalignment: MisalignmentConfig,
    /// ADC quantisation.
    pub quantisation: QuantisationConfig,
    /// Output rails.
    pub saturation: SaturationConfig,
    /// Magnetometer hard and soft iron.
    pub mag_iron: MagIronConfig,
    /// A ferrous tool passing near the handle (off by default).
    pub ferrous_pass: FerrousPassConfig,
    /// The rate gyroscope.
    pub gyro: GyroConfig,
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            // The estimation stage's default geometry (one definition: the two must agree).
            accel_pos_body_m: steadytip_models::kinematics::DEFAULT_ACCEL_POS_BODY_M,
            accel_bias_v: 2.5,
            accel_scale_v_per_g: 1.0,
            mag_field_ut: 50.0,
            mag_inclination_deg: 60.0,
            mag_bias_v: 2.5,
            mag_scale_v_per_ut: 0.01,
            temp_offset_v: 0.5,
            temp_scale_v_per_c: 0.01,
            bias_scale: BiasScaleConfig::default(),
            cross_axis: CrossAxisConfig::default(),
            nonlinearity: NonlinearityConfig::default(),
            noise: NoiseConfig::default(),
            temperature: TemperatureConfig::default(),
            misalignment: MisalignmentConfig::default(),
            quantisation: QuantisationConfig::default(),
            saturation: SaturationConfig::default(),
            mag_iron: MagIronConfig::default(),
            ferrous_pass: FerrousPassConfig::default(),
            gyro: GyroConfig::default(),
        }
    }
}

fn rails(field: &str, r: [f64; 2]) -> Result<(), SimError> {
    let [lo, hi] = r;
    if lo.is_finite() && hi.is_finite() && lo < hi && lo.abs() <= 1e3 && hi.abs() <= 1e3 {
        Ok(())
    } else {
        Err(bad(
            field,
            "must be finite, within ±1e3, with low < high",
            r,
        ))
    }
}

impl ImuConfig {
    /// Check every field; the error names the first bad one as `sim.imu.<…>`.
    pub fn validate(&self) -> Result<(), SimError> {
        for (i, p) in self.accel_pos_body_m.iter().enumerate() {
            vec_in_range(&format!("imu.accel_pos_body_m[{i}]"), p, -1.0, 1.0)?;
        }
        in_range("imu.accel_bias_v", self.accel_bias_v, -1e3, 1e3)?;
        positive("imu.accel_scale_v_per_g", self.accel_scale_v_per_g, 1e3)?;
        in_range("imu.mag_field_ut", self.mag_field_ut, 0.0, 1e3)?;
        in_range(
            "imu.mag_inclination_deg",
            self.mag_inclination_deg,
            -90.0,
            90.0,
        )?;
        in_range("imu.mag_bias_v", self.mag_bias_v, -1e3, 1e3)?;
        positive("imu.mag_scale_v_per_ut", self.mag_scale_v_per_ut, 1e3)?;
        in_range("imu.temp_offset_v", self.temp_offset_v, -1e3, 1e3)?;
        in_range("imu.temp_scale_v_per_c", self.temp_scale_v_per_c, -1e3, 1e3)?;

        let b = &self.bias_scale;
        vec_in_range(
            "imu.bias_scale.bias_offset_v",
            &b.bias_offset_v,
            -10.0,
            10.0,
        )?;
        vec_in_range("imu.bias_scale.scale_error", &b.scale_error, -0.5, 0.5)?;

        let c = &self.cross_axis;
        for (name, v) in [
            ("inplane_v_per_g", &c.inplane_v_per_g),
            ("inplane_v_per_g2", &c.inplane_v_per_g2),
            ("normal_v_per_g", &c.normal_v_per_g),
            ("normal_v_per_g2", &c.normal_v_per_g2),
        ] {
            vec_in_range(&format!("imu.cross_axis.{name}"), v, -1.0, 1.0)?;
        }
        // |u_n| ≤ a few g in use; ±0.2/g keeps the scale factor positive up to 2.5 g.
        vec_in_range(
            "imu.cross_axis.scale_normal_per_g",
            &c.scale_normal_per_g,
            -0.2,
            0.2,
        )?;
        vec_in_range(
            "imu.cross_axis.scale_normal_per_g2",
            &c.scale_normal_per_g2,
            -0.1,
            0.1,
        )?;
        vec_in_range(
            "imu.nonlinearity.cubic_per_g2",
            &self.nonlinearity.cubic_per_g2,
            -0.1,
            0.1,
        )?;

        let n = &self.noise;
        in_range(
            "imu.noise.vrw_mps2_per_sqrt_hz",
            n.vrw_mps2_per_sqrt_hz,
            0.0,
            10.0,
        )?;
        in_range(
            "imu.noise.arw_mps2_per_sqrt_s",
            n.arw_mps2_per_sqrt_s,
            0.0,
            10.0,
        )?;
        in_range(
            "imu.noise.bias_instability_mps2",
            n.bias_instability_mps2,
            0.0,
            10.0,
        )?;
        in_range(
            "imu.noise.bias_instability_tau_min_s",
            n.bias_instability_tau_min_s,
            MIN_BIAS_TAU_S,
            1e6,
        )?;
        in_range(
            "imu.noise.bias_instability_tau_max_s",
            n.bias_instability_tau_max_s,
            n.bias_instability_tau_min_s,
            1e6,
        )?;
        in_range("imu.noise.mag_white_ut", n.mag_white_ut, 0.0, 1e3)?;
        in_range("imu.noise.temp_white_c", n.temp_white_c, 0.0, 100.0)?;

        let t = &self.temperature;
        in_range("imu.temperature.ambient_c", t.ambient_c, -100.0, 200.0)?;
        in_range(
            "imu.temperature.warmup_rise_c",
            t.warmup_rise_c,
            -100.0,
            100.0,
        )?;
        positive("imu.temperature.warmup_tau_s", t.warmup_tau_s, 1e7)?;
        positive("imu.temperature.time_scale", t.time_scale, 1e9)?;
        in_range("imu.temperature.reference_c", t.reference_c, -100.0, 200.0)?;
        vec_in_range(
            "imu.temperature.bias_tempco_v_per_c",
            &t.bias_tempco_v_per_c,
            -0.1,
            0.1,
        )?;
        vec_in_range(
            "imu.temperature.scale_tempco_per_c",
            &t.scale_tempco_per_c,
            -1e-2,
            1e-2,
        )?;

        for (i, r) in self.misalignment.axis_rotation_rad.iter().enumerate() {
            vec_in_range(
                &format!("imu.misalignment.axis_rotation_rad[{i}]"),
                r,
                -0.2,
                0.2,
            )?;
        }

        let q = &self.quantisation;
        if !(1..=32).contains(&q.bits) {
            return Err(bad("imu.quantisation.bits", "must be in 1..=32", q.bits));
        }
        rails("imu.quantisation.range_v", q.range_v)?;
        rails("imu.saturation.accel_rail_v", self.saturation.accel_rail_v)?;
        rails("imu.saturation.mag_rail_v", self.saturation.mag_rail_v)?;

        let m = &self.mag_iron;
        vec_in_range("imu.mag_iron.hard_iron_ut", &m.hard_iron_ut, -1e3, 1e3)?;
        for (i, row) in m.soft_iron.iter().enumerate() {
            vec_in_range(&format!("imu.mag_iron.soft_iron[{i}]"), row, -10.0, 10.0)?;
        }
        let f = &self.ferrous_pass;
        in_range("imu.ferrous_pass.start_s", f.start_s, 0.0, 1e7)?;
        positive("imu.ferrous_pass.duration_s", f.duration_s, 1e7)?;
        vec_in_range("imu.ferrous_pass.field_ut", &f.field_ut, -1e3, 1e3)?;
        let g = &self.gyro;
        in_range(
            "imu.gyro.white_deg_s_per_sqrt_hz",
            g.white_deg_s_per_sqrt_hz,
            0.0,
            1e3,
        )?;
        vec_in_range("imu.gyro.bias_deg_s", &g.bias_deg_s, -1e3, 1e3)?;
        positive("imu.gyro.range_deg_s", g.range_deg_s, 1e5)?;
        let s = Matrix3::from_fn(|r, c| m.soft_iron[r][c]);
        let det = s.determinant();
        // The rows are finite (checked above), so `det` is finite too.
        if det.abs() <= 1e-3 {
            return Err(bad(
                "imu.mag_iron.soft_iron",
                "must be invertible (|det| > 1e-3)",
                m.soft_iron,
            ));
        }
        Ok(())
    }
}
