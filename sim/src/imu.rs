//! The magnetometer-aided all-accelerometer IMU of [NTU]: three dual-axis ADXL-203-class
//! accelerometers, a three-axis HMC-2003-class magnetometer and a temperature sensor, with every
//! sensor error effect of [NTU] switchable in its own sub-table of `[sim.imu]`.
//!
//! Accelerometer channel `c` (order of `RawSample::accel_v`, chip `c / 2`) senses the specific
//! force `f = A_CG − g + Ω×Ω×P_i + Ω̇×P_i` of its chip (body frame; the sign convention makes a
//! sensor at rest read +1 g up) along its sensing axis `e_c`. With `u = f·e/g` in g for its own
//! axis (`u_a`), the other in-plane axis of the same chip (`u_o`) and the chip normal (`u_n`):
//!
//! ```text
//! V = B(T, u_o, u_n) + SF(T, u_n) · u_a · (1 + k3·u_a²) + w_white + (arw + bias instability)
//! B = B0 + δB_c + β_T·(T − T_ref) + c1·u_o + c2·u_o² + d1·u_n + d2·u_n²
//! SF = SF0 · (1 + δS_c) · (1 + σ_T·(T − T_ref)) · (1 + s1·u_n + s2·u_n²)
//! ```
//!
//! `B0`, `SF0` are the nominal numbers (what the pipeline's sensing stage assumes), `δB`, `δS`
//! the per-channel bias and scale error (`bias_scale`), `c·`, `d·`, `s·` [NTU]'s
//! phenomenological cross-axis model `B_x(V_y, V_z) = B_x + g_x(V_y) + h_x(V_z)`,
//! `SF_x(V_z) = r2·V_z² + r1·V_z + r0` (`cross_axis`), `k3` a cubic non-linearity of the own
//! axis that neither the linear nor [NTU]'s model contains (`nonlinearity`; it is what keeps a
//! fitted phenomenological model above the noise floor, as in [NTU]'s 31 vs 22.1 mm/s²).
//! Then the output is clipped at the rails (`saturation`) and quantised by the ADC
//! (`quantisation`).
//!
//! Noise (`noise`) follows [NTU]'s Allan-variance model: velocity random walk (white noise
//! on acceleration), acceleration random walk and bias instability. The white part of sample
//! `seq` comes from that sample's own random stream; the random walk and the bias instability
//! (a bank of first-order Gauss–Markov processes with log-spaced correlation times, whose sum
//! has a flat Allan floor) are stateful and advance in blocks of [`DRIFT_BLOCK_SAMPLES`] samples,
//! linearly interpolated inside a block — far below their correlation times, so their Allan
//! deviation is unaffected above one block, and advancing over a long gap costs little.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use steadytip_contract::ACCEL_AXES;

use crate::validate::{bad, in_range, positive, vec_in_range, SimError};

/// Standard gravity, m/s². One "g" of the accelerometer scale.
pub const G_MPS2: f64 = 9.80665;

/// The stateful noise (random walk, bias instability) advances once per this many samples
/// (10 ms at 2 kHz) and is interpolated linearly in between.
pub const DRIFT_BLOCK_SAMPLES: u64 = 20;

/// A gap of more than this many blocks (~11.6 h at 2 kHz) is crossed in one exact Gaussian
/// transition instead of block by block. Below it, advancing is bit-identical to sampling every
/// sample; above it the result has the same distribution (an absurd `seq` must not hang).
pub const MAX_STEPPED_BLOCKS: u64 = 1 << 22;

/// Smallest allowed bias-instability correlation time, s: ten blocks, so the block-wise stepping
/// and interpolation of the Gauss–Markov bank stay far below its dynamics.
pub const MIN_BIAS_TAU_S: f64 = 0.1;

/// `√(2·ln 2/π)`: the Allan deviation floor of bias instability `B` is this times `B`
/// (IEEE Std 952 convention).
pub const BIAS_INSTABILITY_FLOOR: f64 = 0.664_282_5;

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

/// Allan variance of a first-order Gauss–Markov process of variance `var` and correlation time
/// `tc` at averaging time `tau`: `var·(tc/τ)²·(2x − 3 + 4e^{−x} − e^{−2x})`, `x = τ/tc`.
pub fn gauss_markov_allan_var(var: f64, tc_s: f64, tau_s: f64) -> f64 {
    let x = tau_s / tc_s;
    if x < 1e-4 {
        // The bracket is (2/3)x³ − x⁴/2 + …: use the series to avoid cancellation. (For
        // τ ≪ tc the process looks like a random walk with K² = 2·var/tc: K²τ/3 = var·x·2/3.)
        return var * x * (2.0 / 3.0 - x / 2.0);
    }
    var / (x * x) * (2.0 * x - 3.0 + 4.0 * (-x).exp() - (-2.0 * x).exp())
}

