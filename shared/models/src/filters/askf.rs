//! [NTU]'s augmented-state Kalman filter ("Augmented State Kalman Filtering"), one
//! per world axis: the accelerometer-derived motion and the accelerometer's drifting bias in one
//! state, so that the bias is estimated instead of integrated.
//!
//! State `[u, a, ȧ, b_u, b_a]` with [NTU]'s transition
//!
//! ```text
//! u[k+1]   = u + T a + T²/2 ȧ            a  : acceleration, ȧ : jerk, u : velocity
//! a[k+1]   = a + T ȧ + ξ_vrw              ξ_vrw : velocity-random-walk (white acceleration) noise
//! ȧ[k+1]   = ȧ + ξ_arw                    ξ_arw : acceleration-random-walk noise
//! b_u[k+1] = b_u + T b_a                  b_u : velocity error the bias would integrate to
//! b_a[k+1] = b_a + c[k] + β               c[k] = c₁T + c₂(2kT + T²): quadratic bias drift
//! ```
//!
//! Reading the slide's `u` as velocity is what makes its `A` matrix consistent (`u` integrates
//! `a` and `ȧ`; `b_u` integrates `b_a`), and `c[k]` is exactly `b(t_{k+1}) − b(t_k)` of the
//! quadratic drift `b(t) = b₀ + c₁t + c₂t²` (the temperature warm-up of "Temperature Drift").
//!
//! Measurements: the gravity-removed acceleration `z = a + b_a` (every sample), and the
//! pseudo-measurement `0 = u` with the spread of the hand's velocity: the instrument stays in
//! the surgeon's workspace, so its velocity is zero-mean — what keeps velocity (and the
//! displacement integrated from it) from walking away, and what makes `a` and `b_a` separable
//! (a constant acceleration would otherwise be either).

use crate::error::{non_negative, path, positive, ModelError};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

type M5 = SMatrix<f64, 5, 5>;
type V5 = SVector<f64, 5>;

/// Noise figures of [`AugmentedKf`]; every one a physical quantity (see each default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentedKfConfig {
    /// White acceleration measurement noise per sample, m/s². Default 0.0156: the ADXL-203's
    /// 22.1 mm/s² with two accelerometers per direction ([NTU]: σ_A = σ_Ai/√2).
    pub accel_noise_mps2: f64,
    /// Spectral density of the acceleration state's random walk (ξ_vrw), m/s²/√s: how fast the
    /// hand's acceleration may change. Default 20: a 0.2 m/s², 10 Hz tremor changes its
    /// acceleration at 2π·10·0.2 ≈ 13 m/s³.
    pub accel_rw_mps2_sqrt_s: f64,
    /// Spectral density of the jerk random walk (ξ_arw), m/s³/√s. Default 0 ([NTU]'s third
    /// motion state, kept for the transition, driven only through `a`).
    pub jerk_rw_mps3_sqrt_s: f64,
    /// Accelerometer bias random walk β (the Allan acceleration random walk), m/s²/√s.
    /// Default 2e-3 ≈ 10 × the simulator's ADXL-203 figure (2e-4), for the tilt error of
    /// the gravity removal that it also absorbs.
    pub bias_rw_mps2_sqrt_s: f64,
    /// Known quadratic bias drift `b(t) = b₀ + c₁t + c₂t²`: c₁, m/s³.
    pub bias_drift_c1_mps3: f64,
    /// c₂, m/s⁴.
    pub bias_drift_c2_mps4: f64,
    /// Spread of the hand's velocity about zero (the pseudo-measurement), m/s. Default 0.02.
    pub velocity_spread_mps: f64,
}

impl Default for AugmentedKfConfig {
    fn default() -> Self {
        Self {
            accel_noise_mps2: 0.0221 / std::f64::consts::SQRT_2,
            accel_rw_mps2_sqrt_s: 20.0,
            jerk_rw_mps3_sqrt_s: 0.0,
            bias_rw_mps2_sqrt_s: 2e-3,
            bias_drift_c1_mps3: 0.0,
            bias_drift_c2_mps4: 0.0,
            velocity_spread_mps: 0.02,
        }
    }
}

