//! The human-readable table `steadytip run` and `steadytip summary` print.

use super::Summary;
use crate::tip::WARMUP_SAMPLES;

impl Summary {
    /// The human-readable table `steadytip run` prints.
    pub fn table(&self) -> String {
        let mut o = String::new();
        o.push_str(&format!(
            "run: {} clock, {:.2} s simulated in {:.2} s wall\n",
            self.clock, self.duration_s, self.wall_s
        ));
        o.push_str("channel       samples  seq_gaps\n");
        for (ch, n) in &self.samples {
            o.push_str(&format!(
                "  {:<11} {:>7}  {:>8}\n",
                ch,
                n,
                self.seq_gaps.get(ch).copied().unwrap_or(0)
            ));
        }
        for (what, l) in [
            ("all samples", &self.latency_us),
            ("on time    ", &self.latency_on_time_us),
        ] {
            o.push_str(&format!(
                "latency sample→command µs, {what}: p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  (n={})\n",
                l.p50, l.p90, l.p99, l.p999, l.max, l.count
            ));
        }
        for (hop, p) in &self.hop_latency_us {
            o.push_str(&format!(
                "  hop →{:<10} p50 {:>6.1}  p99 {:>7.1}  max {:>8.1}\n",
                hop, p.p50, p.p99, p.max
            ));
        }
        if let Some(line) = self.latency_tail.line() {
            o.push_str(&line);
        }
        for (stage, p) in &self.stage_cost_us {
            o.push_str(&format!(
                "  cost {:<20} p50 {:>6.2}  p99 {:>7.2}  max {:>8.1}  µs\n",
                stage, p.p50, p.p99, p.max
            ));
        }
        o.push_str(&format!(
            "deadline misses: {}   late samples: {}   safe-state commands: {}\n",
            self.deadline_misses, self.late_samples, self.safe_state_commands
        ));
        match (
            self.tip_error_rms_um,
            self.hand_error_rms_um,
            self.tip_error_vs_intent_rms_um,
            self.hand_error_vs_intent_rms_um,
        ) {
            (Some(tip), Some(hand), Some(tip_i), Some(hand_i)) => o.push_str(&format!(
                "tip error RMS after {:.1} s: {tip:.2} µm vs intended position (hand tremor without compensation: {hand:.2} µm); \
                 vs intent alone, drift counted: {tip_i:.2} µm (hand: {hand_i:.2} µm)\n",
                WARMUP_SAMPLES as f64 / steadytip_contract::RATE_HZ
            )),
            _ => o.push_str(&format!(
                "tip error RMS: none (no truth after the {:.1} s warm-up)\n",
                WARMUP_SAMPLES as f64 / steadytip_contract::RATE_HZ
            )),
        }
        if !self.deaths.is_empty() {
            o.push_str("deaths:\n");
            for d in &self.deaths {
                o.push_str(&format!(
                    "  {:<11} pid {:<7} at {:>7.3} s: {}{}\n",
                    d.process,
                    d.pid,
                    d.at_s,
                    d.reason,
                    if d.restarted { " → restarted" } else { "" }
                ));
            }
        }
        if !self.faults.is_empty() {
            o.push_str("injected faults:\n");
            for f in &self.faults {
                let ms = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2} ms"));
                o.push_str(&format!(
                    "  {:<11} {:?} at {:>7.3} s{}  recovery {}  safe state {}\n",
                    f.process,
                    f.action,
                    f.at_s,
                    if f.skipped {
                        " (skipped: not running)"
                    } else {
                        ""
                    },
                    ms(f.recovery_ms),
                    ms(f.safe_state_ms)
                ));
            }
        }
        o.push_str(&format!(
            "unsafe commands: {}   samples the log lost: {}\n",
            self.unsafe_commands, self.logger_samples_lost
        ));
        o.push_str(&format!(
            "stale commands acted on: {}   motion-limit cuts: {}   outside commands applied: {}, \
             rejected: {}   fell behind real time: {:.1} ms\n",
            self.stale_commands_acted,
            self.motion_limit_violations,
            self.rogue_commands_applied,
            self.rogue_commands_rejected,
            self.fell_behind_s * 1e3
        ));
        if let Some(f) = &self.failure {
            o.push_str(&format!("FAILED: {f}\n"));
        }
        for d in &self.degraded {
            o.push_str(&format!("DEGRADED: {d}\n"));
        }
        o
    }
}
