//! `steadytip run`: the pipeline, supervised (or in one process), and its summary.

use super::{Execute, Outcome};
use crate::CliError;
use std::path::PathBuf;
use steadytip_launcher::supervise::{self, LaunchOptions};
use steadytip_launcher::{inprocess, RunConfig};
use steadytip_runtime::ClockMode;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Run configuration (TOML). Default: built-in defaults (simulated instrument).
    #[arg(long)]
    pub config: Option<String>,
    /// Seconds to run (overrides run.duration_s). Default: until Ctrl-C.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Clock mode (overrides run.clock): realtime = 2 kHz wall clock; lockstep = as fast as
    /// possible, each sample waits for the previous command, deterministic.
    #[arg(long, value_enum)]
    pub clock: Option<ClockMode>,
    /// Keep the log of every channel here (MCAP).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write the summary as JSON here.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Instance name: prefixes every service (overrides run.instance).
    #[arg(long)]
    pub instance: Option<String>,
    /// Run the same stages in this one process, no IPC (needs --duration and --record).
    #[arg(long)]
    pub in_process: bool,
    /// Folder of the service binaries. Default: next to this executable.
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Do not print process events.
    #[arg(long, short)]
    pub quiet: bool,
}

impl Execute for RunArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        let mut cfg = RunConfig::load(a.config.as_deref())?;
        if let Some(d) = a.duration {
            cfg.run.duration_s = d;
        }
        if let Some(c) = a.clock {
            cfg.run.clock = c;
        }
        if let Some(i) = a.instance {
            cfg.run.instance = i;
        }
        cfg.validate()?;
        let s = if a.in_process {
            let rec = a
                .record
                .ok_or_else(|| CliError::Usage("--in-process needs --record FILE.mcap".into()))?;
            inprocess::run(&cfg, &rec)?
        } else {
            supervise::run(LaunchOptions {
                config: cfg,
                record: a.record,
                bin_dir: a.bin_dir.unwrap_or_else(supervise::default_bin_dir),
                verbose: !a.quiet,
            })?
        };
        if let Some(p) = a.summary_json {
            let text = serde_json::to_string_pretty(&s).expect("the summary is plain data");
            std::fs::write(&p, text + "\n")
                .map_err(|e| CliError::Io(format!("write {}: {e}", p.display())))?;
        }
        if !s.degraded.is_empty() {
            eprintln!("steadytip run: the run degraded:");
            for d in &s.degraded {
                eprintln!("  - {d}");
            }
        }
        let ok = s.failure.is_none() && s.degraded.is_empty();
        Ok(Outcome::report(&s, s.table()).passed(ok))
    }
}
