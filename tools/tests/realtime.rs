//! `run.realtime_priority` on a machine that does not allow SCHED_FIFO: the launcher says so
//! once on stderr, names what it needs and what running without it means, and the run goes
//! on, complete, on the normal scheduler (a bench without the privilege must still run).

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

/// The two tests start pipelines pinned to the same CPU: one at a time, or the SCHED_FIFO
/// one starves the one on the normal scheduler and the count below measures the other test.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn fifo_not_permitted_is_said_once_and_the_run_completes() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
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
    let said: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("SCHED_FIFO"))
        .collect();
    assert_eq!(
        said.len(),
        1,
        "one line about SCHED_FIFO, not one per process:\n{stderr}"
    );
    // The chain would take priorities 20 (instrument) … 24 (actuation): the top one is needed.
    let line = said[0];
    assert!(
        line.starts_with("steadytip run: warning: SCHED_FIFO not permitted")
            && line.contains("priority 24")
            && line.contains("CAP_SYS_NICE")
            && line.contains("RLIMIT_RTPRIO")
            && line.contains("normal scheduler")
            && line.contains("fall behind"),
        "{line}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let raw = s["samples"]["raw"].as_u64().unwrap();
    assert!((1998..=2002).contains(&raw), "raw: {raw} samples in 1 s");
    // On the normal scheduler a busy host makes inputs stale: actuation refuses those (never
    // acts on them), so commands may be missing — a third of them with a compiler running
    // beside the test — but none is computed from stale input, and most periods are answered.
    let commands = s["samples"]["command"].as_u64().unwrap();
    assert!(
        (1000..=2002).contains(&commands),
        "command: {commands} samples in 1 s"
    );
    assert_eq!(s["stale_commands_acted"], 0, "{s}");
    assert_eq!(s["deaths"].as_array().map(Vec::len), Some(0), "{s}");
}

#[test]
fn fifo_permitted_puts_the_chain_on_it_by_default() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // Where this test may use SCHED_FIFO (root or CAP_SYS_NICE or an rtprio limit, as on the
    // machines this is built on), a run without --config puts every chain process on it,
    // priorities rising along the chain, and the logger just below the chain.
    if steadytip_runtime::rt::fifo_permitted(14).is_err() {
        eprintln!("SCHED_FIFO not permitted here: nothing to check");
        return;
    }
    let inst = format!("rt-default-{}", std::process::id());
    let run = Command::new(env!("CARGO_BIN_EXE_steadytip"))
        .args(["run", "--duration", "4", "--quiet", "--instance", &inst])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let policy_of = |bin: &str| -> Option<(i32, i32)> {
        let pid = pid_of(bin, &inst)?;
        // SAFETY: plain queries of another process's scheduling.
        let policy = unsafe { libc::sched_getscheduler(pid) };
        let mut p = libc::sched_param { sched_priority: 0 };
        // SAFETY: as above; `p` is this test's child.
        unsafe { libc::sched_getparam(pid, &mut p) };
        Some((policy, p.sched_priority))
    };
    let t0 = std::time::Instant::now();
    while pid_of("steadytip-sim", &inst).is_none() {
        assert!(t0.elapsed().as_secs() < 15, "the pipeline did not come up");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let want = [
        ("steadytip-sim", libc::SCHED_FIFO, 10),
        ("steadytip-sensing", libc::SCHED_FIFO, 11),
        ("steadytip-estimation", libc::SCHED_FIFO, 12),
        ("steadytip-tremor", libc::SCHED_FIFO, 13),
        ("steadytip-actuation", libc::SCHED_FIFO, 14),
        ("steadytip-logger", libc::SCHED_FIFO, 9),
    ];
    // A process is there from its exec on and sets its scheduling a moment later, at start.
    for (bin, policy, prio) in want {
        let t0 = std::time::Instant::now();
        while policy_of(bin) != Some((policy, prio)) && t0.elapsed().as_secs() < 3 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert_eq!(policy_of(bin), Some((policy, prio)), "{bin}");
    }
    let out = run.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("SCHED_FIFO"), "{stderr}");
}

/// The pid of the process running `bin` for instance `inst`.
fn pid_of(bin: &str, inst: &str) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let words: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
        let is_bin = words
            .first()
            .is_some_and(|w| String::from_utf8_lossy(w).ends_with(bin));
        if is_bin && words.contains(&inst.as_bytes()) {
            return Some(pid);
        }
    }
    None
}
