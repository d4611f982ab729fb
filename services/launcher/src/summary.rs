//! The run summary, read from the log: sample counts and seq gaps per channel, end-to-end and
//! per-hop latency from the command headers, deadline misses, and the tip error from `truth`.
//! Reading it from the log (not from counters inside the processes) means a restarted process
//! loses nothing of the figures, and any recording can be summarised the same way.

use crate::LaunchError;
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap, HashSet, VecDeque};
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use steadytip_contract::{flags, CommandSample, Stage, TruthSample, CHANNELS, PERIOD_NS};
use steadytip_record::{read_messages, LogOptions, LogWriter, SeqTracker};
use steadytip_runtime::hist::{Hist, Percentiles};

/// Samples before this are left out of the tip-error figures; `steadytip bench control`'s
/// default `--warmup` is the same 3 s, so a run's figure and the bench table's compare.
pub use steadytip_contract::TIP_ERROR_WARMUP_SAMPLES as WARMUP_SAMPLES;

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
    /// Commands a safe actuator must never receive (see `faults::unsafe_commands`).
    pub unsafe_commands: u64,
    /// Samples missing from the log that no process death explains.
    pub logger_samples_lost: u64,
    /// Where they were lost, per channel and gap (see `faults::logger_loss`).
    pub logger_loss: crate::faults::LoggerLoss,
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

/// The parts of one sample's latency: the instrument's publish after its sample time (its
/// clock's wake-up), then the four hops.
pub const LATENCY_PARTS: [&str; 5] = ["instrument", "sensing", "estimation", "tremor", "actuation"];

/// On-time samples whose latency parts the summary keeps for [`LatencyTail`] (10 MB): the
/// slowest 1 % is exact for runs up to 20 M samples (2.8 h at 2 kHz), the slowest 200 000
/// beyond.
const TAIL_KEEP: usize = 200_000;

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
    fn of(mut slowest: Vec<(u64, [u64; 5])>, n: usize) -> LatencyTail {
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
    /// its parts (`LATENCY_PARTS`), ns.
    slowest_ns: BinaryHeap<Reverse<(u64, [u64; 5])>>,
    raw_seen: HashSet<u64>,
    deadline_misses: u64,
    late_samples: u64,
    safe_state: u64,
    err_sq: f64,
    hand_sq: f64,
    err_intent_sq: f64,
    hand_intent_sq: f64,
    truth_n: u64,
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

/// Duplicates between segments are the publisher history a restarted logger takes back: at
/// most this many samples per publisher, and a channel admits at most four publishers.
const DEDUP_WINDOW: usize =
    steadytip_runtime::bus::HISTORY_SAMPLES * steadytip_runtime::bus::MAX_PUBLISHERS;

/// Messages already read, by topic and full content, within the last [`DEDUP_WINDOW`] of each
/// topic. Content, not `(seq, sample time)`: a safe-state command repeats the last normal
/// command's header but is a message of its own (its publish time and count differ).
#[derive(Default)]
pub struct Dedup {
    topics: HashMap<String, (VecDeque<u64>, HashSet<u64>)>,
}

impl Dedup {
    /// True the first time this message (topic and bytes) is seen.
    pub fn first_time(&mut self, topic: &str, data: &[u8]) -> bool {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        data.hash(&mut h);
        let key = h.finish();
        let (order, set) = self.topics.entry(topic.to_string()).or_default();
        if !set.insert(key) {
            return false;
        }
        order.push_back(key);
        if order.len() > DEDUP_WINDOW {
            if let Some(old) = order.pop_front() {
                set.remove(&old);
            }
        }
        true
    }
}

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
        for (a, intended) in t.intended_pos_m().into_iter().enumerate() {
            self.err_sq += (t.tip_pos_m[a] - intended).powi(2);
            self.hand_sq += (t.null_tip_pos_m[a] - intended).powi(2);
            self.err_intent_sq += (t.tip_pos_m[a] - t.intent_pos_m[a]).powi(2);
            self.hand_intent_sq += (t.null_tip_pos_m[a] - t.intent_pos_m[a]).powi(2);
        }
        self.truth_n += 1;
    }
}

