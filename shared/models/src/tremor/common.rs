//! Pieces every tremor filter shares: the per-axis output, a voluntary-motion high-pass,
//! frequency and amplitude trackers, and the sinusoid extrapolation used for prediction.

use crate::filters::Butterworth2;
use std::f64::consts::PI;

/// What one axis filter says about one sample. Units are those of the input (the stage feeds
/// metres; the bench too).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisEstimate {
    /// Tremor at this sample.
    pub tremor: f64,
    /// Tremor predicted at this sample + the configured horizon.
    pub pred: f64,
    /// Dominant tremor frequency, Hz.
    pub freq_hz: f64,
    /// Tremor amplitude (√2·RMS of the estimate over the amplitude window).
    pub amp: f64,
}

/// `x − LP(x)` with a causal 2nd-order Butterworth low-pass: removes the voluntary motion
/// (≤ 1–2 Hz) before the tremor filters that cannot cope with it (the LMS family). At 10 Hz
/// with a 2 Hz corner its phase lead is 0.6°, inside the 2° zero-phase budget.
///
/// Optionally followed by a causal band-pass (Butterworth, 1st-order prototype) over the
/// tremor band, as Riviere's WFLC is fed: it removes what the high-pass leaves between 2 and
/// 6 Hz, at the price of its phase away from the band centre.
#[derive(Debug, Clone, PartialEq)]
pub struct HighPass {
    lp: Butterworth2,
    bp: Option<super::zerophase::Iir>,
    started: bool,
}

impl HighPass {
    pub fn new(cutoff_hz: f64, rate_hz: f64) -> Result<Self, crate::ModelError> {
        Ok(Self {
            lp: Butterworth2::new(cutoff_hz, rate_hz)?,
            bp: None,
            started: false,
        })
    }

    /// Adds the band-pass over `band_hz`.
    pub fn with_bandpass(
        mut self,
        band_hz: [f64; 2],
        rate_hz: f64,
    ) -> Result<Self, crate::ModelError> {
        let tf = super::zerophase::butter_bandpass(1, band_hz[0], band_hz[1], rate_hz)?;
        self.bp = Some(super::zerophase::Iir::new(&tf));
        Ok(self)
    }

    pub fn step(&mut self, x: f64) -> f64 {
        if !self.started {
            // Start at rest on the first sample, or its distance from 0 rings as "tremor".
            self.lp.reset(x);
            self.started = true;
        }
        let h = x - self.lp.step(x);
        match &mut self.bp {
            Some(bp) => bp.step(h),
            None => h,
        }
    }
}

/// What the FLC family and the adaptive band-pass see of the position: [`HighPass`] at
/// `cutoff_hz`, then optionally a band-pass over `band_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct Prefilter {
    pub cutoff_hz: f64,
    pub band_hz: Option<[f64; 2]>,
}

impl Prefilter {
    pub fn build(&self, rate_hz: f64) -> Result<HighPass, crate::ModelError> {
        let hp = HighPass::new(self.cutoff_hz, rate_hz)?;
        match self.band_hz {
            Some(b) => hp.with_bandpass(b, rate_hz),
            None => Ok(hp),
        }
    }
}

/// Dominant frequency from the ratio of the mean squares of the first difference and of the
/// signal (Rice): for a sinusoid E[Δy²]/E[y²] = 4 sin²(ωT/2) exactly, at any sample rate.
#[derive(Debug, Clone, PartialEq)]
pub struct FreqTracker {
    alpha: f64,
    rate_hz: f64,
    prev: f64,
    dy2: f64,
    y2: f64,
    lo_hz: f64,
    hi_hz: f64,
}

impl FreqTracker {
    /// `window_s`: time constant of the mean squares; the result is clamped to the band.
    pub fn new(window_s: f64, rate_hz: f64, band_hz: [f64; 2]) -> Self {
        Self {
            alpha: ewma_weight(window_s, rate_hz),
            rate_hz,
            prev: 0.0,
            dy2: 0.0,
            y2: 0.0,
            lo_hz: band_hz[0],
            hi_hz: band_hz[1],
        }
    }

    pub fn step(&mut self, y: f64) -> f64 {
        let d = y - self.prev;
        self.prev = y;
        self.dy2 += self.alpha * (d * d - self.dy2);
        self.y2 += self.alpha * (y * y - self.y2);
        self.freq_hz()
    }

