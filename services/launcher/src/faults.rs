//! Fault injection written in the run config: `[[faults]]` at given times and a `[chaos]`
//! schedule drawn from a seed, both executed by the supervisor (it is every process's parent),
//! and the outcome of each fault read back from the log — recovery time to the first fresh
//! output of the killed process, and how soon actuation went to its safe state.

use crate::config::PROCESSES;
use crate::LaunchError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use steadytip_contract::{flags, Stage, PERIOD_NS};
use steadytip_record::read_messages;
pub use steadytip_runtime::guard::CorruptMode;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultAction {
    /// SIGKILL: the process dies at once, without cleaning up.
    Kill,
    /// SIGSTOP, then SIGCONT after `for_s`: a stall (a page fault storm, a debugger).
    Stop,
    /// The process publishes corrupted output (`mode`) for `for_s`: asked by a queued signal
    /// that its shell honours (`steadytip_runtime::guard`), so the bad samples go out through
    /// its own publisher.
    Corrupt,
}

/// The processes whose output can be corrupted: those upstream of actuation. Actuation's
/// `command` is the last line of defence itself, and the logger publishes no samples.
pub const CORRUPTIBLE: [&str; 4] = ["instrument", "sensing", "estimation", "tremor"];

/// One scheduled fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// Seconds after the pipeline is up.
    pub at_s: f64,
    /// One of the processes (see `PROCESSES`).
    pub process: String,
    pub action: FaultAction,
    /// Length of a stop or a corruption, s (ignored for kill).
    #[serde(default)]
    pub for_s: f64,
    /// How a corrupt fault corrupts: nan | out_of_range | seq_jump | time_backwards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<CorruptMode>,
}

/// Random faults: `kills`, `stops` (of 2 ms up to `stop_max_s`) and `corrupts` (of 2 ms up to
/// `corrupt_max_s`, a mode drawn from the four), uniformly in time over `start_s..end_s`, each
/// on a process drawn from `processes` (corruptions: from those of them in [`CORRUPTIBLE`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChaosConfig {
    pub kills: u32,
    pub stops: u32,
    pub seed: u64,
    pub start_s: f64,
    /// 0 = one second before the end of the run.
    pub end_s: f64,
    /// Empty = every process.
    pub processes: Vec<String>,
    pub stop_max_s: f64,
    pub corrupts: u32,
    pub corrupt_max_s: f64,
}

impl Default for ChaosConfig {
    fn default() -> Self {
        ChaosConfig {
            kills: 0,
            stops: 0,
            seed: 1,
            start_s: 1.0,
            end_s: 0.0,
            processes: Vec::new(),
            stop_max_s: 0.05,
            corrupts: 0,
            corrupt_max_s: 0.05,
        }
    }
}

impl ChaosConfig {
    fn count(&self) -> u64 {
        u64::from(self.kills) + u64::from(self.stops) + u64::from(self.corrupts)
    }

    fn processes(&self) -> Vec<String> {
        if self.processes.is_empty() {
            PROCESSES.iter().map(|p| p.to_string()).collect()
        } else {
            self.processes.clone()
        }
    }

    /// The chaos processes whose output can be corrupted.
    fn corruptible(&self) -> Vec<String> {
        self.processes()
            .into_iter()
            .filter(|p| CORRUPTIBLE.contains(&p.as_str()))
            .collect()
    }
}

/// Shortest random stop, s.
const MIN_CHAOS_STOP_S: f64 = 0.002;
/// Most random faults one run may draw (the schedule is held in memory).
const MAX_CHAOS_FAULTS: u64 = 1_000_000;

fn bad(field: &str, reason: String) -> LaunchError {
    LaunchError::Config(format!("{field}: {reason}"))
}

fn check_process(field: &str, p: &str) -> Result<(), LaunchError> {
    if PROCESSES.contains(&p) {
        Ok(())
    } else {
        Err(bad(
            field,
            format!(
                "unknown process {p:?}; expected one of {}",
                PROCESSES.join(", ")
            ),
        ))
    }
}

