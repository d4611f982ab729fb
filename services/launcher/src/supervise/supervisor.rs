//! The supervisor: the children, their restart policies, the faults it carries out, and the
//! deaths it sees.

use super::*;

pub struct Supervisor {
    pub(super) procs: Vec<Proc>,
    /// Faults still to inject, in time order, and stopped processes to continue: (when, pid).
    pub(super) faults: std::collections::VecDeque<FaultSpec>,
    pub(super) to_continue: Vec<(Instant, i32)>,
    pub(super) fault_events: Vec<FaultEvent>,
    pub(super) reaper: mpsc::Receiver<(i32, i32)>,
    pub(super) t0: Instant,
    pub(super) deaths: Vec<Death>,
    pub(super) verbose: bool,
    pub(super) stopping: bool,
    /// Keeps what a dying process or logger would take with it (standby.rs; realtime only).
    pub(super) standby: Option<crate::standby::Standby>,
    /// Actuation's commands, read to hand the last one to its next life: the stacks hold that
    /// displacement, and a restarted controller must continue from it, not from neutral.
    pub(super) commands: Option<Input<steadytip_contract::CommandSample>>,
    pub(super) last_tip_offset_m: Option<[f64; 3]>,
    /// Where the hand-over is written (`steadytip-actuation --resume-from`).
    pub(super) resume_path: PathBuf,
    /// The run's owner table (`steadytip_runtime::owners`): rewritten at every (re)start, so
    /// each process takes samples only from the processes this launcher started.
    pub(super) owners_path: PathBuf,
    /// Every pid this launcher started, per process, in start order (the log's `command_pid`
    /// is checked against it).
    pub started_pids: BTreeMap<&'static str, Vec<i32>>,
    /// Pids sent SIGKILL and not reaped yet: a second fault on one of them is skipped (it
    /// would be a kill without a death of its own; the 100-kill soak drew one).
    pub(super) killed: Vec<i32>,
    /// Processes dead since the last clean-up of dead nodes.
    pub(super) unburied: Vec<&'static str>,
}

impl Supervisor {
    pub(super) fn log(&self, msg: &str) {
        if self.verbose {
            stderr_line(&format!(
                "steadytip run [{:7.3} s]: {msg}",
                self.t0.elapsed().as_secs_f64()
            ));
        }
    }

    pub(super) fn spawn(&mut self, i: usize) -> Result<(), LaunchError> {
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

    pub(super) fn write_owners(&self) -> Result<(), LaunchError> {
        let owners: Vec<(&str, u32)> = self
            .procs
            .iter()
            .filter_map(|p| Some((p.name, p.pid? as u32)))
            .collect();
        steadytip_runtime::owners::Owners::write(&self.owners_path, &owners)
            .map_err(|e| LaunchError::Io(format!("write {}: {e}", self.owners_path.display())))
    }

    /// Handle one reaped child. Returns a fatal reason if the run cannot go on.
    pub(super) fn on_exit(&mut self, pid: i32, status: i32) -> Option<String> {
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
    pub(super) fn drain_commands(&mut self) {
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
    pub(super) fn pump(&mut self, timeout: Duration) -> Option<String> {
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
    pub(super) fn next_wait(&self, since_up: Duration) -> Duration {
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
    pub(super) fn inject_due(&mut self, since_up: Duration) {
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
    pub(super) fn restart_due(&mut self) -> Result<(), LaunchError> {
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
    pub(super) fn clean_dead(&mut self) {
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
    pub(super) fn stop_all(&mut self) {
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
