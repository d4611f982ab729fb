//! `run.realtime_priority` on a machine that does not allow SCHED_FIFO: every chain process
//! says so on stderr, names the priority and what it needs, and the run goes on, complete, on
//! the normal scheduler (a bench without the privilege must still run).

use std::os::unix::process::CommandExt;
use std::process::Command;

/// linux/capability.h (the libc crate does not export the capability numbers).
const CAP_SYS_NICE: libc::c_ulong = 23;

/// Take the SCHED_FIFO privilege away from the child: RLIMIT_RTPRIO 0 (what an unprivileged
/// user has by default) and, where we may, CAP_SYS_NICE out of the bounding set, so that even
/// root loses it across exec. Async-signal-safe: syscalls on stack values only.
fn without_rt_privilege(cmd: &mut Command) {
    // SAFETY: setrlimit and prctl between fork and exec, on values owned by this frame.
    unsafe {
        cmd.pre_exec(|| {
            let none = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &none) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // EPERM here means we never had CAP_SETPCAP, so we hold no CAP_SYS_NICE to lose
            // either (short of an unusual capability set, which the assertion below reports).
            libc::prctl(libc::PR_CAPBSET_DROP, CAP_SYS_NICE, 0, 0, 0);
            Ok(())
        });
    }
}

#[test]
fn fifo_not_permitted_warns_per_process_and_the_run_completes() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("run.toml");
    std::fs::write(
        &cfg,
        format!(
            "[run]\ninstance = \"rt-denied-{}\"\nclock = \"realtime\"\nduration_s = 1.0\n\
             realtime_priority = 20\n",
            std::process::id()
        ),
    )
    .unwrap();
    let summary = d.path().join("s.json");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_steadytip"));
    cmd.arg("run")
        .arg("--config")
        .arg(&cfg)
        .arg("--quiet")
        .arg("--summary-json")
        .arg(&summary);
    without_rt_privilege(&mut cmd);
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed: {stderr}");
    // Priorities rise along the chain from 20: instrument 20 … actuation 24.
    for (pos, name) in ["instrument", "sensing", "estimation", "tremor", "actuation"]
        .iter()
        .enumerate()
    {
        let line = stderr
            .lines()
            .find(|l| l.contains(&format!("steadytip-{name}: warning: SCHED_FIFO")))
            .unwrap_or_else(|| panic!("no SCHED_FIFO warning from {name}:\n{stderr}"));
        let prio = 20 + pos;
        assert!(
            line.contains(&format!("priority {prio} not permitted"))
                && line.contains("normal scheduler kept")
                && line.contains("CAP_SYS_NICE"),
            "{name}: {line}"
        );
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    for ch in ["raw", "command"] {
        let n = s["samples"][ch].as_u64().unwrap();
        assert!((1998..=2002).contains(&n), "{ch}: {n} samples in 1 s");
    }
    assert_eq!(s["deaths"].as_array().map(Vec::len), Some(0), "{s}");
}
