//! The commands of `steadytip`, one file per verb. Each command's arguments implement
//! [`Execute`]: `run(self)` does the work and returns an [`Outcome`], which `main` prints in
//! one place (text, or the report as JSON with the global `--json`) and turns into the exit
//! code.

pub mod allan;
pub mod bench;
pub mod calibrate;
pub mod compare;
pub mod contract;
pub mod device_emulator;
pub mod estimate;
pub mod export;
pub mod fit_hysteresis;
pub mod identify;
pub mod inject;
pub mod latency;
pub mod logcheck;
pub mod recover;
pub mod rogue;
pub mod run;
pub mod sim;
pub mod soak;
pub mod summary;

use crate::CliError;
use clap::Subcommand;
use serde::Serialize;
use std::path::PathBuf;

/// What a command produced: the text a person reads, the report a program reads (`--json`),
/// and whether the checks it makes passed (exit code 1 if not).
#[derive(Debug, Default)]
pub struct Outcome {
    pub text: String,
    /// `None`: the command has no report beyond its text (`--json` prints the text).
    pub report: Option<serde_json::Value>,
    pub ok: bool,
    /// Why a check failed, for stderr (the figures are still printed).
    pub failure: Option<String>,
}

impl Outcome {
    /// Text only, checks passed.
    pub fn text(text: String) -> Self {
        Self {
            text,
            ok: true,
            ..Self::default()
        }
    }

    /// A report and its text, checks passed.
    pub fn report(report: &impl Serialize, text: String) -> Self {
        Self {
            text,
            report: Some(serde_json::to_value(report).expect("reports are plain data")),
            ok: true,
            failure: None,
        }
    }

    /// The same outcome, failed unless `ok`.
    pub fn passed(mut self, ok: bool) -> Self {
        self.ok &= ok;
        self
    }

    /// The same outcome, failed for this reason.
    pub fn failed(mut self, why: String) -> Self {
        self.ok = false;
        self.failure = Some(why);
        self
    }
}

/// One command: its arguments, run.
pub trait Execute {
    fn run(self) -> Result<Outcome, CliError>;
}

