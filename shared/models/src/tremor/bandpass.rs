//! Band-pass tremor estimators: the classical causal Butterworth band-pass (the baseline whose
//! phase lag [NTU]'s "Filter Phase Characteristics" slide shows), and [NTU]'s adaptive
//! phase-compensating band-pass.
//!
//! The adaptive one cascades a low-pass and a high-pass with equal and opposite phase at the
//! tremor frequency f (from a WFLC). With an analog prototype H(s), the low-pass H(s/ω_l) and
//! the high-pass H(ω_h/s) have phases φ(Ω/ω_l) and −φ(ω_h/Ω) at Ω, so choosing
//! ω_l = a·Ω_f and ω_h = Ω_f/a makes the pair exactly zero-phase at f, for any prototype, and
//! (with Ω the bilinear-prewarped frequency) in the digital domain too. The filters' roots are
//! the prototype's roots times a constant times Ω_f — linear in frequency, as [NTU]
//! models them — so the pair is re-designed every sample at negligible cost. The prototype is
//! [NTU]'s 2nd-order elliptic low-pass. The cascade is divided by its gain at f, so the
//! tremor at f passes with unit gain and no phase error.

use super::common::{
    extrapolate_sinusoid, AmpTracker, AxisEstimate, FreqTracker, HighPass, Prefilter,
};
use super::flc::{Wflc, WflcConfig};
use super::zerophase::{butter_bandpass, Iir, Tf};
use crate::error::{path, positive, ModelError};
use nalgebra::Complex;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

type C = Complex<f64>;

/// Classical causal band-pass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BandPassConfig {
    /// Pass band, Hz (the scoring band by default).
    pub band_hz: [f64; 2],
    /// Order of the Butterworth prototype (the band-pass has twice this order), 1 or 2.
    pub order: usize,
}

impl Default for BandPassConfig {
    fn default() -> Self {
        Self {
            band_hz: [6.0, 16.0],
            order: 2,
        }
    }
}

/// Causal Butterworth band-pass on the raw position.
#[derive(Debug, Clone, PartialEq)]
pub struct BandPass {
    f: Iir,
    offset: Option<f64>,
    freq: FreqTracker,
    amp: AmpTracker,
    prev: f64,
    rate_hz: f64,
    horizon_samples: f64,
}

impl BandPass {
    pub fn new(
        cfg: &BandPassConfig,
        rate_hz: f64,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        if !(1..=2).contains(&cfg.order) {
            return Err(ModelError::invalid(
                "bandpass.order",
                format!("must be 1 or 2 (got {})", cfg.order),
            ));
        }
        let tf = butter_bandpass(cfg.order, cfg.band_hz[0], cfg.band_hz[1], rate_hz)
            .map_err(|e| ModelError::invalid("bandpass.band_hz", e.to_string()))?;
        Ok(Self {
            f: Iir::new(&tf),
            offset: None,
            freq: FreqTracker::new(amp_window_s, rate_hz, cfg.band_hz),
            amp: AmpTracker::new(amp_window_s, rate_hz),
            prev: 0.0,
            rate_hz,
            horizon_samples: horizon_s * rate_hz,
        })
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        // Filter the deviation from the first sample: the band-pass has no DC gain, so a
        // 0.2 m offset only costs precision.
        let x0 = *self.offset.get_or_insert(x);
        let y = self.f.step(x - x0);
        let f = self.freq.step(y);
        let pred = extrapolate_sinusoid(
            y,
            self.prev,
            2.0 * PI * f / self.rate_hz,
            self.horizon_samples,
        );
        self.prev = y;
        AxisEstimate {
            tremor: y,
            pred,
            freq_hz: f,
            amp: self.amp.step(y),
        }
    }
}

/// [NTU]'s adaptive phase-compensating band-pass.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApcbpConfig {
    /// The low-pass corner is `spread · f`, the high-pass corner `f / spread`.
    pub spread: f64,
    /// Pass-band ripple of the elliptic prototype, dB.
    pub ripple_db: f64,
    /// Selectivity of the elliptic prototype: stop-band edge / pass-band edge (> 1).
    pub selectivity: f64,
    /// Number of cascaded low-pass/high-pass pairs.
    pub pairs: usize,
    /// The WFLC that supplies the frequency.
    pub wflc: WflcConfig,
}

