//! `steadytip bench tremor`: the documented JSON shape on a CSV it has never seen, and clear
//! errors (exit code 2, the file named, no panic) for bad input.

mod common;

use common::BIN;
use std::f64::consts::PI;
use std::process::Command;

/// A synthetic recording in the M2S2 layout: 250 Hz, mm, 10 Hz tremor of 10 µm on slow motion.
fn write_recording(path: &std::path::Path, seconds: f64) {
    let n = (seconds * 250.0) as usize;
    let mut s = String::new();
    for k in 0..n {
        let t = k as f64 / 250.0;
        // Tremor on every axis (the score is the mean over axes; an axis without tremor has
        // no reference to remove).
        let tr = |ph: f64| 0.010 * (2.0 * PI * 10.0 * t + ph).sin();
        let v = 0.3 * (2.0 * PI * 0.3 * t).sin();
        s += &format!(
            "{k}.000000,{:.6},{:.6},{:.6},200.0\n",
            5.0 + v + tr(0.0),
            6.0 + tr(1.0),
            7.0 - v + tr(2.0)
        );
    }
    std::fs::write(path, s).unwrap();
}

fn bench(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(BIN)
        .args(["bench", "tremor", "--sim-s", "0"])
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn json_has_every_filter_on_an_unseen_file() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("unseen.csv");
    write_recording(&f, 12.0);
    let (code, out, err) = bench(&["--data", f.to_str().unwrap(), "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rows = v["results"].as_array().unwrap();
    let filters: Vec<&str> = rows.iter().map(|r| r["filter"].as_str().unwrap()).collect();
    for name in [
        "flc",
        "wflc",
        "wflc_flc",
        "bmflc",
        "kf",
        "bandpass",
        "apcbp",
        "awf",
        "lsfir_oracle",
    ] {
        assert!(filters.contains(&name), "{name} missing: {filters:?}");
    }
    for r in rows {
        for key in [
            "tremor_removed_pct",
            "tremor_removed_pct_at_latency",
            "delay_ms",
            "us_per_sample",
        ] {
            assert!(r[key].as_f64().is_some_and(f64::is_finite), "{key}: {r}");
        }
        assert_eq!(r["file"], "unseen.csv");
        assert_eq!(
            r.as_object().unwrap().len(),
            6,
            "exactly the documented fields: {r}"
        );
    }
    // A clean 10 Hz tremor in the middle of the band is easy: the default filter removes most
    // of it (the reference itself passes 10 Hz with gain |H|² ≈ 1).
    let awf = rows.iter().find(|r| r["filter"] == "awf").unwrap();
    assert!(awf["tremor_removed_pct"].as_f64().unwrap() > 80.0, "{awf}");

    // The default 2 ms is half a sample at 250 Hz, scored as asked, not rounded to a sample.
    assert_eq!(
        v["horizon_samples"].as_f64(),
        Some(0.5),
        "{}",
        v["horizon_samples"]
    );
    // Every filter that predicts does better than reusing its estimate (on a 10 Hz sinusoid
    // that costs 2 sin(π·10·0.002) = 12.5 % of it); the KF does not predict.
    let summary = v["summary"].as_array().unwrap();
    let pct = |name: &str, key: &str| {
        summary.iter().find(|r| r["filter"] == name).unwrap()[key]
            .as_f64()
            .unwrap()
    };
    for name in [
        "flc", "wflc", "wflc_flc", "bmflc", "bandpass", "apcbp", "awf",
    ] {
        let (pred, last) = (
            pct(name, "mean_removed_pct_at_latency"),
            pct(name, "mean_last_value_pct_at_latency"),
        );
        assert!(
            pred > last,
            "{name}: prediction {pred} vs last value {last}"
        );
    }
    assert_eq!(
        pct("kf", "mean_removed_pct_at_latency"),
        pct("kf", "mean_last_value_pct_at_latency")
    );
}

/// On the shared real recordings, where the FLC family's rotated coefficients and the KF's
/// rotated resonators once scored below reusing the estimate (FLC 10.0 % against 17.0 % at a
/// rounded 4 ms): every prediction now at least matches its own last value.
#[test]
fn predictions_beat_the_last_value_on_real_tremor() {
    let data = common::data_dir("tremor-m2s2");
    let (code, out, err) = bench(&["--data", data.to_str().unwrap(), "--json"]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for r in v["summary"].as_array().unwrap() {
        let name = r["filter"].as_str().unwrap();
        let (pred, last) = (
            r["mean_removed_pct_at_latency"].as_f64().unwrap(),
            r["mean_last_value_pct_at_latency"].as_f64().unwrap(),
        );
        assert!(
            pred >= last,
            "{name}: prediction {pred} vs last value {last}"
        );
    }
}

#[test]
fn bad_input_is_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.csv");
    let (code, _, err) = bench(&["--data", missing.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("nope.csv") && !err.contains("panicked"),
        "{err}"
    );

    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "0,1,2,3,4\n1,1,oops,3,4\n").unwrap();
    let (code, _, err) = bench(&["--data", bad.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("bad.csv: line 2"), "{err}");

    let short = dir.path().join("short.csv");
    write_recording(&short, 2.0);
    let (code, _, err) = bench(&["--data", short.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("short.csv: too short"), "{err}");
}