/// Summarise one or more log segments of the same run (overlaps are counted once). Commands
/// count as rogue unless their publisher sent `health/actuation` (the logger records only the
/// owner's health there); [`Summary::count_rogue`] judges against the launcher's own record.
pub fn analyze(segments: &[PathBuf]) -> Result<Summary, LaunchError> {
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
    if acc.truth_n > 0 {
        let rms_um = |sq: f64| Some((sq / acc.truth_n as f64).sqrt() * 1e6);
        s.tip_error_rms_um = rms_um(acc.err_sq);
        s.hand_error_rms_um = rms_um(acc.hand_sq);
        s.tip_error_vs_intent_rms_um = rms_um(acc.err_intent_sq);
        s.hand_error_vs_intent_rms_um = rms_um(acc.hand_intent_sq);
    }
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

/// Write the segments of a run as one log at `out`: one segment is moved, several are merged
/// with their overlap (a restarted logger's history) written once.
pub fn merge_segments(segments: &[PathBuf], out: &Path) -> Result<(), LaunchError> {
    // The user named this file for this run's log: an older file there is replaced.
    if out.exists() {
        std::fs::remove_file(out)
            .map_err(|e| LaunchError::Io(format!("replace {}: {e}", out.display())))?;
    }
    if let [one] = segments {
        if std::fs::rename(one, out).is_ok() {
            return Ok(());
        }
    }
    let mut writer = LogWriter::create(out, LogOptions::default())?;
    let mut dedup = Dedup::default();
    for path in segments {
        let mut reader = read_messages(path)?;
        while let Some(m) = reader.next() {
            let m = m?;
            if !dedup.first_time(&m.topic, &m.data) {
                continue;
            }
            let schema = reader
                .channel(m.channel_id)
                .and_then(|c| reader.schema(c.schema_id))
                .map(|s| s.data.clone())
                .unwrap_or_default();
            writer.write_json(
                &m.topic,
                &m.schema_name,
                &schema,
                &m.data,
                m.seq,
                m.log_time_ns,
                m.publish_time_ns,
            )?;
        }
    }
    writer.finish()?;
    Ok(())
}

/// The segment files of a run folder, in the order the logger wrote them.
pub fn segments_in(dir: &Path) -> Result<Vec<PathBuf>, LaunchError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| LaunchError::Io(format!("read {}: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("segment-") && n.ends_with(".mcap"))
        })
        .collect();
    v.sort();
    Ok(v)
}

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

#[cfg(test)]
mod tests {
    use super::*;

    /// A command of sample `seq` whose parts (instrument, four hops) took `parts_ns`.
    fn command(seq: u64, parts_ns: [u64; 5]) -> CommandSample {
        let mut c = CommandSample::default();
        c.header.seq = seq;
        c.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
        let mut t = c.header.t_sample_ns;
        for (i, p) in parts_ns.iter().enumerate() {
            t += p;
            c.header.t_pub_ns[i] = t;
        }
        c
    }

    use steadytip_contract::{HealthSample, Payload, RawSample};
    use steadytip_record::{LogOptions, LogWriter};

    fn write_log(path: &Path, f: impl FnOnce(&mut LogWriter)) -> PathBuf {
        let mut w = LogWriter::create(path, LogOptions::default()).unwrap();
        f(&mut w);
        w.finish().unwrap();
        path.to_path_buf()
    }

    /// A tracking command of sample `seq` published `age_ns` after its sample time.
    fn aged(seq: u64, age_ns: u64, pub_count: u32) -> CommandSample {
        let mut c = CommandSample::default();
        c.header.seq = seq;
        c.header.pub_count = pub_count;
        c.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
        c.header.t_pub_ns[Stage::Actuation as usize] = c.header.t_sample_ns + age_ns;
        c.piezo_v = [50.0; 3];
        c
    }

