//! Mapping a device's free-running clock onto the host's CLOCK_MONOTONIC.
//!
//! Every sensor frame carries its device sampling time `d` and arrives at host time `h`:
//! `h = map(d) + delay`, delay ≥ the link's minimum. Jitter, queuing and host stalls only ever
//! add delay, so the truth is the *lower envelope* of the offsets `h − d`. The estimator keeps
//! the least offset of each window of frames (the frame with the least delay), over the last
//! few seconds, and fits the line that lies under all of them and is closest to them in sum:
//! the edge of their lower convex hull above their mean device time (the linear-programming
//! skew estimator of one-way clock synchronisation). Windows that were all delayed (a host
//! stall, a flushed FIFO) sit above that line and do not move it, however far above they are.
//! The link's fixed minimum delay (wire time of a UART frame, the receive path) cannot be
//! seen from one-way stamps; `link_delay_ns` subtracts it when it is known.

use std::collections::VecDeque;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockSyncConfig {
    /// Frames per window; the window's least-delayed frame is one fit point.
    pub window_frames: usize,
    /// Window minima kept for the fit (`window_frames × windows` frames of history).
    pub windows: usize,
    /// Window minima this far above the fitted line are outliers, ns.
    pub reject_ns: f64,
    /// Known fixed one-way delay of the link, subtracted from the mapping, ns.
    pub link_delay_ns: u64,
}

impl Default for ClockSyncConfig {
    fn default() -> Self {
        ClockSyncConfig {
            // 50 ms windows at 2 kHz: ≥ 1 undelayed frame per window even under load, and a
            // point every 50 ms follows 100 ppm of drift (5 µs per window) without lag.
            window_frames: 100,
            // 20 s of history. With 5 s the slope was off by 0.2–2.4 ppm when the least delay
            // wandered (a shared 2-core host), and the line's ends by that × 2.5 s; paired 60 s
            // UDP runs (tools/scripts/bridge-soak.sh): clock p99 21.7 → 14.4 and 9.2 → 7.7 µs,
            // drift error 2.44 → 0.04 and 0.21 → 0.07 ppm. A crystal's drift changes far slower.
            windows: 400,
            reject_ns: 50_000.0,
            link_delay_ns: 0,
        }
    }
}

/// Fitted line `offset(x) = a + b·(x − x0)`, offsets and device times relative to the first
/// frame seen (f64 keeps sub-ns resolution over days that way).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Line {
    a: f64,
    b: f64,
    x0: f64,
}

impl Line {
    fn at(&self, x: f64) -> f64 {
        self.a + self.b * (x - self.x0)
    }
}

/// What the estimator currently believes.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ClockEstimate {
    /// host CLOCK_MONOTONIC − device time at the newest frame, ns (link delay subtracted).
    pub offset_ns: i64,
    /// How fast the device clock runs relative to the host's, ppm (positive: device fast).
    pub device_drift_ppm: f64,
    /// RMS distance of the fitted window minima from the line, ns: the jitter of the least
    /// delay, a floor on how well the mapping can be known.
    pub fit_rms_ns: f64,
    /// Window minima in the fit / rejected in the last fit.
    pub fit_points: usize,
    pub rejected_points: usize,
}

#[derive(Debug, Clone)]
pub struct ClockSync {
    cfg: ClockSyncConfig,
    /// (device time, host − device offset) of the first frame: the origin of every x and y.
    origin: Option<(u64, i128)>,
    /// Least offset of the current window, as (x, y).
    window_min: Option<(f64, f64)>,
    window_count: usize,
    points: VecDeque<(f64, f64)>,
    line: Option<Line>,
    last_x: f64,
    estimate: ClockEstimate,
}

impl ClockSync {
    pub fn new(cfg: ClockSyncConfig) -> Self {
        ClockSync {
            cfg: ClockSyncConfig {
                window_frames: cfg.window_frames.max(1),
                windows: cfg.windows.max(2),
                ..cfg
            },
            origin: None,
            window_min: None,
            window_count: 0,
            points: VecDeque::new(),
            line: None,
            last_x: 0.0,
            estimate: ClockEstimate::default(),
        }
    }

    /// Forget everything (the device restarted: its clock may have been reset).
    pub fn reset(&mut self) {
        *self = ClockSync::new(self.cfg);
    }

    /// One frame: sampled at device time `device_ns`, received at host time `host_rx_ns`.
    pub fn observe(&mut self, device_ns: u64, host_rx_ns: u64) {
        let offset = host_rx_ns as i128 - device_ns as i128;
        let (d0, o0) = *self.origin.get_or_insert((device_ns, offset));
        let x = (device_ns as i128 - d0 as i128) as f64;
        let y = (offset - o0) as f64;
        self.last_x = x;
        if self.window_min.is_none_or(|(_, ym)| y < ym) {
            self.window_min = Some((x, y));
        }
        self.window_count += 1;
        if self.window_count >= self.cfg.window_frames {
            if let Some(p) = self.window_min.take() {
                self.points.push_back(p);
            }
            while self.points.len() > self.cfg.windows {
                self.points.pop_front();
            }
            self.window_count = 0;
            self.refit();
        }
        self.update_estimate();
    }