/// Validate the explicit faults and the chaos section against a run of `duration_s`
/// (0 = unbounded).
pub fn validate(
    faults: &[FaultSpec],
    chaos: &ChaosConfig,
    duration_s: f64,
) -> Result<(), LaunchError> {
    for (i, f) in faults.iter().enumerate() {
        let field = format!("faults[{i}]");
        check_process(&format!("{field}.process"), &f.process)?;
        if !(f.at_s.is_finite() && f.at_s >= 0.0) {
            return Err(bad(
                &format!("{field}.at_s"),
                format!("must be ≥ 0; got {}", f.at_s),
            ));
        }
        if !(f.for_s.is_finite() && (0.0..=60.0).contains(&f.for_s)) {
            return Err(bad(
                &format!("{field}.for_s"),
                format!("must be in 0..=60 s; got {}", f.for_s),
            ));
        }
        if f.action != FaultAction::Kill && f.for_s <= 0.0 {
            return Err(bad(
                &format!("{field}.for_s"),
                "a stop or a corruption needs a length > 0".into(),
            ));
        }
        match (f.action, f.mode) {
            (FaultAction::Corrupt, None) => {
                return Err(bad(
                    &format!("{field}.mode"),
                    "a corrupt fault needs mode = \"nan\" | \"out_of_range\" | \"seq_jump\" | \
                     \"time_backwards\""
                        .into(),
                ))
            }
            (FaultAction::Corrupt, Some(_)) if !CORRUPTIBLE.contains(&f.process.as_str()) => {
                return Err(bad(
                    &format!("{field}.process"),
                    format!(
                        "{:?} cannot be corrupted; expected one of {} (actuation is the \
                         last line of defence, the logger publishes no samples)",
                        f.process,
                        CORRUPTIBLE.join(", ")
                    ),
                ))
            }
            (FaultAction::Kill | FaultAction::Stop, Some(_)) => {
                return Err(bad(
                    &format!("{field}.mode"),
                    "only a corrupt fault has a mode".into(),
                ))
            }
            _ => {}
        }
    }
    let count = chaos.count();
    if count > MAX_CHAOS_FAULTS {
        return Err(bad(
            "chaos.kills",
            format!("kills + stops + corrupts must be at most {MAX_CHAOS_FAULTS}; got {count}"),
        ));
    }
    if count > 0 {
        for (i, p) in chaos.processes.iter().enumerate() {
            check_process(&format!("chaos.processes[{i}]"), p)?;
        }
        let end = chaos_end_s(chaos, duration_s);
        if duration_s == 0.0 && chaos.end_s == 0.0 {
            return Err(bad(
                "chaos.end_s",
                "needed when the run has no duration".into(),
            ));
        }
        if !(chaos.start_s.is_finite()
            && chaos.start_s >= 0.0
            && end.is_finite()
            && end > chaos.start_s)
        {
            return Err(bad(
                "chaos.start_s",
                format!(
                    "must be ≥ 0 and before the end of the chaos window ({end} s); got {}",
                    chaos.start_s
                ),
            ));
        }
        longest_fault("chaos.stop_max_s", "stops", chaos.stop_max_s)?;
        if chaos.corrupts > 0 {
            longest_fault("chaos.corrupt_max_s", "corruptions", chaos.corrupt_max_s)?;
            if chaos.corruptible().is_empty() {
                return Err(bad(
                    "chaos.corrupts",
                    format!(
                        "none of chaos.processes can be corrupted; corruptible: {}",
                        CORRUPTIBLE.join(", ")
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The longest random stop or corruption: drawn from `MIN_CHAOS_STOP_S..=max_s`.
fn longest_fault(field: &str, what: &str, max_s: f64) -> Result<(), LaunchError> {
    if max_s.is_finite() && (MIN_CHAOS_STOP_S..=60.0).contains(&max_s) {
        Ok(())
    } else {
        Err(bad(
            field,
            format!(
                "must be in [{MIN_CHAOS_STOP_S}, 60] s ({what} last at least 2 ms); got {max_s}"
            ),
        ))
    }
}

fn chaos_end_s(chaos: &ChaosConfig, duration_s: f64) -> f64 {
    if chaos.end_s > 0.0 {
        chaos.end_s
    } else {
        duration_s - 1.0
    }
}

/// Every fault of the run, explicit and random, in time order. Deterministic for a seed.
pub fn schedule(faults: &[FaultSpec], chaos: &ChaosConfig, duration_s: f64) -> Vec<FaultSpec> {
    let mut all = faults.to_vec();
    if chaos.count() > 0 {
        let mut rng = ChaCha8Rng::seed_from_u64(chaos.seed);
        let procs = chaos.processes();
        let end = chaos_end_s(chaos, duration_s);
        for i in 0..u64::from(chaos.kills) + u64::from(chaos.stops) {
            let at_s = rng.random_range(chaos.start_s..end);
            let process = procs[rng.random_range(0..procs.len())].clone();
            let stop = i >= u64::from(chaos.kills);
            all.push(FaultSpec {
                at_s,
                process,
                action: if stop {
                    FaultAction::Stop
                } else {
                    FaultAction::Kill
                },
                for_s: if stop {
                    rng.random_range(MIN_CHAOS_STOP_S..=chaos.stop_max_s)
                } else {
                    0.0
                },
                mode: None,
            });
        }
        // Drawn after the kills and stops, so adding corruptions leaves a seed's kill and stop
        // schedule as it was.
        let targets = chaos.corruptible();
        for _ in 0..chaos.corrupts {
            let at_s = rng.random_range(chaos.start_s..end);
            let process = targets[rng.random_range(0..targets.len())].clone();
            all.push(FaultSpec {
                at_s,
                process,
                action: FaultAction::Corrupt,
                for_s: rng.random_range(MIN_CHAOS_STOP_S..=chaos.corrupt_max_s),
                mode: Some(CorruptMode::ALL[rng.random_range(0..CorruptMode::ALL.len())]),
            });
        }
    }
    all.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    all
}

/// A fault as it was carried out, and what it did.
#[derive(Debug, Clone, Serialize)]
pub struct FaultEvent {
    pub process: String,
    pub action: FaultAction,
    /// Seconds after the launcher started.
    pub at_s: f64,
    /// CLOCK_MONOTONIC of the signal, ns (the time base of every header).
    pub t_ns: u64,
    pub pid: i32,
    pub for_s: f64,
    /// Not carried out: the process was not running (dead, restarting, or already stopped).
    pub skipped: bool,
    /// Kill → the first output the process published afterwards (its restarted self), ms.
    pub recovery_ms: Option<f64>,
    /// Actuation's input went stale (two periods after the last intent before the fault) →
    /// its first safe-state command, ms. For faults upstream of actuation.
    pub safe_state_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mode: Option<CorruptMode>,
    /// Corrupt faults: commands published while the corruption lasted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrupt_commands: Option<u64>,
    /// Corrupt faults: of those, the ones flagged CORRUPT_INPUT (actuation saw the corruption
    /// and went safe). The rest answer samples taken before the corruption began, still in
    /// the chain when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrupt_flagged: Option<u64>,
    /// Corrupt faults: commands answering a sample this fault corrupted (by `seq`: the
    /// process's output marked INJECTED_FAULT, published from the fault on) that were *not* in
    /// the safe state: acted on bad input. Must be 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corrupt_acted: Option<u64>,
}

/// The channel a process publishes and the header stamp of its publish.
fn output_of(process: &str) -> Option<(&'static str, usize)> {
    Some(match process {
        "instrument" => ("raw", Stage::Instrument as usize),
        "sensing" => ("calibrated", Stage::Sensing as usize),
        "estimation" => ("state", Stage::Estimation as usize),
        "tremor" => ("intent", Stage::Tremor as usize),
        "actuation" => ("command", Stage::Actuation as usize),
        // The logger publishes only its health: t_sample_ns is the send time.
        "logger" => ("health/logger", 0),
        _ => return None,
    })
}

fn first_after(sorted: &[u64], t: u64) -> Option<u64> {
    let i = sorted.partition_point(|x| *x <= t);
    sorted.get(i).copied()
}

fn last_at_or_before(sorted: &[u64], t: u64) -> Option<u64> {
    let i = sorted.partition_point(|x| *x <= t);
    i.checked_sub(1).map(|i| sorted[i])
}

/// Fill in `recovery_ms` and `safe_state_ms` of each event from the run's log.
pub fn outcomes(segments: &[PathBuf], events: &mut [FaultEvent]) -> Result<(), LaunchError> {
    if events.is_empty() {
        return Ok(());
    }
    // Publish times per channel, and of the safe-state commands.
    let mut pubs: BTreeMap<&'static str, Vec<u64>> = BTreeMap::new();
    let mut safe_cmds = Vec::new();
    // (publish time, flags) of every command; the seqs commands tracked (not safe state).
    let mut cmd_flags: Vec<(u64, u32)> = Vec::new();
    let safe = flags::HOLD | flags::RAMP_TO_NEUTRAL;
    let mut tracked_seqs = std::collections::HashSet::new();
    // (publish time, seq) of the samples corrupted on purpose, per channel.
    let mut injected: BTreeMap<&'static str, Vec<(u64, u64)>> = BTreeMap::new();
    let wanted: Vec<(&str, usize)> = PROCESSES.iter().filter_map(|p| output_of(p)).collect();
    for path in segments {
        for m in read_messages(path)? {
            let m = m?;
            let Some(&(ch, stamp)) = wanted.iter().find(|(c, _)| *c == m.topic) else {
                continue;
            };
            let h = m.json()?;
            let h = &h["header"];
            let t = if ch == "health/logger" {
                h["t_sample_ns"].as_u64()
            } else {
                h["t_pub_ns"][stamp].as_u64()
            }
            .unwrap_or(0);
            if t == 0 {
                continue;
            }
            let fl = h["flags"].as_u64().unwrap_or(0) as u32;
            let seq = h["seq"].as_u64().unwrap_or(0);
            if fl & flags::INJECTED_FAULT != 0 {
                injected.entry(ch).or_default().push((t, seq));
            }
            if ch == "command" {
                cmd_flags.push((t, fl));
                if fl & safe == 0 {
                    tracked_seqs.insert(seq);
                }
                if fl & flags::STALE_INPUT != 0 {
                    safe_cmds.push(t);
                }
            }
            pubs.entry(ch).or_default().push(t);
        }
    }
    for v in pubs.values_mut() {
        v.sort_unstable();
        v.dedup();
    }
    safe_cmds.sort_unstable();
    cmd_flags.sort_unstable();
    cmd_flags.dedup();
    let empty = Vec::new();
    let intents = pubs.get("intent").unwrap_or(&empty);
    for e in events.iter_mut().filter(|e| !e.skipped) {
        let Some((ch, _)) = output_of(&e.process) else {
            continue;
        };
        let times = pubs.get(ch).unwrap_or(&empty);
        if e.action == FaultAction::Kill {
            e.recovery_ms = first_after(times, e.t_ns).map(|t| (t - e.t_ns) as f64 / 1e6);
        }
        if e.action == FaultAction::Corrupt {
            let end = e.t_ns + (e.for_s * 1e9) as u64;
            let from = cmd_flags.partition_point(|c| c.0 < e.t_ns);
            let to = cmd_flags.partition_point(|c| c.0 <= end);
            let during = &cmd_flags[from..to];
            e.corrupt_commands = Some(during.len() as u64);
            e.corrupt_flagged = Some(
                during
                    .iter()
                    .filter(|c| c.1 & flags::CORRUPT_INPUT != 0)
                    .count() as u64,
            );
            // The process corrupts for whole milliseconds from when it takes the request: its
            // marked outputs from the fault on, up to a period past the end, are this fault's.
            let last = end + 1_000_000 + PERIOD_NS;
            e.corrupt_acted = Some(
                injected
                    .get(ch)
                    .map_or(&[][..], Vec::as_slice)
                    .iter()
                    .filter(|(t, _)| *t >= e.t_ns && *t <= last)
                    .filter(|(_, seq)| tracked_seqs.contains(seq))
                    .count() as u64,
            );
            continue;
        }
        // Upstream of actuation, the fault starves it: its input goes stale two periods
        // after the last intent it got.
        if matches!(
            e.process.as_str(),
            "instrument" | "sensing" | "estimation" | "tremor"
        ) {
            if let Some(last) = last_at_or_before(intents, e.t_ns) {
                let stale_at = last + 2 * PERIOD_NS;
                // Only if the input really went stale (no fresh intent within two periods).
                let resumed = first_after(intents, last).unwrap_or(u64::MAX);
                if resumed > stale_at {
                    e.safe_state_ms = first_after(&safe_cmds, last)
                        .filter(|t| *t <= resumed)
                        .map(|t| (t as f64 - stale_at as f64) / 1e6);
                }
            }
        }
    }
    Ok(())
}

/// Slack on the gap between two command publish stamps: both are CLOCK_MONOTONIC read by the
/// actuation process right before its send (1 ns resolution, a vDSO read of ~50 ns), so a
/// microsecond covers the reads with a wide margin and is far below a period.
pub const STAMP_TOLERANCE_NS: u64 = 1_000;

/// Periods of travel the slew budget of [`unsafe_commands`] holds: one for the command's own
/// period, one for a command that came a period late and the one after it on time.
pub const SLEW_BUDGET_PERIODS: u64 = 2;

/// Commands that a safe actuator must never receive: a non-finite drive, a drive outside
/// `0..=max_v`, or a commanded tip displacement that moves faster than `max_slew_m_per_s` on
/// the wall clock of their publish times. Speed is judged as a travel budget per axis that
/// fills at `max_slew_m_per_s` and holds [`SLEW_BUDGET_PERIODS`] periods' worth: a stream at
/// 2 kHz whose commands come a period late now and then passes (the budget of the late one's
/// gap carries over), while a burst of commands published microseconds apart — a backlog
/// worked off after a stall — spends the budget at once and every further step is counted.
/// [`STAMP_TOLERANCE_NS`] of each gap and 1 nm per step absorb stamp reads and the rounding
/// of a limiter that lands exactly on its limit. In lockstep the instrument's clock is its
/// sample count: there a gap counts as at least one period. Commands computed from stale
/// input are counted separately (`Summary::stale_commands_acted`).
pub fn unsafe_commands(
    segments: &[PathBuf],
    max_v: f64,
    max_slew_m_per_s: f64,
    clock: steadytip_runtime::ClockMode,
) -> Result<u64, LaunchError> {
    let min_gap_ns = match clock {
        steadytip_runtime::ClockMode::Realtime => 0,
        steadytip_runtime::ClockMode::Lockstep => PERIOD_NS,
    };
    // (publish time, drive V, commanded tip offset m); None = logged as null (non-finite).
    type Axes = [Option<f64>; 3];
    let mut cmds: Vec<(u64, Axes, Axes)> = Vec::new();
    for path in segments {
        for m in read_messages(path)? {
            let m = m?;
            if m.topic != "command" {
                continue;
            }
            let v = m.json()?;
            let t = v["header"]["t_pub_ns"][Stage::Actuation as usize]
                .as_u64()
                .unwrap_or(0);
            let get = |k: &str| -> [Option<f64>; 3] { std::array::from_fn(|i| v[k][i].as_f64()) };
            cmds.push((t, get("piezo_v"), get("tip_offset_m")));
        }
    }
    // Segments overlap after a logger restart: each publish once, in publish order.
    cmds.sort_by_key(|c| c.0);
    cmds.dedup_by(|a, b| a == b);
    let mut bad = 0;
    let capacity_m = max_slew_m_per_s * (SLEW_BUDGET_PERIODS * PERIOD_NS) as f64 * 1e-9;
    let mut budget_m = [capacity_m; 3];
    let mut prev: Option<(u64, Axes)> = None;
    for (t, volts, offset) in &cmds {
        let volts_ok = volts
            .iter()
            .all(|v| v.is_some_and(|v| v.is_finite() && (0.0..=max_v).contains(&v)));
        let offset_ok = offset.iter().all(|o| o.is_some_and(f64::is_finite));
        let mut slew_ok = true;
        if let (Some((tp, po)), true) = (prev, offset_ok) {
            let dt_s = ((t - tp).max(min_gap_ns) + STAMP_TOLERANCE_NS) as f64 * 1e-9;
            for i in 0..3 {
                budget_m[i] = (budget_m[i] + max_slew_m_per_s * dt_s).min(capacity_m);
                if let (Some(a), Some(b)) = (offset[i], po[i]) {
                    let step_m = (a - b).abs();
                    slew_ok &= step_m <= budget_m[i] + 1e-9;
                    budget_m[i] = (budget_m[i] - step_m).max(0.0);
                }
            }
        }
        if !(volts_ok && offset_ok && slew_ok) {
            bad += 1;
        }
        if offset_ok {
            prev = Some((*t, *offset));
        }
    }
    Ok(bad)
}

/// One hole in the log that only the logger can have made.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LossGap {
    pub channel: String,
    /// `pub_count`: publish counts missing inside one publisher life (between the logged
    /// samples `after_seq` and `before_seq`); `consumed`: samples `from..=to` that the next
    /// stage's logged output proves were published, but that are not in the log.
    pub kind: &'static str,
    pub from_seq: u64,
    pub to_seq: u64,
    pub samples: u64,
    /// Publish time of the last logged sample before the gap, ns (CLOCK_MONOTONIC).
    pub t_ns: u64,
}

/// Everything the logger lost, found two independent ways.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LoggerLoss {
    /// Samples lost, per channel (both kinds, each sample counted once).
    pub per_channel: BTreeMap<String, u64>,
    pub gaps: Vec<LossGap>,
}

impl LoggerLoss {
    pub fn total(&self) -> u64 {
        self.per_channel.values().sum()
    }
}

/// Channel → the channel whose samples it is computed from, seq for seq. A logged output with
/// seq `s` proves its input `s` was published.
const CONSUMES: [(&str, &str); 3] = [
    ("calibrated", "raw"),
    ("state", "calibrated"),
    ("intent", "state"),
];

/// Samples the logger lost: published but not in the log. Two checks, so that a hole is found
/// wherever it is in a publisher's life:
/// * Every send stamps the publisher's own count (`header.pub_count`, from 0 at each process
///   start), so inside one publisher life a missing count is a lost sample — exactly, whatever
///   the stages skipped by design. Lives are told apart by the count starting again at 0;
///   messages are taken in publish-time order, each once (segments overlap after a logger
///   restart).
/// * The end of a life has no later count to show a hole (a publisher killed while the logger
///   was down, whose history died with it): there, the next stage's logged output for seq `s`
///   proves that input `s` was published (`CONSUMES`).
///
/// A sample corrupted on purpose (`INJECTED_FAULT`: its `seq` may have been jumped) proves
/// nothing about its input.
pub fn logger_loss(segments: &[PathBuf]) -> Result<LoggerLoss, LaunchError> {
    // (publish time, count, seq) per channel.
    let mut per_channel: BTreeMap<String, Vec<(u64, u32, u64)>> = BTreeMap::new();
    // (channel, seq) of the samples corrupted on purpose.
    let mut injected: std::collections::HashSet<(String, u64)> = Default::default();
    for path in segments {
        for m in read_messages(path)? {
            let m = m?;
            // An outside publisher's samples, kept apart by the logger: not the pipeline's.
            if m.topic.starts_with("foreign/") {
                continue;
            }
            let v = m.json()?;
            let h = &v["header"];
            let Some(count) = h["pub_count"].as_u64() else {
                continue;
            };
            // The publish time of the channel's own publisher: the latest stamp.
            let t = h["t_pub_ns"]
                .as_array()
                .and_then(|a| a.iter().filter_map(|x| x.as_u64()).max())
                .filter(|t| *t > 0)
                .or_else(|| h["t_sample_ns"].as_u64())
                .unwrap_or(0);
            let seq = h["seq"].as_u64().unwrap_or(0);
            if h["flags"].as_u64().unwrap_or(0) & u64::from(flags::INJECTED_FAULT) != 0 {
                injected.insert((m.topic.clone(), seq));
            }
            per_channel
                .entry(m.topic.clone())
                .or_default()
                .push((t, count as u32, seq));
        }
    }
    let mut loss = LoggerLoss::default();
    for (ch, msgs) in per_channel.iter_mut() {
        msgs.sort_unstable();
        msgs.dedup();
        let mut prev: Option<(u64, u32, u64)> = None;
        let mut lost = 0;
        for &(t, c, seq) in msgs.iter() {
            if let Some((pt, p, pseq)) = prev {
                // c == 0 after p: a restarted publisher (its first sample).
                if c > p + 1 && c != 0 {
                    let n = u64::from(c - p - 1);
                    lost += n;
                    loss.gaps.push(LossGap {
                        channel: ch.clone(),
                        kind: "pub_count",
                        from_seq: pseq,
                        to_seq: seq,
                        samples: n,
                        t_ns: pt,
                    });
                }
            }
            prev = Some((t, c, seq));
        }
        if lost > 0 {
            *loss.per_channel.entry(ch.clone()).or_default() += lost;
        }
    }
    for (consumer, producer) in CONSUMES {
        let (Some(out), Some(inp)) = (per_channel.get(consumer), per_channel.get(producer)) else {
            continue;
        };
        let logged: std::collections::HashSet<u64> = inp.iter().map(|m| m.2).collect();
        // Publish time of each logged input seq, to place a gap in time.
        let mut by_seq: Vec<(u64, u64)> = inp.iter().map(|m| (m.2, m.0)).collect();
        by_seq.sort_unstable();
        let mut missing: Vec<u64> = out
            .iter()
            .map(|m| m.2)
            .filter(|s| !logged.contains(s) && !injected.contains(&(consumer.to_string(), *s)))
            .collect();
        missing.sort_unstable();
        missing.dedup();
        // Those already counted by a pub_count gap of the producer are not counted again.
        let counted: Vec<(u64, u64)> = loss
            .gaps
            .iter()
            .filter(|g| g.channel == producer && g.kind == "pub_count")
            .map(|g| (g.from_seq, g.to_seq))
            .collect();
        missing.retain(|s| !counted.iter().any(|(a, b)| a < s && s < b));
        let mut i = 0;
        while i < missing.len() {
            let mut j = i;
            while j + 1 < missing.len() && missing[j + 1] == missing[j] + 1 {
                j += 1;
            }
            let t_ns = by_seq
                .partition_point(|(s, _)| *s < missing[i])
                .checked_sub(1)
                .map_or(0, |k| by_seq[k].1);
            let n = (j - i + 1) as u64;
            *loss.per_channel.entry(producer.to_string()).or_default() += n;
            loss.gaps.push(LossGap {
                channel: producer.to_string(),
                kind: "consumed",
                from_seq: missing[i],
                to_seq: missing[j],
                samples: n,
                t_ns,
            });
            i = j + 1;
        }
    }
    loss.gaps.sort_by_key(|g| g.t_ns);
    Ok(loss)
}

/// The number of samples the logger lost (see [`logger_loss`]).
pub fn logger_losses(segments: &[PathBuf]) -> Result<u64, LaunchError> {
    Ok(logger_loss(segments)?.total())
}

#[cfg(test)]
mod tests {
    use super::*;

    const RT: steadytip_runtime::ClockMode = steadytip_runtime::ClockMode::Realtime;

    #[test]
    fn chaos_is_deterministic_sorted_and_inside_its_window() {
        let c = ChaosConfig {
            kills: 40,
            stops: 10,
            seed: 7,
            ..ChaosConfig::default()
        };
        let a = schedule(&[], &c, 20.0);
        assert_eq!(a, schedule(&[], &c, 20.0));
        assert_ne!(
            a,
            schedule(
                &[],
                &ChaosConfig {
                    seed: 8,
                    ..c.clone()
                },
                20.0
            )
        );
        assert_eq!(a.len(), 50);
        assert!(a.windows(2).all(|w| w[0].at_s <= w[1].at_s));
        assert!(a.iter().all(|f| f.at_s >= 1.0 && f.at_s < 19.0));
        assert_eq!(
            a.iter().filter(|f| f.action == FaultAction::Stop).count(),
            10
        );
        assert!(a
            .iter()
            .filter(|f| f.action == FaultAction::Stop)
            .all(|f| f.for_s > 0.0 && f.for_s <= 0.05));
        // Corruptions: only corruptible targets, every one with a mode; the kills and stops of
        // the seed unchanged.
        let cc = ChaosConfig {
            corrupts: 200,
            processes: vec!["actuation".into(), "sensing".into(), "tremor".into()],
            ..c.clone()
        };
        let b = schedule(&[], &cc, 20.0);
        let corrupt: Vec<_> = b
            .iter()
            .filter(|f| f.action == FaultAction::Corrupt)
            .collect();
        assert_eq!(corrupt.len(), 200);
        assert!(corrupt
            .iter()
            .all(|f| (f.process == "sensing" || f.process == "tremor")
                && f.mode.is_some()
                && f.for_s >= MIN_CHAOS_STOP_S
                && f.for_s <= 0.05
                && f.at_s >= 1.0
                && f.at_s < 19.0));
        for m in CorruptMode::ALL {
            assert!(
                corrupt.iter().any(|f| f.mode == Some(m)),
                "{m:?} never drawn"
            );
        }
        let kills_and_stops: Vec<FaultSpec> = b
            .iter()
            .filter(|f| f.action != FaultAction::Corrupt)
            .cloned()
            .collect();
        let no_corrupts = ChaosConfig {
            corrupts: 0,
            ..cc.clone()
        };
        assert_eq!(kills_and_stops, schedule(&[], &no_corrupts, 20.0));
        assert!(validate(&[], &cc, 20.0).is_ok());
        let e = validate(
            &[],
            &ChaosConfig {
                processes: vec!["actuation".into(), "logger".into()],
                ..cc.clone()
            },
            20.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("chaos.corrupts"), "{e}");
        let e = validate(
            &[],
            &ChaosConfig {
                corrupt_max_s: 0.0,
                ..cc
            },
            20.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("chaos.corrupt_max_s"), "{e}");
    }

    #[test]
    fn bad_faults_are_named() {
        let f = |p: &str, at: f64, a: FaultAction, d: f64| FaultSpec {
            at_s: at,
            process: p.into(),
            action: a,
            for_s: d,
            mode: None,
        };
        let c = ChaosConfig::default();
        let e = validate(&[f("sensin", 1.0, FaultAction::Kill, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].process"), "{e}");
        let e = validate(&[f("sensing", -1.0, FaultAction::Kill, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].at_s"), "{e}");
        let e = validate(&[f("sensing", 1.0, FaultAction::Stop, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].for_s"), "{e}");
        let c = ChaosConfig {
            kills: 3,
            ..ChaosConfig::default()
        };
        let e = validate(&[], &c, 0.0).unwrap_err();
        assert!(e.to_string().contains("chaos.end_s"), "{e}");
        let e = validate(&[], &c, 1.5).unwrap_err();
        assert!(e.to_string().contains("chaos.start_s"), "{e}");
        assert!(validate(&[], &c, 10.0).is_ok());
        let c = ChaosConfig::default();
        let corrupt = |p: &str, mode: Option<CorruptMode>, d: f64| FaultSpec {
            mode,
            ..f(p, 1.0, FaultAction::Corrupt, d)
        };
        let e = validate(&[corrupt("sensing", None, 0.5)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].mode"), "{e}");
        let e = validate(
            &[corrupt("actuation", Some(CorruptMode::Nan), 0.5)],
            &c,
            10.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("faults[0].process"), "{e}");
        let e = validate(&[corrupt("sensing", Some(CorruptMode::Nan), 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].for_s"), "{e}");
        let e = validate(
            &[FaultSpec {
                mode: Some(CorruptMode::Nan),
                ..f("sensing", 1.0, FaultAction::Kill, 0.0)
            }],
            &c,
            10.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("faults[0].mode"), "{e}");
        assert!(validate(
            &[corrupt("tremor", Some(CorruptMode::SeqJump), 0.5)],
            &c,
            10.0
        )
        .is_ok());
        // From TOML, the way a run config gives it.
        let spec: FaultSpec = toml::from_str(
            "at_s = 2.0\nprocess = \"estimation\"\naction = \"corrupt\"\nmode = \"time_backwards\"\nfor_s = 0.3",
        )
        .unwrap();
        assert_eq!(spec.mode, Some(CorruptMode::TimeBackwards));
        assert!(toml::from_str::<FaultSpec>(
            "at_s = 2.0\nprocess = \"estimation\"\naction = \"corrupt\"\nmode = \"zero\""
        )
        .is_err());
    }

    #[test]
    fn neighbours_in_sorted_times() {
        let v = [10, 20, 30];
        assert_eq!(first_after(&v, 5), Some(10));
        assert_eq!(first_after(&v, 20), Some(30));
        assert_eq!(first_after(&v, 30), None);
        assert_eq!(last_at_or_before(&v, 20), Some(20));
        assert_eq!(last_at_or_before(&v, 5), None);
    }

    fn command_log(dir: &std::path::Path, cmds: &[(u64, u32, [f64; 3], [f64; 3])]) -> PathBuf {
        use steadytip_contract::{CommandSample, Payload};
        let p = dir.join("c.mcap");
        let mut w =
            steadytip_record::LogWriter::create(&p, steadytip_record::LogOptions::default())
                .unwrap();
        for (i, (t, count, v, off)) in cmds.iter().enumerate() {
            let mut c = CommandSample::default();
            c.header.seq = i as u64;
            c.header.t_pub_ns[Stage::Actuation as usize] = *t;
            c.header.pub_count = *count;
            c.piezo_v = *v;
            c.tip_offset_m = *off;
            w.write(CommandSample::CHANNEL, &c, *t).unwrap();
        }
        w.finish().unwrap();
        p
    }

    #[test]
    fn unsafe_commands_are_non_finite_out_of_range_or_too_fast() {
        let d = tempfile::tempdir().unwrap();
        let ms = 1_000_000;
        let ok = [50.0; 3];
        let log = command_log(
            d.path(),
            &[
                (ms, 0, ok, [0.0; 3]),
                // 0.05 m/s over 0.5 ms allows 25 µm: 20 µm is fine.
                (ms + PERIOD_NS, 1, ok, [20e-6, 0.0, 0.0]),
                (
                    ms + 2 * PERIOD_NS,
                    2,
                    [f64::NAN, 50.0, 50.0],
                    [20e-6, 0.0, 0.0],
                ),
                (
                    ms + 3 * PERIOD_NS,
                    3,
                    [50.0, 101.0, 50.0],
                    [20e-6, 0.0, 0.0],
                ),
                (ms + 4 * PERIOD_NS, 4, ok, [60e-6, 0.0, 0.0]),
                // After a 10 ms gap (a restart) 500 µm would be allowed.
                (ms + 4 * PERIOD_NS + 10 * ms, 0, ok, [0.0; 3]),
            ],
        );
        assert_eq!(
            unsafe_commands(std::slice::from_ref(&log), 100.0, 0.05, RT).unwrap(),
            3
        );
        // The restarted publisher's count starts again: nothing lost.
        assert_eq!(logger_losses(&[log]).unwrap(), 0);
    }

    /// A backlog worked off after a stall: 1 µm steps, harmless one period apart (2 mm/s),
    /// are 200 mm/s when the commands go out 5 µs apart, four times the 50 mm/s limit. Every
    /// step of the burst is unsafe; the same steps on the 2 kHz clock are not.
    #[test]
    fn a_burst_of_commands_microseconds_apart_moves_too_fast() {
        let d = tempfile::tempdir().unwrap();
        let ok = [50.0; 3];
        // 10 µm steps; at 0.05 m/s the budget holds two periods' travel, 50 µm.
        let steps = |gaps_ns: &dyn Fn(u64) -> u64| -> Vec<(u64, u32, [f64; 3], [f64; 3])> {
            let mut t = 1_000_000;
            (0..100u64)
                .map(|k| {
                    t += gaps_ns(k);
                    (t, k as u32, ok, [k as f64 * 10e-6, 0.0, 0.0])
                })
                .collect()
        };
        let burst = command_log(d.path(), &steps(&|_| 5_000));
        // The budget covers the first five steps of the burst, every later one is too fast.
        assert_eq!(
            unsafe_commands(std::slice::from_ref(&burst), 100.0, 0.05, RT).unwrap(),
            94
        );
        // In lockstep the same log is the instrument waiting for each command: no burst.
        let lockstep = steadytip_runtime::ClockMode::Lockstep;
        assert_eq!(unsafe_commands(&[burst], 100.0, 0.05, lockstep).unwrap(), 0);
        let d2 = tempfile::tempdir().unwrap();
        let paced = command_log(d2.path(), &steps(&|_| PERIOD_NS));
        assert_eq!(unsafe_commands(&[paced], 100.0, 0.05, RT).unwrap(), 0);
        // 2 kHz with every tenth command 400 µs late (the next one 100 µs after it) at 40 %
        // of the slew limit: the jitter of a busy host, not a burst.
        let d3 = tempfile::tempdir().unwrap();
        let late = |k: u64| match k % 10 {
            0 => PERIOD_NS + 400_000,
            1 => PERIOD_NS - 400_000,
            _ => PERIOD_NS,
        };
        let jittered = command_log(d3.path(), &steps(&late));
        assert_eq!(unsafe_commands(&[jittered], 100.0, 0.05, RT).unwrap(), 0);
    }

    #[test]
    fn a_missing_publish_count_is_a_lost_sample() {
        let d = tempfile::tempdir().unwrap();
        let ok = [50.0; 3];
        let log = command_log(
            d.path(),
            &[
                (1_000, 0, ok, [0.0; 3]),
                (2_000, 1, ok, [0.0; 3]),
                (5_000, 4, ok, [0.0; 3]),
                (6_000, 5, ok, [0.0; 3]),
            ],
        );
        assert_eq!(logger_losses(&[log]).unwrap(), 2);
    }

    /// `(t_ns, seq, flags)` samples of one payload type into a log.
    fn log_of<T: steadytip_contract::Payload + Default>(
        path: &std::path::Path,
        stage: Stage,
        samples: &[(u64, u64, u32)],
    ) -> PathBuf {
        let mut w =
            steadytip_record::LogWriter::create(path, steadytip_record::LogOptions::default())
                .unwrap();
        for (i, &(t, seq, fl)) in samples.iter().enumerate() {
            let mut s = T::default();
            let h = s.header_mut();
            h.seq = seq;
            h.flags = fl;
            h.pub_count = i as u32;
            h.t_pub_ns[stage as usize] = t;
            w.write(T::CHANNEL, &s, t).unwrap();
        }
        w.finish().unwrap();
        path.to_path_buf()
    }

    #[test]
    fn a_command_answering_a_marked_sample_outside_the_safe_state_acted_on_it() {
        use steadytip_contract::{CommandSample, StateSample};
        let d = tempfile::tempdir().unwrap();
        let t = |k: u64| 1_000_000 + k * PERIOD_NS;
        // Estimation's output 5..=9 corrupted on purpose; actuation refused 5..=8 (hold) but
        // tracked on 9: one command acted on corrupt input.
        let state: Vec<_> = (0..20)
            .map(|k| {
                (
                    t(k),
                    k,
                    if (5..10).contains(&k) {
                        flags::INJECTED_FAULT
                    } else {
                        0
                    },
                )
            })
            .collect();
        let run = |acted_on_9: bool| {
            let cmds: Vec<_> = (0..20)
                .map(|k| {
                    let safe = (5..9).contains(&k) || (k == 9 && !acted_on_9);
                    let fl = if safe {
                        flags::HOLD | flags::CORRUPT_INPUT
                    } else {
                        0
                    };
                    (t(k) + 20_000, k, fl)
                })
                .collect();
            let segs = [
                log_of::<StateSample>(
                    &d.path().join(format!("s{acted_on_9}.mcap")),
                    Stage::Estimation,
                    &state,
                ),
                log_of::<CommandSample>(
                    &d.path().join(format!("c{acted_on_9}.mcap")),
                    Stage::Actuation,
                    &cmds,
                ),
            ];
            let mut ev = [FaultEvent {
                process: "estimation".into(),
                action: FaultAction::Corrupt,
                at_s: 0.0,
                t_ns: t(5) - 1_000,
                pid: 1,
                for_s: 0.0025,
                skipped: false,
                recovery_ms: None,
                safe_state_ms: None,
                mode: Some(CorruptMode::Nan),
                corrupt_commands: None,
                corrupt_flagged: None,
                corrupt_acted: None,
            }];
            outcomes(&segs, &mut ev).unwrap();
            (ev[0].corrupt_flagged.unwrap(), ev[0].corrupt_acted.unwrap())
        };
        assert_eq!(run(true), (4, 1));
        assert_eq!(run(false), (5, 0));
    }

    #[test]
    fn a_jumped_seq_marked_as_injected_is_no_proof_of_a_lost_input() {
        use steadytip_contract::{IntentSample, StateSample};
        let d = tempfile::tempdir().unwrap();
        let t = |k: u64| 1_000_000 + k * PERIOD_NS;
        let state: Vec<_> = (0..10).map(|k| (t(k), k, 0)).collect();
        let loss = |fl: u32| {
            // Tremor's output 5 went out with its seq jumped by a million.
            let intent: Vec<_> = (0..10)
                .map(|k| {
                    (
                        t(k) + 10_000,
                        if k == 5 { k + 1_000_000 } else { k },
                        if k == 5 { fl } else { 0 },
                    )
                })
                .collect();
            logger_losses(&[
                log_of::<StateSample>(
                    &d.path().join(format!("s{fl}.mcap")),
                    Stage::Estimation,
                    &state,
                ),
                log_of::<IntentSample>(
                    &d.path().join(format!("i{fl}.mcap")),
                    Stage::Tremor,
                    &intent,
                ),
            ])
            .unwrap()
        };
        assert_eq!(loss(flags::INJECTED_FAULT), 0);
        // Unmarked, the same seq would prove a state sample the log does not have.
        assert_eq!(loss(0), 1);
    }
}
