//! Realtime process setup. Measured here (docs/architecture.md): 1 ns timer slack and a chain that
//! shares one CPU give the lowest latency. SCHED_FIFO was worse than the normal scheduler on a
//! quiet VM, but it is what keeps the chain at 2 kHz once another process wants the chain's CPU
//! (README "RT setup"), so the shipped default uses it where it is permitted.

/// Apply the realtime settings; returns warnings (a bench without the privilege should still
/// run, and say what it could not do).
pub fn setup(cpu: Option<usize>, lock_memory: bool) -> Vec<String> {
    let mut warnings = Vec::new();
    // SAFETY: prctl with PR_SET_TIMERSLACK takes a plain integer.
    if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } != 0 {
        warnings.push(format!("timer slack: {}", std::io::Error::last_os_error()));
    }
    if let Some(cpu) = cpu {
        if let Err(e) = pin_to_cpu(cpu) {
            warnings.push(e);
        }
    }
    if lock_memory {
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            warnings.push(format!("mlockall: {}", std::io::Error::last_os_error()));
        }
    }
    warnings
}

/// SCHED_FIFO at `priority` (1–99) for the whole process. Returns a warning where it is not
/// permitted (no CAP_SYS_NICE / RLIMIT_RTPRIO): the process then runs on the normal scheduler.
pub fn set_fifo(priority: u8) -> Option<String> {
    if priority == 0 {
        return None;
    }
    if priority > 99 {
        return Some(format!(
            "SCHED_FIFO priority {priority}: must be 1..=99; normal scheduler kept"
        ));
    }
    let param = libc::sched_param {
        sched_priority: libc::c_int::from(priority),
    };
    // SAFETY: sched_setscheduler on ourselves (pid 0) with a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        return Some(format!(
            "SCHED_FIFO priority {priority} not permitted ({}): normal scheduler kept \
             (needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority})",
            std::io::Error::last_os_error()
        ));
    }
    None
}

/// Whether this process may put a thread on SCHED_FIFO at `priority` (1–99): tried on a
/// throwaway thread (`sched_setscheduler(0, …)` changes the calling thread only), so the
/// caller's own scheduling is untouched. The error says why not, in words a user can act on.
pub fn fifo_permitted(priority: u8) -> Result<(), String> {
    if priority == 0 {
        return Ok(());
    }
    let tried = std::thread::Builder::new()
        .name("fifo-probe".into())
        .spawn(move || {
            let param = libc::sched_param {
                sched_priority: libc::c_int::from(priority),
            };
            // SAFETY: sched_setscheduler on the calling thread with a valid sched_param.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        })
        .map_err(|e| format!("cannot start a thread to try it: {e}"))?
        .join()
        .map_err(|_| "the thread trying it panicked".to_string())?;
    tried.map_err(|e| {
        let mut limit = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes into `limit` only.
        let rtprio = if unsafe { libc::getrlimit(libc::RLIMIT_RTPRIO, &mut limit) } == 0 {
            limit.rlim_cur.to_string()
        } else {
            "unknown".into()
        };
        format!(
            "priority {priority}: {e}; it needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least \
             {priority}, and this process has RLIMIT_RTPRIO {rtprio}"
        )
    })
}

/// The CPUs this process may run on now (its affinity mask), in increasing order.
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: the cpu_set_t is a local; sched_getaffinity fills at most its size.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return (0..cpu_count()).collect();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|c| libc::CPU_ISSET(*c, &set))
            .collect()
    }
}

/// Number of CPUs online (not just those this process is allowed on now).
pub fn cpu_count() -> usize {
    // SAFETY: sysconf reads a system constant.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 {
        1
    } else {
        n as usize
    }
}

/// Allow the calling thread on every online CPU again. A child inherits its parent's CPU set,
/// so the launcher, pinned off the chain's CPU, calls this between fork and exec.
/// Async-signal-safe: one syscall on a stack value.
pub fn unpin() -> std::io::Result<()> {
    // SAFETY: the cpu_set_t is a local; CPU_SET stays below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        let n =
            libc::sysconf(libc::_SC_NPROCESSORS_ONLN).clamp(1, libc::CPU_SETSIZE as libc::c_long);
        for c in 0..n as usize {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Pin the calling thread to `cpu`; the error names the CPU and why.
pub fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    if cpu >= cpu_count() || cpu >= libc::CPU_SETSIZE as usize {
        return Err(format!(
            "cpu {cpu} does not exist here ({} CPUs): not pinned",
            cpu_count()
        ));
    }
    // SAFETY: the cpu_set_t is a local and zeroed; CPU_SET is bounds-checked above.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!(
                "pin to cpu {cpu}: {}",
                std::io::Error::last_os_error()
            ));
        }
    }
    Ok(())
}
