//! The run summary, read from the log: sample counts and seq gaps per channel, end-to-end and
//! per-hop latency from the command headers, deadline misses, and the tip error from `truth`.
//! Reading it from the log (not from counters inside the processes) means a restarted process
//! loses nothing of the figures, and any recording can be summarised the same way.

use crate::latency::{LatencyHists, LatencyTail, TAIL_KEEP};
use crate::segments::Dedup;
use crate::tip::{TipError, WARMUP_SAMPLES};
use crate::EvalError;
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashSet};
use std::path::PathBuf;
use steadytip_contract::{flags, CommandSample, Stage, TruthSample, CHANNELS, PERIOD_NS};
use steadytip_record::{read_messages, SeqTracker};
use steadytip_runtime::hist::{Hist, Percentiles};

mod table;

/// A process death seen by the launcher.
#[derive(Debug, Clone, Serialize)]
pub struct Death {
    pub process: String,
    pub pid: i32,
    pub at_s: f64,
    /// CLOCK_MONOTONIC when the launcher reaped it, ns.
    pub t_ns: u64,
    pub reason: String,
    pub restarted: bool,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct Summary {
    pub clock: String,
    pub duration_s: f64,
    pub wall_s: f64,
    /// Distinct `seq` values logged per channel.
    pub samples: BTreeMap<String, u64>,
    /// Missing `seq` values between the first and last logged, per channel.
    pub seq_gaps: BTreeMap<String, u64>,
    /// Commands published after the next sample was due (they act one period late or more).
    pub deadline_misses: u64,
    /// Raw samples the instrument delivered late (host stall), marked LATE.
    pub late_samples: u64,
    /// Instrument sample time → command publish, µs (tracking commands only).
    pub latency_us: Percentiles,
    /// The same over samples the instrument delivered on time: the pipeline's own latency,
    /// without the host stalls that delayed whole batches of samples (see `late_samples`).
    pub latency_on_time_us: Percentiles,
    /// Previous stage's publish → this stage's publish, µs.
    pub hop_latency_us: BTreeMap<String, Percentiles>,
    /// Where the on-time p99 comes from: the samples at or above it, by their largest part.
    pub latency_tail: LatencyTail,
    /// Compute time of each stage per sample, µs: measured by the in-process runner only
    /// (empty otherwise), where no IPC or scheduling is in the way.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub stage_cost_us: BTreeMap<String, Percentiles>,
    /// Commands issued by the safe state while the input was stale (hold / ramp to neutral),
    /// each repeating the last input's `seq`.
    pub safe_state_commands: u64,
    /// RMS of true tip − intended position, from `truth`, after the warm-up
    /// ([`WARMUP_SAMPLES`]); `None` for a run that ends before it. The intended position is
    /// `null_tip − tremor` (the intent plus the hand's slow drift, which the surgeon corrects by
    /// eye and a tremor canceller must not fight): `bench control`'s `rms_um`.
    pub tip_error_rms_um: Option<f64>,
    /// The uncompensated hand motion the tip error is measured against (null tip − intended
    /// position, i.e. the tremor and jerks), same span: the tip error with the manipulator off.
    pub hand_error_rms_um: Option<f64>,
    /// RMS of true tip − `truth.intent_pos_m` alone, same span: the drift counted as error
    /// (`bench control`'s `rms_vs_intent_um`).
    pub tip_error_vs_intent_rms_um: Option<f64>,
    /// Null tip − intent, same span: the hand's tremor and drift.
    pub hand_error_vs_intent_rms_um: Option<f64>,
    pub restarts: BTreeMap<String, u32>,
    pub deaths: Vec<Death>,
    /// Commands a safe actuator must never receive (see `safety::unsafe_commands`).
    pub unsafe_commands: u64,
    /// Samples missing from the log that no process death explains.
    pub logger_samples_lost: u64,
    /// Where they were lost, per channel and gap (see `loss::logger_loss`).
    pub logger_loss: crate::loss::LoggerLoss,
    /// Injected faults and their outcome (recovery, safe state).
    pub faults: Vec<crate::faults::FaultEvent>,
    pub segments: usize,
    /// Segments that ended without a valid MCAP footer (a killed logger), read up to the last
    /// complete chunk.
    pub truncated_segments: usize,
    pub record: Option<String>,
    pub failure: Option<String>,
    /// Why the run degraded, one plain sentence each; empty for a clean run. `steadytip run`
    /// exits 1 when it is not empty.
    pub degraded: Vec<String>,
    /// Tracking commands (not the safe state) computed from an input older than its
    /// deadline (two periods) when they were published. Must be 0.
    pub stale_commands_acted: u64,
    /// Commands the instrument's own motion limit (tip speed and acceleration on its own
    /// clock) had to cut. Must be 0.
    pub motion_limit_violations: u64,
    /// Commands from a process other than this run's actuation that reached the actuators.
    /// Must be 0.
    pub rogue_commands_applied: u64,
    /// Commands from outside processes that the instrument dropped (the owner table).
    pub rogue_commands_rejected: u64,
    /// Samples from outside processes that any of the pipeline's processes dropped, on any
    /// channel (each subscriber counts its own: one outside command is dropped by the
    /// instrument and by estimation alike).
    pub foreign_rejected: u64,
    /// How far the instrument fell behind its own real-time schedule at worst, s: the largest
    /// `t_pub_ns[Instrument] − t_sample_ns` of a raw sample.
    pub fell_behind_s: f64,
    /// Truth samples per publisher pid of the command the instrument had applied (0: none
    /// yet): who drove the actuators, period by period.
    pub applied_command_pids: BTreeMap<u32, u64>,
    /// Samples an outside publisher sent on the pipeline's channels, as the logger recorded
    /// them (`foreign/<channel>`), per channel. They are no part of any other figure.
    pub foreign_samples: BTreeMap<String, u64>,
    /// The histograms behind the latency figures, for tools that plot or merge them.
    #[serde(skip)]
    pub hists: LatencyHists,
}

#[derive(Default)]
struct Acc {
    seq: SeqTracker,
    commands_seen: HashSet<u64>,
    truth_seen: HashSet<u64>,
    latency: Hist,
    latency_on_time: Hist,
    hops: [Hist; 4],
    instrument_late: Hist,
    /// The slowest on-time tracking commands, at most [`TAIL_KEEP`]: their total latency and
    /// its parts ([`LATENCY_PARTS`](crate::latency::LATENCY_PARTS)), ns.
    slowest_ns: BinaryHeap<Reverse<(u64, [u64; 5])>>,
    raw_seen: HashSet<u64>,
    deadline_misses: u64,
    late_samples: u64,
    safe_state: u64,
    tip_error: TipError,
    /// Tracking commands published more than [`STALE_AFTER_NS`] after their sample time.
    stale_acted: u64,
    /// Worst raw `t_pub − t_sample`, ns.
    behind_ns: u64,
    /// `(seq, motion_limited)` of every truth sample: a counter per instrument life.
    motion_limited: Vec<(u64, u32)>,
    applied_pids: BTreeMap<u32, u64>,
    /// Per health channel and publisher pid, the last `(foreign_rejected, motion_limited)`.
    health: BTreeMap<(String, u32), (u64, u64)>,
    foreign: BTreeMap<String, u64>,
}

/// A tracking command published this long after its sample time was computed from input
/// older than actuation's deadline (two periods, README): it should have been refused.
pub const STALE_AFTER_NS: u64 = 2 * PERIOD_NS;

impl Acc {
    fn command(&mut self, c: &CommandSample) {
        let h = &c.header;
        // Safe-state commands repeat the last input's header: not a response to a sample.
        if h.flags & flags::STALE_INPUT != 0 {
            self.safe_state += 1;
            return;
        }
        if !self.commands_seen.insert(h.seq) {
            return;
        }
        let t_cmd = h.t_pub_ns[Stage::Actuation as usize];
        let latency_ns = t_cmd.saturating_sub(h.t_sample_ns);
        self.latency.record(latency_ns);
        if h.flags & flags::LATE == 0 {
            self.latency_on_time.record(latency_ns);
            let mut parts = [h.t_pub_ns[0].saturating_sub(h.t_sample_ns); 5];
            for (i, p) in parts.iter_mut().enumerate().skip(1) {
                *p = h.t_pub_ns[i].saturating_sub(h.t_pub_ns[i - 1]);
            }
            self.slowest_ns.push(Reverse((latency_ns, parts)));
            if self.slowest_ns.len() > TAIL_KEEP {
                self.slowest_ns.pop();
            }
        }
        if t_cmd > h.t_sample_ns + PERIOD_NS {
            self.deadline_misses += 1;
        }
        if t_cmd > h.t_sample_ns + STALE_AFTER_NS {
            self.stale_acted += 1;
        }
        for i in 1..5 {
            self.hops[i - 1].record(h.t_pub_ns[i].saturating_sub(h.t_pub_ns[i - 1]));
        }
    }

