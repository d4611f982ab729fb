//! Realtime process setup. Measured here (ARCHITECTURE.md): 1 ns timer slack and a chain that
//! shares one CPU give the lowest latency; SCHED_FIFO made it worse on this VM, so it is an
//! opt-in (`run.realtime_priority`, README "RT setup" has the side-by-side figures).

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
    // SAFETY: the cpu_set_t is ours; CPU_SET stays below CPU_SETSIZE.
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
    // SAFETY: the cpu_set_t is ours and zeroed; CPU_SET is bounds-checked above.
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
