//! Adaptive Wiener FIR ("awf"): a causal FIR on the recent positions, re-fitted online by
//! recursive least squares to the zero-phase tremor reference itself.
//!
//! Why: the tremor is defined as the zero-phase 6–16 Hz band of the position minus its 2 Hz
//! low-pass. That reference at sample t needs the positions up to t + L (L ≈ the support of
//! the zero-phase impulse response, a few hundred ms), so it is known exactly — just late. The
//! filter therefore trains on the past: at sample k it computes the reference at t = k − L − h
//! and at t + h, and updates, by exponentially-weighted RLS, the FIR that maps the position
//! window ending at t to each of them (h = prediction horizon). It then applies both FIRs to
//! the window ending at k. A causal FIR fitted to a whole recording is the best linear
//! estimator for that recording (the per-file "oracle"); fitting it online with a
//! forgetting time of some seconds gets there within seconds and follows changes of the
//! tremor's spectrum within a recording, so one configuration serves every hand.
//!
//! Rate independence: the taps are spaced `tap_spacing_s` apart whatever the sample rate (at
//! 2 kHz every 8th sample for 4 ms), and at high rates the RLS update runs only every
//! `stride`-th sample, so the cost per second and the fitted filter are those of the 250 Hz
//! case. The regressors are the tap positions minus the newest position, so an offset (a tip
//! at 0.18 m) never enters the arithmetic and the FIR has no DC gain, like the reference.

