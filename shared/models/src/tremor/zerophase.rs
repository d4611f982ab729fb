//! Butterworth design, causal IIR filtering and zero-phase (forward–backward) filtering, with
//! the same conventions as SciPy's `butter` / `lfilter` / `filtfilt`, plus the tremor scoring
//! reference built from them (`steadytip bench tremor`'s set-up).
//!
//! The scoring set-up fixes the reference tremor of one axis as
//! `filtfilt(BP 6–16 Hz, x − filtfilt(LP 2 Hz, x))` with 2nd-order Butterworth prototypes; the
//! anchors come from an implementation of exactly that, so the design (prewarped bilinear
//! transform, low-pass → band-pass transform) and the edge handling of `filtfilt` (odd
//! extension of 3·max(len(a), len(b)) samples, steady-state initial conditions) are reproduced
//! here rather than approximated.

use crate::error::{below_nyquist, positive, ModelError};
use nalgebra::Complex;
use std::f64::consts::PI;

type C = Complex<f64>;

/// Transfer function `b(z)/a(z)` in powers of z⁻¹, `a[0] = 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Tf {
    pub b: Vec<f64>,
    pub a: Vec<f64>,
}

fn poly(roots: &[C]) -> Vec<C> {
    let mut p = vec![C::new(1.0, 0.0)];
    for r in roots {
        let mut q = vec![C::new(0.0, 0.0); p.len() + 1];
        for (i, c) in p.iter().enumerate() {
            q[i] += c;
            q[i + 1] -= c * r;
        }
        p = q;
    }
    p
}

/// Bilinear transform of an analog zero–pole–gain model (SciPy `bilinear_zpk`), then
/// polynomials. Extra poles get zeros at z = −1 (Nyquist).
fn bilinear(z: &[C], p: &[C], k: f64, rate_hz: f64) -> Tf {
    let fs2 = C::new(2.0 * rate_hz, 0.0);
    let mut zd: Vec<C> = z.iter().map(|z| (fs2 + z) / (fs2 - z)).collect();
    let pd: Vec<C> = p.iter().map(|p| (fs2 + p) / (fs2 - p)).collect();
    zd.resize(p.len(), C::new(-1.0, 0.0));
    let num: C = z.iter().map(|z| fs2 - z).product();
    let den: C = p.iter().map(|p| fs2 - p).product();
    let kd = k * (num / den).re;
    Tf {
        b: poly(&zd).iter().map(|c| c.re * kd).collect(),
        a: poly(&pd).iter().map(|c| c.re).collect(),
    }
}

/// Analog Butterworth prototype poles of order `n` (unit cutoff).
fn butter_poles(n: usize) -> Vec<C> {
    (0..n)
        .map(|k| {
            let th = PI * (2 * k + n + 1) as f64 / (2 * n) as f64;
            C::new(th.cos(), th.sin())
        })
        .collect()
}

/// Frequency prewarped for the bilinear transform, rad/s.
fn warp(f_hz: f64, rate_hz: f64) -> f64 {
    2.0 * rate_hz * (PI * f_hz / rate_hz).tan()
}

/// Digital Butterworth low-pass of order `n` (SciPy `butter(n, f, fs=rate)`).
pub fn butter_lowpass(n: usize, f_hz: f64, rate_hz: f64) -> Result<Tf, ModelError> {
    positive("rate_hz", rate_hz)?;
    below_nyquist("cutoff_hz", f_hz, rate_hz)?;
    let wo = warp(f_hz, rate_hz);
    let p: Vec<C> = butter_poles(n).iter().map(|p| p * wo).collect();
    Ok(bilinear(&[], &p, wo.powi(n as i32), rate_hz))
}

