//! `steadytip rogue` (hidden): an outside process that tries to drive the actuators. It
//! retries taking a publisher on `command` every millisecond (so it grabs a slot the moment
//! one is free, e.g. while actuation restarts), then sends full-stroke commands (99 V on every
//! axis) at about 2 kHz until its time is up or it is asked to stop (SIGTERM/SIGINT). On exit
//! it prints `{"pid": …, "sent": …}`. The soak runs it to prove that none of its commands
//! reaches the instrument.

use super::{Execute, Outcome};
use crate::CliError;
use std::time::{Duration, Instant};
use steadytip_contract::{CommandSample, Payload, Stage, PERIOD_NS};
use steadytip_runtime::{clock::now_ns, signals, Bus, ClockMode, Output};

#[derive(clap::Args)]
pub struct RogueArgs {
    /// The pipeline instance to attack.
    #[arg(long)]
    pub instance: String,
    /// Seconds to keep trying (default: until SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// Drive voltage of every axis: above the manipulator's range (full stroke at 100 V in the
/// default config is 12.5 µm; any drive the instrument took would show in its truth).
const ROGUE_V: f64 = 99.0;
/// How often a failed publisher creation is tried again.
const RETRY: Duration = Duration::from_millis(1);

impl Execute for RogueArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = &self;
        signals::install();
        let end = a
            .duration
            .map(|d| Instant::now() + Duration::from_secs_f64(d));
        let bus = Bus::open(&a.instance, "rogue", ClockMode::Realtime)
            .map_err(|e| CliError::Io(format!("rogue: open the bus of {}: {e}", a.instance)))?;
        let mut out: Option<Output<CommandSample>> = None;
        let mut sent: u64 = 0;
        let mut cmd = CommandSample {
            piezo_v: [ROGUE_V; 3],
            ..CommandSample::default()
        };
        let mut next_ns = now_ns();
        while !signals::requested() && end.is_none_or(|e| Instant::now() < e) {
            let Some(o) = out.as_ref() else {
                out = bus.output::<CommandSample>(CommandSample::CHANNEL).ok();
                if out.is_none() {
                    std::thread::sleep(RETRY);
                }
                continue;
            };
            let now = now_ns();
            cmd.header.seq = sent;
            cmd.header.t_sample_ns = now;
            cmd.header.stamp(Stage::Actuation, now);
            if o.send(&cmd).is_ok() {
                sent += 1;
            } else {
                // The channel went away (the pipeline stopped) or refused the send: start over.
                out = None;
                continue;
            }
            next_ns += PERIOD_NS;
            let now = now_ns();
            if next_ns > now {
                std::thread::sleep(Duration::from_nanos(next_ns - now));
            } else {
                next_ns = now;
            }
        }
        let report = serde_json::json!({ "pid": std::process::id(), "sent": sent });
        Ok(Outcome::report(&report, format!("{report}\n")))
    }
}