impl Default for ApcbpConfig {
    fn default() -> Self {
        Self {
            spread: 1.5,
            ripple_db: 0.5,
            selectivity: 2.5,
            pairs: 1,
            wflc: WflcConfig::default(),
        }
    }
}

/// Analog 2nd-order elliptic low-pass prototype with pass-band edge 1 rad/s: one pole of the
/// conjugate pair, the zero frequency ω_z (zeros at ±jω_z) and the gain. From the 2nd-order
/// elliptic rational function R₂(ξ, x) = ((t+1)x² − 1)/((t−1)x² + 1), t = √(1 − 1/ξ²):
/// |H(jx)|² = 1/(1 + ε²R₂²), so the poles solve R₂ = ±j/ε and the zeros are the poles of R₂.
fn ellip2(ripple_db: f64, selectivity: f64) -> (C, f64, f64) {
    let eps = (10f64.powf(ripple_db / 10.0) - 1.0).sqrt();
    let t = (1.0 - 1.0 / (selectivity * selectivity)).sqrt();
    let j = C::new(0.0, 1.0 / eps);
    let x2 = (C::new(1.0, 0.0) + j) / (C::new(t + 1.0, 0.0) - j * (t - 1.0));
    let mut p = (-x2).sqrt();
    if p.re > 0.0 {
        p = -p;
    }
    let wz = 1.0 / (1.0 - t).sqrt();
    // Even order: |H(0)|² = 1/(1+ε²) (R₂(ξ, 0) = −1).
    let k = p.norm_sqr() / (wz * wz) / (1.0 + eps * eps).sqrt();
    (p, wz, k)
}

/// Digital biquad from analog zeros ±jω_z', poles p', p̄' and gain k (bilinear at `fs2 = 2·rate`).
fn biquad(wz: f64, p: C, k: f64, fs2: f64) -> ([f64; 3], [f64; 3]) {
    let bl = |s: C| (C::new(fs2, 0.0) + s) / (C::new(fs2, 0.0) - s);
    let zd = bl(C::new(0.0, wz));
    let pd = bl(p);
    let num = (C::new(fs2, 0.0) - C::new(0.0, wz)).norm_sqr();
    let den = (C::new(fs2, 0.0) - p).norm_sqr();
    let kd = k * num / den;
    (
        [kd, -2.0 * zd.re * kd, zd.norm_sqr() * kd],
        [1.0, -2.0 * pd.re, pd.norm_sqr()],
    )
}

fn gain_at(b: &[f64; 3], a: &[f64; 3], w_rad: f64) -> C {
    let z1 = C::from_polar(1.0, -w_rad);
    let z2 = z1 * z1;
    (z1 * b[1] + z2 * b[2] + b[0]) / (z1 * a[1] + z2 * a[2] + a[0])
}

#[derive(Debug, Clone, PartialEq)]
pub struct Apcbp {
    wflc: Wflc,
    hp: HighPass,
    /// Low-pass and high-pass of every pair.
    stages: Vec<(Iir, Iir)>,
    proto: (C, f64, f64),
    spread: f64,
    rate_hz: f64,
    amp: AmpTracker,
    prev: f64,
}

impl Apcbp {
    pub fn new(
        cfg: &ApcbpConfig,
        rate_hz: f64,
        pre: &Prefilter,
        horizon_s: f64,
        amp_window_s: f64,
    ) -> Result<Self, ModelError> {
        let s = "apcbp";
        if !(cfg.spread.is_finite() && cfg.spread > 1.0) {
            return Err(ModelError::invalid(
                path(s, "spread"),
                format!("must be > 1 (got {})", cfg.spread),
            ));
        }
        positive(&path(s, "ripple_db"), cfg.ripple_db)?;
        if !(cfg.selectivity.is_finite() && cfg.selectivity > 1.0) {
            return Err(ModelError::invalid(
                path(s, "selectivity"),
                format!("must be > 1 (got {})", cfg.selectivity),
            ));
        }
        if !(1..=3).contains(&cfg.pairs) {
            return Err(ModelError::invalid(
                path(s, "pairs"),
                format!("must be 1..=3 (got {})", cfg.pairs),
            ));
        }
        cfg.wflc.validate_in("apcbp.wflc", rate_hz)?;
        crate::error::below_nyquist(
            &path(s, "spread"),
            cfg.wflc.band_hz[1] * cfg.spread,
            rate_hz,
        )?;
        let unit = Iir::new(&Tf {
            b: vec![1.0, 0.0, 0.0],
            a: vec![1.0, 0.0, 0.0],
        });
        Ok(Self {
            wflc: Wflc::new(&cfg.wflc, rate_hz, pre, horizon_s, amp_window_s)?,
            hp: pre.build(rate_hz)?,
            stages: vec![(unit.clone(), unit); cfg.pairs],
            proto: ellip2(cfg.ripple_db, cfg.selectivity),
            spread: cfg.spread,
            rate_hz,
            amp: AmpTracker::new(amp_window_s, rate_hz),
            prev: 0.0,
        })
    }

