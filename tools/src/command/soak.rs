//! `steadytip soak`: a realtime run with random kills and stalls of every process (and, asked
//! for, corrupted output), then the verdict read from its log — recovery times, unsafe
//! commands, commands that acted on corrupt input, samples the logger lost, crashes of
//! processes nobody killed.

use super::{Execute, Outcome};
use crate::CliError;
use serde::Serialize;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use steadytip_contract::PERIOD_NS;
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
    /// CPU-bound processes running for the whole soak: the first pinned to the chain's CPU
    /// (`run.chain_cpu`), the others to the other CPUs in turn.
    #[arg(long, default_value_t = 0)]
    pub load: u32,
    /// Run an outside process (`steadytip rogue`) that keeps trying to publish full-stroke
    /// commands on `command` from the moment the pipeline is up.
    #[arg(long)]
    pub rogue: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Millis {
    pub p50: f64,
    pub p90: f64,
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
    /// Per channel, and every gap with its kind and time (`steadytip_evaluate::loss::logger_loss`).
    pub logger_loss: steadytip_evaluate::loss::LoggerLoss,
    /// Deaths that no injected kill caused.
    pub crashes: u64,
    pub failure: Option<String>,
    /// Every restart matches an injected kill.
    pub restarts_accounted: bool,
    /// Tracking commands computed from input older than two periods. Must be 0.
    pub stale_commands_acted: u64,
    /// Commands the instrument's own motion limit had to cut. Must be 0.
    pub motion_limit_violations: u64,
    /// Instrument periods driven by a command from a process this run did not start as
    /// actuation. Must be 0.
    pub rogue_commands_applied: u64,
    /// Outside samples the pipeline's processes dropped (their health counters).
    pub rogue_commands_rejected: u64,
    /// Commands the rogue sent (`--rogue`; none: it never got a publisher, and the soak saw
    /// nothing of what it was asked to test).
    pub rogue_sent: Option<u64>,
    /// Processes of this instance still alive after the run ended. Must be 0.
    pub orphans: u64,
    /// The instrument's worst lateness behind its real-time schedule, s.
    pub fell_behind_s: f64,
    /// The most the run config allows (`run.max_behind_periods`), s.
    pub max_behind_s: f64,
    /// CPU-bound load processes run during the soak.
    pub load: u32,
    /// The run's own verdict (`Summary::degraded`); an outside process's rejected samples are
    /// expected with `--rogue`.
    pub degraded: Vec<String>,
}

fn millis(v: &[f64]) -> Millis {
    let mut h = Hist::default();
    for x in v {
        h.record((x * 1e6).max(0.0) as u64);
    }
    Millis {
        p50: h.quantile_ns(0.5) as f64 / 1e6,
        p90: h.quantile_ns(0.9) as f64 / 1e6,
        max: h.max_ns as f64 / 1e6,
        count: h.count,
    }
}

fn soak(a: &SoakArgs) -> Result<SoakReport, CliError> {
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
    for p in steadytip_contract::PROCESSES {
        let pol = cfg.processes.entry(p.to_string()).or_default();
        pol.restart = Restart::OnFailure;
        pol.max_restarts = pol.max_restarts.max(a.kills + 1);
    }
    cfg.validate()?;
    let instance = cfg.run.instance.clone();
    let max_behind_s = cfg.run.max_behind_periods as f64 * PERIOD_NS as f64 * 1e-9;
    // Dropped on every way out of this function: the load and the rogue never outlive it.
    let load = Load::start(a.load, cfg.run.chain_cpu)?;
    let rogue = if a.rogue {
        Some(Rogue::start_when_up(&instance, a.duration + 30.0)?)
    } else {
        None
    };
    let result = supervise::run(LaunchOptions {
        config: cfg,
        record: a.record.clone(),
        bin_dir: a.bin_dir.clone().unwrap_or_else(supervise::default_bin_dir),
        verbose: a.verbose,
    });
    let rogue_sent = rogue.map(Rogue::stop);
    drop(load);
    let s = result?;
    let orphans = orphans_of(&instance);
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
        stale_commands_acted: s.stale_commands_acted,
        motion_limit_violations: s.motion_limit_violations,
        rogue_commands_applied: s.rogue_commands_applied,
        rogue_commands_rejected: s.rogue_commands_rejected,
        rogue_sent,
        orphans: orphans.len() as u64,
        fell_behind_s: s.fell_behind_s,
        max_behind_s,
        load: a.load,
        degraded: s.degraded,
    })
}