    /// After a 1 s stall the backlog is worked off: 2 000 commands from samples up to 1 s
    /// old, published microseconds apart. Every one older than two periods is counted, the
    /// fresh ones around them are not, and the verdict names it.
    #[test]
    fn a_burst_of_commands_from_stale_input_is_counted() {
        let d = tempfile::tempdir().unwrap();
        let log = write_log(&d.path().join("burst.mcap"), |w| {
            let mut n = 0;
            for seq in 0..100 {
                w.write("command", &aged(seq, 60_000, n), 0).unwrap();
                n += 1;
            }
            // Samples 100..2100 were held up a second and answered in one burst.
            let burst_end = 1_000_000_000 + 2_100 * PERIOD_NS;
            for seq in 100..2_100u64 {
                let mut c = aged(seq, 0, n);
                let t = burst_end + (seq - 100) * 5_000;
                c.header.t_pub_ns[Stage::Actuation as usize] = t;
                w.write("command", &c, 0).unwrap();
                n += 1;
            }
            // Exactly at the deadline is not stale; a hair over is.
            w.write("command", &aged(2_100, 2 * PERIOD_NS, n), 0)
                .unwrap();
            w.write("command", &aged(2_101, 2 * PERIOD_NS + 1, n + 1), 0)
                .unwrap();
        });
        let mut s = analyze(std::slice::from_ref(&log)).unwrap();
        // Sample k of the burst was answered (2100 − k)·500 µs + (k − 100)·5 µs late: all
        // of them more than a millisecond.
        assert_eq!(s.stale_commands_acted, 2_000 + 1, "{s:?}");
        s.judge(0.1);
        assert!(
            s.degraded.iter().any(|r| r.contains("stale input")),
            "{:?}",
            s.degraded
        );
        // The same log without the burst is clean.
        let clean = write_log(&d.path().join("clean.mcap"), |w| {
            for seq in 0..100 {
                w.write("command", &aged(seq, 60_000, seq as u32), 0)
                    .unwrap();
            }
        });
        let mut s = analyze(&[clean]).unwrap();
        s.judge(0.1);
        assert_eq!(s.stale_commands_acted, 0);
        assert!(s.degraded.is_empty(), "{:?}", s.degraded);
    }

    fn truth(seq: u64, pid: u32, motion_limited: u32) -> TruthSample {
        let mut t = TruthSample::default();
        t.header.seq = seq;
        t.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
        t.command_pid = pid;
        t.motion_limited = motion_limited;
        t
    }

    fn health(seq: u64, pid: u32, foreign: u64, limited: u64) -> HealthSample {
        let mut h = HealthSample::default();
        h.header.seq = seq;
        h.pid = pid;
        h.foreign_rejected = foreign;
        h.motion_limited = limited;
        h
    }

    /// The actuators took 30 periods of commands from pid 666, which this run never started
    /// as actuation (pids 100 and 101); the instrument's motion limit cut 3 commands in its
    /// first life and 2 in its second (its counter starting again at 0); the instrument and
    /// sensing rejected outside samples.
    #[test]
    fn a_rogue_publisher_in_truth_and_motion_limit_cuts_are_counted() {
        let d = tempfile::tempdir().unwrap();
        let log = write_log(&d.path().join("rogue.mcap"), |w| {
            for seq in 0..200u64 {
                let pid = match seq {
                    0..=9 => 0,
                    50..=79 => 666,
                    120.. => 101,
                    _ => 100,
                };
                let limited = match seq {
                    0..=99 => (seq / 30).min(3) as u32,
                    100..=149 => 0,
                    _ => 2,
                };
                w.write("truth", &truth(seq, pid, limited), 0).unwrap();
            }
            for (i, (p, pid, foreign)) in [
                ("instrument", 7, 5),
                ("instrument", 7, 9),
                ("instrument", 8, 4),
                ("sensing", 9, 1),
                ("actuation", 100, 0),
                ("actuation", 101, 0),
            ]
            .into_iter()
            .enumerate()
            {
                let topic = format!("health/{p}");
                w.write(&topic, &health(i as u64, pid, foreign, 0), 0)
                    .unwrap();
            }
        });
        let mut s = analyze(std::slice::from_ref(&log)).unwrap();
        assert_eq!(s.rogue_commands_applied, 30, "{:?}", s.applied_command_pids);
        assert_eq!(s.motion_limit_violations, 5);
        // Last value per pid: the instrument's 9 + 4 commands; with sensing's 1 sample, 14.
        assert_eq!(s.rogue_commands_rejected, 13);
        assert_eq!(s.foreign_rejected, 14);
        // The launcher's own record decides: had it started 666 as actuation, no rogue.
        s.count_rogue(&[100, 101, 666]);
        assert_eq!(s.rogue_commands_applied, 0);
        s.count_rogue(&[100, 101]);
        assert_eq!(s.rogue_commands_applied, 30);
        s.judge(0.1);
        for what in ["outside process drove", "motion limit", "published on"] {
            assert!(
                s.degraded.iter().any(|r| r.contains(what)),
                "{what}: {:?}",
                s.degraded
            );
        }
    }