    fn refit(&mut self) {
        let pts: Vec<(f64, f64)> = self.points.iter().copied().collect();
        let Some(line) = lower_envelope(&pts) else {
            return;
        };
        let n = pts.len() as f64;
        // Distance above the envelope: the jitter of the least delay per window.
        let rms = (pts
            .iter()
            .map(|&(x, y)| (y - line.at(x)).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        self.line = Some(line);
        self.estimate.fit_rms_ns = rms;
        self.estimate.fit_points = pts.len();
        self.estimate.rejected_points = pts
            .iter()
            .filter(|&&(x, y)| y - line.at(x) > self.cfg.reject_ns)
            .count();
    }

    /// Offset y (relative to the origin) predicted at device x.
    fn offset_at(&self, x: f64) -> Option<f64> {
        match (&self.line, self.window_min) {
            (Some(l), _) => Some(l.at(x)),
            // Before the first window closes: the least offset so far, no drift.
            (None, Some((_, ym))) => Some(ym),
            (None, None) => None,
        }
    }

    fn update_estimate(&mut self) {
        if let (Some(y), Some((_, o0))) = (self.offset_at(self.last_x), self.origin) {
            let off = o0 as f64 + y - self.cfg.link_delay_ns as f64;
            self.estimate.offset_ns = off.round() as i64;
            let b = self.line.map_or(0.0, |l| l.b);
            self.estimate.device_drift_ppm = (1.0 / (1.0 + b) - 1.0) * 1e6;
        }
    }

    /// Host CLOCK_MONOTONIC time of device time `device_ns`; `None` before the first frame.
    pub fn to_host_ns(&self, device_ns: u64) -> Option<u64> {
        let (d0, o0) = self.origin?;
        let x = (device_ns as i128 - d0 as i128) as f64;
        let y = self.offset_at(x)?;
        let host = device_ns as f64 + o0 as f64 + y - self.cfg.link_delay_ns as f64;
        // A device time before host boot cannot be represented: clamp at 0.
        Some(if host.is_finite() && host > 0.0 {
            host.min(u64::MAX as f64) as u64
        } else {
            0
        })
    }

    pub fn estimate(&self) -> ClockEstimate {
        self.estimate
    }
}

/// The line under every point with the least summed distance to them: the edge of the
/// points' lower convex hull that spans their mean x (for one point, or points at one x,
/// the flat line through the lowest).
fn lower_envelope(p: &[(f64, f64)]) -> Option<Line> {
    let lowest = p.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1))?;
    let mut s: Vec<(f64, f64)> = p.to_vec();
    s.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    // Monotone chain, lower hull.
    let mut hull: Vec<(f64, f64)> = Vec::new();
    for q in s {
        while hull.len() >= 2 {
            let (a, b) = (hull[hull.len() - 2], hull[hull.len() - 1]);
            let cross = (b.0 - a.0) * (q.1 - a.1) - (b.1 - a.1) * (q.0 - a.0);
            if cross <= 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        if hull.last().is_some_and(|h| h.0 == q.0) {
            // Same x, higher y (sorted): not on the lower hull.
            continue;
        }
        hull.push(q);
    }
    if hull.len() < 2 {
        return Some(Line {
            a: lowest.1,
            b: 0.0,
            x0: lowest.0,
        });
    }
    let xm = p.iter().map(|q| q.0).sum::<f64>() / p.len() as f64;
    let i = hull
        .windows(2)
        .position(|w| w[1].0 >= xm)
        .unwrap_or(hull.len() - 2);
    let (a, b) = (hull[i], hull[i + 1]);
    Some(Line {
        a: a.1,
        b: (b.1 - a.1) / (b.0 - a.0),
        x0: a.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A device 37 ppm fast, 1.234 s offset, delays 8 µs + exponential-ish jitter with one
    /// 40 ms host stall: the mapping stays within 1 µs of truth after the first windows.
    #[test]
    fn tracks_offset_and_drift_through_jitter_and_a_stall() {
        let drift = 37e-6;
        let mut cs = ClockSync::new(ClockSyncConfig::default());
        let host0: u64 = 5_000_000_000;
        let dev0: u64 = 1_234_000_000;
        let mut worst_after_1s: f64 = 0.0;
        let mut lcg: u64 = 1;
        for k in 0..20_000u64 {
            let host_true = host0 + k * 500_000;
            let dev = dev0 + ((host_true - host0) as f64 * (1.0 + drift)) as u64;
            lcg = lcg
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let jitter = (lcg >> 40) % 200_000; // 0..200 µs
            let stall = if (8000..8080).contains(&k) {
                40_000_000 - (k - 8000) * 500_000
            } else {
                0
            };
            cs.observe(dev, host_true + 8_000 + jitter.min(jitter / 7) + stall);
            if k > 2000 {
                let err = cs.to_host_ns(dev).unwrap() as f64 - (host_true + 8_000) as f64;
                worst_after_1s = worst_after_1s.max(err.abs());
            }
        }
        // The LCG's smallest jitter per 100-frame window is well under 1 µs of 28 µs span.
        assert!(worst_after_1s < 1_000.0, "worst {worst_after_1s} ns");
        let e = cs.estimate();
        assert!((e.device_drift_ppm - 37.0).abs() < 0.5, "{e:?}");
    }

    #[test]
    fn before_any_frame_there_is_no_mapping() {
        let cs = ClockSync::new(ClockSyncConfig::default());
        assert_eq!(cs.to_host_ns(10), None);
    }

    #[test]
    fn link_delay_is_subtracted() {
        let mut cs = ClockSync::new(ClockSyncConfig {
            link_delay_ns: 360_000,
            ..Default::default()
        });
        cs.observe(1000, 2_000_000);
        assert_eq!(cs.to_host_ns(1000), Some(2_000_000 - 360_000));
    }
}
