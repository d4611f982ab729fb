//! Where a run's latency went: the histograms behind the figures, and the slowest 1 % of the
//! samples split by the part of their path that took the time.

use serde::Serialize;
use std::collections::BTreeMap;
use steadytip_runtime::hist::Hist;

/// The parts of one sample's latency: the instrument's publish after its sample time (its
/// clock's wake-up), then the four hops.
pub const LATENCY_PARTS: [&str; 5] = ["instrument", "sensing", "estimation", "tremor", "actuation"];

/// On-time samples whose latency parts the summary keeps for [`LatencyTail`] (10 MB): the
/// slowest 1 % is exact for runs up to 20 M samples (2.8 h at 2 kHz), the slowest 200 000
/// beyond.
pub(crate) const TAIL_KEEP: usize = 200_000;

/// The slowest 1 % of the on-time samples, split by which part of their latency was the
/// largest. A tail made of one part ~100 µs or more over its median, while the others stay at
/// theirs, is the process or its CPU taken away for that long (a host preemption, a late timer
/// wake-up), not slower IPC or compute.
#[derive(Debug, Clone, Serialize, Default)]
pub struct LatencyTail {
    /// The fastest sample of the tail: about the on-time p99.
    pub threshold_us: f64,
    pub samples: u64,
    /// Per part: how many tail samples had it as their largest part.
    pub largest_part: BTreeMap<String, u64>,
    /// Median over the tail samples of their largest part, µs.
    pub largest_part_median_us: f64,
    /// Median over the tail samples of everything but the largest part, µs.
    pub rest_median_us: f64,
}

impl LatencyTail {
    /// The one-line report `run` and `latency` print (none for a run without samples).
    pub fn line(&self) -> Option<String> {
        if self.samples == 0 {
            return None;
        }
        let by: Vec<String> = self
            .largest_part
            .iter()
            .filter(|(_, n)| **n > 0)
            .map(|(p, n)| format!("{p} {n}"))
            .collect();
        Some(format!(
            "  on-time tail (slowest 1 %: {} samples ≥ {:.1} µs): largest part median {:.1} µs, \
             the rest {:.1} µs; largest part was {}\n",
            self.samples,
            self.threshold_us,
            self.largest_part_median_us,
            self.rest_median_us,
            by.join(", ")
        ))
    }

    /// The `n` slowest of `slowest` (total latency, parts), ns.
    pub(crate) fn of(mut slowest: Vec<(u64, [u64; 5])>, n: usize) -> LatencyTail {
        slowest.sort_unstable_by(|a, b| b.cmp(a));
        slowest.truncate(n);
        let mut largest_part: BTreeMap<String, u64> =
            LATENCY_PARTS.iter().map(|n| (n.to_string(), 0)).collect();
        let (mut big, mut rest) = (Vec::new(), Vec::new());
        for (total, parts) in &slowest {
            let (i, m) = parts
                .iter()
                .enumerate()
                .max_by_key(|(_, v)| **v)
                .map(|(i, v)| (i, *v))
                .unwrap_or_default();
            *largest_part
                .entry(LATENCY_PARTS[i].to_string())
                .or_default() += 1;
            big.push(m);
            rest.push(total - m);
        }
        let median_us = |v: &mut Vec<u64>| {
            v.sort_unstable();
            v.get(v.len() / 2).map_or(0.0, |x| *x as f64 / 1e3)
        };
        LatencyTail {
            threshold_us: slowest.last().map_or(0.0, |s| s.0 as f64 / 1e3),
            samples: slowest.len() as u64,
            largest_part,
            largest_part_median_us: median_us(&mut big),
            rest_median_us: median_us(&mut rest),
        }
    }
}

/// Latency histograms of a log (ns).
#[derive(Debug, Clone, Default)]
pub struct LatencyHists {
    /// Sample time → command publish (tracking commands, each `seq` once).
    pub end_to_end: Hist,
    /// Per hop (sensing, estimation, tremor, actuation): previous publish → this publish.
    pub hops: [Hist; 4],
    /// Sample time → the instrument's publish of `raw`: its 2 kHz clock's jitter plus its
    /// own work before publishing.
    pub instrument_late: Hist,
    /// Distinct raw samples.
    pub raw_samples: u64,
}
