//! The tip error: the one definition behind every tip-error figure (the run summary,
//! `steadytip bench control`, the device emulator's report), so that they compare.

use serde::Serialize;
use steadytip_contract::{TruthSample, RATE_HZ};

/// Samples left out at the start of every tip-error figure: the filters' start-up (the tremor
/// stage's 2 s warm-up and the estimators' convergence).
pub const WARMUP_SAMPLES: u64 = 6000;

/// [`WARMUP_SAMPLES`] in seconds.
pub fn warmup_s() -> f64 {
    WARMUP_SAMPLES as f64 / RATE_HZ
}

/// Sums of squared tip errors over the truth samples added, 3-D norms, m². The intended
/// position is `null tip − tremor` ([`TruthSample::intended_pos_m`]: the intent plus the
/// hand's slow drift, which the surgeon corrects by eye and a tremor canceller must not
/// fight); the "vs intent" sums count that drift as error too. The "hand" sums are the same
/// figures for the null tip: the tip error with the manipulator off.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TipError {
    pub tip_sq_m2: f64,
    pub hand_sq_m2: f64,
    pub tip_vs_intent_sq_m2: f64,
    pub hand_vs_intent_sq_m2: f64,
    /// Largest single tip error vs the intended position, m.
    pub max_m: f64,
    /// Truth samples added.
    pub samples: u64,
}

impl TipError {
    pub fn add(&mut self, t: &TruthSample) {
        let intended = t.intended_pos_m();
        let sq = |p: [f64; 3], q: [f64; 3]| (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f64>();
        let tip_sq = sq(t.tip_pos_m, intended);
        self.tip_sq_m2 += tip_sq;
        self.hand_sq_m2 += sq(t.null_tip_pos_m, intended);
        self.tip_vs_intent_sq_m2 += sq(t.tip_pos_m, t.intent_pos_m);
        self.hand_vs_intent_sq_m2 += sq(t.null_tip_pos_m, t.intent_pos_m);
        self.max_m = self.max_m.max(tip_sq.sqrt());
        self.samples += 1;
    }

    fn rms_um(&self, sq_m2: f64) -> Option<f64> {
        (self.samples > 0).then(|| (sq_m2 / self.samples as f64).sqrt() * 1e6)
    }

    /// RMS of true tip − intended position, µm; `None` before any sample.
    pub fn tip_rms_um(&self) -> Option<f64> {
        self.rms_um(self.tip_sq_m2)
    }

    /// RMS of null tip − intended position (the hand's tremor and jerks), µm.
    pub fn hand_rms_um(&self) -> Option<f64> {
        self.rms_um(self.hand_sq_m2)
    }

    /// RMS of true tip − intent alone (the drift counted as error), µm.
    pub fn tip_vs_intent_rms_um(&self) -> Option<f64> {
        self.rms_um(self.tip_vs_intent_sq_m2)
    }

    /// RMS of null tip − intent (the hand's tremor and drift), µm.
    pub fn hand_vs_intent_rms_um(&self) -> Option<f64> {
        self.rms_um(self.hand_vs_intent_sq_m2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tip 3 µm off along x and 4 µm along y is 5 µm off; the hand, with 12 µm of tremor
    /// along z, is 12 µm off the intended position and 13 µm off the intent with 5 µm drift.
    #[test]
    fn errors_are_3d_norms_against_the_intended_position() {
        let t = TruthSample {
            intent_pos_m: [0.0, 0.0, 0.0],
            tremor_m: [0.0, 0.0, 12e-6],
            null_tip_pos_m: [5e-6, 0.0, 12e-6],
            tip_pos_m: [5e-6 + 3e-6, 4e-6, 0.0],
            ..Default::default()
        };
        let mut e = TipError::default();
        assert_eq!(e.tip_rms_um(), None);
        e.add(&t);
        e.add(&t);
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-9;
        assert!(close(e.tip_rms_um(), 5.0), "{e:?}");
        assert!(close(e.hand_rms_um(), 12.0), "{e:?}");
        assert!(close(e.hand_vs_intent_rms_um(), 13.0), "{e:?}");
        assert!((e.max_m - 5e-6).abs() < 1e-15);
        assert_eq!(e.samples, 2);
    }
}
