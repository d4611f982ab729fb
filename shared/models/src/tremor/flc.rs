//! The Fourier-linear-combiner family ([NTU]: "Fourier Linear Combiner", "Weighted-frequency
//! Fourier Linear Combiner"; Riviere et al. 1998; BMFLC: Veluvolu et al. 2007).
//!
//! All three model the (high-passed) tremor as a truncated Fourier series whose coefficients
//! are tracked by LMS; they differ in where the frequencies come from: FLC — one known
//! frequency and its harmonics; WFLC — one frequency, itself adapted by a second LMS; BMFLC — a
//! fixed grid over the band. The estimate of a Fourier series has no phase lag at its own
//! frequencies ([NTU]'s "zero-phase notch"). The prediction over the actuation latency
//! extrapolates the estimate as a sinusoid at the filter's frequency (from its last two
//! values), as the band-pass filters do: rotating each term's LMS coefficients instead scored
//! below reusing the unpredicted estimate on the shared tremor recordings (`steadytip bench
//! tremor`), and the sinusoid scored above both, there and on the simulator.
//!
//! Adaptation gains are given as time constants in seconds so that one configuration behaves the
//! same at 250 Hz and at 2 kHz: with regressors `sin`, `cos` (mean square ½ each) the LMS
//! update `w += 2μ ε x` has time constant 1/μ samples, so μ = 1 / (τ · rate).

use super::common::{extrapolate_sinusoid, AmpTracker, AxisEstimate, HighPass, Prefilter, Rotor};
use crate::error::{path, positive, ModelError};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

fn lms_mu(adapt_s: f64, rate_hz: f64, n_terms: usize) -> f64 {
    // Normalised so that the sum of the regressors' power (n_terms sinusoid pairs → n_terms)
    // times 2μ stays below 1, the LMS stability limit, whatever the configuration.
    (1.0 / (adapt_s * rate_hz)).min(0.5 / n_terms as f64)
}

/// FLC: known frequency.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FlcConfig {
    /// The tremor frequency, Hz.
    pub freq_hz: f64,
    /// Number of harmonics M (1 = the fundamental only).
    pub harmonics: usize,
    /// LMS time constant of the Fourier coefficients, s.
    pub adapt_s: f64,
}

impl Default for FlcConfig {
    fn default() -> Self {
        Self {
            freq_hz: 10.0,
            harmonics: 1,
            adapt_s: 0.03,
        }
    }
}

impl FlcConfig {
    pub fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        crate::error::below_nyquist(
            &path(s, "freq_hz"),
            self.freq_hz * self.harmonics.max(1) as f64,
            rate_hz,
        )?;
        if !(1..=8).contains(&self.harmonics) {
            return Err(ModelError::invalid(
                path(s, "harmonics"),
                format!("must be 1..=8 (got {})", self.harmonics),
            ));
        }
        positive(&path(s, "adapt_s"), self.adapt_s)
    }
}

/// Fourier coefficients of M harmonics of a phase θ, adapted by LMS.
#[derive(Debug, Clone, PartialEq)]
struct Harmonics {
    /// `[a_1, b_1, a_2, b_2, …]` for `a_r sin rθ + b_r cos rθ`.
    w: Vec<f64>,
    mu: f64,
}

impl Harmonics {
    fn new(m: usize, mu: f64) -> Self {
        Self {
            w: vec![0.0; 2 * m],
            mu,
        }
    }

    /// `sc[r] = (sin (r+1)θ, cos (r+1)θ)`. Returns the a-posteriori estimate and the error
    /// before the update.
    fn step(&mut self, s: f64, sc: &[(f64, f64)]) -> (f64, f64) {
        let y: f64 = sc
            .iter()
            .enumerate()
            .map(|(r, (si, co))| self.w[2 * r] * si + self.w[2 * r + 1] * co)
            .sum();
        let e = s - y;
        let mut post = 0.0;
        for (r, (si, co)) in sc.iter().enumerate() {
            self.w[2 * r] += 2.0 * self.mu * e * si;
            self.w[2 * r + 1] += 2.0 * self.mu * e * co;
            post += self.w[2 * r] * si + self.w[2 * r + 1] * co;
        }
        (post, e)
    }

    fn amp2(&self) -> f64 {
        self.w.iter().map(|v| v * v).sum()
    }
}

/// Fourier linear combiner at a known frequency.
#[derive(Debug, Clone, PartialEq)]
pub struct Flc {
    hp: HighPass,
    rotors: Vec<Rotor>,
    h: Harmonics,
    freq_hz: f64,
    /// The frequency, rad/sample, and the horizon, samples: the prediction's.
    w: f64,
    horizon_samples: f64,
    /// The previous estimate.
    prev: f64,
    amp: AmpTracker,
    sc: Vec<(f64, f64)>,
}

