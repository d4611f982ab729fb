//! What each injected fault did, read from the run's log: how long a killed process took to
//! publish again, how long actuation took to reach its safe state, and for a corruption how
//! many commands saw it and whether any acted on it.

use crate::EvalError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use steadytip_contract::{flags, Stage, PERIOD_NS, PROCESSES};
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
pub fn outcomes(segments: &[PathBuf], events: &mut [FaultEvent]) -> Result<(), EvalError> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbours_in_sorted_times() {
        let v = [10, 20, 30];
        assert_eq!(first_after(&v, 5), Some(10));
        assert_eq!(first_after(&v, 20), Some(30));
        assert_eq!(first_after(&v, 30), None);
        assert_eq!(last_at_or_before(&v, 20), Some(20));
        assert_eq!(last_at_or_before(&v, 5), None);
    }
}
