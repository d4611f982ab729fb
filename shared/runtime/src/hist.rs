//! A mergeable latency histogram: 100 ns bins below 1 ms, 10 µs bins up to 1 s, exact max.
//! Mergeable so a restarted process, or several segments of a log, add up to one figure.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

const FINE_NS: u64 = 100;
const FINE_LIMIT_NS: u64 = 1_000_000;
const COARSE_NS: u64 = 10_000;
const COARSE_LIMIT_NS: u64 = 1_000_000_000;

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Hist {
    bins: BTreeMap<u32, u64>,
    pub count: u64,
    pub max_ns: u64,
    sum_ns: u128,
}

fn bin_of(v: u64) -> u32 {
    if v < FINE_LIMIT_NS {
        (v / FINE_NS) as u32
    } else {
        let v = v.min(COARSE_LIMIT_NS);
        ((FINE_LIMIT_NS / FINE_NS) + (v - FINE_LIMIT_NS) / COARSE_NS) as u32
    }
}

/// Centre of a bin, ns.
fn value_of(bin: u32) -> u64 {
    let b = bin as u64;
    let fine_bins = FINE_LIMIT_NS / FINE_NS;
    if b < fine_bins {
        b * FINE_NS + FINE_NS / 2
    } else {
        FINE_LIMIT_NS + (b - fine_bins) * COARSE_NS + COARSE_NS / 2
    }
}

/// Percentiles in µs, the shape every report prints.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct Percentiles {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub mean: f64,
}

impl Hist {
    pub fn record(&mut self, v_ns: u64) {
        *self.bins.entry(bin_of(v_ns)).or_insert(0) += 1;
        self.count += 1;
        self.max_ns = self.max_ns.max(v_ns);
        self.sum_ns += v_ns as u128;
    }

    /// Every non-empty bin as (bin centre ns, count), ascending.
    pub fn bins_ns(&self) -> Vec<(u64, u64)> {
        self.bins.iter().map(|(b, n)| (value_of(*b), *n)).collect()
    }

    pub fn merge(&mut self, other: &Hist) {
        for (b, n) in &other.bins {
            *self.bins.entry(*b).or_insert(0) += n;
        }
        self.count += other.count;
        self.max_ns = self.max_ns.max(other.max_ns);
        self.sum_ns += other.sum_ns;
    }

    /// Value at quantile q (0..=1), ns; the bin centre, never above the recorded max.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (b, n) in &self.bins {
            seen += n;
            if seen >= rank {
                return value_of(*b).min(self.max_ns);
            }
        }
        self.max_ns
    }

    pub fn percentiles_us(&self) -> Percentiles {
        let us = |ns: u64| ns as f64 / 1e3;
        Percentiles {
            count: self.count,
            p50: us(self.quantile_ns(0.5)),
            p90: us(self.quantile_ns(0.9)),
            p99: us(self.quantile_ns(0.99)),
            p999: us(self.quantile_ns(0.999)),
            max: us(self.max_ns),
            mean: if self.count == 0 {
                0.0
            } else {
                self.sum_ns as f64 / self.count as f64 / 1e3
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_one_bin() {
        let mut h = Hist::default();
        for v in 1..=10_000u64 {
            h.record(v * 10); // 10 ns .. 100 µs uniform
        }
        let p50 = h.quantile_ns(0.5) as i64;
        assert!((p50 - 50_000).abs() <= FINE_NS as i64, "{p50}");
        assert_eq!(h.max_ns, 100_000);
        let mut a = Hist::default();
        let mut b = Hist::default();
        a.record(5_000_000);
        b.record(20);
        a.merge(&b);
        assert_eq!(a.count, 2);
        assert!(a.quantile_ns(1.0) <= 5_000_000 && a.quantile_ns(1.0) >= 4_990_000);
        assert_eq!(Hist::default().quantile_ns(0.5), 0);
    }
}
