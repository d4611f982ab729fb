//! `steadytip calibrate` on simulated calibration procedures: [NTU]'s figures (linear ≈ 300
//! → phenomenological ≈ 31 mm/s², rated noise 22.1), scored both by the command (against the
//! gravity directions it finds in the data) and here against the simulator's truth; the fitted
//! file in the sensing stage beats the nominal numbers on a hold recording; bad input exits 2.

mod common;

use common::{st, stderr};
use std::path::{Path, PathBuf};
use steadytip_contract::{RawSample, ACCEL_AXES};
use steadytip_models::calibration::Calibration;
use steadytip_models::{Sensing, SensingConfig};
use steadytip_sim::{
    calibration_schedule, sample_time_s, CalMotion, Instrument, Scenario, SimConfig,
};

fn sim(dir: &Path, name: &str, scenario: &str, duration: &str, seed: &str) -> PathBuf {
    let rec = dir.join(format!("{name}.mcap"));
    let o = st(&[
        "sim",
        "-q",
        "--scenario",
        scenario,
        "--duration",
        duration,
        "--seed",
        seed,
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    rec
}

fn raw_of(rec: &Path) -> Vec<RawSample> {
    steadytip_record::read_messages(rec)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "raw")
        .map(|m| m.decode::<RawSample>().unwrap())
        .collect()
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Truth-scored RMSE of a calibration on the quasi-static samples (holds and rolls) of a
/// simulated calibration run whose raw samples are `raw`.
fn truth_rmse(cfg: &SimConfig, raw: &[RawSample], cal: &Calibration) -> f64 {
    let schedule = calibration_schedule(&cfg.calibration);
    let mut inst = Instrument::new(cfg).unwrap();
    let mut err = Vec::new();
    for (k, r) in raw.iter().enumerate() {
        let (again, _) = inst.sample(k as u64);
        assert_eq!(again.accel_v, r.accel_v, "the recording is this simulation");
        let t = sample_time_s(k as u64);
        let seg = schedule.iter().rev().find(|s| s.start_s <= t).unwrap();
        if matches!(seg.motion, CalMotion::Move { .. }) {
            continue;
        }
        let f = inst.specific_force_body_mps2(t);
        let a = cal.accel_mps2(&r.accel_v, &[true; 6], None);
        for c in 0..6 {
            err.push(a[c].unwrap() - f[c / 2][ACCEL_AXES[c]]);
        }
    }
    rms(&err)
}

fn calibrate(rec: &Path, out: &Path, extra: &[&str]) -> (serde_json::Value, Calibration) {
    let mut args = vec![
        "calibrate",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let o = st(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let text = std::fs::read_to_string(out).unwrap();
    (v, Calibration::from_toml("out", &text).unwrap())
}

#[test]
fn sim_calibration_reproduces_the_seed_figures_and_beats_nominal_on_a_hold() {
    let dir = tempfile::tempdir().unwrap();
    let rec = sim(dir.path(), "cal", "calibration", "100", "1");
    let out = dir.path().join("calib.toml");
    let (rep, cal) = calibrate(&rec, &out, &[]);
    let lin = rep["linear_score"]["held_out_rmse_mps2"].as_f64().unwrap();
    let phen = rep["phenomenological_score"]["held_out_rmse_mps2"]
        .as_f64()
        .unwrap();
    let cfg = SimConfig {
        scenario: Scenario::Calibration,
        seed: 1,
        ..SimConfig::default()
    };
    let raw = raw_of(&rec);
    let mut lin_cal = cal.clone();
    lin_cal.model = steadytip_models::calibration::AccelModel::Linear;
    let lin_truth = truth_rmse(&cfg, &raw, &lin_cal);
    let phen_truth = truth_rmse(&cfg, &raw, &cal);
    println!(
        "calibrate (data-only score): linear {:.1}, phenomenological {:.1} mm/s²; vs truth: \
         linear {:.1}, phenomenological {:.1} mm/s² (seed 300 / 31, noise 22.1)",
        lin * 1e3,
        phen * 1e3,
        lin_truth * 1e3,
        phen_truth * 1e3
    );
    for (name, v, want) in [
        ("linear", lin, 0.300),
        ("phenomenological", phen, 0.031),
        ("linear vs truth", lin_truth, 0.300),
    ] {
        assert!(
            (v / want - 1.0).abs() < 0.15,
            "{name}: {v} (want {want} ± 15 %)"
        );
    }
    // Against truth the data-only fit is worse than a fit on the fixture's true angles (31):
    // the tilt of the tilted rolls is not observable from the accelerometers alone (see the
    // report); still ~7× better than linear.
    assert!(
        phen_truth < 0.050 && phen_truth < 0.2 * lin_truth,
        "{phen_truth}"
    );
    assert!(rep["segments"].as_array().unwrap().len() >= 9);

    // The file in the sensing stage, on a hold recording (hand-held, tremor): lower error than
    // the nominal numbers against the true specific force.
    let hold = sim(dir.path(), "hold", "hold", "5", "3");
    let hold_raw = raw_of(&hold);
    let hcfg = SimConfig {
        seed: 3,
        ..SimConfig::default()
    };
    let mut inst = Instrument::new(&hcfg).unwrap();
    let nominal = SensingConfig::default();
    let with_file = SensingConfig {
        calibration_file: Some(out.to_str().unwrap().to_string()),
        ..SensingConfig::default()
    };
    let mut s_nom = Sensing::new(&nominal).unwrap();
    // As the sensing process does: the shell reads the file, the stage takes the model.
    let cal = steadytip_models::files::calibration(&with_file).unwrap();
    let mut s_cal = Sensing::with_calibration(&with_file, cal).unwrap();
    assert!(s_cal.calibration().is_some());
    let (mut e_nom, mut e_cal) = (Vec::new(), Vec::new());
    for (k, r) in hold_raw.iter().enumerate() {
        let (again, _) = inst.sample(k as u64);
        assert_eq!(again.accel_v, r.accel_v);
        let f = inst.specific_force_body_mps2(sample_time_s(k as u64));
        let (a, b) = (s_nom.step(r), s_cal.step(r));
        assert_eq!(b.valid_mask & 0x3f, 0x3f);
        for c in 0..6 {
            let t = f[c / 2][ACCEL_AXES[c]];
            e_nom.push(a.accel_mps2[c] - t);
            e_cal.push(b.accel_mps2[c] - t);
        }
    }
    let (n, c) = (rms(&e_nom), rms(&e_cal));
    println!(
        "hold: accel RMSE vs truth nominal {:.1} mm/s², calibrated {:.1} mm/s²",
        n * 1e3,
        c * 1e3
    );
    assert!(c < 0.25 * n && c < 0.045, "nominal {n}, calibrated {c}");
}

#[test]
fn linear_only_and_bad_input_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.toml");
    let outs = out.to_str().unwrap();
    // Missing file.
    let o = st(&["calibrate", "/nonexistent/x.mcap", "--out", outs]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no such file"), "{}", stderr(&o));
    // A hold recording: one orientation, not six.
    let hold = sim(dir.path(), "hold", "hold", "3", "1");
    let o = st(&["calibrate", hold.to_str().unwrap(), "--out", outs]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("too few static segments"),
        "{}",
        stderr(&o)
    );
    // Wrong channel: absent, or present without voltages.
    let o = st(&[
        "calibrate",
        hold.to_str().unwrap(),
        "--out",
        outs,
        "--channel",
        "nope",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no samples on channel nope"),
        "{}",
        stderr(&o)
    );
    let o = st(&[
        "calibrate",
        hold.to_str().unwrap(),
        "--out",
        outs,
        "--channel",
        "truth",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no accel_v"), "{}", stderr(&o));
    // Not an MCAP file.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, "not a log").unwrap();
    let o = st(&["calibrate", junk.to_str().unwrap(), "--out", outs]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // Only the six positions (cut before the rolls): linear works, phenomenological refused.
    let six = sim(dir.path(), "six", "calibration", "35", "2");
    let o = st(&["calibrate", six.to_str().unwrap(), "--out", outs]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("tilted"), "{}", stderr(&o));
    let (rep, cal) = calibrate(&six, &out, &["--model", "linear"]);
    assert!(cal.phenomenological.is_none());
    assert!(rep["phenomenological_score"].is_null());
    assert!(!out.with_extension("partial").exists());
}

#[test]
#[ignore]
fn diagnose_reference_directions() {
    use steadytip_fit::calibration::{fit_procedure, FitOptions, ProcedureSample};
    let cfg = SimConfig {
        scenario: Scenario::Calibration,
        seed: 1,
        ..SimConfig::default()
    };
    let mut inst = Instrument::new(&cfg).unwrap();
    let mut samples = Vec::new();
    let mut truth = Vec::new();
    for k in 0..200_000u64 {
        let (r, _) = inst.sample(k);
        samples.push(ProcedureSample {
            accel_v: r.accel_v,
            mag_ut: [0.0; 3],
            temp_c: 25.0,
        });
        let f = inst.specific_force_body_mps2(sample_time_s(k))[0];
        truth.push(f / f.norm());
    }
    let r = fit_procedure(&samples, &FitOptions::default()).unwrap();
    for s in &r.segments {
        let errs: Vec<nalgebra::Vector3<f64>> = r
            .reference
            .iter()
            .filter(|(k, _)| *k >= s.start && *k < s.end)
            .map(|(k, d)| nalgebra::Vector3::from(*d) - truth[*k + 20])
            .collect();
        let n = errs.len() as f64;
        let mean = errs.iter().sum::<nalgebra::Vector3<f64>>() / n;
        let rmsn = (errs.iter().map(|e| e.norm_squared()).sum::<f64>() / n).sqrt();
        println!(
            "{:?} {:.1}-{:.1}s pos {:?}: dir error rms {:.2} mrad, mean [{:.2} {:.2} {:.2}] mrad",
            s.kind,
            s.start as f64 / 2000.0,
            s.end as f64 / 2000.0,
            s.position,
            rmsn * 1e3,
            mean.x * 1e3,
            mean.y * 1e3,
            mean.z * 1e3
        );
    }
}