use super::common::{AmpTracker, AxisEstimate, FreqTracker};
use crate::filters::Butterworth2;
use super::zerophase::Reference;
use crate::error::{path, positive, ModelError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AwfConfig {
    /// Number of taps (the regressor has taps − 1 differences).
    pub taps: usize,
    /// Time between taps, s.
    pub tap_spacing_s: f64,
    /// Forgetting time constant of the RLS, s.
    pub forget_s: f64,
    /// Regularisation: the RLS starts as if it had seen white input of this RMS, m. Smaller
    /// = faster start, noisier first second.
    pub reg_m: f64,
    /// Fraction of the reference impulse response's energy dropped by truncating it (sets L).
    pub tail_energy: f64,
}

impl Default for AwfConfig {
    fn default() -> Self {
        Self {
            taps: 32,
            tap_spacing_s: 0.004,
            forget_s: 10.0,
            reg_m: 1e-6,
            tail_energy: 1e-5,
        }
    }
}

impl AwfConfig {
    pub fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        if !(4..=256).contains(&self.taps) {
            return Err(ModelError::invalid(
                path(s, "taps"),
                format!("must be 4..=256 (got {})", self.taps),
            ));
        }
        positive(&path(s, "tap_spacing_s"), self.tap_spacing_s)?;
        if self.tap_spacing_s * rate_hz < 0.5 {
            return Err(ModelError::invalid(
                path(s, "tap_spacing_s"),
                format!(
                    "must be at least half a sample period (got {} at {rate_hz} Hz)",
                    self.tap_spacing_s
                ),
            ));
        }
        positive(&path(s, "forget_s"), self.forget_s)?;
        positive(&path(s, "reg_m"), self.reg_m)?;
        if !(self.tail_energy > 0.0 && self.tail_energy < 0.1) {
            return Err(ModelError::invalid(
                path(s, "tail_energy"),
                format!("must be in (0, 0.1) (got {})", self.tail_energy),
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Awf {
    /// Ring buffer of positions minus the first one.
    buf: Vec<f64>,
    head: usize,
    seen: usize,
    offset: Option<f64>,
    /// Symmetric reference impulse response, length 2L+1.
    href: Vec<f64>,
    l: usize,
    h: usize,
    spacing: usize,
    stride: usize,
    n: usize,
    /// RLS inverse correlation, n×n row-major.
    p: Vec<f64>,
    p_max_trace: f64,
    lambda: f64,
    w0: Vec<f64>,
    wh: Vec<f64>,
    phi: Vec<f64>,
    pphi: Vec<f64>,
    /// The FIR output carries the tracker noise of the newest sample at high rates; the
    /// frequency is read from its band below 20 Hz.
    freq_lp: Butterworth2,
    freq: FreqTracker,
    amp: AmpTracker,
}

impl Awf {
    pub fn new(
        cfg: &AwfConfig,
        rate_hz: f64,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        cfg.validate_in("awf", rate_hz)?;
        let reference = Reference::new(rate_hz)?;
        let href = reference.impulse_response(rate_hz, cfg.tail_energy);
        let l = href.len() / 2;
        let h = (horizon_s * rate_hz).round() as usize;
        let spacing = (cfg.tap_spacing_s * rate_hz).round().max(1.0) as usize;
        // Update about as often as the taps are spaced: more often adds nothing new.
        let stride = spacing;
        let n = cfg.taps - 1;
        let len = ((cfg.taps - 1) * spacing + l + h).max(2 * l + h) + 1;
        let p0 = 1.0 / (cfg.reg_m * cfg.reg_m);
        let mut p = vec![0.0; n * n];
        for i in 0..n {
            p[i * n + i] = p0;
        }
        let updates_per_s = rate_hz / stride as f64;
        Ok(Self {
            buf: vec![0.0; len],
            head: 0,
            seen: 0,
            offset: None,
            href,
            l,
            h,
            spacing,
            stride,
            n,
            p,
            p_max_trace: 10.0 * n as f64 * p0,
            lambda: (-1.0 / (cfg.forget_s * updates_per_s)).exp(),
            w0: vec![0.0; n],
            wh: vec![0.0; n],
            phi: vec![0.0; n],
            pphi: vec![0.0; n],
            freq_lp: Butterworth2::new(20f64.min(0.4 * rate_hz), rate_hz)?,
            freq: FreqTracker::new(amp_window_s, rate_hz, [4.0, 20.0]),
            amp: AmpTracker::new(amp_window_s, rate_hz),
        })
    }

    /// Position `age` samples before the newest.
    #[inline]
    fn at(&self, age: usize) -> f64 {
        let len = self.buf.len();
        self.buf[(self.head + len - age) % len]
    }

    /// Regressor of the window whose newest sample is `age` samples old.
    fn regressor(&mut self, age: usize) {
        let x0 = self.at(age);
        for j in 0..self.n {
            self.phi[j] = self.at(age + (j + 1) * self.spacing) - x0;
        }
    }

    /// Reference tremor at the sample `age` samples old (needs `age >= L`).
    fn reference(&self, age: usize) -> f64 {
        let mut acc = 0.0;
        for (i, c) in self.href.iter().enumerate() {
            // href[i] weighs the position at (t + i − L): age − i + L samples old.
            acc += c * self.at(age + self.l - i);
        }
        acc
    }

    fn train(&mut self) {
        let age = self.l + self.h;
        self.regressor(age);
        let t0 = self.reference(age);
        let th = self.reference(self.l);
        let n = self.n;
        let mut denom = self.lambda;
        for i in 0..n {
            let row = &self.p[i * n..(i + 1) * n];
            let v: f64 = row.iter().zip(&self.phi).map(|(a, b)| a * b).sum();
            self.pphi[i] = v;
            denom += self.phi[i] * v;
        }
        if !(denom.is_finite() && denom > 0.0) {
            return;
        }
        let e0 = t0 - dot(&self.w0, &self.phi);
        let eh = th - dot(&self.wh, &self.phi);
        let inv = 1.0 / denom;
        for i in 0..n {
            let g = self.pphi[i] * inv;
            self.w0[i] += g * e0;
            self.wh[i] += g * eh;
        }
        // P ← (P − P φ φᵀ P / denom) / λ, kept symmetric; forgetting is suspended while the
        // trace is large (no excitation, e.g. a still hand), or P would grow without bound.
        let trace: f64 = (0..n).map(|i| self.p[i * n + i]).sum();
        let scale = if trace > self.p_max_trace {
            1.0
        } else {
            1.0 / self.lambda
        };
        for i in 0..n {
            let gi = self.pphi[i] * inv;
            for j in i..n {
                let v = (self.p[i * n + j] - gi * self.pphi[j]) * scale;
                self.p[i * n + j] = v;
                self.p[j * n + i] = v;
            }
        }
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let x0 = *self.offset.get_or_insert(x);
        let len = self.buf.len();
        self.head = (self.head + 1) % len;
        self.buf[self.head] = x - x0;
        self.seen = self.seen.saturating_add(1);
        if self.seen >= len && self.seen % self.stride == 0 {
            self.train();
        }
        let (mut tremor, mut pred) = (0.0, 0.0);
        if self.seen >= len {
            self.regressor(0);
            tremor = dot(&self.w0, &self.phi);
            pred = dot(&self.wh, &self.phi);
        }
        AxisEstimate {
            tremor,
            pred,
            freq_hz: self.freq.step(self.freq_lp.step(tremor)),
            amp: self.amp.step(tremor),
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}
