//! Adaptive Wiener FIR ("awf"): a causal FIR on the recent positions, re-fitted online by
//! recursive least squares to the zero-phase tremor reference itself.
//!
//! Why: the tremor is defined as the zero-phase 6–16 Hz band of the position minus its 2 Hz
//! low-pass. That reference at sample t needs the positions up to t + L (L ≈ the support of
//! the zero-phase impulse response, a few hundred ms), so it is known exactly — just late. The
//! filter therefore trains on the past: at sample k it computes the reference at t = k − L − h
//! and at t + h, and updates, by exponentially-weighted RLS, the FIR that maps the position
//! window ending at t to each of them (h = prediction horizon; one between two samples, such as
//! 2 ms at 250 Hz, is trained against the reference interpolated between its samples, one
//! sample later). It then applies both FIRs to
//! the window ending at k. A causal FIR fitted to a whole recording is the best linear
//! estimator for that recording (the per-file "oracle" of the tremor bench's scoring); fitting it online with a
//! forgetting time of some seconds gets there within seconds and follows changes of the
//! tremor's spectrum within a recording, so one configuration serves every hand.
//!
//! Channels: with one channel per axis the regressor is that axis's window; with the three
//! axes as channels ("awf3") the regressor holds all three windows and each axis's FIR also
//! sees the other two — the tremor is one oscillation of the hand seen along three axes, so the
//! others are further noisy looks at the same phase. The three axes then share one RLS
//! inverse-correlation matrix (their regressor is the same), so the joint filter costs about
//! one RLS of 3×(taps − 1) unknowns for all three axes.
//!
//! Rate independence: the taps are spaced `tap_spacing_s` apart whatever the sample rate (at
//! 2 kHz every 8th sample for 4 ms), and at high rates the RLS update runs only every
//! `stride`-th sample, so the cost per second and the fitted filter are those of the 250 Hz
//! case. The regressors are the tap positions minus the newest position, so an offset (a tip
//! at 0.18 m) never enters the arithmetic and the FIR has no DC gain, like the reference.

use super::common::{AmpTracker, AxisEstimate, FreqTracker};
use super::zerophase::{interpolate, Reference};
use crate::error::{path, positive, ModelError};
use crate::filters::Butterworth2;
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
    /// Per channel: ring buffer of positions minus the channel's first one, stored twice (see
    /// [`Awf::window`]).
    buf: Vec<Vec<f64>>,
    len: usize,
    head: usize,
    seen: usize,
    offset: Option<Vec<f64>>,
    /// Symmetric reference impulse response, length 2L+1.
    href: Vec<f64>,
    l: usize,
    /// The training regressor's age − L: the horizon in whole samples, or, for a horizon
    /// between samples, one more than its ceiling (the interpolation's later nodes).
    lead: usize,
    /// For a horizon between samples, where its training target falls between the reference's
    /// samples at ages L + 2 and L + 1 ([`interpolate`]'s `u`).
    frac_u: Option<f64>,
    spacing: usize,
    stride: usize,
    /// Updates run when `(seen + phase) % stride == 0`: the stage gives its per-axis filters
    /// different phases so that their updates do not land on the same sample at 2 kHz.
    phase: usize,
    /// Differences per channel (taps − 1).
    per: usize,
    /// Regressor length: channels × per.
    n: usize,
    /// RLS inverse correlation, n×n row-major.
    p: Vec<f64>,
    p_max_trace: f64,
    lambda: f64,
    /// Per channel: FIR to the reference now, and to the reference `h` samples ahead.
    w0: Vec<Vec<f64>>,
    wh: Vec<Vec<f64>>,
    phi: Vec<f64>,
    pphi: Vec<f64>,
    /// The FIR output carries the tracker noise of the newest sample at high rates; the
    /// frequency is read from its band below 20 Hz.
    freq_lp: Vec<Butterworth2>,
    freq: Vec<FreqTracker>,
    amp: Vec<AmpTracker>,
}

impl Awf {
    /// A filter of `channels` inputs (1: one axis; 3: the three axes jointly).
    pub fn new(
        cfg: &AwfConfig,
        channels: usize,
        rate_hz: f64,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        cfg.validate_in("awf", rate_hz)?;
        let c = channels.max(1);
        let reference = Reference::new(rate_hz)?;
        let href = reference.impulse_response(rate_hz, cfg.tail_energy);
        let l = href.len() / 2;
        let hs = horizon_s * rate_hz;
        let (lead, frac_u) = if (hs - hs.round()).abs() < 1e-9 {
            (hs.round() as usize, None)
        } else {
            let c = hs.ceil();
            (c as usize + 1, Some(1.0 - (c - hs)))
        };
        let spacing = (cfg.tap_spacing_s * rate_hz).round().max(1.0) as usize;
        // Update about as often as the taps are spaced: more often adds nothing new.
        let stride = spacing;
        let per = cfg.taps - 1;
        let n = c * per;
        // The interpolation's oldest node is the reference at age L + 3.
        let len = (per * spacing + l + lead).max(2 * l + lead.max(3)) + 1;
        let p0 = 1.0 / (cfg.reg_m * cfg.reg_m);
        let mut p = vec![0.0; n * n];
        for i in 0..n {
            p[i * n + i] = p0;
        }
        let updates_per_s = rate_hz / stride as f64;
        let lp = Butterworth2::new(20f64.min(0.4 * rate_hz), rate_hz)?;
        Ok(Self {
            buf: vec![vec![0.0; 2 * len]; c],
            len,
            head: 0,
            seen: 0,
            offset: None,
            href,
            l,
            lead,
            frac_u,
            spacing,
            stride,
            phase: 0,
            per,
            n,
            p,
            p_max_trace: 10.0 * n as f64 * p0,
            lambda: (-1.0 / (cfg.forget_s * updates_per_s)).exp(),
            w0: vec![vec![0.0; n]; c],
            wh: vec![vec![0.0; n]; c],
            phi: vec![0.0; n],
            pphi: vec![0.0; n],
            freq_lp: vec![lp; c],
            freq: vec![FreqTracker::new(amp_window_s, rate_hz, [4.0, 20.0]); c],
            amp: vec![AmpTracker::new(amp_window_s, rate_hz); c],
        })
    }