/// CPU-bound processes (`sh` spinning), SIGKILLed and reaped when dropped.
struct Load {
    pids: Vec<i32>,
}

impl Load {
    fn start(n: u32, chain_cpu: Option<usize>) -> Result<Load, CliError> {
        let cpus = steadytip_runtime::rt::cpu_count().max(1);
        let mut load = Load { pids: Vec::new() };
        for i in 0..n as usize {
            // The first on the chain's CPU; the rest on the others in turn (or anywhere when
            // the chain is not pinned, or there is no other CPU).
            let cpu = match chain_cpu {
                Some(c) if i == 0 => Some(c),
                Some(c) if cpus > 1 => Some((c + 1 + (i - 1) % (cpus - 1)) % cpus),
                _ => None,
            };
            let mut cmd = std::process::Command::new("sh");
            cmd.args(["-c", "while :; do :; done"])
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null());
            if let Some(cpu) = cpu {
                // SAFETY: sched_setaffinity is one async-signal-safe syscall on a stack
                // buffer, allowed between fork and exec.
                unsafe {
                    cmd.pre_exec(move || {
                        let mut set: libc::cpu_set_t = std::mem::zeroed();
                        libc::CPU_SET(cpu, &mut set);
                        if libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) != 0 {
                            return Err(std::io::Error::last_os_error());
                        }
                        Ok(())
                    });
                }
            }
            let child = cmd
                .spawn()
                .map_err(|e| CliError::Io(format!("start load process {i} (sh): {e}")))?;
            load.pids.push(child.id() as i32);
        }
        Ok(load)
    }
}

impl Drop for Load {
    fn drop(&mut self) {
        for pid in &self.pids {
            // SAFETY: signalling a child this process started and has not reaped (the
            // launcher's reaper may reap it once dead; a spinning shell does not die before).
            unsafe { libc::kill(*pid, libc::SIGKILL) };
            let mut status = 0;
            // SAFETY: waitpid writes only into `status`; ECHILD if the reaper got it first.
            unsafe { libc::waitpid(*pid, &mut status, 0) };
        }
    }
}

/// The outside process of `--rogue`, started by a thread once the pipeline's actuation is up.
struct Rogue {
    thread: std::thread::JoinHandle<Option<u64>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Rogue {
    fn start_when_up(instance: &str, max_s: f64) -> Result<Rogue, CliError> {
        use std::sync::atomic::Ordering;
        let exe = std::env::current_exe()
            .map_err(|e| CliError::Io(format!("find the steadytip executable: {e}")))?;
        let instance = instance.to_string();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let actuation = format!("{instance}-actuation");
            while steadytip_runtime::bus::live_node_pids(&actuation).is_empty() {
                if flag.load(Ordering::Relaxed) {
                    return None;
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            let mut child = std::process::Command::new(exe)
                .args(["rogue", "--instance", &instance, "--duration"])
                .arg(max_s.to_string())
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::piped())
                .spawn()
                .ok()?;
            let pid = child.id() as i32;
            let mut stdout = child.stdout.take()?;
            while !flag.load(Ordering::Relaxed) {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            // Only if it still is the rogue: had it died, the launcher's reaper may have
            // reaped it and its pid may be another process's by now.
            let still_rogue = std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| c.split(|b| *b == 0).any(|a| a == b"rogue"));
            if still_rogue {
                // SAFETY: signalling our own child.
                unsafe { libc::kill(pid, libc::SIGTERM) };
            }
            let mut text = String::new();
            let _ = std::io::Read::read_to_string(&mut stdout, &mut text);
            let _ = child.wait();
            serde_json::from_str::<serde_json::Value>(text.trim())
                .ok()
                .and_then(|v| v["sent"].as_u64())
        });
        Ok(Rogue { thread, stop })
    }

    /// Stop the rogue; the commands it sent (None: it never ran or said nothing).
    fn stop(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().ok().flatten().unwrap_or(0)
    }
}

