//! The pipeline's life cycle around its launcher: when the launcher dies (SIGKILL, no chance to
//! stop anything), every process of the run exits on its own, and the next run of the same
//! instance starts clean; a run refuses to start while any process still holds a node of its
//! instance.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use steadytip_runtime::{Bus, ClockMode};
use steadytip_tests::*;

/// Pid and command line of every live process whose command line names `instance` (the
/// launcher passes `--instance NAME` to each process it starts). Zombies have an empty command
/// line and are not listed: they hold nothing.
fn processes_of(instance: &str) -> Vec<(i32, String)> {
    let mut found = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return found;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let words: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|w| String::from_utf8_lossy(w).into_owned())
            .collect();
        if words.iter().any(|w| w == instance) {
            found.push((pid, words.join(" ")));
        }
    }
    found
}

/// Kills whatever of the instance is still alive when the test ends, so a failing test leaves
/// no orphans running on the machine.
struct KillLeftovers(String);

impl Drop for KillLeftovers {
    fn drop(&mut self) {
        for (pid, _) in processes_of(&self.0) {
            // SAFETY: kill takes plain integers; these are the test's own leftovers.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
    }
}

#[test]
fn a_sigkilled_launcher_leaves_no_process_and_the_next_run_starts_clean() {
    let _one_at_a_time = exclusive();
    let inst = instance("life-kill");
    let _cleanup = KillLeftovers(inst.clone());
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("out.mcap");
    let mut launcher = Command::new(bin("steadytip"))
        .args(["run", "--duration", "30", "--instance", &inst, "-q"])
        .arg("--record")
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The instrument starts last, once every other process has its ports open: the pipeline
    // is up when it is there. Then let samples flow for a moment.
    let t0 = Instant::now();
    while find_pid(&["steadytip-sim", &inst]).is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "the pipeline did not come up"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(1000));
    let before = processes_of(&inst);
    assert_eq!(
        before.len(),
        7,
        "the launcher and its six processes before the kill: {before:#?}"
    );

    launcher.kill().unwrap();
    launcher.wait().unwrap();
    let killed = Instant::now();
    // PR_SET_PDEATHSIG (SIGTERM) should take them all within ~100 ms; the must-show is 1 s.
    let mut left = processes_of(&inst);
    while !left.is_empty() && killed.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(10));
        left = processes_of(&inst);
    }
    let gone_ms = killed.elapsed().as_secs_f64() * 1e3;
    assert!(
        left.is_empty(),
        "alive 1 s after the launcher's SIGKILL: {left:#?}"
    );
    eprintln!("every process of the run gone {gone_ms:.0} ms after the launcher's SIGKILL");

    // The next run of the same instance: clean start, exit 0, and a summary of its own 3 s
    // only (the orphaned logger's segment of the first run is not counted).
    let sum = dir.path().join("s.json");
    let o = steadytip(&[
        "run",
        "--duration",
        "3",
        "--instance",
        &inst,
        "-q",
        "--record",
        rec.to_str().unwrap(),
        "--summary-json",
        sum.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let s = json(&sum);
    // A stage that stalls on a loaded host acts on the newest input and skips the rest, which
    // the logger counts as sequence gaps: a sample either arrived or is a gap, and together
    // they are this run's 3 s alone. The orphaned segment, if counted, would add thousands.
    for ch in ["raw", "calibrated", "state", "intent", "command", "truth"] {
        let n = s["samples"][ch].as_u64().unwrap_or(0);
        let gaps = s["seq_gaps"][ch].as_u64().unwrap_or(0);
        assert!(
            (5_998..=6_002).contains(&(n + gaps)) && n >= 5_700,
            "{ch}: {n} samples and {gaps} gaps in 3 s: {s}"
        );
    }
    assert_eq!(s["deaths"].as_array().map(Vec::len), Some(0), "{s}");
}

#[test]
fn a_run_refuses_to_start_while_a_process_holds_a_node_of_its_instance() {
    let _one_at_a_time = exclusive();
    let inst = instance("life-held");
    // This test process plays a leftover sensing process of the instance (no launcher alive).
    let held = Bus::open(&inst, "sensing", ClockMode::Realtime).unwrap();
    let o = steadytip(&["run", "--duration", "1", "--instance", &inst, "-q"]);
    let err = String::from_utf8_lossy(&o.stderr);
    // Refused as a second run of a running instance is: exit 2.
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let me = std::process::id().to_string();
    assert!(
        err.contains(&inst) && err.contains(&me) && err.contains("sensing"),
        "the refusal names the instance, the process and its pid {me}: {err}"
    );
    assert!(
        processes_of(&inst).is_empty(),
        "a refused run starts nothing"
    );
    drop(held);
    // Once the node is gone the same instance runs.
    let o = steadytip(&["run", "--duration", "1", "--instance", &inst, "-q"]);
    assert!(o.status.success(), "{}", text(&o));
}
