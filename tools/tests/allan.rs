//! `steadytip allan`: agreement with Python allantools, sim recordings, bursty stamps, and bad
//! input refused with a message and a non-zero exit, never a panic.

mod common;

use common::{data_dir, root, run, BIN};
use std::path::PathBuf;
use std::process::Command;

fn mpu6050() -> PathBuf {
    data_dir("").join("imu-static-mpu6050/unmoved-with-x-pointing-forward-10min_mpu6050.csv.gz")
}

fn json(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = run(args);
    assert_eq!(code, Some(0), "{args:?}: {err}");
    serde_json::from_str(&out).unwrap()
}

#[test]
fn agrees_with_allantools_within_2_percent() {
    let script = root().join("tests/python/allan_check.py");
    let o = match Command::new("python3")
        .arg(&script)
        .args(["--bin", BIN, "--tol", "0.02"])
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            eprintln!("SKIP agrees_with_allantools: python3 not runnable ({e})");
            return;
        }
    };
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    if o.status.code() == Some(77) {
        eprintln!("SKIP agrees_with_allantools: {err}");
        return;
    }
    println!("{out}");
    assert!(o.status.success(), "{out}\n{err}");
    assert!(
        out.contains("MPU6050 gx_dps") && out.trim_end().ends_with("OK"),
        "{out}"
    );
}

#[test]
fn mpu6050_gyro_has_white_noise_slope_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let svg = dir.path().join("gyro.svg");
    let v = json(&[
        "allan",
        mpu6050().to_str().unwrap(),
        "--channel",
        "gx_dps",
        "--channel",
        "gz_dps",
        "--scale",
        "0.017453292519943295",
        "--json",
        "--plot",
        svg.to_str().unwrap(),
    ]);
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 2);
    for ch in arr {
        // Index time base at (n − 1)/span ≈ 99.3 Hz (data README), not the burst spacing.
        let rate = ch["rate_hz"].as_f64().unwrap();
        assert!((rate - 99.3).abs() < 0.1, "rate {rate}");
        let pts = ch["points"].as_array().unwrap();
        let a = |i: usize| pts[i]["adev"].as_f64().unwrap();
        let t = |i: usize| pts[i]["tau_s"].as_f64().unwrap();
        // Gyro white noise dominates the first decades: slope −½ within the estimator's
        // scatter and the sensor's digital low-pass (±0.1).
        let slope = (a(6) / a(2)).ln() / (t(6) / t(2)).ln();
        assert!((slope + 0.5).abs() < 0.1, "slope {slope}");
        assert!(ch["terms"]["white_n"].as_f64().unwrap() > 0.0);
    }
    let text = std::fs::read_to_string(&svg).unwrap();
    assert!(text.starts_with("<svg") && text.contains("gx_dps"));
}

#[test]
fn sim_recording_channels_are_read() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("sim.mcap");
    let (code, _, err) = run(&[
        "run",
        "--in-process",
        "--duration",
        "1",
        "--clock",
        "lockstep",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let v = json(&[
        "allan",
        rec.to_str().unwrap(),
        "--channel",
        "accel_mps2[0]",
        "--channel",
        "raw.accel_v[3]",
        "--json",
    ]);
    let arr = v.as_array().unwrap();
    assert_eq!(arr[0]["channel"], "accel_mps2[0]");
    // 1 s at 2 kHz from the sample times in the headers.
    assert!((arr[0]["rate_hz"].as_f64().unwrap() - 2000.0).abs() < 1.0);
    assert!(arr[0]["samples"].as_u64().unwrap() >= 1900);
    assert!(arr[1]["points"].as_array().unwrap().len() >= 8);
    let (code, _, err) = run(&["allan", rec.to_str().unwrap(), "--channel", "nope[0]"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("nope[0]") && !err.contains("panicked"),
        "{err}"
    );
}

/// Bursty stamps: `index` uses the mean rate over the file and leaves values alone; `bin`
/// averages into bins on the stamps and reports lost bins.
#[test]
fn bursty_and_lossy_stamps() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bursty.csv");
    let mut text = String::from("t_s,v\n");
    let mut x: u64 = 12345;
    for i in 0..20_000u64 {
        let burst = i / 10;
        if burst % 40 == 7 {
            continue; // a lost burst
        }
        let t = burst as f64 * 0.1 + (i % 10) as f64 * 0.002;
        // xorshift: uniform white noise, no extra dependency
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        let v = (x % 10_000) as f64 / 10_000.0 - 0.5;
        text.push_str(&format!("{t},{v}\n"));
    }
    std::fs::write(&p, text).unwrap();
    let v = json(&["allan", p.to_str().unwrap(), "--json"]);
    let idx = &v[0];
    assert_eq!(idx["time_base"], "index");
    let rate = idx["rate_hz"].as_f64().unwrap();
    assert!(rate > 90.0 && rate < 100.0, "{rate}");
    let v = json(&[
        "allan",
        p.to_str().unwrap(),
        "--time-base",
        "bin",
        "--rate",
        "10",
        "--json",
    ]);
    let b = &v[0];
    assert_eq!(b["empty_bins"].as_u64().unwrap(), 2000 / 40);
    assert_eq!(b["samples"].as_u64().unwrap(), 2000);
}

#[test]
fn bad_input_is_refused_without_panic() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let many = |extra: &str| {
        let mut s = String::from("t_s,a\n");
        for i in 0..100 {
            s.push_str(&format!("{},{}\n", i as f64 * 0.01, (i % 7) as f64));
        }
        s.push_str(extra);
        s
    };
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec![write("empty.csv", "")], "empty file"),
        (vec![write("header.csv", "t_s,a\n")], "no data rows"),
        (vec![write("nan.csv", &many("1.0,nan\n"))], "row 101 is NaN"),
        (vec![write("text.csv", &many("1.0,abc\n"))], "not a number"),
        (
            vec![write("short.csv", "t_s,a\n0,1\n0.01,2\n")],
            "at least 3",
        ),
        (
            vec![write("ok.csv", &many("")), "--channel".into(), "b".into()],
            "no column named \"b\"",
        ),
        (
            vec![write("ok2.csv", &many("")), "--rate=-5".into()],
            "--rate",
        ),
        (vec![write("nostamp.csv", "a\n1\n2\n3\n4\n")], "give --rate"),
        (vec!["/nonexistent/x.csv".into()], "No such file"),
    ];
    for (args, needle) in cases {
        let mut full = vec!["allan".to_string()];
        full.extend(args.clone());
        let refs: Vec<&str> = full.iter().map(String::as_str).collect();
        let (code, _, err) = run(&refs);
        assert!(matches!(code, Some(c) if c != 0), "{args:?}: exit {code:?}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            err.to_lowercase().contains(&needle.to_lowercase()),
            "{args:?}: expected {needle:?} in {err}"
        );
    }
}