/// Correlation times of the bias-instability bank: two per decade from `tau_min` to `tau_max`.
fn bank_taus(tau_min_s: f64, tau_max_s: f64) -> Vec<f64> {
    let decades = (tau_max_s / tau_min_s).log10();
    let n = (2.0 * decades).ceil().max(0.0) as usize + 1;
    (0..n)
        .map(|k| {
            if n == 1 {
                tau_min_s
            } else {
                tau_min_s * (tau_max_s / tau_min_s).powf(k as f64 / (n - 1) as f64)
            }
        })
        .collect()
}

/// The variance each bank member needs so that the bank's Allan deviation averages
/// `0.664·B` over the middle of its range (log-spaced τ between 3·τ_min and τ_max/3, or the
/// geometric centre when the range is narrow).
fn bank_member_var(taus: &[f64], b_mps2: f64) -> f64 {
    let (lo, hi) = (taus[0], taus[taus.len() - 1]);
    let (a, z) = if hi / lo > 9.0 {
        (3.0 * lo, hi / 3.0)
    } else {
        let c = (lo * hi).sqrt() * 1.9;
        (c, c)
    };
    let m = 16;
    let mut mean = 0.0;
    for j in 0..m {
        let tau = a * (z / a).powf(j as f64 / (m - 1) as f64);
        mean += taus
            .iter()
            .map(|&tc| gauss_markov_allan_var(1.0, tc, tau))
            .sum::<f64>();
    }
    mean /= m as f64;
    (BIAS_INSTABILITY_FLOOR * b_mps2).powi(2) / mean
}

/// Random walk plus a Gauss–Markov bank per accelerometer channel, advanced block by block.
#[derive(Debug, Clone)]
struct DriftNoise {
    rng: ChaCha8Rng,
    /// Random-walk increment per block, `K·√(M·T)`, m/s².
    arw_step_mps2: f64,
    /// Per bank member: `exp(−M·T/τ)`, stationary σ, drive σ·√(1 − a²).
    gm: Vec<(f64, f64, f64)>,
    /// Random walk state at block `block + 1`, per channel.
    rw_mps2: [f64; 6],
    /// Bank states at block `block + 1`: `gm_state[member][channel]`.
    gm_state: Vec<[f64; 6]>,
    /// Total at the start of block `block` and of block `block + 1`.
    start_mps2: [f64; 6],
    end_mps2: [f64; 6],
    block: u64,
}

impl DriftNoise {
    fn new(cfg: &NoiseConfig, period_s: f64, seed: [u8; 32], stream: u64) -> Self {
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        let block_s = DRIFT_BLOCK_SAMPLES as f64 * period_s;
        let gm: Vec<(f64, f64, f64)> = if cfg.bias_instability_mps2 > 0.0 {
            let taus = bank_taus(
                cfg.bias_instability_tau_min_s,
                cfg.bias_instability_tau_max_s,
            );
            let var = bank_member_var(&taus, cfg.bias_instability_mps2);
            taus.iter()
                .map(|tc| {
                    let a = (-block_s / tc).exp();
                    let sd = var.sqrt();
                    (a, sd, sd * (1.0 - a * a).max(0.0).sqrt())
                })
                .collect()
        } else {
            Vec::new()
        };
        // The bank starts in its stationary distribution (the sensor has been powered long
        // enough for its flicker to be what it always is); the random walk starts at 0 (its
        // turn-on value is the configured bias).
        let gm_state: Vec<[f64; 6]> = gm
            .iter()
            .map(|&(_, sd, _)| std::array::from_fn(|_| sd * rng.sample::<f64, _>(StandardNormal)))
            .collect();
        let mut n = Self {
            rng,
            arw_step_mps2: cfg.arw_mps2_per_sqrt_s * block_s.sqrt(),
            gm,
            rw_mps2: [0.0; 6],
            gm_state,
            start_mps2: [0.0; 6],
            end_mps2: [0.0; 6],
            block: 0,
        };
        n.start_mps2 = n.total();
        n.step_states(1);
        n.end_mps2 = n.total();
        n
    }

    fn total(&self) -> [f64; 6] {
        std::array::from_fn(|c| self.rw_mps2[c] + self.gm_state.iter().map(|s| s[c]).sum::<f64>())
    }

