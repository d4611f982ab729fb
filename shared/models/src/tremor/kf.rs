//! Kalman-filter tremor estimator: a bank of resonators over the tremor band plus an
//! integrated-random-walk model of the voluntary motion (the tremor bench's Kalman anchor; a
//! state-space form of BMFLC-KF, Veluvolu & Ang 2011).
//!
//! State `[p, v, c₁, s₁, …, c_n, s_n]`: voluntary position and velocity (white jerk-free
//! acceleration: p̈ = w), and per resonator a phasor rotating at ω_i whose real part c_i is its
//! contribution to the position, driven by white noise (so amplitude and phase wander like
//! physiological tremor). Position = p + Σ c_i + measurement noise.
//!
//! The model is time-invariant, so the Kalman gain converges; it is computed once at
//! construction by iterating the Riccati recursion to its fixed point, and each sample costs
//! one O(n) prediction and update — a few hundred flops rather than the O(n³) of a full
//! covariance update. All noise parameters are continuous-time intensities, so one
//! configuration gives the same filter at 250 Hz and 2 kHz.
//!
//! Its prediction is its estimate: the resonators rotated over the horizon scored below
//! reusing the estimate on the shared tremor recordings and no better on the simulator
//! (`steadytip bench tremor`): on the recordings the estimate already leads the zero-phase
//! reference (by 1.8 ms, the bench's `delay_ms`). A sinusoidal extrapolation of it loses on the
//! simulator.

use super::common::{AmpTracker, AxisEstimate};
use crate::error::{path, positive, ModelError};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KfConfig {
    /// Resonator frequencies spread evenly over this band, Hz.
    pub band_hz: [f64; 2],
    pub resonators: usize,
    /// Intensity of the voluntary acceleration noise, m²/s³.
    pub q_voluntary_m2_s3: f64,
    /// Intensity of each resonator's phasor noise, m²/s.
    pub q_tremor_m2_s: f64,
    /// Damping of each resonator, 1/s (0 = pure rotation).
    pub damping_per_s: f64,
    /// Standard deviation of the position measurement noise per sample at 250 Hz, m (scaled
    /// by √(rate/250) so its spectral density is rate-independent).
    pub meas_noise_m: f64,
}

impl Default for KfConfig {
    fn default() -> Self {
        Self {
            band_hz: [6.0, 14.0],
            resonators: 9,
            q_voluntary_m2_s3: 1e-5,
            q_tremor_m2_s: 1e-10,
            damping_per_s: 2.0,
            meas_noise_m: 3e-6,
        }
    }
}

