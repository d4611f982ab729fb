//! The accumulators behind the bench's error figures.

use super::*;

/// One-sample rate resolution: std of the error of each sample-to-sample rate change.
#[derive(Default)]
pub(super) struct StepAcc {
    pub(super) prev: Option<([f64; 3], [f64; 3])>,
    pub(super) rate: RateAcc,
}

impl StepAcc {
    pub(super) fn add(&mut self, est: &[f64; 3], truth: &[f64; 3]) {
        if let Some((pe, pt)) = self.prev {
            let d = |a: &[f64; 3], b: &[f64; 3]| std::array::from_fn(|i| a[i] - b[i]);
            self.rate.add(&d(est, &pe), &d(truth, &pt));
        }
        self.prev = Some((*est, *truth));
    }
}

/// Running orientation error statistics.
#[derive(Default)]
pub(super) struct AngleAcc {
    pub(super) sq: f64,
    pub(super) max: f64,
    pub(super) n: u64,
    pub(super) first_sq: f64,
    pub(super) first_n: u64,
    pub(super) last: Vec<f64>,
}

impl AngleAcc {
    pub(super) fn add(&mut self, e_rad: f64, in_first: bool) {
        let e = e_rad.to_degrees();
        self.sq += e * e;
        self.max = self.max.max(e);
        self.n += 1;
        if in_first {
            self.first_sq += e * e;
            self.first_n += 1;
        }
        self.last.push(e);
    }
    pub(super) fn row(&self, name: &str, last_n: usize) -> OrientationRow {
        let tail = &self.last[self.last.len().saturating_sub(last_n)..];
        let rms = |s: f64, n: u64| (s / n.max(1) as f64).sqrt();
        OrientationRow {
            filter: name.to_string(),
            rms_deg: rms(self.sq, self.n),
            max_deg: self.max,
            rms_first_deg: rms(self.first_sq, self.first_n),
            rms_last_deg: rms(tail.iter().map(|e| e * e).sum(), tail.len() as u64),
        }
    }
}

#[derive(Default)]
pub(super) struct RateAcc {
    pub(super) sum: [f64; 3],
    pub(super) sq: [f64; 3],
    pub(super) n: u64,
}

impl RateAcc {
    pub(super) fn add(&mut self, est: &[f64; 3], truth: &[f64; 3]) {
        for i in 0..3 {
            let e = (est[i] - truth[i]).to_degrees();
            self.sum[i] += e;
            self.sq[i] += e * e;
        }
        self.n += 1;
    }
    pub(super) fn row(&self, name: &str) -> RateRow {
        let n = self.n.max(1) as f64;
        RateRow {
            source: name.to_string(),
            std_deg_s: std::array::from_fn(|i| {
                (self.sq[i] / n - (self.sum[i] / n).powi(2)).max(0.0).sqrt()
            }),
            rms_deg_s: std::array::from_fn(|i| (self.sq[i] / n).sqrt()),
        }
    }
}

#[derive(Default)]
pub(super) struct TipAcc {
    pub(super) sq: f64,
    pub(super) max: f64,
    pub(super) n: u64,
}

impl TipAcc {
    pub(super) fn add(&mut self, est: &[f64; 3], truth: &[f64; 3]) {
        let e2: f64 = (0..3).map(|i| (est[i] - truth[i]).powi(2)).sum();
        self.sq += e2;
        self.max = self.max.max(e2.sqrt());
        self.n += 1;
    }
    pub(super) fn row(&self, name: &str) -> TipRow {
        TipRow {
            estimate: name.to_string(),
            rms_um: (self.sq / self.n.max(1) as f64).sqrt() * 1e6,
            max_um: self.max * 1e6,
        }
    }
}