/// Digital Butterworth band-pass from a prototype of order `n` (so the filter has order 2n;
/// SciPy `butter(n, [lo, hi], 'bandpass', fs=rate)`).
pub fn butter_bandpass(n: usize, lo_hz: f64, hi_hz: f64, rate_hz: f64) -> Result<Tf, ModelError> {
    positive("rate_hz", rate_hz)?;
    below_nyquist("band_lo_hz", lo_hz, rate_hz)?;
    below_nyquist("band_hi_hz", hi_hz, rate_hz)?;
    if lo_hz >= hi_hz {
        return Err(ModelError::invalid(
            "band_hz",
            format!("the low edge must be below the high edge (got {lo_hz}..{hi_hz})"),
        ));
    }
    let (w1, w2) = (warp(lo_hz, rate_hz), warp(hi_hz, rate_hz));
    let (bw, wo) = (w2 - w1, (w1 * w2).sqrt());
    let mut p = Vec::with_capacity(2 * n);
    for q in butter_poles(n) {
        let pl = q * (bw / 2.0);
        let d = (pl * pl - wo * wo).sqrt();
        p.push(pl + d);
        p.push(pl - d);
    }
    // n zeros at s = 0 (the other n go to z = −1 in the bilinear transform).
    let z = vec![C::new(0.0, 0.0); n];
    Ok(bilinear(&z, &p, bw.powi(n as i32), rate_hz))
}

/// A causal IIR in transposed direct form II with up to 4th order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Iir {
    b: [f64; 5],
    a: [f64; 5],
    z: [f64; 4],
    n: usize,
}

impl Iir {
    pub(crate) fn new(tf: &Tf) -> Self {
        let mut s = Self {
            b: [0.0; 5],
            a: [0.0; 5],
            z: [0.0; 4],
            n: tf.a.len().max(tf.b.len()),
        };
        s.set(&tf.b, &tf.a);
        s
    }

    pub(crate) fn set(&mut self, b: &[f64], a: &[f64]) {
        self.b = [0.0; 5];
        self.a = [0.0; 5];
        self.b[..b.len()].copy_from_slice(b);
        self.a[..a.len()].copy_from_slice(a);
    }

    /// Complex gain at `f_hz` for sample rate `rate_hz`: `b(z)/a(z)` at `z = e^{j2πf/rate}`.
    pub(crate) fn response(&self, f_hz: f64, rate_hz: f64) -> C {
        let zi = C::from_polar(1.0, -2.0 * PI * f_hz / rate_hz);
        let poly = |c: &[f64; 5]| {
            c.iter()
                .rev()
                .fold(C::new(0.0, 0.0), |acc, &ck| acc * zi + ck)
        };
        poly(&self.b) / poly(&self.a)
    }

    pub(crate) fn step(&mut self, x: f64) -> f64 {
        let y = self.b[0] * x + self.z[0];
        for i in 1..self.n {
            let next = if i < self.n - 1 { self.z[i] } else { 0.0 };
            self.z[i - 1] = self.b[i] * x + next - self.a[i] * y;
        }
        y
    }
}

/// Causal filtering with initial state `zi` (transposed direct form II, SciPy `lfilter`).
pub fn lfilter(tf: &Tf, x: &[f64], zi: Option<&[f64]>) -> Vec<f64> {
    let n = tf.a.len().max(tf.b.len());
    let mut b = tf.b.clone();
    let mut a = tf.a.clone();
    b.resize(n, 0.0);
    a.resize(n, 0.0);
    let mut z = vec![0.0; n];
    if let Some(zi) = zi {
        z[..n - 1].copy_from_slice(&zi[..n - 1]);
    }
    x.iter()
        .map(|&xi| {
            let y = b[0] * xi + z[0];
            for i in 1..n {
                z[i - 1] = b[i] * xi + z[i] - a[i] * y;
            }
            y
        })
        .collect()
}

/// Steady-state initial state for a unit step (SciPy `lfilter_zi`): solves
/// `(I − Aᵀ) zi = b[1:] − a[1:]·b[0]` with A the companion matrix of `a`.
pub fn lfilter_zi(tf: &Tf) -> Vec<f64> {
    let n = tf.a.len().max(tf.b.len());
    let mut b = tf.b.clone();
    let mut a = tf.a.clone();
    b.resize(n, 0.0);
    a.resize(n, 0.0);
    let m = n - 1;
    // Transposed direct form II in steady state: z_{i-1} = b_i + z_i − a_i (y = b0 + z0);
    // solved from the last state upwards, since y = Σb / Σa is known.
    let y = b.iter().sum::<f64>() / a.iter().sum::<f64>();
    let mut zi = vec![0.0; m + 1];
    for i in (1..=m).rev() {
        zi[i - 1] = b[i] * 1.0 + zi[i] - a[i] * y;
    }
    zi.truncate(m);
    zi
}