impl KfConfig {
    pub fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        let [lo, hi] = self.band_hz;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(ModelError::invalid(
                path(s, "band_hz"),
                format!("must be [low, high] with 0 < low <= high (got [{lo}, {hi}])"),
            ));
        }
        crate::error::below_nyquist(&path(s, "band_hz"), hi, rate_hz)?;
        if !(1..=40).contains(&self.resonators) {
            return Err(ModelError::invalid(
                path(s, "resonators"),
                format!("must be 1..=40 (got {})", self.resonators),
            ));
        }
        positive(&path(s, "q_voluntary_m2_s3"), self.q_voluntary_m2_s3)?;
        positive(&path(s, "q_tremor_m2_s"), self.q_tremor_m2_s)?;
        crate::error::non_negative(&path(s, "damping_per_s"), self.damping_per_s)?;
        positive(&path(s, "meas_noise_m"), self.meas_noise_m)
    }

    fn freqs_hz(&self) -> Vec<f64> {
        let n = self.resonators;
        if n == 1 {
            return vec![0.5 * (self.band_hz[0] + self.band_hz[1])];
        }
        (0..n)
            .map(|i| {
                self.band_hz[0] + (self.band_hz[1] - self.band_hz[0]) * i as f64 / (n - 1) as f64
            })
            .collect()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ResonatorKf {
    /// `[p, v, c₁, s₁, …]`, relative to `offset`.
    x: Vec<f64>,
    gain: Vec<f64>,
    /// Per resonator: damped rotation (ρ cos ωT, ρ sin ωT).
    rot: Vec<(f64, f64)>,
    dt: f64,
    freqs_hz: Vec<f64>,
    offset: Option<f64>,
    amp: AmpTracker,
}

impl ResonatorKf {
    pub fn new(cfg: &KfConfig, rate_hz: f64, amp_window_s: f64) -> Result<Self, ModelError> {
        cfg.validate_in("kf", rate_hz)?;
        let dt = 1.0 / rate_hz;
        let freqs_hz = cfg.freqs_hz();
        let n = 2 + 2 * freqs_hz.len();
        let rho = (-cfg.damping_per_s * dt).exp();
        let rot: Vec<(f64, f64)> = freqs_hz
            .iter()
            .map(|f| {
                let (s, c) = (2.0 * PI * f * dt).sin_cos();
                (rho * c, rho * s)
            })
            .collect();
        // Transition, process noise and measurement model.
        let mut a = DMatrix::<f64>::zeros(n, n);
        a[(0, 0)] = 1.0;
        a[(0, 1)] = dt;
        a[(1, 1)] = 1.0;
        let mut q = DMatrix::<f64>::zeros(n, n);
        let qv = cfg.q_voluntary_m2_s3;
        q[(0, 0)] = qv * dt.powi(3) / 3.0;
        q[(0, 1)] = qv * dt * dt / 2.0;
        q[(1, 0)] = q[(0, 1)];
        q[(1, 1)] = qv * dt;
        for (i, (c, s)) in rot.iter().enumerate() {
            let j = 2 + 2 * i;
            a[(j, j)] = *c;
            a[(j, j + 1)] = -s;
            a[(j + 1, j)] = *s;
            a[(j + 1, j + 1)] = *c;
            q[(j, j)] = cfg.q_tremor_m2_s * dt;
            q[(j + 1, j + 1)] = cfg.q_tremor_m2_s * dt;
        }
        let mut h = DVector::<f64>::zeros(n);
        h[0] = 1.0;
        for i in 0..freqs_hz.len() {
            h[2 + 2 * i] = 1.0;
        }
        let r = (cfg.meas_noise_m * (rate_hz / 250.0).sqrt()).powi(2);
        let gain = steady_state_gain(&a, &q, &h, r, rate_hz).ok_or_else(|| {
            ModelError::invalid(
                "kf",
                "the Kalman gain does not converge for these noise parameters",
            )
        })?;
        Ok(Self {
            x: vec![0.0; n],
            gain,
            rot,
            dt,
            freqs_hz,
            offset: None,
            amp: AmpTracker::new(amp_window_s, rate_hz),
        })
    }

    pub fn step(&mut self, z: f64) -> AxisEstimate {
        let z0 = *self.offset.get_or_insert(z);
        let z = z - z0;
        // Predict.
        self.x[0] += self.dt * self.x[1];
        let mut y = self.x[0];
        for (i, (c, s)) in self.rot.iter().enumerate() {
            let j = 2 + 2 * i;
            let (a, b) = (self.x[j], self.x[j + 1]);
            self.x[j] = c * a - s * b;
            self.x[j + 1] = s * a + c * b;
            y += self.x[j];
        }
        // Update.
        let e = z - y;
        for (x, k) in self.x.iter_mut().zip(&self.gain) {
            *x += k * e;
        }
        let mut tremor = 0.0;
        let (mut pw, mut pwf) = (0.0, 0.0);
        for i in 0..self.freqs_hz.len() {
            let j = 2 + 2 * i;
            let (a, b) = (self.x[j], self.x[j + 1]);
            tremor += a;
            let p = a * a + b * b;
            pw += p;
            pwf += p * self.freqs_hz[i];
        }
        AxisEstimate {
            tremor,
            pred: tremor,
            freq_hz: if pw > 0.0 {
                pwf / pw
            } else {
                self.freqs_hz[self.freqs_hz.len() / 2]
            },
            amp: self.amp.step(tremor),
        }
    }
}

/// Fixed point of the Riccati recursion; `None` if it does not settle (relative change of the
/// gain < 1e-10) within 60 s of samples or goes non-finite.
fn steady_state_gain(
    a: &DMatrix<f64>,
    q: &DMatrix<f64>,
    h: &DVector<f64>,
    r: f64,
    rate_hz: f64,
) -> Option<Vec<f64>> {
    let n = a.nrows();
    let mut p = DMatrix::<f64>::identity(n, n) * 1e-6;
    let mut k_prev = DVector::<f64>::zeros(n);
    let at = a.transpose();
    let max_iter = (60.0 * rate_hz) as usize;
    for it in 0..max_iter {
        let pm = a * &p * &at + q;
        let ph = &pm * h;
        let s = h.dot(&ph) + r;
        let k = &ph / s;
        p = &pm - &k * ph.transpose();
        p = (&p + p.transpose()) * 0.5;
        let change = (&k - &k_prev).norm();
        let size = k.norm();
        if !size.is_finite() {
            return None;
        }
        if it > 10 && change <= 1e-10 * size {
            return Some(k.iter().copied().collect());
        }
        k_prev = k;
    }
    None
}