    /// Advance the states by `n` blocks: block by block for `n == 1`, else the exact `n`-block
    /// Gaussian transition (same distribution, one draw per state).
    fn step_states(&mut self, n: u64) {
        let nf = n as f64;
        for c in 0..6 {
            let w: f64 = self.rng.sample(StandardNormal);
            self.rw_mps2[c] += self.arw_step_mps2 * nf.sqrt() * w;
            for (k, &(a, sd, drive)) in self.gm.iter().enumerate() {
                let w: f64 = self.rng.sample(StandardNormal);
                let s = &mut self.gm_state[k][c];
                if n == 1 {
                    *s = a * *s + drive * w;
                } else {
                    let an = a.powf(nf);
                    *s = an * *s + sd * (1.0 - an * an).max(0.0).sqrt() * w;
                }
            }
        }
    }

    fn advance_to_block(&mut self, b: u64) {
        if b <= self.block {
            return;
        }
        let gap = b - self.block;
        if gap > MAX_STEPPED_BLOCKS {
            // States are at block+1; bring them to b, then one more block for `end`.
            if gap > 1 {
                self.step_states(gap - 1);
            }
            self.block = b;
            self.start_mps2 = self.total();
            self.step_states(1);
            self.end_mps2 = self.total();
            return;
        }
        while self.block < b {
            self.block += 1;
            self.start_mps2 = self.end_mps2;
            self.step_states(1);
            self.end_mps2 = self.total();
        }
    }

    /// Value at `seq` (whose block must be the current one; an earlier seq gets the current
    /// block's start, the state cannot rewind).
    fn value_mps2(&self, seq: u64) -> [f64; 6] {
        let b = seq / DRIFT_BLOCK_SAMPLES;
        if b != self.block {
            return self.start_mps2;
        }
        let frac = (seq % DRIFT_BLOCK_SAMPLES) as f64 / DRIFT_BLOCK_SAMPLES as f64;
        std::array::from_fn(|c| self.start_mps2[c] + (self.end_mps2[c] - self.start_mps2[c]) * frac)
    }
}

/// Index of the body axis normal to both of a chip's axes.
fn normal_axis(a: usize, b: usize) -> usize {
    3 - a - b
}

/// The IMU sensor model; see the module documentation.
#[derive(Debug, Clone)]
pub struct ImuModel {
    cfg: ImuConfig,
    /// Actual sensing axis of each channel, body frame (misaligned when enabled).
    axis: [Vector3<f64>; 6],
    /// Actual axis of the other channel of the same chip.
    other: [Vector3<f64>; 6],
    /// Normal of each channel's chip (nominal: the chip plane's normal).
    normal: [Vector3<f64>; 6],
    soft_iron: Matrix3<f64>,
    hard_iron_ut: Vector3<f64>,
    /// Earth field, world frame, µT.
    mag_world_ut: Vector3<f64>,
    white_sd_v: f64,
    /// Gyroscope white noise per sample, rad/s.
    gyro_sd_rad_s: f64,
    drift: Option<DriftNoise>,
}

