//! The launcher's standby recorder: the samples that iceoryx2 history cannot give back to a
//! restarted logger.
//!
//! A restarted logger takes back each publisher's history (2048 samples ≈ 1 s), but only from
//! publishers that are alive when it subscribes. Measured in the 100-kill soak (seed 7): when
//! a publisher died while the logger was down — or before the logger had written its open
//! chunk — its last 50–175 ms were lost with its history (1431 of 1583 lost samples; the other
//! 152 were health, which keeps no history). The launcher is the one process that is never
//! killed and the first to know of a death (it is the parent), so it keeps the last
//! `RING_NS` of every channel in memory and writes them into a segment of its own
//! (`segment-standby.mcap`) when they are at risk:
//! * a logger death: the last `RING_NS` of every channel (the logger's open chunk, ≤ 100 ms,
//!   and what it had not drained yet), then every sample drained until the restarted logger
//!   has been up for `LOGGER_SETTLE_NS` (by then it holds the history of every live
//!   publisher);
//! * a publisher death: the last `PUBLISHER_TAIL_NS` of that process's own channels (what the
//!   logger had not drained when the dead node's resources were cleaned).
//!
//! It drains before the launcher cleans the dead node's resources. The segments overlap;
//! the merge and the checks take each sample once. Realtime only: in lockstep a subscriber
//! that drains only every few milliseconds would hold the publishers back.

use crate::LaunchError;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use steadytip_contract::*;
use steadytip_record::{LogOptions, LogWriter};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::{Bus, Input, Role};

/// How far back the rings reach: five times the logger's open chunk (100 ms) and drain
/// period (10 ms), for a logger that was also stalled (stops last ≤ 50 ms). Older samples were
/// written by the logger, or are still in a live publisher's history. A logger down longer
/// than the history loses nothing either: the standby writes everything from the logger's
/// death until it is back.
const RING_NS: u64 = 500_000_000;
/// What a publisher death dumps of the dead process's channels.
const PUBLISHER_TAIL_NS: u64 = 200_000_000;
/// How long a restarted logger must have been up before the standby stops covering for it:
/// its history arrives with each publisher's next send (≤ 0.5 ms); 300 ms covers a loaded
/// machine.
const LOGGER_SETTLE_NS: u64 = 300_000_000;

trait Ring {
    fn channel(&self) -> &str;
    /// Take every queued sample; write each to `out` too.
    fn drain(&mut self, now_ns: u64, out: Option<&mut LogWriter>) -> Result<usize, LaunchError>;
    /// Write every sample the ring holds that was received at or after `since_ns`.
    fn dump(&self, since_ns: u64, out: &mut LogWriter) -> Result<u64, LaunchError>;
}

struct Topic<T: Payload> {
    input: Input<T>,
    channel: String,
    /// (receive time, sample), oldest first.
    ring: VecDeque<(u64, T)>,
}

impl<T: Payload> Ring for Topic<T> {
    fn channel(&self) -> &str {
        &self.channel
    }

    fn drain(
        &mut self,
        now_ns: u64,
        mut out: Option<&mut LogWriter>,
    ) -> Result<usize, LaunchError> {
        let mut n = 0;
        while let Some(s) = self.input.recv()? {
            if let Some(w) = out.as_deref_mut() {
                w.write(&self.channel, &s, now_ns)?;
            }
            self.ring.push_back((now_ns, s));
            n += 1;
        }
        while self
            .ring
            .front()
            .is_some_and(|(t, _)| now_ns.saturating_sub(*t) > RING_NS)
        {
            self.ring.pop_front();
        }
        Ok(n)
    }

    fn dump(&self, since_ns: u64, out: &mut LogWriter) -> Result<u64, LaunchError> {
        let mut n = 0;
        for (t, s) in self.ring.iter().filter(|(t, _)| *t >= since_ns) {
            out.write(&self.channel, s, *t)?;
            n += 1;
        }
        Ok(n)
    }
}

fn topic<T: Payload>(bus: &Bus, channel: &str) -> Result<Box<dyn Ring>, LaunchError> {
    Ok(Box::new(Topic::<T> {
        input: bus.input::<T>(channel, Role::Recorder)?,
        channel: channel.to_string(),
        ring: VecDeque::new(),
    }))
}

/// The channels a process publishes.
fn channels_of(process: &str) -> Vec<String> {
    let mut v = match process {
        "instrument" => vec!["raw".to_string(), "truth".to_string()],
        "sensing" => vec!["calibrated".into()],
        "estimation" => vec!["state".into()],
        "tremor" => vec!["intent".into()],
        "actuation" => vec!["command".into()],
        _ => vec![],
    };
    v.push(health_channel(process));
    v
}