impl Flc {
    pub fn new(
        cfg: &FlcConfig,
        rate_hz: f64,
        pre: &Prefilter,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        cfg.validate_in("flc", rate_hz)?;
        let m = cfg.harmonics;
        let w = 2.0 * PI * cfg.freq_hz / rate_hz;
        Ok(Self {
            hp: pre.build(rate_hz)?,
            rotors: (1..=m).map(|r| Rotor::new(r as f64 * w)).collect(),
            h: Harmonics::new(m, lms_mu(cfg.adapt_s, rate_hz, m)),
            freq_hz: cfg.freq_hz,
            w,
            horizon_samples: horizon_s * rate_hz,
            prev: 0.0,
            amp: AmpTracker::new(amp_window_s, rate_hz),
            sc: vec![(0.0, 1.0); m],
        })
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let s = self.hp.step(x);
        for (r, sc) in self.rotors.iter_mut().zip(self.sc.iter_mut()) {
            r.advance();
            *sc = (r.s, r.c);
        }
        let (y, _) = self.h.step(s, &self.sc);
        let pred = extrapolate_sinusoid(y, self.prev, self.w, self.horizon_samples);
        self.prev = y;
        AxisEstimate {
            tremor: y,
            pred,
            freq_hz: self.freq_hz,
            amp: self.amp.step(y),
        }
    }
}

/// WFLC: frequency adapted too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WflcConfig {
    /// The frequency is kept inside this band, Hz (physiological tremor 6–14 Hz).
    pub band_hz: [f64; 2],
    /// Starting frequency, Hz.
    pub init_freq_hz: f64,
    pub harmonics: usize,
    /// LMS time constant of the Fourier coefficients, s.
    pub adapt_s: f64,
    /// Frequency-loop gain: Hz/s of frequency change per radian of phase error. The phase
    /// error is the LMS error projected on the series' derivative and divided by its power,
    /// so the loop gain does not depend on the tremor amplitude (the plain WFLC's gain grows
    /// with amplitude², which is what makes the double-adaptive loop unstable on big tremor
    /// and dead on small tremor).
    pub freq_gain_hz_per_s: f64,
    /// Largest frequency change, Hz/s: a jerk or a step cannot throw the frequency across the
    /// band in one sample.
    pub max_slew_hz_per_s: f64,
    /// Below this amplitude (input units, m) the frequency is held: in silence there is no
    /// phase to lock to, and the error is noise.
    pub min_amp: f64,
    /// Second stage: an FLC with its own, faster coefficients on the WFLC's phase
    /// (Riviere's two-stage WFLC + FLC). 0 = off.
    pub flc_adapt_s: f64,
}

impl Default for WflcConfig {
    fn default() -> Self {
        Self {
            band_hz: [6.0, 14.0],
            init_freq_hz: 10.0,
            harmonics: 1,
            adapt_s: 0.05,
            freq_gain_hz_per_s: 3.0,
            max_slew_hz_per_s: 5.0,
            min_amp: 0.5e-6,
            flc_adapt_s: 0.0,
        }
    }
}

impl WflcConfig {
    pub fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        let [lo, hi] = self.band_hz;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
            return Err(ModelError::invalid(
                path(s, "band_hz"),
                format!("must be [low, high] with 0 < low < high (got [{lo}, {hi}])"),
            ));
        }
        if !(1..=8).contains(&self.harmonics) {
            return Err(ModelError::invalid(
                path(s, "harmonics"),
                format!("must be 1..=8 (got {})", self.harmonics),
            ));
        }
        crate::error::below_nyquist(&path(s, "band_hz"), hi * self.harmonics as f64, rate_hz)?;
        if !(self.init_freq_hz >= lo && self.init_freq_hz <= hi) {
            return Err(ModelError::invalid(
                path(s, "init_freq_hz"),
                format!("must be inside band_hz (got {})", self.init_freq_hz),
            ));
        }
        positive(&path(s, "adapt_s"), self.adapt_s)?;
        crate::error::non_negative(&path(s, "freq_gain_hz_per_s"), self.freq_gain_hz_per_s)?;
        positive(&path(s, "max_slew_hz_per_s"), self.max_slew_hz_per_s)?;
        crate::error::non_negative(&path(s, "min_amp"), self.min_amp)?;
        crate::error::non_negative(&path(s, "flc_adapt_s"), self.flc_adapt_s)
    }
}

