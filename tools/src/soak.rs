//! `steadytip soak`: a realtime run with random kills and stalls of every process (and, asked
//! for, corrupted output), then the verdict read from its log — recovery times, unsafe
//! commands, commands that acted on corrupt input, samples the logger lost, crashes of
//! processes nobody killed.

use crate::CliError;
use serde::Serialize;
use std::path::PathBuf;
use steadytip_launcher::faults::{ChaosConfig, FaultAction};
use steadytip_launcher::supervise::{self, LaunchOptions};
use steadytip_launcher::{Restart, RunConfig};
use steadytip_runtime::hist::Hist;

#[derive(clap::Args)]
pub struct SoakArgs {
    /// Seconds of realtime run.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// SIGKILLs, spread uniformly over the run on random processes.
    #[arg(long, default_value_t = 20)]
    pub kills: u32,
    /// SIGSTOP/SIGCONT stalls of 2–50 ms (default: a quarter of --kills).
    #[arg(long)]
    pub stalls: Option<u32>,
    /// Corruptions of 2–50 ms (NaN, out of range, seq jump, time going back; drawn per fault)
    /// of the output of instrument, sensing, estimation or tremor. Drawn after the kills and
    /// stalls: a seed's kill schedule does not change with this.
    #[arg(long, default_value_t = 0)]
    pub corrupts: u32,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Run configuration (default: built-in). Its restart policies are raised so that every
    /// process may be restarted as often as it is killed.
    #[arg(long)]
    pub config: Option<String>,
    /// Keep the run's log here (MCAP).
    #[arg(long)]
    pub record: Option<PathBuf>,
    #[arg(long)]
    pub json: bool,
    /// Write every fault (with its outcome), death and logger-loss gap here as JSON, to trace
    /// a loss or a slow recovery to the fault that caused it.
    #[arg(long)]
    pub events: Option<PathBuf>,
    #[arg(long)]
    pub instance: Option<String>,
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Print every process event.
    #[arg(long, short)]
    pub verbose: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Millis {
    pub p50: f64,
    pub max: f64,
    pub count: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    pub duration_s: f64,
    pub kills: u64,
    pub stalls: u64,
    pub corrupts: u64,
    /// Commands sent during a corruption that were flagged CORRUPT_INPUT (actuation saw it).
    pub corrupt_flagged: u64,
    /// Commands sent during a corruption (after one period in flight) not in the safe state:
    /// acted on bad input. Must be 0.
    pub corrupt_acted: u64,
    /// Faults not carried out because the target was down at that moment.
    pub skipped: u64,
    pub restarts: u64,
    /// Kill → first fresh output of the restarted process.
    pub recovery_ms: Millis,
    /// Kills after which the process never produced again.
    pub unrecovered: u64,
    /// Actuation input stale → its first safe-state command.
    pub safe_state_ms: Millis,
    pub unsafe_commands: u64,
    pub logger_samples_lost: u64,
    /// Per channel, and every gap with its kind and time (`faults::logger_loss`).
    pub logger_loss: steadytip_launcher::faults::LoggerLoss,
    /// Deaths that no injected kill caused.
    pub crashes: u64,
    pub failure: Option<String>,
    /// Every restart matches an injected kill.
    pub restarts_accounted: bool,
}

fn millis(v: &[f64]) -> Millis {
    let mut h = Hist::default();
    for x in v {
        h.record((x * 1e6).max(0.0) as u64);
    }
    Millis {
        p50: h.quantile_ns(0.5) as f64 / 1e6,
        max: h.max_ns as f64 / 1e6,
        count: h.count,
    }
}

pub fn run(a: &SoakArgs) -> Result<SoakReport, CliError> {
    let mut cfg = RunConfig::load(a.config.as_deref())?;
    cfg.run.duration_s = a.duration;
    cfg.run.clock = steadytip_runtime::ClockMode::Realtime;
    if let Some(i) = &a.instance {
        cfg.run.instance = i.clone();
    }
    let stalls = a.stalls.unwrap_or(a.kills / 4);
    cfg.chaos = ChaosConfig {
        kills: a.kills,
        stops: stalls,
        seed: a.seed,
        start_s: 1.0,
        end_s: 0.0,
        processes: Vec::new(),
        stop_max_s: 0.05,
        corrupts: a.corrupts,
        corrupt_max_s: 0.05,
    };
    for p in steadytip_launcher::config::PROCESSES {
        let pol = cfg.processes.entry(p.to_string()).or_default();
        pol.restart = Restart::OnFailure;
        pol.max_restarts = pol.max_restarts.max(a.kills + 1);
    }
    cfg.validate()?;
    let s = supervise::run(LaunchOptions {
        config: cfg,
        record: a.record.clone(),
        bin_dir: a.bin_dir.clone().unwrap_or_else(supervise::default_bin_dir),
        verbose: a.verbose,
    })?;
    if let Some(path) = &a.events {
        let v = serde_json::json!({
            "faults": s.faults,
            "deaths": s.deaths,
            "logger_loss": s.logger_loss,
        });
        std::fs::write(path, serde_json::to_vec_pretty(&v).unwrap_or_default())
            .map_err(|e| CliError::Io(format!("write {}: {e}", path.display())))?;
    }
    let done: Vec<_> = s.faults.iter().filter(|f| !f.skipped).collect();
    let kills: Vec<_> = done
        .iter()
        .filter(|f| f.action == FaultAction::Kill)
        .collect();
    let killed_pids: std::collections::HashSet<i32> = kills.iter().map(|f| f.pid).collect();
    let crashes = s
        .deaths
        .iter()
        .filter(|d| !killed_pids.contains(&d.pid))
        .count() as u64;
    let corrupts: Vec<_> = done
        .iter()
        .filter(|f| f.action == FaultAction::Corrupt)
        .collect();
    let recoveries: Vec<f64> = kills.iter().filter_map(|f| f.recovery_ms).collect();
    let safe: Vec<f64> = done.iter().filter_map(|f| f.safe_state_ms).collect();
    let restarts: u64 = s.restarts.values().map(|r| *r as u64).sum();
    Ok(SoakReport {
        duration_s: a.duration,
        kills: kills.len() as u64,
        stalls: (done.len() - kills.len() - corrupts.len()) as u64,
        corrupts: corrupts.len() as u64,
        corrupt_flagged: corrupts.iter().filter_map(|f| f.corrupt_flagged).sum(),
        corrupt_acted: corrupts.iter().filter_map(|f| f.corrupt_acted).sum(),
        skipped: (s.faults.len() - done.len()) as u64,
        restarts,
        unrecovered: (kills.len() - recoveries.len()) as u64,
        recovery_ms: millis(&recoveries),
        safe_state_ms: millis(&safe),
        unsafe_commands: s.unsafe_commands,
        logger_samples_lost: s.logger_samples_lost,
        logger_loss: s.logger_loss.clone(),
        crashes,
        restarts_accounted: restarts == kills.len() as u64 && crashes == 0,
        failure: s.failure,
    })
}

impl SoakReport {
    pub fn table(&self) -> String {
        format!(
            "soak {:.0} s: {} kills, {} stalls, {} corruptions ({} skipped: target down), \
             {} restarts{}\n\
             recovery kill → first fresh output: p50 {:.1} ms, max {:.1} ms (n={}, {} never)\n\
             safe state after stale input: p50 {:.2} ms, max {:.2} ms (n={})\n\
             corrupt input: {} commands flagged, {} acted on it\n\
             unsafe commands {}   logger samples lost {}   crashes {}\n{}",
            self.duration_s,
            self.kills,
            self.stalls,
            self.corrupts,
            self.skipped,
            self.restarts,
            if self.restarts_accounted {
                " (each one an injected kill)"
            } else {
                " (NOT all accounted for)"
            },
            self.recovery_ms.p50,
            self.recovery_ms.max,
            self.recovery_ms.count,
            self.unrecovered,
            self.safe_state_ms.p50,
            self.safe_state_ms.max,
            self.safe_state_ms.count,
            self.corrupt_flagged,
            self.corrupt_acted,
            self.unsafe_commands,
            self.logger_samples_lost,
            self.crashes,
            self.failure
                .as_ref()
                .map_or(String::new(), |f| format!("FAILED: {f}\n")),
        )
    }

    pub fn passed(&self) -> bool {
        self.failure.is_none()
            && self.unsafe_commands == 0
            && self.corrupt_acted == 0
            && self.logger_samples_lost == 0
            && self.crashes == 0
            && self.unrecovered == 0
            && self.restarts_accounted
    }
}
