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
use steadytip_contract::ACCEL_AXES;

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

mod config;
mod drift;

pub use config::*;
pub use drift::gauss_markov_allan_var;
use drift::*;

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

    /// Magnetometer outputs, V, at `t_s` for the handle orientation `body_from_world` (three
    /// white-noise draws always taken).
    pub fn mag_v(
        &self,
        t_s: f64,
        body_from_world: &nalgebra::UnitQuaternion<f64>,
        gauss: &mut impl FnMut() -> f64,
    ) -> [f64; 3] {
        let c = &self.cfg;
        let world = self.mag_world_ut + c.ferrous_pass.field_at_ut(t_s);
        let b = self.soft_iron * (body_from_world * world) + self.hard_iron_ut;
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
