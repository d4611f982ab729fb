//! The run summary, read from the log: sample counts and seq gaps per channel, end-to-end and
//! per-hop latency from the command headers, deadline misses, and the tip error from `truth`.
//! Reading it from the log (not from counters inside the processes) means a restarted process
//! loses nothing of the figures, and any recording can be summarised the same way.

use crate::LaunchError;
use serde::Serialize;
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashSet};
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
    /// Samples from outside processes that the pipeline's processes dropped (the owner table).
    pub rogue_commands_rejected: u64,
    /// How far the instrument fell behind its own real-time schedule at worst, s.
    pub fell_behind_s: f64,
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
        for i in 1..5 {
            self.hops[i - 1].record(h.t_pub_ns[i].saturating_sub(h.t_pub_ns[i - 1]));
        }
    }

    fn truth(&mut self, t: &TruthSample) {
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

/// Summarise one or more log segments of the same run (overlaps are counted once).
pub fn analyze(segments: &[PathBuf]) -> Result<Summary, LaunchError> {
    let mut acc = Acc::default();
    let mut truncated = 0;
    for path in segments {
        let mut reader = read_messages(path)?;
        for m in reader.by_ref() {
            let m = m?;
            if m.topic.starts_with("health/") {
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
                        acc.instrument_late.record(t_pub.saturating_sub(t_sample));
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
    let mut seen: HashSet<(String, u32, u64)> = HashSet::new();
    for path in segments {
        let mut reader = read_messages(path)?;
        while let Some(m) = reader.next() {
            let m = m?;
            if !seen.insert((m.topic.clone(), m.seq, m.publish_time_ns)) {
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
        if let Some(f) = &self.failure {
            o.push_str(&format!("FAILED: {f}\n"));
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