impl AugmentedKfConfig {
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "accel_noise_mps2"), self.accel_noise_mps2)?;
        positive(&path(s, "accel_rw_mps2_sqrt_s"), self.accel_rw_mps2_sqrt_s)?;
        non_negative(&path(s, "jerk_rw_mps3_sqrt_s"), self.jerk_rw_mps3_sqrt_s)?;
        positive(&path(s, "bias_rw_mps2_sqrt_s"), self.bias_rw_mps2_sqrt_s)?;
        crate::error::finite(&path(s, "bias_drift_c1_mps3"), self.bias_drift_c1_mps3)?;
        crate::error::finite(&path(s, "bias_drift_c2_mps4"), self.bias_drift_c2_mps4)?;
        positive(&path(s, "velocity_spread_mps"), self.velocity_spread_mps)?;
        Ok(())
    }
}

/// One axis of the augmented-state filter.
#[derive(Debug, Clone, PartialEq)]
pub struct AugmentedKf {
    a: M5,
    q: M5,
    r_acc: f64,
    r_vel: f64,
    c1: f64,
    c2: f64,
    dt_s: f64,
    x: V5,
    p: M5,
    k: u64,
}

impl AugmentedKf {
    pub fn new(cfg: &AugmentedKfConfig, rate_hz: f64, section: &str) -> Result<Self, ModelError> {
        cfg.validate_in(section)?;
        positive(&path(section, "rate_hz"), rate_hz)?;
        let t = 1.0 / rate_hz;
        let mut a = M5::identity();
        a[(0, 1)] = t;
        a[(0, 2)] = 0.5 * t * t;
        a[(1, 2)] = t;
        a[(3, 4)] = t;
        let mut q = M5::zeros();
        q[(1, 1)] = cfg.accel_rw_mps2_sqrt_s.powi(2) * t;
        q[(2, 2)] = cfg.jerk_rw_mps3_sqrt_s.powi(2) * t;
        q[(4, 4)] = cfg.bias_rw_mps2_sqrt_s.powi(2) * t;
        // The measurement weights as variances per sample.
        let mut p = M5::zeros();
        p[(0, 0)] = cfg.velocity_spread_mps.powi(2);
        p[(1, 1)] = 1.0;
        p[(2, 2)] = 1.0;
        p[(4, 4)] = 1.0;
        Ok(Self {
            a,
            q,
            r_acc: cfg.accel_noise_mps2.powi(2),
            r_vel: cfg.velocity_spread_mps.powi(2),
            c1: cfg.bias_drift_c1_mps3,
            c2: cfg.bias_drift_c2_mps4,
            dt_s: t,
            x: V5::zeros(),
            p,
            k: 0,
        })
    }

    /// `[u, a, ȧ, b_u, b_a]`.
    pub fn state(&self) -> [f64; 5] {
        [self.x[0], self.x[1], self.x[2], self.x[3], self.x[4]]
    }

    fn predict(&mut self) {
        let t = self.dt_s;
        let kt = self.k as f64 * t;
        let mut x = self.a * self.x;
        x[4] += self.c1 * t + self.c2 * (2.0 * kt * t + t * t);
        self.x = x;
        self.p = self.a * self.p * self.a.transpose() + self.q;
        self.k += 1;
    }