    pub fn channels(&self) -> usize {
        self.buf.len()
    }

    /// Positions of channel `ch`, oldest first, ending with the one `age` samples old, `n`
    /// long (`age + n <= len`): the buffer is written twice, at `head` and `head + len`, so
    /// any window is one slice.
    #[inline]
    fn window(&self, ch: usize, age: usize, n: usize) -> &[f64] {
        let end = self.head + self.len - age + 1;
        &self.buf[ch][end - n..end]
    }

    /// Regressor of the windows whose newest sample is `age` samples old: per channel the tap
    /// positions minus the newest, newest tap first.
    fn regressor(&mut self, age: usize) {
        let span = self.per * self.spacing + 1;
        let end = self.head + self.len - age + 1;
        for ch in 0..self.buf.len() {
            let w = &self.buf[ch][end - span..end];
            let x0 = w[span - 1];
            let out = &mut self.phi[ch * self.per..(ch + 1) * self.per];
            for (j, p) in out.iter_mut().enumerate() {
                *p = w[span - 1 - (j + 1) * self.spacing] - x0;
            }
        }
    }

    /// Reference tremor of channel `ch` at the sample `age` samples old (needs `age >= L`):
    /// href is symmetric, so the order of the window does not matter.
    fn reference(&self, ch: usize, age: usize) -> f64 {
        dot(&self.href, self.window(ch, age - self.l, self.href.len()))
    }

    fn train(&mut self) {
        let age = self.l + self.lead;
        self.regressor(age);
        let n = self.n;
        let mut denom = self.lambda;
        for i in 0..n {
            let v = dot(&self.p[i * n..(i + 1) * n], &self.phi);
            self.pphi[i] = v;
            denom += self.phi[i] * v;
        }
        if !(denom.is_finite() && denom > 0.0) {
            return;
        }
        let inv = 1.0 / denom;
        for ch in 0..self.buf.len() {
            let e0 = self.reference(ch, age) - dot(&self.w0[ch], &self.phi);
            let ahead = match self.frac_u {
                None => self.reference(ch, self.l),
                Some(u) => {
                    let l = self.l;
                    let at = |a| self.reference(ch, a);
                    interpolate([at(l + 3), at(l + 2), at(l + 1), at(l)], u)
                }
            };
            let eh = ahead - dot(&self.wh[ch], &self.phi);
            for i in 0..n {
                let g = self.pphi[i] * inv;
                self.w0[ch][i] += g * e0;
                self.wh[ch][i] += g * eh;
            }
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

    /// Shifts the samples on which the RLS updates run by `phase` (mod the stride).
    pub fn set_update_phase(&mut self, phase: usize) {
        self.phase = phase % self.stride;
    }

    /// One sample of every channel (`x.len()` = channels); the estimates go to `out`.
    pub fn step_all(&mut self, x: &[f64], out: &mut [AxisEstimate]) {
        let c = self.buf.len();
        let x0 = self.offset.get_or_insert_with(|| x[..c].to_vec()).clone();
        self.head = (self.head + 1) % self.len;
        for ch in 0..c {
            let v = x[ch] - x0[ch];
            self.buf[ch][self.head] = v;
            self.buf[ch][self.head + self.len] = v;
        }
        self.seen = self.seen.saturating_add(1);
        let ready = self.seen >= self.len;
        if ready && (self.seen + self.phase).is_multiple_of(self.stride) {
            self.train();
        }
        if ready {
            self.regressor(0);
        }
        for ch in 0..c {
            let (tremor, pred) = if ready {
                (dot(&self.w0[ch], &self.phi), dot(&self.wh[ch], &self.phi))
            } else {
                (0.0, 0.0)
            };
            out[ch] = AxisEstimate {
                tremor,
                pred,
                freq_hz: self.freq[ch].step(self.freq_lp[ch].step(tremor)),
                amp: self.amp[ch].step(tremor),
            };
        }
    }

    /// One sample of a one-channel filter.
    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let mut out = [AxisEstimate::default()];
        self.step_all(&[x], &mut out);
        out[0]
    }
}
/// Dot product in four independent lanes, so the compiler can vectorise it (a single
/// running sum is a serial dependency chain).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        for l in 0..4 {
            acc[l] += a[4 * c + l] * b[4 * c + l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in 4 * chunks..n {
        s += a[i] * b[i];
    }
    s
}