pub struct Standby {
    rings: Vec<Box<dyn Ring>>,
    path: PathBuf,
    writer: Option<LogWriter>,
    /// The logger died at this time and has not been back for LOGGER_SETTLE_NS yet: every
    /// drained sample is written.
    logger_down_since_ns: Option<u64>,
    /// When the restarted logger was first heard of (its health).
    logger_back_ns: Option<u64>,
    pub samples_written: u64,
}

impl Standby {
    /// Subscribe to every channel of the pipeline (with the publishers' history).
    pub fn open(bus: &Bus, run_dir: &Path, processes: &[&str]) -> Result<Standby, LaunchError> {
        let mut rings = vec![
            topic::<RawSample>(bus, "raw")?,
            topic::<CalibratedSample>(bus, "calibrated")?,
            topic::<StateSample>(bus, "state")?,
            topic::<IntentSample>(bus, "intent")?,
            topic::<CommandSample>(bus, "command")?,
            topic::<TruthSample>(bus, "truth")?,
        ];
        for p in processes {
            rings.push(topic::<HealthSample>(bus, &health_channel(p))?);
        }
        Ok(Standby {
            rings,
            path: run_dir.join("segment-standby.mcap"),
            writer: None,
            logger_down_since_ns: None,
            logger_back_ns: None,
            samples_written: 0,
        })
    }

    fn writer(&mut self) -> Result<&mut LogWriter, LaunchError> {
        if self.writer.is_none() {
            let options = LogOptions {
                metadata: vec![("segment".into(), self.path.display().to_string())],
                ..LogOptions::default()
            };
            self.writer = Some(LogWriter::create(&self.path, options)?);
        }
        Ok(self.writer.as_mut().expect("just created"))
    }

    /// Take what is queued on every channel (call often: at least every 10 ms).
    pub fn drain(&mut self) -> Result<(), LaunchError> {
        let now = now_ns();
        let covering = self.logger_down_since_ns.is_some();
        if covering {
            self.writer()?;
        }
        let mut logger_heard = false;
        for r in self.rings.iter_mut() {
            let out = if covering { self.writer.as_mut() } else { None };
            let n = r.drain(now, out)?;
            if covering {
                self.samples_written += n as u64;
            }
            logger_heard |= n > 0 && r.channel() == "health/logger";
        }
        if let Some(down) = self.logger_down_since_ns {
            // Health sent by the restarted logger (the dead one sends nothing after `down`).
            if logger_heard && self.logger_back_ns.is_none() && now > down {
                self.logger_back_ns = Some(now);
            }
            if self
                .logger_back_ns
                .is_some_and(|b| now.saturating_sub(b) >= LOGGER_SETTLE_NS)
            {
                self.logger_down_since_ns = None;
                self.logger_back_ns = None;
                if let Some(w) = self.writer.as_mut() {
                    w.flush()?;
                }
            }
        }
        Ok(())
    }

    /// `process` died: keep what only this process's rings still hold. Call before the dead
    /// node's resources are cleaned.
    pub fn on_death(&mut self, process: &str) -> Result<(), LaunchError> {
        self.drain()?;
        let now = now_ns();
        let (wanted, since): (Vec<String>, u64) = if process == "logger" {
            // Everything the logger may not have written, and cover until it is back.
            let first = self.logger_down_since_ns.is_none();
            self.logger_down_since_ns = Some(now);
            self.logger_back_ns = None;
            if !first {
                // Already covering: every sample since the first death is written.
                return Ok(());
            }
            (
                self.rings.iter().map(|r| r.channel().to_string()).collect(),
                now.saturating_sub(RING_NS),
            )
        } else {
            (channels_of(process), now.saturating_sub(PUBLISHER_TAIL_NS))
        };
        self.writer()?;
        let w = self.writer.as_mut().expect("created above");
        for r in self
            .rings
            .iter()
            .filter(|r| wanted.iter().any(|c| c == r.channel()))
        {
            self.samples_written += r.dump(since, w)?;
        }
        w.flush()?;
        Ok(())
    }

    /// Finish the standby segment (if one was needed) and return its path.
    pub fn finish(mut self) -> Result<Option<PathBuf>, LaunchError> {
        self.drain()?;
        match self.writer.take() {
            Some(w) => {
                w.finish()?;
                Ok(Some(self.path))
            }
            None => Ok(None),
        }
    }
}
