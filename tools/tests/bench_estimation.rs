//! `steadytip bench estimation`: the quaternion KF does not drift over a 10-minute simulated
//! run while pure integration of the same differential rate does; the figures have the documented
//! shape; bad arguments are refused (exit 2).

mod common;

use common::BIN;
use std::process::Command;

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
    // The band-pass on the tip velocity keeps the slow errors (attitude error × g, the
    // integrated rate's walk) out of the double integral, and the rotation term uses the raw
    // rate: what is left is the IMU's noise. Within 1.5× the noise bound computed from the
    // simulated IMU's Allan terms (a leak alone let through 21 mm against 35 µm; the
    // drift-corrected rate 2× the bound), and the bound itself is below the band's motion.
    let inertial = row(&v, "tip", "inertial");
    let signal = f(&v, "tip_band_signal_rms_um");
    let bound = &v["tip_noise_bound"];
    assert!(
        f(inertial, "rms_um") <= 1.5 * f(bound, "total_um"),
        "{inertial} vs {bound}"
    );
    assert!(
        f(bound, "total_um") > 0.0 && f(bound, "total_um") < signal,
        "{bound} vs {signal} µm"
    );
}

fn bench(args: &[&str]) -> serde_json::Value {
    let o = Command::new(BIN)
        .args(["bench", "estimation", "--json", "--pose-duration", "0"])
        .args(args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn num(r: &serde_json::Value, k: &str) -> f64 {
    r[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing in {r}"))
}

#[test]
fn one_sample_resolution_follows_the_levers_and_reproduces_the_seed_table() {
    // Measured in the simulator, the one-sample rate resolution of the accelerometer array
    // is σ_Ω̇·T with σ_Ω̇ = √2·σ_A/lever from the geometry (a std estimate over 28 000 samples
    // has a 0.4 % spread: 3 %), and the gyro reads its white noise (1.41 °/s).
    for (levers, seed_axes) in [(None, &[][..]), (Some(["82.9", "20.3"]), &[1usize, 2][..])] {
        let mut args = vec!["--duration", "15"];
        if let Some(l) = &levers {
            args.extend(["--levers-mm", l[0], l[1]]);
        }
        let v = bench(&args);
        let rows = v["resolution"].as_array().unwrap();
        for r in rows {
            let (got, want) = (num(r, "accel_6a_deg_s"), num(r, "accel_6a_predicted_deg_s"));
            assert!((got / want - 1.0).abs() < 0.03, "{r}");
            assert!((num(r, "gyro_3g3a_deg_s") / 1.41 - 1.0).abs() < 0.03, "{r}");
        }
        // With the levers [NTU]'s figures imply, the axes that have them reproduce its
        // improvements (131× about y with the axial lever, 32× about z with the radial one)
        // to the 3 % above; x keeps the radial lever, which no placement of [NTU]'s three
        // dual-axis chips avoids (`kinematics::slender_geometry`).
        for &i in seed_axes {
            let r = &rows[i];
            assert!(
                (num(r, "improvement") / num(r, "seed_improvement") - 1.0).abs() < 0.05,
                "{r}"
            );
        }
    }
}

#[test]
fn the_gyro_rate_source_runs_the_stage_on_the_instruments_gyroscope() {
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sim-gyro.toml");
    let v = bench(&["--duration", "15", "--config", cfg.to_str().unwrap()]);
    let stage = row(&v, "orientation", "quaternion KF (gyro + TRIAD): the stage");
    let diff = row(&v, "orientation", "quaternion KF, analytic solver");
    // The gyro's 1.41 °/s white noise integrates to a far smaller attitude walk than the
    // differential rate's (0.07 rad/s/√s about x and z): well under the differential chain's
    // error, and the stage reads the gyro itself (its rate error is the gyro's noise).
    assert!(
        num(stage, "rms_deg") < 0.5 * num(diff, "rms_deg"),
        "{stage} vs {diff}"
    );
    let rate = row(&v, "rate", "gyro + QKF: the stage");
    let raw = row(&v, "rate", "3-gyro raw");
    // The bench's own gyro chain runs `gyro_orientation_defaults`: the shipped config must be
    // exactly that tuning (the same numbers, so the same output bit for bit).
    assert_eq!(
        rate["std_deg_s"],
        row(&v, "rate", "3-gyro + QKF")["std_deg_s"]
    );
    for i in 0..3 {
        let (a, b) = (
            rate["std_deg_s"][i].as_f64().unwrap(),
            raw["std_deg_s"][i].as_f64().unwrap(),
        );
        assert!((a / b - 1.0).abs() < 0.05, "{rate} vs {raw}");
    }
}

#[test]
fn bad_arguments_are_refused() {
    for args in [
        vec!["--duration", "1"],
        vec!["--gyro-noise-deg-s", "0"],
        vec!["--scenario", "no-such-scenario"],
        vec!["--levers-mm", "0", "10"],
        vec!["--levers-mm", "50", "nan"],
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

#[test]
fn tracker_pose_filters_are_compared_on_the_same_run() {
    let o = Command::new(BIN)
        .args([
            "bench",
            "estimation",
            "--json",
            "--duration",
            "4.5",
            "--pose-duration",
            "8",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let f = |r: &serde_json::Value, k: &str| {
        r[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {r}"))
    };
    let noise = f(&v["noise"], "tracker_pos_m") * 1e6;
    let rot = f(&v["noise"], "tracker_rot_rad") * 1e6;
    let raw = row(&v, "tracker_pose", "raw tracker");
    let ca = row(&v, "tracker_pose", "CA per axis");
    let seed = row(&v, "tracker_pose", "seed 15-state, u = 0");
    let literal = row(
        &v,
        "tracker_pose",
        "seed 15-state, u = B·R·Δe, seed's literal",
    );
    // Scored against the sample the tracker saw, the raw reading is the tracker's white
    // noise alone: 3-D RMS √3·σ, to the sampling spread of 10 000 samples (< 1 %; 5 % margin).
    let sqrt3 = 3f64.sqrt();
    for (k, sigma) in [
        ("tip_pos_rms_um", noise),
        ("handle_pos_rms_um", noise),
        ("handle_rot_rms_urad", rot),
    ] {
        let r = f(raw, k) / (sqrt3 * sigma);
        assert!((0.95..1.05).contains(&r), "{k}: {raw}");
    }
    // Both tunings average over ≳ 10 samples: well below the raw noise. [Micron]'s 15-state
    // filter filters the handle pose, which the CA stage passes through.
    assert!(
        f(ca, "tip_pos_rms_um") < 0.5 * f(raw, "tip_pos_rms_um"),
        "{ca}"
    );
    assert!(
        f(seed, "handle_pos_rms_um") < 0.5 * f(raw, "handle_pos_rms_um"),
        "{seed}"
    );
    assert!(
        f(seed, "handle_rot_rms_urad") < 0.75 * f(raw, "handle_rot_rms_urad"),
        "{seed}"
    );
    assert_eq!(f(ca, "handle_pos_rms_um"), f(raw, "handle_pos_rms_um"));
    // Same position tuning ([Micron]'s diagonal Q is the white-jerk Q's diagonal): the tip
    // errors agree to a few per cent (the off-diagonal terms are ~dt-small).
    let tr = f(seed, "tip_pos_rms_um") / f(ca, "tip_pos_rms_um");
    assert!((0.95..1.05).contains(&tr), "{seed} vs {ca}");
    // [Micron]'s literal Q/R ratio of 100 leaves the position gain ≈ 1: no smoothing.
    assert!(
        f(literal, "tip_pos_rms_um") > 0.9 * f(raw, "tip_pos_rms_um"),
        "{literal}"
    );
    assert!(ca["handle_vel_rms_mm_s"].is_null() && !seed["tip_vel_rms_mm_s"].is_null());
}

#[test]
fn bad_pose_duration_is_refused() {
    let o = Command::new(BIN)
        .args(["bench", "estimation", "--pose-duration", "2"])
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--pose-duration"));
}