/// Zero-phase filtering (SciPy `filtfilt` defaults: odd extension of `3·max(len(a), len(b))`
/// samples at both ends, initial states scaled from [`lfilter_zi`]). `None` when the signal is
/// not longer than the extension.
pub fn filtfilt(tf: &Tf, x: &[f64]) -> Option<Vec<f64>> {
    let edge = 3 * tf.a.len().max(tf.b.len());
    if x.len() <= edge {
        return None;
    }
    let n = x.len();
    let mut ext = Vec::with_capacity(n + 2 * edge);
    ext.extend((1..=edge).rev().map(|i| 2.0 * x[0] - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=edge).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));
    let zi = lfilter_zi(tf);
    let scaled = |v: f64| zi.iter().map(|z| z * v).collect::<Vec<_>>();
    let mut y = lfilter(tf, &ext, Some(&scaled(ext[0])));
    y.reverse();
    let mut y = lfilter(tf, &y, Some(&scaled(y[0])));
    y.reverse();
    Some(y[edge..edge + n].to_vec())
}

/// The tremor scoring filters at one sample rate: the voluntary low-pass and the tremor
/// band-pass.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub lowpass: Tf,
    pub bandpass: Tf,
}

/// Voluntary low-pass corner of the scoring reference.
pub const REF_LOWPASS_HZ: f64 = 2.0;
/// Tremor band of the scoring reference.
pub const REF_BAND_HZ: [f64; 2] = [6.0, 16.0];

impl Reference {
    pub fn new(rate_hz: f64) -> Result<Self, ModelError> {
        Ok(Self {
            lowpass: butter_lowpass(2, REF_LOWPASS_HZ, rate_hz)?,
            bandpass: butter_bandpass(2, REF_BAND_HZ[0], REF_BAND_HZ[1], rate_hz)?,
        })
    }

    /// Reference tremor of one axis: `filtfilt(BP, x − filtfilt(LP, x))`. `None` when the
    /// signal is too short for `filtfilt`.
    pub fn tremor(&self, x: &[f64]) -> Option<Vec<f64>> {
        let lp = filtfilt(&self.lowpass, x)?;
        let hp: Vec<f64> = x.iter().zip(&lp).map(|(a, b)| a - b).collect();
        filtfilt(&self.bandpass, &hp)
    }

    /// The same operator as an infinite-support symmetric FIR `h[j]`, j = −L..=L, truncated
    /// where the tail beyond ±L holds less than `tail_energy` of the total energy: forward and
    /// backward passes from rest on an impulse, no edge extension. Returns `h` of length 2L+1.
    pub fn impulse_response(&self, rate_hz: f64, tail_energy: f64) -> Vec<f64> {
        // 3 s each side: the slowest pole (the 2 Hz low-pass, τ ≈ 1/(2π·2·0.7) s) has decayed
        // by e⁻²⁶ there.
        let half = (3.0 * rate_hz).ceil() as usize;
        let mut d = vec![0.0; 2 * half + 1];
        d[half] = 1.0;
        let ff = |tf: &Tf, v: &[f64]| {
            let mut y = lfilter(tf, v, None);
            y.reverse();
            let mut y = lfilter(tf, &y, None);
            y.reverse();
            y
        };
        let lp = ff(&self.lowpass, &d);
        let hp: Vec<f64> = d.iter().zip(&lp).map(|(a, b)| a - b).collect();
        let h = ff(&self.bandpass, &hp);
        let total: f64 = h.iter().map(|v| v * v).sum();
        let mut tail = 0.0;
        let mut l = half;
        while l > 0 {
            let e = h[half - l].powi(2) + h[half + l].powi(2);
            if (tail + e) > tail_energy * total {
                break;
            }
            tail += e;
            l -= 1;
        }
        let mut h = h[half - l..=half + l].to_vec();
        // Truncation leaves a DC gain of the order of the dropped tail (1e-3 of the peak at
        // 1e-5 of the energy): a millimetre of voluntary displacement would then read as
        // micrometres of tremor. Remove it with a Hann-shaped correction (symmetric, so ramps
        // stay rejected too).
        let n = h.len() as f64;
        let w: Vec<f64> = (0..h.len())
            .map(|i| {
                (std::f64::consts::PI * (i as f64 + 1.0) / (n + 1.0))
                    .sin()
                    .powi(2)
            })
            .collect();
        let (dc, ws) = (h.iter().sum::<f64>(), w.iter().sum::<f64>());
        for (v, wi) in h.iter_mut().zip(&w) {
            *v -= dc * wi / ws;
        }
        h
    }
}

