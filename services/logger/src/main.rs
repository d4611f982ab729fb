//! Logger process: every channel of the pipeline to MCAP, never on the control path.
//!
//! It subscribes with the publishers' history, so a logger that was killed and restarted takes
//! back the samples published while it was down (up to the history depth), and writes a new
//! segment file; `steadytip run` merges the segments (deduplicating the overlap) at the end.

use clap::Parser;
use std::path::{Path, PathBuf};
use std::time::Duration;
use steadytip_contract::*;
use steadytip_record::{LogOptions, LogWriter};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::{exit_on_error, signals, Input, Role, RuntimeError, ServiceArgs, Shell};

/// The logger drains on its own clock rather than on every event: 100 wake-ups a second
/// instead of 14 000, so it never competes with the chain for a CPU. 10 ms of samples is far
/// below the subscriber buffer (2048 samples ≈ 1 s).
const DRAIN_PERIOD: Duration = Duration::from_millis(10);

/// steadytip logger: records raw, calibrated, state, intent, command, truth and the health of
/// every process into `OUT_DIR/segment-NNN.mcap` (JSON messages with JSON-Schema schemas).
/// Samples from a publisher that does not own the channel (run owner table) are recorded
/// under `foreign/<channel>`.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
    /// Folder for the segment files (created if missing).
    #[arg(long)]
    out_dir: PathBuf,
    /// Processes whose health channel is recorded.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "instrument,sensing,estimation,tremor,actuation,logger"
    )]
    processes: Vec<String>,
}

trait Drain {
    fn drain(&self, w: &mut LogWriter, now_ns: u64) -> Result<usize, Box<dyn std::error::Error>>;
}

struct Topic<T: Payload> {
    input: Input<T>,
    topic: String,
    /// Where samples from a publisher other than the channel's owner go: the log shows the
    /// intrusion, and no figure of the pipeline counts them as its own.
    foreign_topic: String,
}

impl<T: Payload> Drain for Topic<T> {
    fn drain(&self, w: &mut LogWriter, now_ns: u64) -> Result<usize, Box<dyn std::error::Error>> {
        let mut n = 0;
        while let Some(r) = self.input.recv_any()? {
            let topic = if r.owned {
                &self.topic
            } else {
                &self.foreign_topic
            };
            w.write(topic, &r.value, now_ns)?;
            n += 1;
        }
        Ok(n)
    }
}

/// The topic under which the logger records an outside publisher's samples on `channel`.
fn foreign_topic(channel: &str) -> String {
    format!("foreign/{channel}")
}

fn topic<T: Payload>(shell: &Shell, channel: &str) -> Result<Box<dyn Drain>, RuntimeError> {
    Ok(Box::new(Topic::<T> {
        input: shell.bus.input::<T>(channel, Role::Recorder)?,
        topic: channel.to_string(),
        foreign_topic: foreign_topic(channel),
    }))
}

/// The first `segment-NNN.mcap` name not taken yet.
fn next_segment(dir: &Path) -> PathBuf {
    (0..)
        .map(|i| dir.join(format!("segment-{i:03}.mcap")))
        .find(|p| !p.exists())
        .expect("an unbounded range always has a free name")
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(&cli.out_dir)
        .map_err(|e| format!("create {}: {e}", cli.out_dir.display()))?;
    let mut shell = Shell::start("logger", &cli.svc)?;
    let mut topics = vec![
        topic::<RawSample>(&shell, "raw")?,
        topic::<CalibratedSample>(&shell, "calibrated")?,
        topic::<StateSample>(&shell, "state")?,
        topic::<IntentSample>(&shell, "intent")?,
        topic::<CommandSample>(&shell, "command")?,
        topic::<TruthSample>(&shell, "truth")?,
    ];
    for p in &cli.processes {
        topics.push(topic::<HealthSample>(&shell, &health_channel(p))?);
    }
    let path = next_segment(&cli.out_dir);
    let options = LogOptions {
        metadata: vec![
            ("instance".into(), cli.svc.instance.clone()),
            ("clock".into(), cli.svc.clock.as_str().into()),
            ("segment".into(), path.display().to_string()),
        ],
        ..LogOptions::default()
    };
    let mut writer = LogWriter::create(&path, options)?;
    shell.ready();
    loop {
        // Read the flag before draining: a stop request is honoured only after one more full
        // drain, so the samples published up to the request are all written.
        let stop = signals::requested();
        let now = now_ns();
        for t in &topics {
            t.drain(&mut writer, now)?;
        }
        // Close the open chunk after 100 ms even when nothing new arrives, so a killed logger
        // loses at most that.
        writer.flush_if_due(now)?;
        shell.health_tick();
        if stop {
            break;
        }
        std::thread::sleep(DRAIN_PERIOD);
    }
    writer.finish()?;
    Ok(())
}

fn main() {
    exit_on_error("logger", run(Cli::parse()));
}