/// Weighted-frequency Fourier linear combiner, optionally followed by an FLC on its phase.
#[derive(Debug, Clone, PartialEq)]
pub struct Wflc {
    hp: HighPass,
    /// Band-pass over the band: the frequency loop runs on it ([NTU]'s "band-pass filter
    /// to select the band of interest"), so voluntary motion left by the high-pass cannot
    /// drag the frequency; its phase lag does not matter for a frequency lock.
    bp: super::zerophase::Iir,
    /// The WFLC proper, on the band-passed input: drives the frequency.
    hf: Harmonics,
    /// The estimate, on the high-passed input with the WFLC's phase: zero phase.
    h: Harmonics,
    flc: Option<Harmonics>,
    /// Phase θ, rad, kept in [0, 2π).
    theta: f64,
    /// Frequency, rad/sample.
    w: f64,
    w_lo: f64,
    w_hi: f64,
    /// Frequency-loop gain, rad/sample per sample per rad.
    gain: f64,
    max_dw: f64,
    min_amp2: f64,
    rate_hz: f64,
    horizon_samples: f64,
    /// The previous estimate.
    prev: f64,
    amp: AmpTracker,
    sc: Vec<(f64, f64)>,
}

impl Wflc {
    pub fn new(
        cfg: &WflcConfig,
        rate_hz: f64,
        pre: &Prefilter,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        cfg.validate_in("wflc", rate_hz)?;
        let m = cfg.harmonics;
        let to_w = 2.0 * PI / rate_hz;
        Ok(Self {
            hp: pre.build(rate_hz)?,
            bp: super::zerophase::Iir::new(&super::zerophase::butter_bandpass(
                1,
                cfg.band_hz[0],
                cfg.band_hz[1],
                rate_hz,
            )?),
            hf: Harmonics::new(m, lms_mu(cfg.adapt_s, rate_hz, m)),
            h: Harmonics::new(m, lms_mu(cfg.adapt_s, rate_hz, m)),
            flc: (cfg.flc_adapt_s > 0.0)
                .then(|| Harmonics::new(m, lms_mu(cfg.flc_adapt_s, rate_hz, m))),
            theta: 0.0,
            w: cfg.init_freq_hz * to_w,
            w_lo: cfg.band_hz[0] * to_w,
            w_hi: cfg.band_hz[1] * to_w,
            gain: cfg.freq_gain_hz_per_s / rate_hz * to_w,
            max_dw: cfg.max_slew_hz_per_s / rate_hz * to_w,
            min_amp2: cfg.min_amp * cfg.min_amp,
            rate_hz,
            horizon_samples: horizon_s * rate_hz,
            prev: 0.0,
            amp: AmpTracker::new(amp_window_s, rate_hz),
            sc: vec![(0.0, 1.0); m],
        })
    }

    /// The current frequency, Hz.
    pub fn freq_hz(&self) -> f64 {
        self.w * self.rate_hz / (2.0 * PI)
    }

    /// The current phase θ (rad) and frequency (rad/sample): what the adaptive band-pass and
    /// the second stage use.
    pub fn phase(&self) -> (f64, f64) {
        (self.theta, self.w)
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let s = self.hp.step(x);
        self.step_highpassed(s)
    }

    /// One step on an input that is already free of voluntary motion.
    pub fn step_highpassed(&mut self, s: f64) -> AxisEstimate {
        self.theta = (self.theta + self.w).rem_euclid(2.0 * PI);
        for (r, sc) in self.sc.iter_mut().enumerate() {
            *sc = ((r + 1) as f64 * self.theta).sin_cos();
        }
        // Sensitivity of the series to θ, before the coefficient update.
        let dy_dth: f64 = self
            .sc
            .iter()
            .enumerate()
            .map(|(r, (si, co))| {
                (r + 1) as f64 * (self.hf.w[2 * r] * co - self.hf.w[2 * r + 1] * si)
            })
            .sum();
        let a2 = self.hf.amp2();
        let sb = self.bp.step(s);
        let (_, e) = self.hf.step(sb, &self.sc);
        let (y, _) = self.h.step(s, &self.sc);
        if a2 > self.min_amp2 && e.is_finite() {
            // Gauss–Newton phase error e·(∂y/∂θ)/|∂y/∂θ|² with |∂y/∂θ|² ≈ A² for the
            // fundamental: amplitude-free, so one gain suits 5 µm and 50 µm tremor.
            let dw = (self.gain * e * dy_dth / a2).clamp(-self.max_dw, self.max_dw);
            self.w = (self.w + dw).clamp(self.w_lo, self.w_hi);
        }
        let tremor = match &mut self.flc {
            Some(f) => f.step(s, &self.sc).0,
            None => y,
        };
        let pred = self.extrapolate(tremor, self.prev);
        self.prev = tremor;
        AxisEstimate {
            tremor,
            pred,
            freq_hz: self.freq_hz(),
            amp: self.amp.step(tremor),
        }
    }