    /// Scalar update `z = h·x + v`, `var(v) = r`, Joseph form.
    fn update(&mut self, h: &SMatrix<f64, 1, 5>, z: f64, r: f64) {
        let ph = self.p * h.transpose();
        let s = (h * ph)[(0, 0)] + r;
        if !(s.is_finite() && s > 0.0) {
            return;
        }
        let k = ph / s;
        let innov = z - (h * self.x)[(0, 0)];
        let x = self.x + k * innov;
        let ikh = M5::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            self.x = x;
            self.p = (p + p.transpose()) * 0.5;
        }
    }

    /// One sample: predict, then correct with the gravity-removed acceleration `accel_mps2`
    /// (`None` = no usable accelerometer: coast on the model and the velocity prior).
    pub fn step(&mut self, accel_mps2: Option<f64>) -> [f64; 5] {
        self.predict();
        if let Some(z) = accel_mps2.filter(|z| z.is_finite()) {
            let h = SMatrix::<f64, 1, 5>::new(0.0, 1.0, 0.0, 0.0, 1.0);
            self.update(&h, z, self.r_acc);
        }
        // The velocity prior is a statement about the hand, not a sensor: it applies every
        // sample, as a correlated constraint weighted over the ~1 s the hand takes to come
        // back (variance × rate, like one independent look per second).
        let h = SMatrix::<f64, 1, 5>::new(1.0, 0.0, 0.0, 0.0, 0.0);
        self.update(&h, 0.0, self.r_vel / self.dt_s);
        self.state()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Noise;
    use std::f64::consts::PI;

    #[test]
    fn tremor_recovered_under_quadratic_bias_drift() {
        // 10 Hz, 50 µm tremor (acceleration amplitude 50e-6·(2π·10)² ≈ 0.197 m/s²) measured
        // with a bias drifting 0.02 + 0.01 t + 0.002 t² m/s² and [NTU]'s white noise.
        // Naive integration of the measurement: the bias alone gives ½·0.02·t² = 0.25 m of
        // displacement after 5 s. The filter must keep the velocity error far below the
        // tremor's own velocity amplitude (2π·10·50 µm = 3.1 mm/s) and track the bias.
        let fs = 2000.0;
        let (c1, c2) = (0.01, 0.002);
        let cfg = AugmentedKfConfig {
            bias_drift_c1_mps3: c1,
            bias_drift_c2_mps4: c2,
            ..Default::default()
        };
        let mut kf = AugmentedKf::new(&cfg, fs, "askf").unwrap();
        let mut n = Noise::new(4);
        let w = 2.0 * PI * 10.0;
        let amp = 50e-6;
        let (mut ev2, mut v2, mut eb2, mut naive_v) = (0.0, 0.0, 0.0, 0.0f64);
        let mut count = 0;
        let steps = 10_000;
        for k in 1..=steps {
            let t = k as f64 / fs;
            // Position −amp·cos: the hand starts at zero velocity, as the filter does (an
            // unknown initial velocity is only pulled out slowly by the velocity prior).
            let acc = amp * w * w * (w * t).cos();
            let vel = amp * w * (w * t).sin();
            let bias = 0.02 + c1 * t + c2 * t * t;
            let z = acc + bias + cfg.accel_noise_mps2 * n.gauss();
            naive_v += z / fs;
            let s = kf.step(Some(z));
            if t > 2.0 {
                ev2 += (s[0] - vel).powi(2);
                v2 += vel * vel;
                eb2 += (s[4] - bias).powi(2);
                count += 1;
            }
        }
        let rms = |x: f64| (x / count as f64).sqrt();
        assert!(
            rms(ev2) < 0.2 * rms(v2),
            "velocity error {} of {}",
            rms(ev2),
            rms(v2)
        );
        // Bias tracked to a fraction of the tremor acceleration amplitude.
        assert!(rms(eb2) < 0.02, "bias error {}", rms(eb2));
        assert!(naive_v > 0.1, "naive velocity {naive_v}");
    }

    #[test]
    fn missing_samples_coast_and_bad_config_is_named() {
        let mut kf = AugmentedKf::new(&AugmentedKfConfig::default(), 2000.0, "a").unwrap();
        for _ in 0..100 {
            kf.step(Some(0.1));
        }
        let s = kf.step(None);
        assert!(s.iter().all(|v| v.is_finite()));
        let s = kf.step(Some(f64::NAN));
        assert!(s.iter().all(|v| v.is_finite()));
        let cfg = AugmentedKfConfig {
            velocity_spread_mps: 0.0,
            ..Default::default()
        };
        let e = AugmentedKf::new(&cfg, 2000.0, "estimation.askf").unwrap_err();
        assert!(e
            .to_string()
            .starts_with("estimation.askf.velocity_spread_mps:"));
    }
}
