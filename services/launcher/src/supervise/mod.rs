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

mod process;
mod supervisor;

use process::*;
pub use supervisor::Supervisor;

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
