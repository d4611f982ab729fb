//! The filters and estimators the stages are built from: the Butterworth low-pass below,
//! the constant-acceleration Kalman filter ([`kalman`]), the orientation KF with TRIAD
//! ([`orientation`]), the 15-state pose KF of the tracker ([`posekf`]), the augmented-state KF
//! with bias drift ([`askf`]) and the inertial chain that joins them ([`inertial`]).

pub mod askf;
pub mod inertial;
pub mod kalman;
pub mod orientation;
pub mod posekf;

use crate::error::{below_nyquist, positive, ModelError};

/// Second-order Butterworth low-pass biquad (bilinear transform, prewarped at the cutoff).
///
/// Prewarping puts the −3 dB point exactly at the requested cutoff even when it is a sizeable
/// fraction of the sample rate, and Butterworth is maximally flat, so the voluntary band below
/// the cutoff passes without ripple. Transposed direct form II keeps the state small and
/// well-conditioned in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Butterworth2 {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
    z1: f64,
    z2: f64,
    y: f64,
    /// Value the filter was reset to. The biquad runs on the deviation from it: with a 4 Hz
    /// corner at 2 kHz the poles sit within 0.02 of 1 and the state recursion amplifies
    /// rounding ~1/(4·tan²(π fc/fs)) ≈ 6000×, so filtering a 0.18 m position directly would
    /// cost picometres; filtering the µm–mm deviation costs nothing measurable.
    offset: f64,
}

impl Butterworth2 {
    /// Fails when the cutoff is not strictly between 0 and the Nyquist frequency.
    pub fn new(cutoff_hz: f64, rate_hz: f64) -> Result<Self, ModelError> {
        positive("rate_hz", rate_hz)?;
        below_nyquist("cutoff_hz", cutoff_hz, rate_hz)?;
        let k = (std::f64::consts::PI * cutoff_hz / rate_hz).tan();
        let k2 = k * k;
        let sqrt2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + sqrt2 * k + k2);
        let b0 = k2 * norm;
        Ok(Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (k2 - 1.0) * norm,
            a2: (1.0 - sqrt2 * k + k2) * norm,
            z1: 0.0,
            z2: 0.0,
            y: 0.0,
            offset: 0.0,
        })
    }

    /// Filters one sample. A non-finite input would poison the state for good, so it is
    /// ignored and the previous output repeated; callers that care flag it themselves.
    pub fn step(&mut self, x: f64) -> f64 {
        let u = x - self.offset;
        if !u.is_finite() {
            return self.y;
        }
        let w = self.b0 * u + self.z1;
        let (z1, z2) = (
            self.b1 * u - self.a1 * w + self.z2,
            self.b2 * u - self.a2 * w,
        );
        let y = w + self.offset;
        if !(y.is_finite() && z1.is_finite() && z2.is_finite()) {
            return self.y;
        }
        (self.z1, self.z2, self.y) = (z1, z2, y);
        y
    }

    /// Puts the filter in the steady state of a constant input `x`, so that starting on a
    /// signal far from zero (a tip at 0.2 m) does not produce a start-up transient.
    pub fn reset(&mut self, x: f64) {
        let x = if x.is_finite() { x } else { 0.0 };
        self.offset = x;
        self.z1 = 0.0;
        self.z2 = 0.0;
        self.y = x;
    }

    /// The last output.
    pub fn output(&self) -> f64 {
        self.y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// Steady-state gain at `f_hz`, measured by correlating the output with sine and cosine over
    /// an integer number of periods after the transient has died.
    fn measured_gain(cutoff_hz: f64, rate_hz: f64, f_hz: f64) -> f64 {
        let mut f = Butterworth2::new(cutoff_hz, rate_hz).unwrap();
        let settle = (rate_hz * 2.0) as usize;
        let n = (rate_hz / f_hz * 20.0).round() as usize; // 20 whole periods
        let (mut s, mut c) = (0.0, 0.0);
        for k in 0..settle + n {
            let ph = 2.0 * PI * f_hz * k as f64 / rate_hz;
            let y = f.step(ph.sin());
            if k >= settle {
                s += y * ph.sin();
                c += y * ph.cos();
            }
        }
        2.0 * (s * s + c * c).sqrt() / n as f64
    }

    #[test]
    fn dc_gain_is_one() {
        // Coefficient rounding (ε ≈ 1e-16) divided by the DC denominator 1 + a1 + a2 = 4k²·norm
        // ≈ 1.6e-4 at 4 Hz / 2 kHz bounds the DC gain error near 1e-12.
        for fc in [4.0, 50.0, 500.0] {
            let mut f = Butterworth2::new(fc, 2000.0).unwrap();
            let mut y = 0.0;
            for _ in 0..20_000 {
                y = f.step(3.5);
            }
            assert!((y / 3.5 - 1.0).abs() < 1e-11, "fc {fc}: {y}");
        }
    }

    #[test]
    fn gain_at_cutoff_is_minus_3_db() {
        for (fc, fs) in [(4.0, 2000.0), (50.0, 2000.0), (300.0, 2000.0)] {
            let g = measured_gain(fc, fs, fc);
            assert!((g - 1.0 / 2f64.sqrt()).abs() < 1e-3, "fc {fc}: {g}");
        }
    }

    #[test]
    fn attenuation_at_ten_times_cutoff_is_40_db() {
        // Analog Butterworth-2: |H(10 fc)|² = 1/(1+10⁴) → −40.0 dB; prewarping changes little
        // at 40 Hz of a 2 kHz rate.
        let g_db = 20.0 * measured_gain(4.0, 2000.0, 40.0).log10();
        assert!((g_db + 40.0).abs() < 1.0, "{g_db} dB");
    }

    #[test]
    fn reset_has_no_transient() {
        let mut f = Butterworth2::new(4.0, 2000.0).unwrap();
        f.reset(0.18);
        for _ in 0..1000 {
            assert_eq!(f.step(0.18), 0.18);
        }
        // A later step of 1 mm starts from rest: the first output moves by b0·1 mm only.
        let y = f.step(0.181);
        assert!((y - 0.18).abs() < 1e-3 * 1e-3, "{y}");
    }

    #[test]
    fn rejects_bad_cutoff_and_ignores_nan() {
        assert!(Butterworth2::new(0.0, 2000.0).is_err());
        assert!(Butterworth2::new(1000.0, 2000.0).is_err());
        assert!(Butterworth2::new(f64::NAN, 2000.0).is_err());
        assert!(Butterworth2::new(4.0, -1.0).is_err());
        let mut f = Butterworth2::new(4.0, 2000.0).unwrap();
        f.reset(1.0);
        assert_eq!(f.step(f64::NAN), 1.0);
        assert!(f.step(1.0).is_finite());
    }
}
