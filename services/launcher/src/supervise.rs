//! Process supervision: start the pipeline's processes, notice a death at once (the launcher
//! is their parent and blocks in waitpid on a thread of its own), clean the dead process's
//! iceoryx2 resources, restart it per policy, and stop everything in pipeline order so that
//! every queued sample is processed and logged.

use crate::config::{ProcessPolicy, Restart, RunConfig};
use crate::faults::{self, FaultAction, FaultSpec};
use crate::LaunchError;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use steadytip_contract::PROCESSES;
use steadytip_contract::{health_channel, HealthSample, RawSample, PERIOD_NS};
use steadytip_evaluate::faults::FaultEvent;
use steadytip_evaluate::{segments, Death, Summary};
use steadytip_runtime::{bus, signals, stderr_line, Bus, Input, Role};

/// How long a process asked to stop may take before it is killed.
const STOP_GRACE: Duration = Duration::from_secs(3);

pub struct LaunchOptions {
    pub config: RunConfig,
    /// Where to write the merged log; None = a temporary one, removed after the summary.
    pub record: Option<PathBuf>,
    /// Folder holding the service binaries (default: next to the running executable).
    pub bin_dir: PathBuf,
    /// Print process events on stderr.
    pub verbose: bool,
}

/// The binary that plays a process.
pub fn binary(name: &str) -> String {
    match name {
        "instrument" => "steadytip-sim".into(),
        n => format!("steadytip-{n}"),
    }
}

/// The folder of the running executable: where `cargo build` puts all workspace binaries.
pub fn default_bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    // Test executables live one level deeper, in target/<profile>/deps.
    if dir.file_name().is_some_and(|n| n == "deps") {
        return dir.parent().map(Path::to_path_buf).unwrap_or(dir);
    }
    dir
}

struct Proc {
    name: &'static str,
    bin: PathBuf,
    args: Vec<String>,
    policy: ProcessPolicy,
    pid: Option<i32>,
    started: Instant,
    restarts: u32,
    /// Doublings of the backoff so far (reset after a healthy life).
    backoff_level: u32,
    restart_at: Option<Instant>,
    /// Exited with 0 (the instrument at the end of its sample budget).
    finished: bool,
}

/// What waitpid said about a child.
fn describe(status: i32) -> (bool, String) {
    if libc::WIFEXITED(status) {
        let code = libc::WEXITSTATUS(status);
        (code == 0, format!("exited with code {code}"))
    } else if libc::WIFSIGNALED(status) {
        let sig = libc::WTERMSIG(status);
        let name = match sig {
            libc::SIGKILL => "SIGKILL",
            libc::SIGTERM => "SIGTERM",
            libc::SIGSEGV => "SIGSEGV",
            libc::SIGABRT => "SIGABRT (panic or abort)",
            libc::SIGINT => "SIGINT",
            _ => "signal",
        };
        (false, format!("killed by {name} ({sig})"))
    } else {
        (false, format!("stopped with status {status:#x}"))
    }
}

/// Reaps every child and reports (pid, status): a blocking waitpid on its own thread, so a
/// death is noticed the moment it happens, not at the next poll.
fn spawn_reaper() -> mpsc::Receiver<(i32, i32)> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .name("reaper".into())
        .spawn(move || loop {
            let mut status = 0;
            // SAFETY: waitpid writes only into `status`.
            let pid = unsafe { libc::waitpid(-1, &mut status, 0) };
            if pid > 0 {
                if tx.send((pid, status)).is_err() {
                    return;
                }
            } else {
                // No children yet (ECHILD) or interrupted: try again shortly.
                std::thread::sleep(Duration::from_millis(2));
            }
        })
        .expect("spawning a thread at start-up");
    rx
}