impl ImuModel {
    /// Build the model; `seed` and `stream` select the random stream of the stateful noise.
    /// The configuration must have been validated.
    pub fn new(cfg: &ImuConfig, period_s: f64, seed: [u8; 32], stream: u64) -> Self {
        let unit = |i: usize| Vector3::from_fn(|r, _| if r == i { 1.0 } else { 0.0 });
        let axis: [Vector3<f64>; 6] = std::array::from_fn(|c| {
            let nominal = unit(ACCEL_AXES[c]);
            if cfg.misalignment.enabled {
                let rot = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::from(
                    cfg.misalignment.axis_rotation_rad[c],
                ));
                rot * nominal
            } else {
                nominal
            }
        });
        let other = std::array::from_fn(|c| axis[c ^ 1]);
        let normal = std::array::from_fn(|c| {
            let chip = c & !1;
            unit(normal_axis(ACCEL_AXES[chip], ACCEL_AXES[chip + 1]))
        });
        let m = &cfg.mag_iron;
        let (soft_iron, hard_iron_ut) = if m.enabled {
            (
                Matrix3::from_fn(|r, c| m.soft_iron[r][c]),
                Vector3::from(m.hard_iron_ut),
            )
        } else {
            (Matrix3::identity(), Vector3::zeros())
        };
        let inc = cfg.mag_inclination_deg.to_radians();
        // North (+x) and down (−z): positive inclination dips the field below the horizon.
        let mag_world_ut = cfg.mag_field_ut * Vector3::new(inc.cos(), 0.0, -inc.sin());
        let n = &cfg.noise;
        let white_sd_v = if n.enabled {
            n.vrw_mps2_per_sqrt_hz / period_s.sqrt() / G_MPS2 * cfg.accel_scale_v_per_g
        } else {
            0.0
        };
        let drift = (n.enabled && (n.arw_mps2_per_sqrt_s > 0.0 || n.bias_instability_mps2 > 0.0))
            .then(|| DriftNoise::new(n, period_s, seed, stream));
        Self {
            cfg: cfg.clone(),
            axis,
            other,
            normal,
            soft_iron,
            hard_iron_ut,
            mag_world_ut,
            white_sd_v,
            gyro_sd_rad_s: cfg.gyro.white_deg_s_per_sqrt_hz.to_radians() / period_s.sqrt(),
            drift,
        }
    }

    /// The actual sensing axis of each channel, body frame.
    pub fn sensing_axes_body(&self) -> [Vector3<f64>; 6] {
        self.axis
    }

    /// Earth field in the world frame, µT.
    pub fn mag_world_ut(&self) -> Vector3<f64> {
        self.mag_world_ut
    }

    /// Advance the stateful noise to `seq` (no-op for an earlier seq).
    pub fn advance_to(&mut self, seq: u64) {
        if let Some(d) = &mut self.drift {
            d.advance_to_block(seq / DRIFT_BLOCK_SAMPLES);
        }
    }

    /// True sensor temperature at `t_s`, °C.
    pub fn temperature_c(&self, t_s: f64) -> f64 {
        let t = &self.cfg.temperature;
        if !t.enabled {
            return t.ambient_c;
        }
        let x = (t_s.max(0.0) * t.time_scale / t.warmup_tau_s).min(700.0);
        t.ambient_c + t.warmup_rise_c * (1.0 - (-x).exp())
    }

    /// The slowly varying part of the accelerometer noise at `seq` (random walk plus bias
    /// instability), m/s² per channel; zero when off.
    pub fn drift_noise_mps2(&self, seq: u64) -> [f64; 6] {
        self.drift.as_ref().map_or([0.0; 6], |d| d.value_mps2(seq))
    }

    /// Clip to rails if saturation is on.
    fn rail(&self, v: f64, r: [f64; 2]) -> f64 {
        if self.cfg.saturation.enabled {
            v.clamp(r[0], r[1])
        } else {
            v
        }
    }

    /// ADC quantisation (mid-tread, end codes for out-of-range inputs) if enabled.
    pub fn quantise(&self, v: f64) -> f64 {
        let q = &self.cfg.quantisation;
        if !q.enabled {
            return v;
        }
        let [lo, hi] = q.range_v;
        let codes = (1u64 << q.bits) as f64 - 1.0;
        let lsb = (hi - lo) / codes;
        let code = ((v - lo) / lsb).round().clamp(0.0, codes);
        lo + code * lsb
    }

    /// Accelerometer outputs, V, for the specific force of each chip (body frame, m/s²) at
    /// sample `seq` / time `t_s`. `gauss` supplies the white noise (six draws, always taken, so
    /// the stream position never depends on the config).
    pub fn accel_v(
        &self,
        seq: u64,
        t_s: f64,
        specific_force_body_mps2: &[Vector3<f64>; 3],
        gauss: &mut impl FnMut() -> f64,
    ) -> [f64; 6] {
        let c = &self.cfg;
        let d_t = self.temperature_c(t_s) - c.temperature.reference_c;
        let drift = self.drift_noise_mps2(seq);
        std::array::from_fn(|ch| {
            let w = gauss();
            let f = &specific_force_body_mps2[ch / 2];
            let u_a = f.dot(&self.axis[ch]) / G_MPS2;
            let mut bias = c.accel_bias_v;
            let mut scale = c.accel_scale_v_per_g;
            if c.bias_scale.enabled {
                bias += c.bias_scale.bias_offset_v[ch];
                scale *= 1.0 + c.bias_scale.scale_error[ch];
            }
            if c.temperature.enabled {
                bias += c.temperature.bias_tempco_v_per_c[ch] * d_t;
                scale *= 1.0 + c.temperature.scale_tempco_per_c[ch] * d_t;
            }
            let x = &c.cross_axis;
            if x.enabled {
                let u_o = f.dot(&self.other[ch]) / G_MPS2;
                let u_n = f.dot(&self.normal[ch]) / G_MPS2;
                bias += x.inplane_v_per_g[ch] * u_o
                    + x.inplane_v_per_g2[ch] * u_o * u_o
                    + x.normal_v_per_g[ch] * u_n
                    + x.normal_v_per_g2[ch] * u_n * u_n;
                scale *=
                    1.0 + x.scale_normal_per_g[ch] * u_n + x.scale_normal_per_g2[ch] * u_n * u_n;
            }
            let u_eff = if c.nonlinearity.enabled {
                u_a * (1.0 + c.nonlinearity.cubic_per_g2[ch] * u_a * u_a)
            } else {
                u_a
            };
            let noise_v = self.white_sd_v * w + drift[ch] / G_MPS2 * c.accel_scale_v_per_g;
            let v = bias + scale * u_eff + noise_v;
            self.quantise(self.rail(v, c.saturation.accel_rail_v))
        })
    }

    /// Magnetometer outputs, V, for the handle orientation `world_from_body` (three white-noise
    /// draws always taken).
    pub fn mag_v(
        &self,
        body_from_world: &nalgebra::UnitQuaternion<f64>,
        gauss: &mut impl FnMut() -> f64,
    ) -> [f64; 3] {
        let c = &self.cfg;
        let b = self.soft_iron * (body_from_world * self.mag_world_ut) + self.hard_iron_ut;
        let sd = if c.noise.enabled {
            c.noise.mag_white_ut
        } else {
            0.0
        };
        std::array::from_fn(|j| {
            let w = gauss();
            let v = c.mag_bias_v + c.mag_scale_v_per_ut * (b[j] + sd * w);
            self.quantise(self.rail(v, c.saturation.mag_rail_v))
        })
    }

    /// Gyroscope reading for the true body rate `rate_body_rad_s`, rad/s, or `None` when the
    /// instrument has none. Three white-noise draws are always taken.
    pub fn gyro_rad_s(
        &self,
        rate_body_rad_s: &Vector3<f64>,
        gauss: &mut impl FnMut() -> f64,
    ) -> Option<[f64; 3]> {
        let g = &self.cfg.gyro;
        let range = g.range_deg_s.to_radians();
        let w: [f64; 3] = std::array::from_fn(|_| gauss());
        g.enabled.then(|| {
            std::array::from_fn(|j| {
                (rate_body_rad_s[j] + g.bias_deg_s[j].to_radians() + self.gyro_sd_rad_s * w[j])
                    .clamp(-range, range)
            })
        })
    }

    /// Temperature sensor output, V (one white-noise draw always taken).
    pub fn temp_v(&self, t_s: f64, gauss: &mut impl FnMut() -> f64) -> f64 {
        let c = &self.cfg;
        let w = gauss();
        let sd = if c.noise.enabled {
            c.noise.temp_white_c
        } else {
            0.0
        };
        let t = self.temperature_c(t_s) + sd * w;
        self.quantise(c.temp_offset_v + c.temp_scale_v_per_c * t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_constant_is_sqrt_2ln2_over_pi() {
        let exact = (2.0 * std::f64::consts::LN_2 / std::f64::consts::PI).sqrt();
        assert!((BIAS_INSTABILITY_FLOOR - exact).abs() < 1e-7);
    }

    #[test]
    fn gauss_markov_allan_limits() {
        // τ ≫ tc: white-like, σ² → 2·var·tc/τ. τ ≪ tc: random-walk-like, σ² → (2/3)·var·τ/tc.
        let v = gauss_markov_allan_var(1.0, 1.0, 1e4);
        assert!((v / (2.0 / 1e4) - 1.0).abs() < 1e-3, "{v}");
        let (a, b) = (
            gauss_markov_allan_var(1.0, 1.0, 0.9e-4),
            gauss_markov_allan_var(1.0, 1.0, 1.1e-4),
        );
        assert!((a / (0.9e-4 * 2.0 / 3.0) - 1.0).abs() < 1e-3, "{a}");
        assert!((b / (1.1e-4 * 2.0 / 3.0) - 1.0).abs() < 1e-3, "{b}");
    }

    #[test]
    fn bank_floor_is_flat_in_the_middle() {
        let taus = bank_taus(0.3, 300.0);
        let var = bank_member_var(&taus, 1.0);
        for tau in [2.0, 5.0, 10.0, 20.0, 50.0] {
            let s: f64 = taus
                .iter()
                .map(|&tc| gauss_markov_allan_var(var, tc, tau))
                .sum();
            let ratio = s.sqrt() / BIAS_INSTABILITY_FLOOR;
            assert!((ratio - 1.0).abs() < 0.05, "τ {tau}: {ratio}");
        }
    }
}
