//! One supervised child: its record, how it died, and how it is started (its own process
//! group, killed with the launcher).

use super::*;

pub(super) struct Proc {
    pub(super) name: &'static str,
    pub(super) bin: PathBuf,
    pub(super) args: Vec<String>,
    pub(super) policy: ProcessPolicy,
    pub(super) pid: Option<i32>,
    pub(super) started: Instant,
    pub(super) restarts: u32,
    /// Doublings of the backoff so far (reset after a healthy life).
    pub(super) backoff_level: u32,
    pub(super) restart_at: Option<Instant>,
    /// Exited with 0 (the instrument at the end of its sample budget).
    pub(super) finished: bool,
}

/// What waitpid said about a child.
pub(super) fn describe(status: i32) -> (bool, String) {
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
pub(super) fn spawn_reaper() -> mpsc::Receiver<(i32, i32)> {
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
pub(super) fn child_setup(launcher: libc::pid_t) -> impl FnMut() -> std::io::Result<()> {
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