    pub fn step(&mut self, x: f64) -> AxisEstimate {
        let s = self.hp.step(x);
        self.wflc.step_highpassed(s);
        let (_, w) = self.wflc.phase();
        let fs2 = 2.0 * self.rate_hz;
        let om = fs2 * (w / 2.0).tan();
        let (p, wz, k) = self.proto;
        let (wl, wh) = (om * self.spread, om / self.spread);
        let (bl, al) = biquad(wz * wl, p * wl, k, fs2);
        // High-pass H(ω_h/s): zeros ±jω_h/ω_z, poles ω_h/p, gain k·ω_z²/|p|² (= H(0)).
        let (bh, ah) = biquad(
            wh / wz,
            C::new(wh, 0.0) / p.conj(),
            k * wz * wz / p.norm_sqr(),
            fs2,
        );
        let g = (gain_at(&bl, &al, w) * gain_at(&bh, &ah, w)).norm();
        let g_total = g.powi(self.stages.len() as i32);
        let mut y = s;
        for (lp, hp) in &mut self.stages {
            lp.set(&bl, &al);
            hp.set(&bh, &ah);
            y = hp.step(lp.step(y));
        }
        let y = if g_total > 1e-6 { y / g_total } else { y };
        let pred = self.wflc.extrapolate(y, self.prev);
        self.prev = y;
        AxisEstimate {
            tremor: y,
            pred,
            freq_hz: self.wflc.freq_hz(),
            amp: self.amp.step(y),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elliptic_prototype_has_its_ripple_and_edges() {
        let (p, wz, k) = ellip2(0.5, 2.5);
        let h = |x: f64| {
            let s = C::new(0.0, x);
            (s * s + wz * wz) * k / ((s - p) * (s - p.conj()))
        };
        let eps2 = 10f64.powf(0.05) - 1.0;
        // |H|² = 1/(1+ε²) at DC and at the pass-band edge x = 1 (R₂ = ∓1 there), a zero at ω_z.
        for x in [0.0, 1.0] {
            assert!((h(x).norm_sqr() - 1.0 / (1.0 + eps2)).abs() < 1e-9, "{x}");
        }
        assert!(h(wz).norm() < 1e-9);
        assert!(p.re < 0.0);
    }

    #[test]
    fn lp_hp_pair_is_zero_phase_at_the_design_frequency() {
        let (p, wz, k) = ellip2(0.5, 2.5);
        let rate = 2000.0;
        let fs2 = 2.0 * rate;
        for f in [7.0, 10.0, 13.0] {
            let w = 2.0 * PI * f / rate;
            let om = fs2 * (w / 2.0).tan();
            let (wl, wh) = (om * 1.5, om / 1.5);
            let (bl, al) = biquad(wz * wl, p * wl, k, fs2);
            let (bh, ah) = biquad(
                wh / wz,
                C::new(wh, 0.0) / p.conj(),
                k * wz * wz / p.norm_sqr(),
                fs2,
            );
            let g = gain_at(&bl, &al, w) * gain_at(&bh, &ah, w);
            assert!(g.arg().abs() < 1e-9, "{f}: {}", g.arg());
            // …while each alone is far from it.
            assert!(gain_at(&bl, &al, w).arg().abs() > 0.1);
        }
    }
}
