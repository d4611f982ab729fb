//! `steadytip fit-hysteresis` on the real PICMA P-885 records, and its refusals.
//!
//! The real-data bounds are the targets: the validation RMSE of the best model must meet the
//! ≤ 0.2 µm goal, and every hysteresis model must beat the linear one by the margin hysteresis
//! (~15 % of the stroke, [NTU]) leaves to gain.

mod common;

use common::BIN;
use std::path::{Path, PathBuf};
use std::process::Command;
use steadytip_models::hysteresis::HysteresisModelFile;

/// The PICMA records beside the project root (see `steadytip_datasets::find_data_dir`).
fn data_dir() -> PathBuf {
    steadytip_datasets::find_data_dir(Path::new(env!("CARGO_MANIFEST_DIR")), "piezo-picma-p885")
        .expect("../shared/data/piezo-picma-p885 beside the project root (or set STEADYTIP_DATA)")
}

fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(BIN)
        .arg("fit-hysteresis")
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
fn fits_real_data_writes_a_loadable_model_and_tracks() {
    let d = data_dir();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("actuator.toml");
    let model = d.join("Model_Vi_Do.dat");
    let test = d.join("Test_Vi_Do_Di.dat");
    let (code, stdout, stderr) = run(&[
        model.to_str().unwrap(),
        "--model",
        "mpi",
        "--creep",
        "--pre-drive-v",
        "0",
        "--track",
        test.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, Some(0), "{stderr}");
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let val = j["models"][0]["validation"]["rmse_um"].as_f64().unwrap();
    assert!(val <= 0.2, "validation RMSE {val} um");
    let loaded =
        HysteresisModelFile::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(loaded.play.weights_um_per_v.iter().all(|w| *w >= 0.0));
    assert!((loaded.fit.as_ref().unwrap().validation_rmse_um - val).abs() < 1e-12);
    let track = j["tracking"].as_array().unwrap();
    let get = |what: &str| {
        track
            .iter()
            .find(|t| t["what"].as_str().unwrap().starts_with(what))
            .unwrap_or_else(|| panic!("{what} in {track:?}"))["rmse_um"]
            .as_f64()
            .unwrap()
    };
    // Through its own forward model the inverse is exact (up to the delay look-ahead at the
    // end of the record); through a plant fitted on the other record it must still beat the
    // uncompensated drive severalfold.
    assert!(get("sim: our mpi inverse, plant = the same") < 1e-6);
    let unc = get("sim: uncompensated, plant fitted");
    let comp = get("sim: our mpi inverse, plant fitted");
    assert!(comp < 0.25 * unc, "{comp} vs {unc}");
}

#[test]
fn hysteresis_models_beat_linear_on_validation() {
    let model = data_dir().join("Model_Vi_Do.dat");
    let mut val = vec![];
    for (kind, ops) in [("linear", "auto"), ("pi", "10")] {
        let (code, stdout, stderr) = run(&[
            model.to_str().unwrap(),
            "--model",
            kind,
            "--operators",
            ops,
            "--json",
        ]);
        assert_eq!(code, Some(0), "{stderr}");
        let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        val.push(j["models"][0]["validation"]["rmse_um"].as_f64().unwrap());
    }
    assert!(val[1] < 0.3 * val[0], "pi {} vs linear {}", val[1], val[0]);
}

/// A 5 kHz record of another layout (a header with an empty index field, named columns, a
/// time column) from the simulator's stack with a 10 ms pure delay and its hysteresis: read
/// by column and time flags, the delay is found and the model file records the true rate.
#[test]
fn a_5khz_table_with_a_10ms_delay_is_read_by_its_columns() {
    use steadytip_sim::{DriveConfig, Manipulator, ManipulatorConfig, Waveform};
    const RATE_HZ: f64 = 5000.0;
    let mut cfg = ManipulatorConfig::default();
    cfg.creep.enabled = false;
    cfg.dynamics.enabled = false;
    cfg.delay.enabled = true;
    cfg.delay.delay_s = 0.010;
    let drive = DriveConfig {
        enabled: true,
        waveform: Waveform::Multisine,
        seed: 3,
        band_hz: [0.5, 8.0],
        components: 5,
        ..DriveConfig::default()
    };
    let mut m = Manipulator::new(&cfg, &drive, 1.0 / RATE_HZ).unwrap();
    let mut text = String::from(",time_s,dac_v,stack_um\n");
    for k in 0..(12.0 * RATE_HZ) as u64 {
        let v = m.drive_voltages(k).unwrap()[0];
        m.advance_to(k + 1);
        let z = m.extension_m()[0] * 1e6;
        text += &format!("{k},{:.7},{v:.6},{z:.6}\n", k as f64 / RATE_HZ);
    }
    let dir = tempfile::tempdir().unwrap();
    let (data, out) = (dir.path().join("rig.csv"), dir.path().join("m.toml"));
    std::fs::write(&data, text).unwrap();
    let data = data.to_str().unwrap();
    let cols = ["--input", "dac_v", "--output", "stack_um", "--model", "pi"];
    let (code, stdout, stderr) = run(&[
        [data].as_slice(),
        &cols,
        &["--time", "time_s", "--json", "--out", out.to_str().unwrap()],
    ]
    .concat());
    assert_eq!(code, Some(0), "{stderr}");
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let d = j["models"][0]["delay_samples"].as_f64().unwrap() / RATE_HZ;
    eprintln!("found delay {d} s");
    assert!((0.009..=0.012).contains(&d), "delay {d} s");
    assert_eq!(j["models"][0]["anchor_rmse_um"], serde_json::Value::Null);
    // The search reached 15 ms (75 samples) and the delay found is inside it.
    assert_eq!(j["max_delay_samples"], 75);
    let loaded =
        HysteresisModelFile::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    // The median step of a 7-decimal time column: 5 kHz to 1e-12.
    assert!(
        (loaded.sample_rate_hz / RATE_HZ - 1.0).abs() < 1e-9,
        "{}",
        loaded.sample_rate_hz
    );
    assert!(
        (loaded.delay_s - d).abs() < 1e-9,
        "{} vs {d}",
        loaded.delay_s
    );
    // A rate that contradicts the time column, a column that is not there: refused.
    let (code, _, stderr) = run(&[
        [data].as_slice(),
        &cols,
        &["--time", "time_s", "--rate", "200"],
    ]
    .concat());
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("contradicts"), "{stderr}");
    let (code, _, stderr) = run(&[
        data, "--input", "volts", "--output", "stack_um", "--rate", "5000",
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("dac_v"), "{stderr}");
}

#[test]
fn bad_input_is_refused_without_panic() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let row = |v: f64, z: f64| format!("{v}\t0\t0\t0\t{z}\t0\t0\n");
    let constant: String = (0..2000).map(|k| row(1.0, k as f64)).collect();
    let short: String = (0..50).map(|k| row(k as f64 / 50.0, k as f64)).collect();
    let mut nan: String = (0..10).map(|k| row(k as f64, 1.0)).collect();
    nan.push_str("1\t0\t0\t0\tnan\t0\t0\n");
    let cases = [
        (
            "/nonexistent/Model.dat".to_string(),
            "/nonexistent/Model.dat",
        ),
        (write("cols.dat", "1\t2\t3\n"), "columns"),
        (
            write("text.dat", "1\t2\t3\t4\tfive\t6\t7\n"),
            "not a number",
        ),
        (write("nan.dat", &nan), "line 11"),
        (write("const.dat", &constant), "constant"),
        (write("short.dat", &short), "too short"),
        (write("empty.dat", ""), "no data rows"),
    ];
    for (path, needle) in &cases {
        let (code, _, stderr) = run(&[path, "--model", "pi"]);
        assert_eq!(code, Some(2), "{path}: {stderr}");
        assert!(
            stderr.contains(needle) && !stderr.contains("panicked"),
            "{path}: {stderr}"
        );
    }
    let model = data_dir().join("Model_Vi_Do.dat");
    let (code, _, stderr) = run(&[model.to_str().unwrap(), "--operators", "zero"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("--operators"), "{stderr}");
}