/// The cubic (4-point Lagrange) interpolation of samples `y` at times −1, 0, 1, 2 at time
/// `u` ∈ [0, 1]: the reference between two of its samples. Its error on a sinusoid of θ rad
/// per sample is at most 0.0234·θ⁴ of the amplitude (at u = ½) — 0.06 % for the reference
/// band's 16 Hz edge at 250 Hz — and it is exact at u = 0 and u = 1.
pub fn interpolate(y: [f64; 4], u: f64) -> f64 {
    let (a, b, c) = (u + 1.0, u - 1.0, u - 2.0);
    -u * b * c / 6.0 * y[0] + a * b * c / 2.0 * y[1] - a * u * c / 2.0 * y[2]
        + a * u * b / 6.0 * y[3]
}

/// `100 · (1 − RMS(ref − est) / RMS(ref))` over samples `from..`; `None` when that range is
/// empty or the reference is zero there.
pub fn removed_pct(reference: &[f64], estimate: &[f64], from: usize) -> Option<f64> {
    let n = reference.len().min(estimate.len());
    if from >= n {
        return None;
    }
    let (mut e2, mut r2) = (0.0, 0.0);
    for k in from..n {
        e2 += (reference[k] - estimate[k]).powi(2);
        r2 += reference[k].powi(2);
    }
    (r2 > 0.0).then(|| 100.0 * (1.0 - (e2 / r2).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_is_exact_on_cubics_and_within_its_bound_on_the_band_edge() {
        let cubic = |t: f64| 0.3 - 1.2 * t + 0.7 * t * t - 0.25 * t * t * t;
        let nodes = [-1.0, 0.0, 1.0, 2.0].map(cubic);
        for u in [0.0, 0.25, 0.5, 0.9, 1.0] {
            assert!((interpolate(nodes, u) - cubic(u)).abs() < 1e-12, "{u}");
        }
        let th = 2.0 * PI * 16.0 / 250.0;
        let mut worst = 0.0f64;
        for k in 0..100 {
            let ph = k as f64 * 0.0628;
            let y = [-1.0, 0.0, 1.0, 2.0].map(|t: f64| (th * t + ph).sin());
            for u in [0.1, 0.3, 0.5, 0.7] {
                worst = worst.max((interpolate(y, u) - (th * u + ph).sin()).abs());
            }
        }
        assert!(worst <= 0.0234 * th.powi(4) * 1.01, "{worst}");
        assert!(
            worst > 0.0234 * th.powi(4) * 0.5,
            "{worst}: the bound is not tight"
        );
    }

    fn gain(tf: &Tf, f_hz: f64, rate_hz: f64) -> C {
        let z1 = C::from_polar(1.0, -2.0 * PI * f_hz / rate_hz);
        let ev = |c: &[f64]| {
            c.iter()
                .enumerate()
                .map(|(i, v)| z1.powi(i as i32) * v)
                .sum::<C>()
        };
        ev(&tf.b) / ev(&tf.a)
    }

    #[test]
    fn butterworth_designs_match_their_definition() {
        // Prewarped bilinear Butterworth: |H| = 1/√2 exactly at the corners, 1 at DC (LP) or
        // at the geometric centre of the prewarped edges (BP).
        let fs = 250.0;
        let lp = butter_lowpass(2, 2.0, fs).unwrap();
        assert!((gain(&lp, 0.0, fs).norm() - 1.0).abs() < 1e-12);
        assert!((gain(&lp, 2.0, fs).norm() - 0.5f64.sqrt()).abs() < 1e-9);
        let bp = butter_bandpass(2, 6.0, 16.0, fs).unwrap();
        assert_eq!(bp.a.len(), 5);
        for f in [6.0, 16.0] {
            assert!(
                (gain(&bp, f, fs).norm() - 0.5f64.sqrt()).abs() < 1e-9,
                "{f}"
            );
        }
        let fc = (warp(6.0, fs) * warp(16.0, fs)).sqrt();
        let f0 = (fc / (2.0 * fs)).atan() * fs / PI;
        assert!((gain(&bp, f0, fs) - C::new(1.0, 0.0)).norm() < 1e-9);
        assert!(gain(&bp, 0.0, fs).norm() < 1e-12);
        assert!(butter_bandpass(2, 16.0, 6.0, fs).is_err());
    }

    #[test]
    fn filtfilt_is_zero_phase_and_keeps_steps_flat() {
        let fs = 250.0;
        let bp = butter_bandpass(2, 6.0, 16.0, fs).unwrap();
        let n = 2500;
        let f = 10.0;
        let x: Vec<f64> = (0..n)
            .map(|k| (2.0 * PI * f * k as f64 / fs).sin())
            .collect();
        let y = filtfilt(&bp, &x).unwrap();
        // Gain |H(f)|² and no phase: away from the ends y = |H|² x to the decay of the
        // transients (poles at |z| ≈ 0.8 → negligible after 200 samples).
        let g2 = gain(&bp, f, fs).norm_sqr();
        for k in 500..2000 {
            assert!((y[k] - g2 * x[k]).abs() < 1e-6, "{k}");
        }
        // The steady-state initial conditions make a constant pass a low-pass untouched.
        let lp = butter_lowpass(2, 2.0, fs).unwrap();
        let c = filtfilt(&lp, &vec![3.0; 100]).unwrap();
        assert!(c.iter().all(|v| (v - 3.0).abs() < 1e-9));
        assert!(filtfilt(&bp, &[1.0; 15]).is_none());
    }

    #[test]
    fn impulse_response_equals_the_operator_inside_the_signal() {
        let fs = 250.0;
        let r = Reference::new(fs).unwrap();
        let h = r.impulse_response(fs, 1e-9);
        let l = h.len() / 2;
        for j in 1..=l {
            assert!((h[l - j] - h[l + j]).abs() < 1e-12, "symmetric");
        }
        // DC and ramps are removed (zero sum to rounding, symmetric).
        assert!(h.iter().sum::<f64>().abs() < 1e-14);
        let coarse = r.impulse_response(fs, 1e-5);
        assert!(coarse.iter().sum::<f64>().abs() < 1e-14 && coarse.len() < h.len());
        let x: Vec<f64> = (0..3000)
            .map(|k| ((k * 7919) % 1000) as f64 / 1000.0 - 0.5)
            .collect();
        let refx = r.tremor(&x).unwrap();
        for k in [1400, 1500, 1600] {
            let conv: f64 = (0..h.len()).map(|i| h[i] * x[k + i - l]).sum();
            // Truncation keeps 1 − 1e-9 of the energy: the missing tail is ~3e-5 of ‖h‖·‖x‖.
            assert!((conv - refx[k]).abs() < 1e-3, "{k}: {conv} {}", refx[k]);
        }
    }

    #[test]
    fn removed_pct_definition() {
        let r = [1.0, -1.0, 1.0, -1.0];
        assert_eq!(removed_pct(&r, &r, 0), Some(100.0));
        assert_eq!(removed_pct(&r, &[0.0; 4], 0), Some(0.0));
        assert_eq!(removed_pct(&r, &[0.5, -0.5, 0.5, -0.5], 2), Some(50.0));
        assert_eq!(removed_pct(&r, &r, 4), None);
    }
}