    pub fn freq_hz(&self) -> f64 {
        if self.y2 <= 0.0 {
            return 0.5 * (self.lo_hz + self.hi_hz);
        }
        let r = (self.dy2 / self.y2).sqrt().min(2.0) / 2.0;
        (2.0 * r.asin() * self.rate_hz / (2.0 * PI)).clamp(self.lo_hz, self.hi_hz)
    }
}

/// Weight of one sample in an exponentially weighted mean with time constant `window_s`.
pub fn ewma_weight(window_s: f64, rate_hz: f64) -> f64 {
    1.0 - (-1.0 / (rate_hz * window_s)).exp()
}

/// √2·RMS over an exponential window: the amplitude of a sinusoid of that RMS.
#[derive(Debug, Clone, PartialEq)]
pub struct AmpTracker {
    alpha: f64,
    ms: f64,
}

impl AmpTracker {
    pub fn new(window_s: f64, rate_hz: f64) -> Self {
        Self {
            alpha: ewma_weight(window_s, rate_hz),
            ms: 0.0,
        }
    }

    pub fn step(&mut self, y: f64) -> f64 {
        self.ms += self.alpha * (y * y - self.ms);
        (2.0 * self.ms).sqrt()
    }
}

/// Extrapolates a sinusoid of angular frequency `w_rad_per_sample` from its last two samples
/// `y0 = y[k]`, `y1 = y[k−1]` to `y[k + h]` (h in samples, fractional allowed). Exact for a pure
/// sinusoid: with θ the phase at k, cos θ = (y0 cos ω − y1)/sin ω.
pub fn extrapolate_sinusoid(y0: f64, y1: f64, w_rad_per_sample: f64, h: f64) -> f64 {
    let (s, c) = w_rad_per_sample.sin_cos();
    if s.abs() < 1e-9 {
        return y0;
    }
    let (sh, ch) = (w_rad_per_sample * h).sin_cos();
    y0 * ch + (y0 * c - y1) * sh / s
}

/// A unit phasor advanced by a fixed angle per sample by complex multiplication (no `sin` per
/// sample), renormalised every step so rounding cannot make it grow or decay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    pub c: f64,
    pub s: f64,
    dc: f64,
    ds: f64,
}

impl Rotor {
    pub fn new(w_rad_per_sample: f64) -> Self {
        let (ds, dc) = w_rad_per_sample.sin_cos();
        Self {
            c: 1.0,
            s: 0.0,
            dc,
            ds,
        }
    }

    pub fn advance(&mut self) {
        let (c, s) = (
            self.c * self.dc - self.s * self.ds,
            self.s * self.dc + self.c * self.ds,
        );
        // First-order renormalisation: |z|² = 1 + ε → scale (3 − |z|²)/2 = 1 − ε/2.
        let g = 0.5 * (3.0 - (c * c + s * s));
        self.c = c * g;
        self.s = s * g;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrapolation_is_exact_for_sinusoids() {
        let w = 2.0 * PI * 10.0 / 250.0;
        let y = |k: f64| 3.0 * (w * k + 0.4).sin();
        for h in [0.5, 1.0, 4.0] {
            assert!((extrapolate_sinusoid(y(10.0), y(9.0), w, h) - y(10.0 + h)).abs() < 1e-12);
        }
    }

    #[test]
    fn frequency_tracker_finds_a_sinusoid() {
        for rate in [250.0, 2000.0] {
            let mut f = FreqTracker::new(0.5, rate, [4.0, 20.0]);
            let mut last = 0.0;
            for k in 0..(5.0 * rate) as usize {
                last = f.step((2.0 * PI * 9.0 * k as f64 / rate).sin());
            }
            // The window (0.5 s = 4.5 periods) leaves a ripple of the ratio of order
            // 1/(2π·9·0.5) ≈ 4 %, i.e. ≈ 2 % in frequency.
            assert!((last - 9.0).abs() < 0.2, "{rate}: {last}");
        }
    }

    #[test]
    fn rotor_keeps_unit_length() {
        let mut r = Rotor::new(0.3);
        for _ in 0..1_000_000 {
            r.advance();
        }
        assert!((r.c.hypot(r.s) - 1.0).abs() < 1e-12);
        let th = 0.3 * 1_000_000.0_f64;
        assert!((r.c - th.cos()).abs() < 1e-6, "phase kept");
    }
}