    fn truth(&mut self, t: &TruthSample) {
        self.motion_limited.push((t.header.seq, t.motion_limited));
        *self.applied_pids.entry(t.command_pid).or_default() += 1;
        if t.header.seq < WARMUP_SAMPLES || !self.truth_seen.insert(t.header.seq) {
            return;
        }
        self.tip_error.add(t);
    }
}

/// Summarise one or more log segments of the same run (overlaps are counted once). Commands
/// count as rogue unless their publisher sent `health/actuation` (the logger records only the
/// owner's health there); [`Summary::count_rogue`] judges against the launcher's own record.
pub fn analyze(segments: &[PathBuf]) -> Result<Summary, EvalError> {
    let mut acc = Acc::default();
    let mut truncated = 0;
    let mut dedup = Dedup::default();
    for path in segments {
        let mut reader = read_messages(path)?;
        for m in reader.by_ref() {
            let m = m?;
            if !dedup.first_time(&m.topic, &m.data) {
                continue;
            }
            if let Some(ch) = m.topic.strip_prefix("foreign/") {
                *acc.foreign.entry(ch.to_string()).or_default() += 1;
                continue;
            }
            if m.topic.starts_with("health/") {
                let h = m.json()?;
                let pid = h["pid"].as_u64().unwrap_or(0) as u32;
                let v = (
                    h["foreign_rejected"].as_u64().unwrap_or(0),
                    h["motion_limited"].as_u64().unwrap_or(0),
                );
                let last = acc.health.entry((m.topic.clone(), pid)).or_default();
                // Counters only grow within a life: the largest is the last.
                *last = (last.0.max(v.0), last.1.max(v.1));
                continue;
            }
            let json = m.json()?;
            let seq = json["header"]["seq"].as_u64().unwrap_or(m.seq as u64);
            acc.seq.observe(&m.topic, seq);
            match m.topic.as_str() {
                "command" => acc.command(&m.decode()?),
                "truth" => acc.truth(&m.decode()?),
                "raw" if acc.raw_seen.insert(seq) => {
                    let h = &json["header"];
                    let f = h["flags"].as_u64().unwrap_or(0) as u32;
                    if f & flags::LATE != 0 {
                        acc.late_samples += 1;
                    }
                    let t_sample = h["t_sample_ns"].as_u64().unwrap_or(0);
                    let t_pub = h["t_pub_ns"][Stage::Instrument as usize].as_u64();
                    if let Some(t_pub) = t_pub.filter(|t| *t > 0) {
                        let late = t_pub.saturating_sub(t_sample);
                        acc.instrument_late.record(late);
                        acc.behind_ns = acc.behind_ns.max(late);
                    }
                }
                _ => {}
            }
        }
        if !reader.complete() {
            truncated += 1;
        }
    }
    let stats = acc.seq.summary();
    let mut s = Summary {
        segments: segments.len(),
        truncated_segments: truncated,
        ..Summary::default()
    };
    for ch in CHANNELS {
        let st = stats.get(ch).cloned().unwrap_or_default();
        s.samples.insert(ch.to_string(), st.samples);
        s.seq_gaps.insert(ch.to_string(), st.gaps);
    }
    s.deadline_misses = acc.deadline_misses;
    s.late_samples = acc.late_samples;
    s.latency_us = acc.latency.percentiles_us();
    s.latency_on_time_us = acc.latency_on_time.percentiles_us();
    if acc.latency_on_time.count > 0 {
        let n = (acc.latency_on_time.count / 100).max(1) as usize;
        s.latency_tail = LatencyTail::of(acc.slowest_ns.into_iter().map(|r| r.0).collect(), n);
    }
    let hop_p = acc.hops.clone().map(|h| h.percentiles_us());
    for (i, st) in [
        Stage::Sensing,
        Stage::Estimation,
        Stage::Tremor,
        Stage::Actuation,
    ]
    .iter()
    .enumerate()
    {
        s.hop_latency_us.insert(st.name().to_string(), hop_p[i]);
    }
    s.safe_state_commands = acc.safe_state;
    s.stale_commands_acted = acc.stale_acted;
    s.fell_behind_s = acc.behind_ns as f64 * 1e-9;
    s.motion_limit_violations = motion_limit_violations(&mut acc.motion_limited, &acc.health);
    s.rogue_commands_rejected = acc
        .health
        .iter()
        .filter(|((topic, _), _)| topic == "health/instrument")
        .map(|(_, v)| v.0)
        .sum();
    s.foreign_rejected = acc.health.values().map(|v| v.0).sum();
    s.foreign_samples = acc.foreign;
    s.applied_command_pids = acc.applied_pids;
    let actuation_pids: Vec<u32> = acc
        .health
        .keys()
        .filter(|(ch, _)| ch == "health/actuation")
        .map(|(_, pid)| *pid)
        .collect();
    s.count_rogue(&actuation_pids);
    s.hists = LatencyHists {
        raw_samples: acc.raw_seen.len() as u64,
        end_to_end: acc.latency,
        hops: acc.hops,
        instrument_late: acc.instrument_late,
    };
    s.tip_error_rms_um = acc.tip_error.tip_rms_um();
    s.hand_error_rms_um = acc.tip_error.hand_rms_um();
    s.tip_error_vs_intent_rms_um = acc.tip_error.tip_vs_intent_rms_um();
    s.hand_error_vs_intent_rms_um = acc.tip_error.hand_vs_intent_rms_um();
    Ok(s)
}

/// Commands the instrument's motion limit cut: its truth counter is cumulative per instrument
/// life (a restarted instrument counts from 0 again, seen as a drop), so the sum of each
/// life's largest value; its health counter, the last of each pid. The larger of the two (a
/// life whose truth the log lost still has its health, and the other way round).
fn motion_limit_violations(
    truth: &mut [(u64, u32)],
    health: &BTreeMap<(String, u32), (u64, u64)>,
) -> u64 {
    truth.sort_unstable();
    let (mut total, mut life_max, mut prev) = (0u64, 0u64, 0u64);
    for &(_, v) in truth.iter() {
        let v = u64::from(v);
        if v < prev {
            total += life_max;
            life_max = 0;
        }
        life_max = life_max.max(v);
        prev = v;
    }
    total += life_max;
    let from_health: u64 = health
        .iter()
        .filter(|((ch, _), _)| ch == "health/instrument")
        .map(|(_, v)| v.1)
        .sum();
    total.max(from_health)
}

impl Summary {
    /// Count the truth samples whose applied command came from a publisher not in
    /// `actuation_pids` (the actuation processes this run started): each is one instrument
    /// period with the actuators driven by an outside process's command. Samples before any
    /// command was applied (pid 0) are not counted.
    pub fn count_rogue(&mut self, actuation_pids: &[u32]) {
        self.rogue_commands_applied = self
            .applied_command_pids
            .iter()
            .filter(|(pid, _)| **pid != 0 && !actuation_pids.contains(pid))
            .map(|(_, n)| *n)
            .sum();
    }

