//! Tremor stage: split the null-tip motion into intent (set point) and tremor.

use crate::error::{below_nyquist, path, positive, ModelError};
use crate::filters::Butterworth2;
use serde::{Deserialize, Serialize};
use steadytip_contract::{flags, IntentSample, StateSample};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TremorConfig {
    pub rate_hz: f64,
    /// Voluntary motion is below 1–2 Hz and tremor 8–12 Hz; 4 Hz sits between them.
    pub cutoff_hz: f64,
    /// Time constant of the tremor amplitude estimate, s: a few tremor periods, so that the
    /// amplitude follows bursts but does not ripple at the tremor frequency.
    pub amp_window_s: f64,
}

impl Default for TremorConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2000.0,
            cutoff_hz: 4.0,
            amp_window_s: 0.5,
        }
    }
}

impl TremorConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("tremor")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "rate_hz"), self.rate_hz)?;
        below_nyquist(&path(s, "cutoff_hz"), self.cutoff_hz, self.rate_hz)?;
        positive(&path(s, "amp_window_s"), self.amp_window_s)?;
        Ok(())
    }
}

/// Low-pass separation of intent from tremor: the simplest separator, with no prediction
/// (the Butterworth's lag shows up as set-point lag, not as tremor leaking through). Later work
/// replaces the insides (WFLC and friends) behind the same name and signature.
#[derive(Debug, Clone, PartialEq)]
pub struct TremorFilter {
    lp: [Butterworth2; 3],
    /// Per-sample weight of the exponentially-weighted mean square.
    alpha: f64,
    mean_sq_m2: [f64; 3],
    started: bool,
    last: IntentSample,
}

impl TremorFilter {
    pub fn new(cfg: &TremorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let lp = Butterworth2::new(cfg.cutoff_hz, cfg.rate_hz)?;
        Ok(Self {
            lp: [lp.clone(), lp.clone(), lp],
            alpha: 1.0 - (-1.0 / (cfg.rate_hz * cfg.amp_window_s)).exp(),
            mean_sq_m2: [0.0; 3],
            started: false,
            last: IntentSample::default(),
        })
    }

