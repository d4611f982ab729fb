//! `steadytip bench control`: a short closed-loop run has the documented JSON shape, every
//! controller on every task, sane figures (the predictive and the feedback controllers beat the
//! uncompensated tip on hold-still), and bad arguments fail cleanly.

mod common;

use common::BIN;
use std::process::Command;

#[test]
fn short_run_has_the_issue_shape() {
    let o = Command::new(BIN)
        .args([
            "bench",
            "control",
            "--json",
            "--duration",
            "5",
            "--warmup",
            "3",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["tasks"].as_array().unwrap();
    assert_eq!(rows.len(), 40, "{v}");
    for (task, sensing, c) in ["hold", "pointing", "tracing", "replay", "clamped"]
        .into_iter()
        .flat_map(|t| ["tracker", "imu"].map(|s| (t, s)))
        .flat_map(|(t, s)| ["none", "feedback", "feedback_ff", "predictive"].map(|c| (t, s, c)))
    {
        let r = rows
            .iter()
            .find(|r| r["task"] == task && r["sensing"] == sensing && r["controller"] == c)
            .unwrap_or_else(|| panic!("no row {task}/{sensing}/{c}: {v}"));
        for k in [
            "rms_um",
            "max_um",
            "reduction_vs_uncompensated_pct",
            "reduction_vs_feedback_pct",
            "attenuation_10hz_db",
        ] {
            assert!(r.get(k).is_some(), "{task}/{c} lacks {k}");
        }
        let rms = r["rms_um"].as_f64().unwrap();
        assert!(rms.is_finite() && rms >= 0.0 && r["max_um"].as_f64().unwrap() >= rms);
    }
    let get_in = |t: &str, s: &str, c: &str, k: &str| {
        rows.iter()
            .find(|r| r["task"] == t && r["sensing"] == s && r["controller"] == c)
            .unwrap()[k]
            .as_f64()
    };
    let get = |t: &str, c: &str, k: &str| get_in(t, "tracker", c, k);
    let none = get("hold", "none", "rms_um").unwrap();
    assert!(none > 10.0, "hold-still tremor {none} µm");
    for c in ["feedback", "feedback_ff", "predictive"] {
        let e = get("hold", c, "rms_um").unwrap();
        assert!(e < 0.8 * none, "{c}: {e} vs uncompensated {none}");
        assert!(get("hold", c, "attenuation_10hz_db").unwrap() < -3.0, "{c}");
    }
    assert!(get("hold", "predictive", "rms_um") < get("hold", "feedback", "rms_um"));
    // The IMU alone cancels tremor open loop, but not below its own noise, which the tracker
    // does not have (the noise bound of the tremor band is ~12 µm, `bench estimation`).
    let imu = get_in("hold", "imu", "predictive", "rms_um").unwrap();
    assert!(imu < 0.8 * none, "IMU-only {imu} vs uncompensated {none}");
    assert!(imu > get("hold", "predictive", "rms_um").unwrap(), "{imu}");
    // The clamped floor: no hand motion, so no attenuation figure and nothing to reduce.
    assert_eq!(get("clamped", "none", "rms_um"), Some(0.0));
    assert!(get("clamped", "predictive", "attenuation_10hz_db").is_none());
    assert!(v["floor_rms_um"].as_f64().is_some());
    // The real hand (M2S2 replay): every compensating controller reduces the error.
    let none = get("replay", "none", "rms_um").unwrap();
    for c in ["feedback", "feedback_ff", "predictive"] {
        assert!(get("replay", c, "rms_um").unwrap() < none, "replay {c}");
    }
}

/// The multi-process lockstep pipeline runs the same stages on the same simulated hand, so
/// its summary must agree with the in-process figure (bit-identical stages: to rounding of
/// the logged JSON, far inside the 10 % bound of `--vs-run`).
#[test]
fn multi_process_run_agrees_with_the_bench() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let o = Command::new(BIN)
        .current_dir(&root)
        .args([
            "bench",
            "control",
            "--json",
            "--duration",
            "5",
            "--warmup",
            "2",
            "--tasks",
            "hold",
            "--vs-run",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &v["vs_run"];
    let (run, bench) = (
        r["run_tip_error_rms_um"].as_f64().unwrap(),
        r["bench_tip_error_rms_um"].as_f64().unwrap(),
    );
    assert!(bench > 1.0, "{v}");
    assert!(
        (run - bench).abs() <= 0.01 * bench,
        "run {run} vs bench {bench}"
    );
    assert!(r["run_command"]
        .as_str()
        .unwrap()
        .contains("--clock lockstep"));
    // Both are scored after the summary's 3 s warm-up (not the table's --warmup 2), and the
    // figure vs intent alone (drift counted) agrees as well.
    assert_eq!(r["scored_after_s"].as_f64(), Some(3.0));
    let (run_i, bench_i) = (
        r["run_tip_error_vs_intent_rms_um"].as_f64().unwrap(),
        r["bench_rms_vs_intent_um"].as_f64().unwrap(),
    );
    assert!(
        (run_i - bench_i).abs() <= 0.01 * bench_i,
        "{run_i} vs {bench_i}"
    );
}

/// A run that does not do what the bench does (here its slew limit keeps the tip from
/// following) disagrees: a failed check, exit 1, after the figures, with both numbers named.
#[test]
fn a_vs_run_disagreement_is_a_failed_check() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("slow.toml");
    std::fs::write(&cfg, "[actuation]\nmax_slew_m_per_s = 0.0001\n").unwrap();
    let o = Command::new(BIN)
        .args([
            "bench",
            "control",
            "--json",
            "--duration",
            "5",
            "--tasks",
            "hold",
            "--hysteresis",
            "none",
            "--vs-run",
            "--run-config",
        ])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--vs-run") && e.contains("disagree"), "{e}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["vs_run"]["difference_pct"].as_f64().unwrap() > 10.0,
        "{v}"
    );
}

#[test]
fn bad_arguments_fail_cleanly() {
    let o = Command::new(BIN)
        .args(["bench", "control", "--duration", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{:?}", o);
    assert!(String::from_utf8_lossy(&o.stderr).contains("--duration"));
    let o = Command::new(BIN)
        .args(["bench", "control", "--hysteresis", "/nonexistent.toml"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent.toml"));
    let o = Command::new(BIN)
        .args(["bench", "control", "--identify-model", "pi"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--identify-model"));
    // --vs-run needs a run longer than the summary's warm-up.
    let o = Command::new(BIN)
        .args([
            "bench",
            "control",
            "--duration",
            "4",
            "--warmup",
            "1",
            "--vs-run",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("warm-up"));
}
