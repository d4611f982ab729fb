//! `steadytip bench estimation`: the quaternion KF does not drift over a 10-minute simulated
//! run while pure integration of the same differential rate does; the figures have the issue's
//! shape; bad arguments are refused (exit 2).

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_steadytip");

fn row<'a>(v: &'a serde_json::Value, key: &str, name_prefix: &str) -> &'a serde_json::Value {
    v[key]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| {
            r["filter"]
                .as_str()
                .or(r["estimate"].as_str())
                .or(r["source"].as_str())
                .is_some_and(|n| n.starts_with(name_prefix))
        })
        .unwrap_or_else(|| panic!("no {key} row {name_prefix}: {v}"))
}

#[test]
fn quaternion_kf_does_not_drift_over_ten_minutes() {
    // In-process, as fast as the machine allows: 10 min of 2 kHz samples in ~20 s of CPU.
    let o = Command::new(BIN)
        .args(["bench", "estimation", "--json", "--duration", "600"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    let stage = row(&v, "orientation", "quaternion KF (differential");
    let triad = row(&v, "orientation", "TRIAD only");
    let integ = row(&v, "orientation", "pure integration");
    // Bounded: the fused error stays below the unfused TRIAD measurement it is corrected by,
    // never exceeds 5° (TRIAD's own worst samples are ~4× its RMS of ~3°), and the last
    // minute is no worse than the first (no drift: 25 % for the spread of a minute's RMS of
    // a slowly varying error, plus 0.1°).
    assert!(
        f(stage, "rms_deg") < f(triad, "rms_deg"),
        "{stage} vs {triad}"
    );
    assert!(f(stage, "max_deg") < 5.0, "{stage}");
    assert!(
        f(stage, "rms_last_deg") <= 1.25 * f(stage, "rms_first_deg") + 0.1,
        "{stage}"
    );
    // Pure integration of the same rate drifts without bound (the rate's random walk).
    assert!(
        f(integ, "rms_last_deg") > 20.0 * f(stage, "rms_last_deg"),
        "{integ} vs {stage}"
    );
    assert_eq!(v["resolution"].as_array().unwrap().len(), 3);
    // The tracker path is untouched by the inertial chain: its null tip is within the 10 µm
    // tracker noise in the tremor band.
    let tracker = row(&v, "tip", "tracker null tip");
    assert!(f(tracker, "rms_um") < 10.0, "{tracker}");
}

#[test]
fn bad_arguments_are_refused() {
    for args in [
        vec!["--duration", "1"],
        vec!["--gyro-noise-deg-s", "0"],
        vec!["--scenario", "no-such-scenario"],
    ] {
        let o = Command::new(BIN)
            .args(["bench", "estimation"])
            .args(&args)
            .output()
            .unwrap();
        assert_eq!(
            o.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}