    /// Fill in `degraded`: one plain sentence for each way the run was not safe and whole.
    /// `max_behind_s`: how far the instrument may fall behind real time before that counts.
    pub fn judge(&mut self, max_behind_s: f64) {
        // In lockstep the instrument waits for each command: no real-time figure applies.
        let realtime = self.clock != "lockstep";
        let mut d = Vec::new();
        if let Some(f) = &self.failure {
            d.push(format!("the run failed: {f}"));
        }
        if self.unsafe_commands > 0 {
            d.push(format!(
                "{} unsafe commands were sent (non-finite, out of range or too fast)",
                self.unsafe_commands
            ));
        }
        if realtime && self.stale_commands_acted > 0 {
            d.push(format!(
                "{} commands were computed from stale input (older than two periods)",
                self.stale_commands_acted
            ));
        }
        let acted_on_corrupt: u64 = self.faults.iter().filter_map(|f| f.corrupt_acted).sum();
        if acted_on_corrupt > 0 {
            d.push(format!(
                "{acted_on_corrupt} commands acted on input corrupted by an injected fault"
            ));
        }
        if self.logger_samples_lost > 0 {
            d.push(format!("the log lost {} samples", self.logger_samples_lost));
        }
        if self.motion_limit_violations > 0 {
            d.push(format!(
                "the instrument's motion limit had to cut {} commands",
                self.motion_limit_violations
            ));
        }
        if self.rogue_commands_applied > 0 {
            d.push(format!(
                "commands from an outside process drove the actuators for {} samples",
                self.rogue_commands_applied
            ));
        }
        let foreign: u64 = self.foreign_samples.values().sum();
        if self.foreign_rejected > 0 || foreign > 0 {
            d.push(format!(
                "an outside process published on the pipeline's channels ({} samples \
                 rejected, {foreign} logged as foreign)",
                self.foreign_rejected
            ));
        }
        if realtime && self.fell_behind_s > max_behind_s {
            d.push(format!(
                "the instrument fell behind real time by {:.3} s (more than the {:.3} s \
                 allowed, run.max_behind_periods)",
                self.fell_behind_s, max_behind_s
            ));
        }
        let unrecovered = self
            .faults
            .iter()
            .filter(|f| !f.skipped && f.action == crate::faults::FaultAction::Kill)
            .filter(|f| f.recovery_ms.is_none())
            .count();
        if unrecovered > 0 {
            d.push(format!(
                "{unrecovered} killed processes never produced output again"
            ));
        }
        self.degraded = d;
    }
}

#[cfg(test)]
mod tests;
