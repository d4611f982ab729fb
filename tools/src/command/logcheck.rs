//! `steadytip logcheck`: is anything missing from the log of a run? Per channel `seq`
//! continuity across every segment given (a restarted logger's overlap is counted once), every
//! gap listed, and each segment's span, so a loss can be traced to the segment boundary (or the
//! stall) where it happened.

use super::{Execute, Outcome};
use crate::CliError;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;
use steadytip_record::{read_messages, SeqTracker, TopicStats};

#[derive(clap::Args)]
pub struct LogcheckArgs {
    /// Log files (MCAP segments of one run, any order).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Also check the health channels (each process numbers its own; a restart starts again).
    #[arg(long)]
    pub health: bool,
    /// Judge only what the logger lost (holes in a publisher's own `pub_count`, and samples
    /// the next stage's logged output proves were published): the `seq` gaps that restarted
    /// stages leave by design (a killed stage's samples were never published) are still
    /// listed, but do not fail the check. What `steadytip soak` counts.
    #[arg(long)]
    pub logger: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct SegmentSpan {
    pub file: String,
    pub messages: u64,
    /// Lowest and highest `raw` seq in the segment (None: no raw samples).
    pub raw_seq: Option<(u64, u64)>,
    /// False: the segment ends without a valid footer (its logger was killed, or the file was
    /// cut); every whole chunk was still read.
    pub complete: bool,
    /// Bytes at the end that could not be read (the torn tail).
    pub unusable_bytes: u64,
    /// Samples an outside publisher sent, recorded apart (`foreign/<channel>`).
    pub foreign: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LogcheckReport {
    pub channels: BTreeMap<String, TopicStats>,
    /// Every missing range `(channel, from_seq, to_seq)`, inclusive.
    pub gaps: Vec<(String, u64, u64)>,
    pub missing_samples: u64,
    pub segments: Vec<SegmentSpan>,
    /// Samples published but not in the log, per channel, and every such hole.
    pub logger_lost: u64,
    pub logger_loss: steadytip_evaluate::loss::LoggerLoss,
    /// What makes a file unfit as a whole record: truncated, or no messages at all.
    pub problems: Vec<String>,
    /// No channel has a gap (`--logger`: the logger lost nothing), and every file is whole
    /// and holds messages.
    pub ok: bool,
}

fn check(a: &LogcheckArgs) -> Result<LogcheckReport, CliError> {
    let mut seq = SeqTracker::new();
    let mut segments = Vec::new();
    let mut problems = Vec::new();
    for f in &a.files {
        let mut reader = read_messages(f)?;
        let mut span = SegmentSpan {
            file: f.display().to_string(),
            messages: 0,
            raw_seq: None,
            complete: false,
            unusable_bytes: 0,
            foreign: 0,
        };
        for m in reader.by_ref() {
            let m = m?;
            if m.topic.starts_with("health/") && !a.health {
                span.messages += 1;
                continue;
            }
            if m.topic.starts_with("foreign/") {
                span.messages += 1;
                span.foreign += 1;
                continue;
            }
            // The MCAP sequence is header.seq truncated to u32; the header has all of it.
            let s = m.json()?["header"]["seq"].as_u64().unwrap_or(m.seq as u64);
            seq.observe(&m.topic, s);
            span.messages += 1;
            if m.topic == "raw" {
                span.raw_seq = Some(match span.raw_seq {
                    Some((lo, hi)) => (lo.min(s), hi.max(s)),
                    None => (s, s),
                });
            }
        }
        span.complete = reader.complete();
        span.unusable_bytes = reader.unusable_bytes();
        if span.messages == 0 {
            problems.push(format!(
                "{}: no messages ({} bytes{}): a header-only or empty log",
                span.file,
                reader.status().file_len,
                if span.complete { "" } else { ", no footer" }
            ));
        } else if !span.complete {
            problems.push(format!(
                "{}: truncated: no footer, {} bytes at the end unreadable (read up to the last \
                 complete chunk; `steadytip recover` makes it whole)",
                span.file, span.unusable_bytes
            ));
        }
        segments.push(span);
    }
    let gaps = seq.gaps();
    let logger_loss = steadytip_evaluate::loss::logger_loss(&a.files)?;
    let logger_lost = logger_loss.total();
    let whole = problems.is_empty();
    Ok(LogcheckReport {
        missing_samples: seq.total_gaps(),
        ok: whole
            && if a.logger {
                logger_lost == 0
            } else {
                gaps.is_empty() && logger_lost == 0
            },
        problems,
        logger_lost,
        logger_loss,
        channels: seq.summary(),
        gaps,
        segments,
    })
}

impl LogcheckReport {
    pub fn table(&self) -> String {
        let mut s = String::new();
        for seg in &self.segments {
            s += &format!(
                "segment {}: {} messages, raw seq {}{}\n",
                seg.file,
                seg.messages,
                seg.raw_seq
                    .map_or("none".to_string(), |(a, b)| format!("{a}..={b}")),
                if seg.complete {
                    ""
                } else {
                    " (truncated: recovered up to the last chunk)"
                }
            );
        }
        for (ch, t) in &self.channels {
            s += &format!(
                "{ch:<18} seq {}..={}  samples {}  missing {}  duplicates {}\n",
                t.first_seq, t.last_seq, t.samples, t.gaps, t.duplicates
            );
        }
        for (ch, a, b) in &self.gaps {
            s += &format!("GAP {ch}: seq {a}..={b} ({} samples)\n", b - a + 1);
        }
        for g in &self.logger_loss.gaps {
            s += &format!(
                "LOST BY THE LOGGER {}: {} samples ({}, seq {}..{}, at {} ns)\n",
                g.channel, g.samples, g.kind, g.from_seq, g.to_seq, g.t_ns
            );
        }
        let foreign: u64 = self.segments.iter().map(|g| g.foreign).sum();
        if foreign > 0 {
            s += &format!("FOREIGN: {foreign} samples from outside publishers (foreign/*)\n");
        }
        s += &format!("logger lost {} samples\n", self.logger_lost);
        for p in &self.problems {
            s += &format!("BAD FILE {p}\n");
        }
        s += if self.ok {
            "OK\n"
        } else if !self.problems.is_empty() {
            "NOT A WHOLE LOG\n"
        } else {
            "GAPS FOUND\n"
        };
        s
    }
}

impl Execute for LogcheckArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = check(&self)?;
        Ok(Outcome::report(&r, r.table()).passed(r.ok))
    }
}