    /// Sinusoid extrapolation helper for stages that take only the frequency from the WFLC.
    pub fn extrapolate(&self, y0: f64, y1: f64) -> f64 {
        extrapolate_sinusoid(y0, y1, self.w, self.horizon_samples)
    }
}

/// BMFLC: a fixed grid of frequencies over the band.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BmflcConfig {
    pub band_hz: [f64; 2],
    /// Grid spacing, Hz.
    pub step_hz: f64,
    /// LMS time constant of the coefficients, s.
    pub adapt_s: f64,
}

impl Default for BmflcConfig {
    fn default() -> Self {
        Self {
            band_hz: [6.0, 14.0],
            step_hz: 0.5,
            adapt_s: 1.0,
        }
    }
}

impl BmflcConfig {
    pub fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        let [lo, hi] = self.band_hz;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi) {
            return Err(ModelError::invalid(
                path(s, "band_hz"),
                format!("must be [low, high] with 0 < low < high (got [{lo}, {hi}])"),
            ));
        }
        crate::error::below_nyquist(&path(s, "band_hz"), hi, rate_hz)?;
        positive(&path(s, "step_hz"), self.step_hz)?;
        if (hi - lo) / self.step_hz > 400.0 {
            return Err(ModelError::invalid(
                path(s, "step_hz"),
                format!("more than 400 grid frequencies (got step {})", self.step_hz),
            ));
        }
        positive(&path(s, "adapt_s"), self.adapt_s)
    }
}

/// Band-limited multiple Fourier linear combiner.
#[derive(Debug, Clone, PartialEq)]
pub struct Bmflc {
    hp: HighPass,
    rotors: Vec<Rotor>,
    /// `[a_i, b_i]` per grid frequency.
    w: Vec<f64>,
    mu: f64,
    freqs_hz: Vec<f64>,
    rate_hz: f64,
    horizon_samples: f64,
    /// The previous estimate.
    prev: f64,
    amp: AmpTracker,
}

impl Bmflc {
    pub fn new(
        cfg: &BmflcConfig,
        rate_hz: f64,
        pre: &Prefilter,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        cfg.validate_in("bmflc", rate_hz)?;
        let n = ((cfg.band_hz[1] - cfg.band_hz[0]) / cfg.step_hz + 1e-9).floor() as usize + 1;
        let freqs_hz: Vec<f64> = (0..n)
            .map(|i| cfg.band_hz[0] + i as f64 * cfg.step_hz)
            .collect();
        Ok(Self {
            hp: pre.build(rate_hz)?,
            rotors: freqs_hz
                .iter()
                .map(|f| Rotor::new(2.0 * PI * f / rate_hz))
                .collect(),
            w: vec![0.0; 2 * n],
            mu: lms_mu(cfg.adapt_s, rate_hz, n),
            freqs_hz,
            rate_hz,
            horizon_samples: horizon_s * rate_hz,
            prev: 0.0,
            amp: AmpTracker::new(amp_window_s, rate_hz),
        })
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let s = self.hp.step(x);
        let mut y = 0.0;
        for (i, r) in self.rotors.iter_mut().enumerate() {
            r.advance();
            y += self.w[2 * i] * r.s + self.w[2 * i + 1] * r.c;
        }
        let g = 2.0 * self.mu * (s - y);
        let mut post = 0.0;
        // Dominant frequency: the grid frequency weighted by the power of its coefficients.
        let (mut pw, mut pwf) = (0.0, 0.0);
        for (i, r) in self.rotors.iter().enumerate() {
            let (a, b) = (self.w[2 * i] + g * r.s, self.w[2 * i + 1] + g * r.c);
            self.w[2 * i] = a;
            self.w[2 * i + 1] = b;
            post += a * r.s + b * r.c;
            let p = a * a + b * b;
            pw += p;
            pwf += p * self.freqs_hz[i];
        }
        let freq_hz = if pw > 0.0 {
            pwf / pw
        } else {
            self.freqs_hz[self.freqs_hz.len() / 2]
        };
        let pred = extrapolate_sinusoid(
            post,
            self.prev,
            2.0 * PI * freq_hz / self.rate_hz,
            self.horizon_samples,
        );
        self.prev = post;
        AxisEstimate {
            tremor: post,
            pred,
            freq_hz,
            amp: self.amp.step(post),
        }
    }
}
