//! Samples the logger lost: published by a pipeline process but missing from the log.

use crate::EvalError;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use steadytip_contract::flags;
use steadytip_record::read_messages;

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
pub fn logger_loss(segments: &[PathBuf]) -> Result<LoggerLoss, EvalError> {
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
pub fn logger_losses(segments: &[PathBuf]) -> Result<u64, EvalError> {
    Ok(logger_loss(segments)?.total())
}
