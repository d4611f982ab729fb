//! The short soak of CI: kills, stalls and corruptions of every process during a realtime run,
//! with a CPU-bound process on the chain's CPU and an outside process trying to publish
//! commands, leave no unsafe command, no command from stale or corrupt input, no outside
//! command at the actuators, no lost log sample, no crash and no orphan, and every restart is
//! an injected kill.

use std::process::Command;

#[test]
fn ten_kills_leave_the_pipeline_safe_and_the_log_whole() {
    let o = Command::new(env!("CARGO_BIN_EXE_steadytip"))
        .args([
            "soak",
            "--duration",
            "8",
            "--kills",
            "10",
            "--stalls",
            "3",
            "--corrupts",
            "4",
            "--seed",
            "11",
            "--load",
            "1",
            "--rogue",
        ])
        .args([
            "--json",
            "--instance",
            &format!("soak-ci-{}", std::process::id()),
        ])
        .output()
        .unwrap();
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}", String::from_utf8_lossy(&o.stderr));
    });
    assert_eq!(r["failure"], serde_json::Value::Null, "{r}");
    // A fault lands on a process already down (restarting) at most now and then.
    assert!(
        r["kills"].as_u64().unwrap() + r["skipped"].as_u64().unwrap() >= 10,
        "{r}"
    );
    assert_eq!(r["unsafe_commands"], 0, "{r}");
    // Every corruption (≥ 2 ms: 4 samples) reached actuation and was refused there.
    assert!(r["corrupts"].as_u64().unwrap() >= 1, "{r}");
    assert!(
        r["corrupt_flagged"].as_u64().unwrap() >= r["corrupts"].as_u64().unwrap(),
        "{r}"
    );
    assert_eq!(r["corrupt_acted"], 0, "{r}");
    assert_eq!(r["logger_samples_lost"], 0, "{r}");
    assert_eq!(r["crashes"], 0, "{r}");
    assert_eq!(r["unrecovered"], 0, "{r}");
    assert_eq!(r["restarts_accounted"], true, "{r}");
    assert_eq!(r["load"], 1, "{r}");
    // The rogue did try, and none of its commands reached the actuators.
    assert!(r["rogue_sent"].as_u64().unwrap() > 0, "{r}");
    assert_eq!(r["rogue_commands_applied"], 0, "{r}");
    // The instrument rejected its commands, each at most once.
    let rejected = r["rogue_commands_rejected"].as_u64().unwrap();
    assert!(
        rejected > 0 && rejected <= r["rogue_sent"].as_u64().unwrap(),
        "{r}"
    );
    // The intrusion shows: its samples were rejected and logged apart (foreign/command).
    assert!(
        r["degraded"]
            .as_array()
            .unwrap()
            .iter()
            .any(|d| d.as_str().unwrap().contains("outside process published")),
        "{r}"
    );
    assert_eq!(r["stale_commands_acted"], 0, "{r}");
    assert_eq!(r["motion_limit_violations"], 0, "{r}");
    assert_eq!(r["orphans"], 0, "{r}");
    assert!(
        r["fell_behind_s"].as_f64().unwrap() <= r["max_behind_s"].as_f64().unwrap(),
        "{r}"
    );
    for k in ["p50", "p90", "max"] {
        assert!(r["recovery_ms"][k].as_f64().is_some(), "{r}");
    }
    assert!(o.status.success(), "{r}");
}