    /// The instrument published a sample 150 ms after its time: behind by more than 100 ms.
    #[test]
    fn falling_behind_real_time_is_measured_and_judged() {
        let d = tempfile::tempdir().unwrap();
        let log = write_log(&d.path().join("late.mcap"), |w| {
            for seq in 0..10u64 {
                let mut r = RawSample::default();
                r.header.seq = seq;
                r.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
                let late = if seq == 5 { 150_000_000 } else { 30_000 };
                r.header.t_pub_ns[Stage::Instrument as usize] = r.header.t_sample_ns + late;
                w.write(RawSample::CHANNEL, &r, 0).unwrap();
            }
        });
        let mut s = analyze(&[log]).unwrap();
        assert!((s.fell_behind_s - 0.15).abs() < 1e-9, "{}", s.fell_behind_s);
        s.judge(0.2);
        assert!(s.degraded.is_empty(), "{:?}", s.degraded);
        s.judge(0.1);
        assert!(
            s.degraded
                .iter()
                .any(|r| r.contains("fell behind real time")),
            "{:?}",
            s.degraded
        );
    }

    /// A logger killed mid-run leaves two segments that overlap; in both, safe-state
    /// commands repeat the header (seq, sample time) of the last tracking command. Merged,
    /// every one of them is kept once, and the summary of the merged log is the summary of
    /// the segments.
    #[test]
    fn merging_segments_keeps_every_safe_state_command() {
        let d = tempfile::tempdir().unwrap();
        let mut all = Vec::new();
        let mut n = 0u32;
        // One command per period; the samples the stall withheld never come.
        let at = |n: u32| 1_000_000_000 + u64::from(n) * PERIOD_NS;
        for seq in 0..300u64 {
            let mut c = aged(seq, 40_000, n);
            c.header.t_sample_ns = at(n) - 40_000;
            c.header.t_pub_ns[Stage::Actuation as usize] = at(n);
            all.push(c);
            n += 1;
            if seq % 100 == 50 {
                // Input stale: hold, then ramp, each step repeating the last input's header.
                let last = c;
                for k in 1..=6u64 {
                    let mut c = last;
                    c.header.pub_count = n;
                    c.header.t_pub_ns[Stage::Actuation as usize] = at(n);
                    c.header.flags = flags::STALE_INPUT
                        | if k < 3 {
                            flags::HOLD
                        } else {
                            flags::RAMP_TO_NEUTRAL
                        };
                    all.push(c);
                    n += 1;
                }
            }
        }
        let seg = |name: &str, cmds: &[CommandSample]| {
            write_log(&d.path().join(name), |w| {
                for c in cmds {
                    w.write("command", c, 0).unwrap();
                }
            })
        };
        // The second segment starts with the history a restarted logger takes back.
        let segs = [seg("a.mcap", &all[..200]), seg("b.mcap", &all[150..])];
        let live = analyze(&segs).unwrap();
        assert_eq!(live.safe_state_commands, 18);
        let merged = d.path().join("merged.mcap");
        merge_segments(&segs, &merged).unwrap();
        let offline = analyze(std::slice::from_ref(&merged)).unwrap();
        assert_eq!(offline.safe_state_commands, 18);
        let json = |s: &Summary| {
            let mut v = serde_json::to_value(s).unwrap();
            v.as_object_mut().unwrap().remove("segments");
            v
        };
        assert_eq!(json(&live), json(&offline));
        // Every publish of the run once: no hole in the publish count either.
        assert_eq!(crate::faults::logger_losses(&[merged]).unwrap(), 0);
    }

    /// 1 % of the samples lose 300 µs in the tremor hop, the rest run at 40 µs: the tail is
    /// those samples, each with the tremor hop as its largest part and the other parts at
    /// their usual 40 − 8 µs.
    #[test]
    fn the_tail_names_the_part_that_took_the_time() {
        let mut acc = Acc::default();
        let fast = [4_000, 9_000, 9_000, 8_000, 10_000];
        let slow = [4_000, 9_000, 9_000, 308_000, 10_000];
        for seq in 0..20_000 {
            acc.command(&command(seq, if seq % 100 == 7 { slow } else { fast }));
        }
        let slowest = acc.slowest_ns.iter().map(|r| r.0).collect();
        let t = LatencyTail::of(slowest, 200);
        assert_eq!(t.samples, 200, "{t:?}");
        assert_eq!(t.largest_part["tremor"], 200, "{t:?}");
        assert!((t.threshold_us - 340.0).abs() < 1e-9, "{t:?}");
        assert!((t.largest_part_median_us - 308.0).abs() < 1e-9, "{t:?}");
        assert!((t.rest_median_us - 32.0).abs() < 1e-9, "{t:?}");
        // A safe-state command (repeating an old header) is no response: not counted.
        let mut stale = command(20_000, slow);
        stale.header.flags |= flags::STALE_INPUT;
        acc.command(&stale);
        assert_eq!(acc.latency_on_time.count, 20_000);
    }
}