    pub fn step(&mut self, state: &StateSample) -> IntentSample {
        let mut out = self.last;
        out.header = state.header;
        let x = state.null_tip_pos_m;
        if !x.iter().all(|v| v.is_finite()) {
            out.header.flags |= flags::INVALID_INPUT;
            return out;
        }
        // Snapshot, so an input that overflows the arithmetic can be undone completely.
        let saved = (self.lp.clone(), self.mean_sq_m2, self.started);
        if !self.started {
            // Start from rest at the first position, or the filter would report the whole
            // distance from the origin as "tremor" for the first second.
            for (lp, xi) in self.lp.iter_mut().zip(x) {
                lp.reset(xi);
            }
            self.started = true;
        }
        for i in 0..3 {
            let intent = self.lp[i].step(x[i]);
            let tremor = x[i] - intent;
            self.mean_sq_m2[i] += self.alpha * (tremor * tremor - self.mean_sq_m2[i]);
            out.intent_pos_m[i] = intent;
            out.tremor_m[i] = tremor;
            out.tremor_pred_m[i] = tremor;
            out.freq_hz[i] = 0.0;
            // √2·RMS is the amplitude of a sinusoid with that RMS.
            out.amp_m[i] = (2.0 * self.mean_sq_m2[i]).sqrt();
        }
        out.prediction_horizon_ns = 0;
        let ok = out
            .intent_pos_m
            .iter()
            .chain(&out.tremor_m)
            .chain(&out.amp_m)
            .all(|v| v.is_finite());
        if !ok {
            // Only huge finite inputs can overflow here; keep the last good output.
            (self.lp, self.mean_sq_m2, self.started) = saved;
            out = self.last;
            out.header = state.header;
            out.header.flags |= flags::INVALID_INPUT;
            return out;
        }
        self.last = out;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;
    use steadytip_contract::Header;

    fn state(k: u64, x: [f64; 3]) -> StateSample {
        StateSample {
            header: Header {
                seq: k,
                flags: flags::LATE,
                ..Default::default()
            },
            null_tip_pos_m: x,
            ..Default::default()
        }
    }

    /// |H| and |1 − H| of the analog Butterworth-2 prototype at `f_hz` (prewarping changes
    /// these by < 1e-4 relative at ≤ 10 Hz of 2 kHz).
    fn analog_gains(f_hz: f64, fc_hz: f64) -> (f64, f64) {
        let r = f_hz / fc_hz;
        // H = 1 / (1 − r² + j√2 r)
        let (re, im) = (1.0 - r * r, 2f64.sqrt() * r);
        let d = re * re + im * im;
        let (h_re, h_im) = (re / d, -im / d);
        (
            d.sqrt().recip(),
            ((1.0 - h_re).powi(2) + h_im * h_im).sqrt(),
        )
    }

    #[test]
    fn separates_slow_intent_from_tremor() {
        let cfg = TremorConfig::default();
        let mut tf = TremorFilter::new(&cfg).unwrap();
        let (a_t, f_t, a_v, f_v) = (30e-6, 10.0, 0.2e-3, 0.2);
        let (mut e2, mut n) = (0.0, 0);
        let mut out = IntentSample::default();
        for k in 0..8000u64 {
            let t = k as f64 / 2000.0;
            let voluntary = 0.1 + a_v * (2.0 * PI * f_v * t).sin();
            let tremor = a_t * (2.0 * PI * f_t * t).sin();
            out = tf.step(&state(k, [voluntary + tremor, 0.05, -0.02]));
            if k >= 4000 {
                e2 += (out.tremor_m[0] - tremor).powi(2);
                n += 1;
            }
            assert_eq!(out.header.seq, k);
            assert_eq!(out.tremor_pred_m, out.tremor_m);
        }
        // Error = voluntary motion the low-pass lags behind (|1 − H(f_v)|) plus tremor it lets
        // through into the intent (|H(f_t)|); the two are at different frequencies so their
        // powers add. 10 % margin for the finite window.
        let (h_t, _) = analog_gains(f_t, cfg.cutoff_hz);
        let (_, one_minus_h_v) = analog_gains(f_v, cfg.cutoff_hz);
        let bound =
            1.1 * ((one_minus_h_v * a_v).powi(2) + (h_t * a_t).powi(2)).sqrt() / 2f64.sqrt();
        let rms = (e2 / n as f64).sqrt();
        assert!(rms < bound, "tremor error {rms} bound {bound}");
        // Amplitude estimate ≈ √2·RMS of the tremor estimate: within the same error plus the
        // ripple of a 0.5 s window on a 10 Hz signal.
        assert!(
            (out.amp_m[0] - a_t).abs() < 2.0 * bound + 0.05 * a_t,
            "amp {}",
            out.amp_m[0]
        );
        assert!(out.amp_m[1] < 1e-12 && out.tremor_m[1].abs() < 1e-15);
        assert_eq!(out.header.flags, flags::LATE);
    }

    #[test]
    fn no_start_up_transient() {
        let mut tf = TremorFilter::new(&TremorConfig::default()).unwrap();
        let out = tf.step(&state(0, [0.1, 0.2, 0.18]));
        assert_eq!(out.intent_pos_m, [0.1, 0.2, 0.18]);
        assert_eq!(out.tremor_m, [0.0; 3]);
    }

    #[test]
    fn non_finite_input_holds_intent() {
        let mut tf = TremorFilter::new(&TremorConfig::default()).unwrap();
        let good = tf.step(&state(0, [0.1, 0.2, 0.18]));
        let bad = tf.step(&state(1, [f64::NAN, 0.2, 0.18]));
        assert_eq!(bad.intent_pos_m, good.intent_pos_m);
        assert_eq!(bad.header.seq, 1);
        assert_ne!(bad.header.flags & flags::INVALID_INPUT, 0);
        let huge = tf.step(&state(2, [f64::MAX, -f64::MAX, 0.18]));
        assert!(huge.amp_m.iter().all(|v| v.is_finite()));
        assert!(huge.intent_pos_m.iter().all(|v| v.is_finite()));
        assert_ne!(huge.header.flags & flags::INVALID_INPUT, 0);
        let after = tf.step(&state(3, [0.1, 0.2, 0.18]));
        assert!(
            (after.intent_pos_m[0] - 0.1).abs() < 1e-12,
            "state restored"
        );
    }

    #[test]
    fn rejects_bad_config() {
        let cfg = TremorConfig {
            cutoff_hz: -1.0,
            ..Default::default()
        };
        assert_eq!(
            TremorFilter::new(&cfg).unwrap_err().to_string(),
            "tremor.cutoff_hz: must be > 0 and below the Nyquist rate (got -1)"
        );
    }
}