/// Live steadytip processes (not zombies) other than this one whose command line names
/// `instance` (`--instance NAME`): what a run left behind.
fn orphans_of(instance: &str) -> Vec<i32> {
    let me = std::process::id() as i32;
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|n| n.parse::<i32>().ok()) else {
            continue;
        };
        if pid == me {
            continue;
        }
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        // A steadytip program (the services, a rogue), not a wrapper such as `timeout` that
        // merely passes the same arguments on.
        let program = args
            .first()
            .and_then(|a| a.rsplit(|b| *b == b'/').next())
            .is_some_and(|name| name.starts_with(b"steadytip"));
        let of_this_instance = program
            && args
                .windows(2)
                .any(|w| w[0] == b"--instance" && w[1] == instance.as_bytes());
        let zombie = std::fs::read_to_string(e.path().join("stat"))
            .ok()
            .and_then(|s| {
                s.rsplit(')')
                    .next()
                    .map(|r| r.trim_start().starts_with('Z'))
            })
            .unwrap_or(true);
        if of_this_instance && !zombie {
            found.push(pid);
        }
    }
    found
}

impl SoakReport {
    pub fn table(&self) -> String {
        format!(
            "soak {:.0} s: {} kills, {} stalls, {} corruptions ({} skipped: target down), \
             {} restarts{}\n\
             recovery kill → first fresh output: p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms (n={}, {} never)\n\
             safe state after stale input: p50 {:.2} ms, max {:.2} ms (n={})\n\
             corrupt input: {} commands flagged, {} acted on it\n\
             unsafe commands {}   logger samples lost {}   crashes {}\n\
             stale commands acted on {}   motion-limit cuts {}   orphans {}   fell behind {:.1} ms \
             (allowed {:.1})\n\
             outside commands: {} applied, {} rejected{}   load processes {}\n{}",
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
            self.recovery_ms.p90,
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
            self.stale_commands_acted,
            self.motion_limit_violations,
            self.orphans,
            self.fell_behind_s * 1e3,
            self.max_behind_s * 1e3,
            self.rogue_commands_applied,
            self.rogue_commands_rejected,
            self.rogue_sent
                .map_or(String::new(), |n| format!(" (the rogue sent {n})")),
            self.load,
            self.failure
                .as_ref()
                .map_or(String::new(), |f| format!("FAILED: {f}\n")),
        )
    }

    pub fn passed(&self) -> bool {
        self.failure.is_none()
            && self.stale_commands_acted == 0
            && self.motion_limit_violations == 0
            && self.rogue_commands_applied == 0
            && self.rogue_sent.is_none_or(|n| n > 0)
            && self.orphans == 0
            && self.fell_behind_s <= self.max_behind_s
            && self.unsafe_commands == 0
            && self.corrupt_acted == 0
            && self.logger_samples_lost == 0
            && self.crashes == 0
            && self.unrecovered == 0
            && self.restarts_accounted
    }
}

impl Execute for SoakArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = soak(&self)?;
        Ok(Outcome::report(&r, r.table()).passed(r.passed()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A process that calls itself a steadytip program of the instance is found; once dead
    /// (reaped), it is not; a wrapper passing the same arguments on is never counted.
    #[test]
    fn a_process_of_the_instance_left_alive_is_an_orphan() {
        let name = format!("orphan-test-{}", std::process::id());
        let spawn = |argv0: &str| {
            std::process::Command::new("sh")
                .arg0(argv0)
                .args([
                    "-c",
                    "while :; do sleep 0.1; done",
                    "x",
                    "--instance",
                    &name,
                ])
                .spawn()
                .unwrap()
        };
        let mut wrapper = spawn("timeout");
        assert!(orphans_of(&name).is_empty());
        let mut child = spawn("steadytip-sensing");
        let pid = child.id() as i32;
        // exec happens a moment after spawn returns, and every 0.1 s the shell forks a child
        // that carries its command line until it execs `sleep`: wait for a moment with only
        // the shell, and assert on what that look saw.
        let t0 = std::time::Instant::now();
        let mut seen = orphans_of(&name);
        while seen != vec![pid] && t0.elapsed().as_secs() < 5 {
            std::thread::sleep(std::time::Duration::from_millis(10));
            seen = orphans_of(&name);
        }
        assert_eq!(seen, vec![pid]);
        for c in [&mut child, &mut wrapper] {
            c.kill().unwrap();
            c.wait().unwrap();
        }
        assert!(orphans_of(&name).is_empty());
    }
}