#[derive(Subcommand)]
pub enum Cmd {
    /// Run the pipeline: the instrument (simulated by default), sensing, estimation, tremor,
    /// actuation and the logger as separate processes on iceoryx2, supervised. Prints a
    /// summary at the end (Ctrl-C ends a run without --duration).
    Run(run::RunArgs),
    /// Make a truncated MCAP log (a killed logger) valid again: every complete chunk is kept.
    Recover(recover::RecoverArgs),
    /// Compare the stage outputs of two logs sample by sample (wall-clock fields ignored).
    /// Exit code 0 only if they are bit-identical.
    Compare(compare::CompareArgs),
    /// Summarise recorded logs (segments of one run are merged): counts, gaps, latency, error,
    /// and the same verdict a live run gives.
    Summary(summary::SummaryArgs),
    /// Overlapping Allan deviation of recorded channels, with fitted noise terms (white noise
    /// N, bias instability B, rate random walk K) and an optional log-log SVG plot.
    Allan(allan::AllanArgs),
    /// Run the orientation Kalman filter (gyro + TRIAD of gravity and magnetic north) offline
    /// on a recorded IMU file; writes `t,qw,qx,qy,qz`.
    Estimate(estimate::EstimateArgs),
    /// Benchmark algorithms on real recordings and on the simulator, beside their anchors.
    Bench {
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
    /// Print the wire contract: every payload's byte layout, for programs outside Rust.
    Contract(contract::ContractArgs),
    /// Make a dataset with the simulated instrument, open loop (no pipeline): a scenario,
    /// every sensor and actuator effect switchable with --set. Writes raw + truth to MCAP.
    Sim(sim::SimArgs),
    /// Write one channel of a log as CSV (header row, one column per field, `t` in s first).
    Export(export::ExportArgs),
    /// Latency per hop and end to end (p50 … max), deadline misses and clock jitter, of a log
    /// or a fresh realtime run (--live); --baseline adds the bare timer and a UDP chain.
    Latency(latency::LatencyArgs),
    /// Check a run's log segments for lost samples: per-channel seq continuity across
    /// segments (overlap counted once), every gap listed. Exit code 1 if anything is missing.
    Logcheck(logcheck::LogcheckArgs),
    /// A realtime run with random kills and stalls of every process; reports recovery
    /// times, unsafe commands, logger losses and crashes. Exit code 1 if any check fails.
    Soak(soak::SoakArgs),
    /// Kill or stall one process of a running pipeline (found by its health channel).
    Inject(inject::InjectArgs),
    /// An outside process that keeps trying to publish full-stroke commands on `command`
    /// (started by `soak --rogue`). Prints `{"pid", "sent"}` on exit.
    #[command(hide = true)]
    Rogue(rogue::RogueArgs),
    /// Identify the piezo hysteresis model (linear, PI, modified PI, rate-dependent PI) from
    /// a drive/displacement record: fit on the first half, report RMSE and max error on the
    /// second, write the model file for the actuation stage.
    FitHysteresis(fit_hysteresis::Args),
    /// Find the residual of a model on validation data, trace it to the effect the model
    /// lacks (delay, rate, hysteresis, saturation, creep, drift, temperature, coupling,
    /// periodic, harmonic, dynamics), add it, report the error before and after each step.
    Identify(identify::IdentifyArgs),
    /// Fit the accelerometer (linear, phenomenological) and magnetometer calibration from a
    /// recorded calibration procedure; prints RMSE per model, writes the sensing stage's
    /// calibration file.
    Calibrate(calibrate::CalibrateArgs),
    /// An instrument front end on the wire protocol (docs/wire-protocol.md) over UDP or a
    /// pseudo-terminal, from the simulator's physics, with its own clock (offset, drift,
    /// jitter) and injected faults (loss, corruption, truncation, wrong version, reordering,
    /// a flood). Point a pipeline with `instrument = "bridge"` at it.
    DeviceEmulator(steadytip_bridge::emulator::EmulatorArgs),
}

impl Execute for Cmd {
    fn run(self) -> Result<Outcome, CliError> {
        match self {
            Cmd::Run(a) => a.run(),
            Cmd::Recover(a) => a.run(),
            Cmd::Compare(a) => a.run(),
            Cmd::Summary(a) => a.run(),
            Cmd::Allan(a) => a.run(),
            Cmd::Estimate(a) => a.run(),
            Cmd::Bench { cmd } => cmd.run(),
            Cmd::Contract(a) => a.run(),
            Cmd::Sim(a) => a.run(),
            Cmd::Export(a) => a.run(),
            Cmd::Latency(a) => a.run(),
            Cmd::Logcheck(a) => a.run(),
            Cmd::Soak(a) => a.run(),
            Cmd::Inject(a) => a.run(),
            Cmd::Rogue(a) => a.run(),
            Cmd::FitHysteresis(a) => a.run(),
            Cmd::Identify(a) => a.run(),
            Cmd::Calibrate(a) => a.run(),
            Cmd::DeviceEmulator(a) => a.run(),
        }
    }
}

/// Warn on stderr about every input file that ends without its footer (a killed writer, a
/// cut copy): what follows was read up to its last complete chunk.
pub fn warn_truncated(command: &str, files: &[PathBuf]) {
    for f in files {
        let Ok(mut r) = steadytip_record::read_messages(f) else {
            continue;
        };
        let n = r.by_ref().filter(|m| m.is_ok()).count();
        let st = r.status();
        if !st.complete {
            eprintln!(
                "steadytip {command}: warning: {} is truncated ({} of {} bytes unreadable, \
                 {n} messages read up to the last complete chunk){}",
                f.display(),
                st.unusable_bytes,
                st.file_len,
                st.problems
                    .first()
                    .map_or(String::new(), |p| format!(": {p}"))
            );
        }
    }
}
