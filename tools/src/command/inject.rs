//! `steadytip inject`: a fault against a running pipeline, from outside. The target's pid is
//! read from its own health channel (every process reports its pid there), so this needs no
//! pid file and works on any instance; the launcher, the target's parent, then sees the death
//! and restarts it per policy.

use super::{Execute, Outcome};
use crate::CliError;
use std::time::Duration;
use steadytip_contract::PROCESSES;
use steadytip_contract::{health_channel, HealthSample};
use steadytip_launcher::faults::{CorruptMode, CORRUPTIBLE};
use steadytip_runtime::{Bus, ClockMode, Role};

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("fault").required(true).args(["kill", "stop", "corrupt"])))]
pub struct InjectArgs {
    /// SIGKILL this process.
    #[arg(long, value_name = "PROCESS", value_parser = clap::builder::PossibleValuesParser::new(PROCESSES))]
    pub kill: Option<String>,
    /// SIGSTOP this process, SIGCONT after --for.
    #[arg(long, value_name = "PROCESS", value_parser = clap::builder::PossibleValuesParser::new(PROCESSES))]
    pub stop: Option<String>,
    /// Make this process (instrument, sensing, estimation or tremor) publish corrupted output
    /// for --for seconds, the way given by --mode. Delivered as a queued signal
    /// (SIGRTMIN+2, mode and length in its value) that the process's shell honours.
    #[arg(long, value_name = "PROCESS", value_parser = clap::builder::PossibleValuesParser::new(CORRUPTIBLE))]
    pub corrupt: Option<String>,
    /// How --corrupt corrupts: nan | out_of_range | seq_jump | time_backwards.
    #[arg(long, default_value = "nan", value_parser = CorruptMode::parse)]
    pub mode: CorruptMode,
    /// Wait this long first, s.
    #[arg(long, default_value_t = 0.0)]
    pub at: f64,
    /// Length of a stop or a corruption, s.
    #[arg(long = "for", default_value_t = 0.05)]
    pub for_s: f64,
    /// Instance of the running pipeline.
    #[arg(long, default_value = "steadytip")]
    pub instance: String,
}

/// The pid a running process last reported on its health channel.
fn pid_of(instance: &str, process: &str) -> Result<i32, CliError> {
    let bus = Bus::open(
        instance,
        &format!("inject-{}", std::process::id()),
        ClockMode::Realtime,
    )
    .map_err(|e| CliError::Io(e.to_string()))?;
    let h = bus
        .input::<HealthSample>(&health_channel(process), Role::Recorder)
        .map_err(|e| CliError::Io(e.to_string()))?;
    // Health comes at 10 Hz; history gives the last ones at once if there are any.
    let deadline = std::time::Instant::now() + Duration::from_millis(500);
    let mut pid = None;
    while std::time::Instant::now() < deadline {
        while let Ok(Some(s)) = h.recv() {
            pid = Some(s.pid as i32);
        }
        if pid.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let pid = pid.ok_or_else(|| {
        CliError::Usage(format!(
            "no health from {process} of instance {instance} within 0.5 s: is it running?"
        ))
    })?;
    // SAFETY: signal 0 only checks that the pid exists.
    if unsafe { libc::kill(pid, 0) } != 0 {
        return Err(CliError::Usage(format!(
            "{process} of instance {instance} last reported pid {pid}, which is gone"
        )));
    }
    Ok(pid)
}

fn inject(a: &InjectArgs) -> Result<String, CliError> {
    let (process, sig) = match (&a.kill, &a.stop, &a.corrupt) {
        (Some(p), None, None) => (p, libc::SIGKILL),
        (None, Some(p), None) => (p, libc::SIGSTOP),
        (None, None, Some(p)) => (p, 0),
        _ => {
            return Err(CliError::Usage(
                "give one of --kill, --stop or --corrupt".into(),
            ))
        }
    };
    let mode = a.mode;
    if a.corrupt.is_some() && !CORRUPTIBLE.contains(&process.as_str()) {
        return Err(CliError::Usage(format!(
            "--corrupt {process}: expected one of {} (actuation is the last line of defence, \
             the logger publishes no samples)",
            CORRUPTIBLE.join(", ")
        )));
    }
    if !PROCESSES.contains(&process.as_str()) {
        return Err(CliError::Usage(format!(
            "unknown process {process:?}; expected one of {}",
            PROCESSES.join(", ")
        )));
    }
    for (name, v, hi) in [("--at", a.at, 3600.0), ("--for", a.for_s, 60.0)] {
        if !(v.is_finite() && (0.0..=hi).contains(&v)) {
            return Err(CliError::Usage(format!(
                "{name} {v}: must be in 0..={hi} s"
            )));
        }
    }
    std::thread::sleep(Duration::from_secs_f64(a.at));
    let pid = pid_of(&a.instance, process)?;
    let t_ns = steadytip_runtime::clock::now_ns();
    if a.corrupt.is_some() {
        if a.for_s <= 0.0 {
            return Err(CliError::Usage(
                "--for: a corruption needs a length > 0".into(),
            ));
        }
        let ms = (a.for_s * 1e3).round() as u32;
        steadytip_runtime::guard::request_corruption(pid, mode, ms)
            .map_err(|e| CliError::Io(format!("corrupt {process} (pid {pid}): {e}")))?;
        return Ok(format!(
            "{process} (pid {pid}) publishes {} output from {t_ns} ns for {:.3} s",
            mode.name(),
            a.for_s
        ));
    }
    // SAFETY: sending a signal to a pid we just checked.
    if unsafe { libc::kill(pid, sig) } != 0 {
        return Err(CliError::Io(format!(
            "signal {process} (pid {pid}): {}",
            std::io::Error::last_os_error()
        )));
    }
    if sig == libc::SIGSTOP {
        std::thread::sleep(Duration::from_secs_f64(a.for_s));
        // SAFETY: as above.
        unsafe { libc::kill(pid, libc::SIGCONT) };
        return Ok(format!(
            "stopped {process} (pid {pid}) at {t_ns} ns for {:.3} s",
            a.for_s
        ));
    }
    Ok(format!("killed {process} (pid {pid}) at {t_ns} ns"))
}

impl Execute for InjectArgs {
    fn run(self) -> Result<Outcome, CliError> {
        inject(&self).map(|m| Outcome::text(m + "\n"))
    }
}