/// What a child does between fork and exec: allowed on every CPU again (it inherits the
/// launcher's pinning), and told to stop (SIGTERM: it drains, as at the end of a run) the
/// moment the launcher dies, however it dies, so that nothing of a run outlives it. The death
/// signal is armed for the thread that forks (the main one: every spawn is on it) and survives
/// exec. A launcher that died before the signal was armed is caught by the parent check right
/// after it. Async-signal-safe: syscalls on plain values only.
fn child_setup(launcher: libc::pid_t) -> impl FnMut() -> std::io::Result<()> {
    move || {
        steadytip_runtime::rt::unpin()?;
        // SAFETY: prctl and getppid take and return plain integers.
        unsafe {
            if libc::prctl(
                libc::PR_SET_PDEATHSIG,
                libc::SIGTERM as libc::c_ulong,
                0,
                0,
                0,
            ) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != launcher {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
        }
        Ok(())
    }
}

pub struct Supervisor {
    procs: Vec<Proc>,
    /// Faults still to inject, in time order, and stopped processes to continue: (when, pid).
    faults: std::collections::VecDeque<FaultSpec>,
    to_continue: Vec<(Instant, i32)>,
    fault_events: Vec<FaultEvent>,
    reaper: mpsc::Receiver<(i32, i32)>,
    t0: Instant,
    deaths: Vec<Death>,
    verbose: bool,
    stopping: bool,
    /// Keeps what a dying process or logger would take with it (standby.rs; realtime only).
    standby: Option<crate::standby::Standby>,
    /// Actuation's commands, read to hand the last one to its next life: the stacks hold that
    /// displacement, and a restarted controller must continue from it, not from neutral.
    commands: Option<Input<steadytip_contract::CommandSample>>,
    last_tip_offset_m: Option<[f64; 3]>,
    /// Where the hand-over is written (`steadytip-actuation --resume-from`).
    resume_path: PathBuf,
    /// The run's owner table (`steadytip_runtime::owners`): rewritten at every (re)start, so
    /// each process takes samples only from the processes this launcher started.
    owners_path: PathBuf,
    /// Every pid this launcher started, per process, in start order (the log's `command_pid`
    /// is checked against it).
    pub started_pids: BTreeMap<&'static str, Vec<i32>>,
    /// Pids sent SIGKILL and not reaped yet: a second fault on one of them is skipped (it
    /// would be a kill without a death of its own; the 100-kill soak drew one).
    killed: Vec<i32>,
    /// Processes dead since the last clean-up of dead nodes.
    unburied: Vec<&'static str>,
}

impl Supervisor {
    fn log(&self, msg: &str) {
        if self.verbose {
            stderr_line(&format!(
                "steadytip run [{:7.3} s]: {msg}",
                self.t0.elapsed().as_secs_f64()
            ));
        }
    }

    fn spawn(&mut self, i: usize) -> Result<(), LaunchError> {
        let p = &mut self.procs[i];
        let mut cmd = Command::new(&p.bin);
        // SAFETY: only async-signal-safe syscalls on plain values between fork and exec.
        unsafe {
            cmd.pre_exec(child_setup(std::process::id() as libc::pid_t));
        }
        let child = cmd
            .args(&p.args)
            .stdin(Stdio::null())
            // Own process group: a Ctrl-C reaches the launcher only, which then stops the
            // pipeline in order instead of every process dying at once.
            .process_group(0)
            .spawn()
            .map_err(|e| LaunchError::Process(format!("start {}: {e}", p.bin.display())))?;
        p.pid = Some(child.id() as i32);
        p.started = Instant::now();
        p.restart_at = None;
        let name = p.name;
        // The reaper thread collects the exit status; the Child handle is not needed.
        drop(child);
        self.started_pids
            .entry(name)
            .or_default()
            .push(self.procs[i].pid.unwrap_or(0));
        // Before the new process has opened its ports (exec is done, its bus is not), so its
        // first sample is already its own.
        self.write_owners()
    }

    fn write_owners(&self) -> Result<(), LaunchError> {
        let owners: Vec<(&str, u32)> = self
            .procs
            .iter()
            .filter_map(|p| Some((p.name, p.pid? as u32)))
            .collect();
        steadytip_runtime::owners::Owners::write(&self.owners_path, &owners)
            .map_err(|e| LaunchError::Io(format!("write {}: {e}", self.owners_path.display())))
    }

    /// Handle one reaped child. Returns a fatal reason if the run cannot go on.
    fn on_exit(&mut self, pid: i32, status: i32) -> Option<String> {
        self.killed.retain(|k| *k != pid);
        let i = self.procs.iter().position(|p| p.pid == Some(pid))?;
        let (clean, reason) = describe(status);
        let at_s = self.t0.elapsed().as_secs_f64();
        let stopping = self.stopping;
        let p = &mut self.procs[i];
        p.pid = None;
        // A dead process owns nothing: its pid may be the next stranger's.
        let _ = self.write_owners();
        let p = &mut self.procs[i];
        if clean && (p.name == "instrument" || stopping) {
            p.finished = true;
            return None;
        }
        if stopping {
            return None;
        }
        let wants = match p.policy.restart {
            Restart::Never => false,
            Restart::OnFailure => !clean,
            Restart::Always => true,
        };
        let restart = wants && p.restarts < p.policy.max_restarts;
        let name = p.name;
        let lived = p.started.elapsed().as_secs_f64();
        let mut fatal = None;
        if restart {
            if lived >= p.policy.healthy_after_s {
                p.backoff_level = 0;
            }
            // The first death after a healthy life restarts at once; each further one waits
            // backoff_ms, doubling.
            let backoff = match p.backoff_level {
                0 => 0,
                n => (p.policy.backoff_ms << (n - 1).min(20)).min(p.policy.backoff_max_ms),
            };
            p.backoff_level += 1;
            p.restarts += 1;
            p.restart_at = Some(Instant::now() + Duration::from_millis(backoff));
            let n = p.restarts;
            let max = p.policy.max_restarts;
            self.log(&format!(
                "{name} (pid {pid}) {reason} after {lived:.3} s: restarting ({n}/{max}) in {backoff} ms"
            ));
        } else {
            let why = if wants {
                "no restarts left"
            } else {
                "restart policy says no"
            };
            fatal = Some(format!("{name} (pid {pid}) {reason} ({why})"));
            self.log(fatal.as_deref().unwrap_or_default());
        }
        if name == "actuation" {
            // Its last commands are still in our queue until its resources are cleaned.
            self.drain_commands();
            if let Some([x, y, z]) = self.last_tip_offset_m {
                if let Err(e) = std::fs::write(&self.resume_path, format!("{x:e} {y:e} {z:e}\n")) {
                    self.log(&format!("actuation hand-over: {e}"));
                }
            }
        }
        // What only the dead process (or the dead logger) still held is kept, and its ports'
        // slots and queues are freed, once the restart (if due now) is spawned: the
        // replacement waits for neither (a channel has spare publisher slots, so both can
        // exist for that moment).
        self.unburied.push(name);
        self.deaths.push(Death {
            process: name.to_string(),
            pid,
            at_s,
            t_ns: steadytip_runtime::clock::now_ns(),
            reason,
            restarted: restart,
        });
        fatal
    }

    /// Keep the newest command actuation published.
    fn drain_commands(&mut self) {
        let Some(input) = &self.commands else {
            return;
        };
        while let Ok(Some(c)) = input.recv() {
            if c.tip_offset_m.iter().all(|v| v.is_finite()) {
                self.last_tip_offset_m = Some(c.tip_offset_m);
            }
        }
    }

    /// Wait up to `timeout` for child events; returns a fatal reason if one happened.
    fn pump(&mut self, timeout: Duration) -> Option<String> {
        self.drain_commands();
        if let Some(sb) = self.standby.as_mut() {
            if let Err(e) = sb.drain() {
                self.log(&format!("standby recorder: {e}"));
            }
        }
        let mut fatal = None;
        if let Ok((pid, status)) = self.reaper.recv_timeout(timeout) {
            fatal = self.on_exit(pid, status);
            while let Ok((pid, status)) = self.reaper.try_recv() {
                fatal = fatal.or(self.on_exit(pid, status));
            }
            // An isolated fault restarts at once: before the dead nodes' clean-up.
            if let Err(e) = self.restart_due() {
                fatal = fatal.or(Some(e.to_string()));
            }
        }
        fatal
    }

    /// How long the supervision loop may block: 10 ms, less when a fault, a continue or a
    /// restart is due sooner, so each lands on time (a restart waiting for the next 10 ms
    /// tick added 5 ms to the mean recovery).
    fn next_wait(&self, since_up: Duration) -> Duration {
        let mut w = Duration::from_millis(10);
        if let Some(f) = self.faults.front() {
            w = w.min(Duration::from_secs_f64(f.at_s).saturating_sub(since_up));
        }
        let now = Instant::now();
        let restarts = self.procs.iter().filter_map(|p| p.restart_at);
        for when in self.to_continue.iter().map(|c| c.0).chain(restarts) {
            w = w.min(when.saturating_duration_since(now));
        }
        w
    }

    /// Inject the faults due `since_up` after the pipeline came up, and continue stopped
    /// processes whose stall is over.
    fn inject_due(&mut self, since_up: Duration) {
        let now = Instant::now();
        self.to_continue.retain(|(when, pid)| {
            if *when <= now {
                // SAFETY: signalling our own child.
                unsafe { libc::kill(*pid, libc::SIGCONT) };
                false
            } else {
                true
            }
        });
        while self
            .faults
            .front()
            .is_some_and(|f| f.at_s <= since_up.as_secs_f64())
        {
            let f = self.faults.pop_front().expect("checked");
            let pid = self
                .procs
                .iter()
                .find(|p| p.name == f.process)
                .and_then(|p| p.pid);
            let stopped = pid.is_some_and(|pid| self.to_continue.iter().any(|c| c.1 == pid));
            let dying = pid.is_some_and(|pid| self.killed.contains(&pid));
            let skipped = pid.is_none() || dying || (stopped && f.action == FaultAction::Stop);
            let t_ns = steadytip_runtime::clock::now_ns();
            if let (Some(pid), false) = (pid, skipped) {
                let sig = match f.action {
                    FaultAction::Kill => libc::SIGKILL,
                    FaultAction::Stop => libc::SIGSTOP,
                    FaultAction::Corrupt => 0,
                };
                if let (FaultAction::Corrupt, Some(mode)) = (f.action, f.mode) {
                    let ms = (f.for_s * 1e3).round() as u32;
                    if let Err(e) = steadytip_runtime::guard::request_corruption(pid, mode, ms) {
                        self.log(&format!("corrupt {}: {e}", f.process));
                    }
                } else {
                    // SAFETY: signalling our own child.
                    unsafe { libc::kill(pid, sig) };
                    if sig == libc::SIGKILL {
                        self.killed.push(pid);
                    }
                }
                if f.action == FaultAction::Stop {
                    self.to_continue
                        .push((now + Duration::from_secs_f64(f.for_s), pid));
                }
            }
            self.log(&format!(
                "fault: {:?} {}{}",
                f.action,
                f.process,
                if skipped {
                    " skipped (not running)"
                } else {
                    ""
                }
            ));
            self.fault_events.push(FaultEvent {
                process: f.process.clone(),
                action: f.action,
                at_s: self.t0.elapsed().as_secs_f64(),
                t_ns,
                pid: pid.unwrap_or(0),
                for_s: f.for_s,
                skipped,
                recovery_ms: None,
                safe_state_ms: None,
                mode: f.mode,
                corrupt_commands: None,
                corrupt_flagged: None,
                corrupt_acted: None,
            });
        }
    }

    /// Spawn the restarts that are due, then clean the dead processes' resources.
    fn restart_due(&mut self) -> Result<(), LaunchError> {
        let now = Instant::now();
        for i in 0..self.procs.len() {
            if self.procs[i].restart_at.is_some_and(|t| t <= now) {
                self.spawn(i)?;
                let p = &self.procs[i];
                self.log(&format!(
                    "{} restarted as pid {}",
                    p.name,
                    p.pid.unwrap_or(0)
                ));
            }
        }
        self.clean_dead();
        Ok(())
    }

    /// Keep what the dead processes still held (standby recorder), then free their
    /// resources.
    fn clean_dead(&mut self) {
        if self.unburied.is_empty() {
            return;
        }
        for name in std::mem::take(&mut self.unburied) {
            if let Some(sb) = self.standby.as_mut() {
                if let Err(e) = sb.on_death(name) {
                    self.log(&format!("standby recorder: {e}"));
                }
            }
        }
        bus::cleanup_dead_nodes();
    }

    /// Stop every running process in pipeline order, each after the previous one is gone, so
    /// queued samples flow through and the logger, last, writes them all.
    fn stop_all(&mut self) {
        self.stopping = true;
        // A stopped process cannot hear SIGTERM.
        for (_, pid) in self.to_continue.drain(..) {
            // SAFETY: signalling our own child.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
        let order = [
            "instrument",
            "sensing",
            "estimation",
            "tremor",
            "actuation",
            "logger",
        ];
        for name in order {
            let Some(i) = self.procs.iter().position(|p| p.name == name) else {
                continue;
            };
            self.procs[i].restart_at = None;
            let Some(pid) = self.procs[i].pid else {
                continue;
            };
            // SAFETY: signalling our own child.
            unsafe { libc::kill(pid, libc::SIGTERM) };
            let deadline = Instant::now() + STOP_GRACE;
            while self.procs[i].pid.is_some() && Instant::now() < deadline {
                self.pump(Duration::from_millis(20));
            }
            if let Some(pid) = self.procs[i].pid {
                self.log(&format!(
                    "{name} (pid {pid}) ignored SIGTERM for {STOP_GRACE:?}: killing"
                ));
                // SAFETY: as above.
                unsafe { libc::kill(pid, libc::SIGKILL) };
                while self.procs[i].pid.is_some() {
                    self.pump(Duration::from_millis(20));
                }
            }
        }
    }
}

/// Run the pipeline as separate processes and return its summary.
pub fn run(opts: LaunchOptions) -> Result<Summary, LaunchError> {
    let cfg = &opts.config;
    cfg.validate()?;
    // Owner-only: the run folder, its MCAP segments, the record and its config copy, and
    // (inherited by every process) the shared memory, sockets and lock files iceoryx2
    // creates. iceoryx2 0.10 itself sets owner-only modes on its segments unless built with
    // `dev_permissions`; the mask also covers what it creates with the default mode.
    // SAFETY: umask only sets the process's file-creation mask.
    unsafe { libc::umask(0o077) };
    // Two pipelines of one instance would fight over every channel, and a process left over
    // from an earlier run (its launcher killed) would feed this one its data: refuse while
    // anything holds a node of the instance, before touching anything of it.
    refuse_if_held(&cfg.run.instance)?;
    // One line here instead of a warning from each chain process: what the run will be.
    let rt_priority = match fifo_for_chain(cfg.run.realtime_priority) {
        Ok(p) => p,
        Err(why) => {
            stderr_line(&format!("steadytip run: warning: {why}"));
            0
        }
    };
    let t0 = Instant::now();
    let run_dir = match &opts.record {
        Some(r) => PathBuf::from(format!("{}.parts", r.display())),
        None => std::env::temp_dir().join(format!(
            "steadytip-{}-{}",
            cfg.run.instance,
            std::process::id()
        )),
    };
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .map_err(|e| LaunchError::Io(format!("clear {}: {e}", run_dir.display())))?;
    }
    std::fs::create_dir_all(&run_dir)
        .map_err(|e| LaunchError::Io(format!("create {}: {e}", run_dir.display())))?;
    // Every process reads this exact file, which stays with the run.
    let cfg_path = run_dir.join("config.toml");
    let text = toml_string(cfg)?;
    std::fs::write(&cfg_path, text)
        .map_err(|e| LaunchError::Io(format!("write {}: {e}", cfg_path.display())))?;

    let bin_of = |name: &str| match name {
        "instrument" => cfg.run.instrument.binary().to_string(),
        n => binary(n),
    };
    for name in PROCESSES {
        let bin = opts.bin_dir.join(bin_of(name));
        if !bin.exists() {
            return Err(LaunchError::Process(format!(
                "{} not found: build the workspace first (cargo build --release) or pass --bin-dir",
                bin.display()
            )));
        }
    }

    signals::install();
    // The launcher keeps off the chain's CPU too.
    for w in steadytip_runtime::rt::setup(cfg.run.logger_cpu, false) {
        stderr_line(&format!("steadytip run: warning: {w}"));
    }
    let owners_path = run_dir.join("owners");
    steadytip_runtime::owners::Owners::write(&owners_path, &[])
        .map_err(|e| LaunchError::Io(format!("write {}: {e}", owners_path.display())))?;
    let mut bus = Bus::open(&cfg.run.instance, "launcher", cfg.run.clock)?;
    bus.set_owners(Some(steadytip_runtime::owners::Owners::open(&owners_path)));
    let health: Vec<(usize, Input<HealthSample>)> = PROCESSES
        .iter()
        .enumerate()
        .map(|(i, n)| {
            Ok((
                i,
                bus.input::<HealthSample>(&health_channel(n), Role::Recorder)?,
            ))
        })
        .collect::<Result<_, LaunchError>>()?;

    let common = |name: &str| -> Vec<String> {
        let mut a = vec![
            "--instance".into(),
            cfg.run.instance.clone(),
            "--config".into(),
            cfg_path.display().to_string(),
            "--clock".into(),
            cfg.run.clock.as_str().into(),
            "--owners".into(),
            owners_path.display().to_string(),
        ];
        let cpu = if name == "logger" {
            cfg.run.logger_cpu
        } else {
            cfg.run.chain_cpu
        };
        if let Some(c) = cpu {
            a.extend(["--cpu".into(), c.to_string()]);
        }
        if cfg.run.lock_memory {
            a.push("--lock-memory".into());
        }
        if cfg.run.handoff && name != "logger" {
            a.push("--handoff".into());
        }
        // Priorities rise along the chain, so each stage preempts the one that woke it at
        // once and the earlier stages' tails run after the command is out (with one priority
        // for all, a woken stage queued behind those tails).
        let chain_pos = steadytip_contract::Stage::ALL
            .iter()
            .position(|s| s.name() == name);
        if let (true, Some(pos)) = (rt_priority > 0, chain_pos) {
            a.extend([
                "--rt-priority".into(),
                (rt_priority as usize + pos).to_string(),
            ]);
        }
        // The logger one below the chain: on the normal scheduler, with one busy process on
        // each CPU, it lost 7 388 and 10 948 of 120 000 samples in 10 s (the chain held).
        // Below the chain so that, sharing a CPU with it (one CPU), it never delays a stage;
        // it sleeps between drains, so it takes its CPU from no one for long.
        if name == "logger" && rt_priority > 1 {
            a.extend(["--rt-priority".into(), (rt_priority - 1).to_string()]);
        }
        match name {
            "logger" => a.extend(["--out-dir".into(), run_dir.display().to_string()]),
            "actuation" => a.extend([
                "--resume-from".into(),
                run_dir.join("actuation-resume").display().to_string(),
            ]),
            // `--epoch-ns` is added at the first start: see `start_and_supervise`.
            "instrument" => a.extend([
                "--samples".into(),
                cfg.samples().to_string(),
                "--spin-us".into(),
                cfg.run.timer_spin_us.to_string(),
            ]),
            _ => {}
        }
        a
    };
    let procs = PROCESSES
        .iter()
        .map(|&name| Proc {
            name,
            bin: opts.bin_dir.join(bin_of(name)),
            args: common(name),
            policy: cfg.policy(name),
            pid: None,
            started: Instant::now(),
            restarts: 0,
            backoff_level: 0,
            restart_at: None,
            finished: false,
        })
        .collect();
    let mut sup = Supervisor {
        procs,
        faults: faults::schedule(&cfg.faults, &cfg.chaos, cfg.run.duration_s).into(),
        to_continue: Vec::new(),
        fault_events: Vec::new(),
        reaper: spawn_reaper(),
        t0,
        deaths: Vec::new(),
        verbose: opts.verbose,
        stopping: false,
        killed: Vec::new(),
        unburied: Vec::new(),
        owners_path: owners_path.clone(),
        commands: match cfg.run.clock {
            steadytip_runtime::ClockMode::Realtime => {
                Some(bus.input::<steadytip_contract::CommandSample>("command", Role::Polled)?)
            }
            // Lockstep is deterministic and repeats exactly: no hand-over.
            steadytip_runtime::ClockMode::Lockstep => None,
        },
        last_tip_offset_m: None,
        resume_path: run_dir.join("actuation-resume"),
        started_pids: BTreeMap::new(),
        standby: match cfg.run.clock {
            steadytip_runtime::ClockMode::Realtime => {
                Some(crate::standby::Standby::open(&bus, &run_dir, &PROCESSES)?)
            }
            steadytip_runtime::ClockMode::Lockstep => None,
        },
    };

    let failure = start_and_supervise(&mut sup, &bus, &health, cfg);
    sup.stop_all();
    if let Some(sb) = sup.standby.take() {
        sb.finish()?;
    }
    let wall_s = t0.elapsed().as_secs_f64();
    drop(health);
    drop(bus);

    let segments = segments::segments_in(&run_dir)?;
    let limits = cfg.limits();
    let mut s =
        steadytip_evaluate::evaluate(&segments, &limits, std::mem::take(&mut sup.fault_events))?;
    s.duration_s = cfg.samples() as f64 / cfg.run.rate_hz;
    s.wall_s = wall_s;
    s.restarts = sup
        .procs
        .iter()
        .map(|p| (p.name.to_string(), p.restarts))
        .collect::<BTreeMap<_, _>>();
    s.deaths = sup.deaths.clone();
    s.failure = failure.clone();
    // Judged against the launcher's own record of who it started, not the log's.
    let actuation_pids: Vec<u32> = sup
        .started_pids
        .get("actuation")
        .map(|v| v.iter().map(|p| *p as u32).collect())
        .unwrap_or_default();
    s.count_rogue(&actuation_pids);
    s.judge(limits.max_behind_s);
    if let Some(out) = &opts.record {
        segments::merge_segments(&segments, out)?;
        s.record = Some(out.display().to_string());
        std::fs::copy(&cfg_path, format!("{}.config.toml", out.display()))
            .map_err(|e| LaunchError::Io(format!("keep config: {e}")))?;
    }
    let _ = std::fs::remove_dir_all(&run_dir);
    Ok(s)
}

/// The node names of a pipeline are `<instance>-<process>`, with process names without a
/// dash; a node `<instance>-x-<process>` belongs to the longer instance `<instance>-x`.
fn refuse_if_held(instance: &str) -> Result<(), LaunchError> {
    let prefix = format!("{instance}-");
    let held: Vec<String> = bus::live_nodes_with_prefix(&prefix)
        .into_iter()
        .filter_map(|(name, pid)| {
            let process = name.strip_prefix(&prefix)?;
            (!process.contains('-')).then(|| format!("{process} (pid {pid})"))
        })
        .collect();
    if held.is_empty() {
        return Ok(());
    }
    let launcher = held.iter().any(|h| h.starts_with("launcher "));
    Err(LaunchError::Config(format!(
        "instance {instance:?} is {}: {} still hold{} its channels; {}, or give this run another \
         name (--instance NAME / run.instance)",
        if launcher {
            "already running"
        } else {
            "held by processes of an earlier run"
        },
        held.join(", "),
        if held.len() == 1 { "s" } else { "" },
        if launcher {
            "stop it"
        } else {
            "they stop on their own within 100 ms of their launcher's death; kill any that did \
             not"
        }
    )))
}

/// The SCHED_FIFO base priority the chain gets: `priority` where this process may use it for
/// the whole chain (the actuation takes +4), else the one sentence that says what running
/// without it means.
fn fifo_for_chain(priority: u8) -> Result<u8, String> {
    if priority == 0 {
        return Ok(0);
    }
    let top = priority.saturating_add(4);
    steadytip_runtime::rt::fifo_permitted(top).map(|()| priority).map_err(|e| {
        format!(
            "SCHED_FIFO not permitted ({e}): the chain runs on the normal scheduler and will \
             fall behind when another process wants its CPU; run as root, with CAP_SYS_NICE or \
             with an RLIMIT_RTPRIO of {top} (ulimit -r {top}; rtprio in limits.conf), or set run.realtime_priority = 0 to choose the normal scheduler"
        )
    })
}

fn toml_string(cfg: &RunConfig) -> Result<String, LaunchError> {
    toml::to_string(cfg).map_err(|e| LaunchError::Config(format!("serialise config: {e}")))
}

/// Start everything, then supervise until the instrument finishes, a signal arrives, or a
/// process dies for good. Returns the failure, if any.
fn start_and_supervise(
    sup: &mut Supervisor,
    bus: &Bus,
    health: &[(usize, Input<HealthSample>)],
    cfg: &RunConfig,
) -> Option<String> {
    let n = sup.procs.len();
    let instrument = n - 1;
    for i in 0..instrument {
        if let Err(e) = sup.spawn(i) {
            return Some(e.to_string());
        }
    }
    // The instrument starts only when every consumer has its ports open.
    let mut ready = vec![false; n];
    let deadline = Instant::now() + Duration::from_secs_f64(cfg.run.startup_timeout_s);
    while !ready[..instrument].iter().all(|r| *r) {
        for (i, h) in health {
            while let Ok(Some(_)) = h.recv() {
                ready[*i] = true;
            }
        }
        if let Some(f) = sup.pump(Duration::from_millis(5)) {
            return Some(format!("at start-up: {f}"));
        }
        if signals::requested() {
            return Some("interrupted during start-up".into());
        }
        if Instant::now() > deadline {
            let missing: Vec<&str> = (0..instrument)
                .filter(|i| !ready[*i])
                .map(|i| sup.procs[i].name)
                .collect();
            return Some(format!(
                "start-up: no sign of life from {} within {} s",
                missing.join(", "),
                cfg.run.startup_timeout_s
            ));
        }
    }
    // The instrument starts on its own clock; the launcher learns that clock's epoch from the
    // first raw sample (epoch = t_sample − seq·period) and hands it to any restarted
    // instrument, which then resumes at the sample due instead of starting over.
    let mut raw_in = match bus.input::<RawSample>("raw", Role::Recorder) {
        Ok(i) => Some(i),
        Err(e) => return Some(e.to_string()),
    };
    if let Err(e) = sup.spawn(instrument) {
        return Some(e.to_string());
    }
    sup.log(&format!(
        "pipeline up ({} clock, {})",
        cfg.run.clock.as_str(),
        if cfg.samples() == 0 {
            "until Ctrl-C".to_string()
        } else {
            format!("{} samples", cfg.samples())
        }
    ));
    let up = Instant::now();
    loop {
        sup.inject_due(up.elapsed());
        for (_, h) in health {
            while let Ok(Some(_)) = h.recv() {}
        }
        if let Some(Ok(Some(r))) = raw_in.as_ref().map(|i| i.recv()) {
            // Wrapping: a bridge's device seq can be anything (its own clock sets the pace and
            // it ignores the epoch); the subtraction must not overflow.
            let epoch_ns = r
                .header
                .t_sample_ns
                .wrapping_sub(r.header.seq.wrapping_mul(PERIOD_NS));
            sup.procs[instrument]
                .args
                .extend(["--epoch-ns".into(), epoch_ns.to_string()]);
            raw_in = None;
        }
        if let Some(f) = sup.pump(sup.next_wait(up.elapsed())) {
            return Some(f);
        }
        if sup.procs[instrument].finished {
            return None;
        }
        if signals::requested() {
            sup.log("interrupted: stopping the pipeline");
            return None;
        }
        if let Err(e) = sup.restart_due() {
            return Some(e.to_string());
        }
    }
}
