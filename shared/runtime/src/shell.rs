//! The part of every service binary that is not its stage: start-up (signals, RT setup, bus),
//! health publishing and the one way to report a fatal error.

use crate::{clock::now_ns, rt, signals, Bus, Output, RuntimeError, ServiceArgs};
use steadytip_contract::{flags, health_channel, Header, HealthSample};

/// Health is published at 10 Hz: often enough for a monitor, rare enough to cost nothing.
pub const HEALTH_PERIOD_NS: u64 = 100_000_000;

pub struct Shell {
    pub bus: Bus,
    pub name: &'static str,
    health: Output<HealthSample>,
    health_seq: u64,
    next_health_ns: u64,
    processed: u64,
    flagged: u64,
    last_seq: u64,
    degraded: bool,
    stale_refused: u64,
    motion_limited: u64,
    /// The launcher, as this process found it at start. A different parent later means the
    /// launcher died and the process was reparented: a backstop for PR_SET_PDEATHSIG (set by
    /// the launcher), which a process started some other way does not have.
    parent_pid: libc::pid_t,
    orphaned: bool,
}

impl Shell {
    /// Signals, realtime setup (warnings go to stderr), bus and health channel.
    pub fn start(name: &'static str, args: &ServiceArgs) -> Result<Shell, RuntimeError> {
        signals::install();
        // Every process listens for `steadytip inject --corrupt`; the stage shells and the
        // instrument apply it to their output (guard.rs).
        crate::guard::install_corrupt_handler();
        for w in rt::setup(args.cpu, args.lock_memory)
            .into_iter()
            .chain(rt::set_fifo(args.rt_priority))
        {
            stderr_line(&format!("steadytip-{name}: warning: {w}"));
        }
        let mut bus = Bus::open(&args.instance, name, args.clock)?;
        bus.set_handoff(args.handoff);
        bus.set_owners(args.owners.as_deref().map(crate::owners::Owners::open));
        let health = bus.output::<HealthSample>(&health_channel(name))?;
        Ok(Shell {
            bus,
            name,
            health,
            health_seq: 0,
            next_health_ns: 0,
            processed: 0,
            flagged: 0,
            last_seq: 0,
            degraded: false,
            stale_refused: 0,
            motion_limited: 0,
            // SAFETY: getppid has no arguments and cannot fail.
            parent_pid: unsafe { libc::getppid() },
            orphaned: false,
        })
    }

    /// Announce that every port is open: the launcher starts the instrument only after each
    /// process said so, so no sample is produced before its consumers exist.
    pub fn ready(&mut self) {
        self.next_health_ns = 0;
        self.health_tick();
    }

    /// Count one handled sample by its output header, and publish health when due.
    pub fn handled(&mut self, out: &Header) {
        self.processed += 1;
        self.last_seq = out.seq;
        if out.flags & (flags::STALE_INPUT | flags::INVALID_INPUT) != 0 {
            self.flagged += 1;
            self.degraded = true;
        }
        self.health_tick();
    }

    /// Count inputs not acted on because they were older than their deadline.
    pub fn stale_refused(&mut self, n: u64) {
        self.stale_refused += n;
        if n > 0 {
            self.degraded = true;
        }
    }

    /// Count commands the instrument's own motion limit cut.
    pub fn motion_limited(&mut self, n: u64) {
        self.motion_limited += n;
        if n > 0 {
            self.degraded = true;
        }
    }

    /// Publish health now, whenever the last one went out (a process about to exit: its
    /// final counts).
    pub fn health_now(&mut self) {
        self.next_health_ns = 0;
        self.health_tick();
    }

    /// Publish health if 100 ms passed since the last one.
    pub fn health_tick(&mut self) {
        let now = now_ns();
        if now < self.next_health_ns {
            return;
        }
        self.next_health_ns = now + HEALTH_PERIOD_NS;
        self.watch_parent();
        let h = HealthSample {
            header: Header {
                seq: self.health_seq,
                t_sample_ns: now,
                ..Header::default()
            },
            pid: std::process::id(),
            state: self.degraded as u32,
            processed: self.processed,
            flagged: self.flagged,
            last_seq: self.last_seq,
            foreign_rejected: crate::owners::foreign_rejected(),
            stale_refused: self.stale_refused,
            motion_limited: self.motion_limited,
        };
        self.health_seq += 1;
        self.degraded = false;
        // Health is best effort: it must never take the control path down.
        let _ = self.health.send(&h);
    }
}

impl Shell {
    /// A process whose launcher is gone stops the way a SIGTERM would stop it (drain, final
    /// health, exit 0): nothing would supervise, stop or restart it any more, and the next
    /// run of the instance would find it holding its channels.
    fn watch_parent(&mut self) {
        // SAFETY: getppid has no arguments and cannot fail.
        if self.orphaned || unsafe { libc::getppid() } == self.parent_pid {
            return;
        }
        self.orphaned = true;
        stderr_line(&format!(
            "steadytip-{}: the launcher (pid {}) is gone: stopping",
            self.name, self.parent_pid
        ));
        // Through the SIGTERM handler, so every loop stops at its usual check.
        // SAFETY: raise sends a signal to this thread; the handler only sets a flag.
        unsafe { libc::raise(libc::SIGTERM) };
    }
}

/// The one way a service reports a fatal error: one line on stderr naming the process, exit 1.
pub fn exit_on_error<E: std::fmt::Display>(name: &str, r: Result<(), E>) {
    if let Err(e) = r {
        stderr_line(&format!("steadytip-{name}: error: {e}"));
        std::process::exit(1);
    }
}

/// One line on stderr in one write: every process of a run shares the launcher's stderr, and
/// `eprintln!` writes its pieces separately, so lines of processes starting together came out
/// spliced into each other (`steadytip-steadytip-estimation: …`). A write of at most PIPE_BUF
/// (4096) bytes to a pipe is atomic.
pub fn stderr_line(line: &str) {
    use std::io::Write;
    let mut s = String::with_capacity(line.len() + 1);
    s.push_str(line);
    s.push('\n');
    let _ = std::io::stderr().lock().write_all(s.as_bytes());
}
