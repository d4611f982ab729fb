//! `steadytip identify` on simulator data with an undeclared effect (the tool sees only the
//! recording), on CSV files with unseen column names, and on bad input.

mod common;

use common::BIN;
use std::path::Path;
use std::process::Command;

/// Switches off every actuator effect but the ones under test.
const QUIET_ACTUATOR: [&str; 4] = [
    "manipulator.creep.enabled=false",
    "manipulator.dynamics.enabled=false",
    "manipulator.delay.enabled=false",
    "manipulator.amplifier.enabled=false",
];

fn sim(dir: &Path, name: &str, sets: &[&str]) -> std::path::PathBuf {
    let out = dir.join(name);
    let mut c = Command::new(BIN);
    c.args([
        "sim",
        "--scenario",
        "actuator-id",
        "--duration",
        "10",
        "-q",
        "--record",
    ])
    .arg(&out);
    for s in QUIET_ACTUATOR.iter().chain(sets) {
        c.args(["--set", s]);
    }
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    out
}

fn identify(args: &[&str]) -> serde_json::Value {
    let o = Command::new(BIN)
        .arg("identify")
        .args(args)
        .args(["--json", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn effects(j: &serde_json::Value) -> Vec<String> {
    j["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["effect"].as_str().unwrap().to_string())
        .collect()
}

fn first_fall(j: &serde_json::Value) -> f64 {
    let r0 = j["rmse_initial"].as_f64().unwrap();
    let r1 = j["steps"][0]["rmse_after"].as_f64().unwrap();
    let floor = j["noise_floor"].as_f64().unwrap();
    (r0 - r1) / (r0 - floor)
}

#[test]
fn actuator_hysteresis_on_vs_off() {
    let dir = tempfile::tempdir().unwrap();
    let on = sim(dir.path(), "on.mcap", &[]);
    let off = sim(
        dir.path(),
        "off.mcap",
        &["manipulator.hysteresis.enabled=false"],
    );
    let model = dir.path().join("model.toml");
    let rep = dir.path().join("rep");
    let j = identify(&[
        on.to_str().unwrap(),
        "--model",
        "actuator",
        "--out",
        model.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]);
    for k in [
        "model",
        "rmse_initial",
        "rmse_final",
        "noise_floor",
        "residual_white",
        "steps",
    ] {
        assert!(j.get(k).is_some(), "no {k} in {j}");
    }
    let e = effects(&j);
    assert_eq!(e[0], "hysteresis", "{e:?}");
    assert!(first_fall(&j) >= 0.5, "{j}");
    // The model file the actuation stage loads.
    let text = std::fs::read_to_string(&model).unwrap();
    let m = steadytip_models::hysteresis::HysteresisModelFile::from_toml_str(&text).unwrap();
    assert_ne!(m.model, steadytip_models::hysteresis::ModelKind::Linear);
    assert!(rep.join("report.md").exists() && rep.join("spectra.svg").exists());
    assert!(rep.join("step1_hysteresis.svg").exists());
    // Hysteresis off: no hysteresis-like effect is reported. (The recording's truth follows
    // the command one sample late, a real delay the tool may find.)
    let j = identify(&[off.to_str().unwrap(), "--model", "actuator"]);
    let e = effects(&j);
    assert!(
        e.iter().all(|x| x == "delay"),
        "false positive with hysteresis off: {e:?}"
    );
}

#[test]
fn actuator_delay() {
    let dir = tempfile::tempdir().unwrap();
    let f = sim(
        dir.path(),
        "delay.mcap",
        &[
            "manipulator.hysteresis.enabled=false",
            "manipulator.delay.enabled=true",
            "manipulator.delay.delay_s=0.005",
        ],
    );
    let j = identify(&[f.to_str().unwrap(), "--model", "actuator"]);
    let e = effects(&j);
    assert_eq!(e[0], "delay", "{e:?}");
    let lag = j["steps"][0]["params"]["lag_samples"].as_f64().unwrap();
    assert!((10.0..=12.0).contains(&lag), "lag {lag}");
    assert!(first_fall(&j) >= 0.5, "{j}");
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn csv_with_unseen_names_and_headerless() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = String::from("time_x,drive,Ambient Temp,response\n");
    let mut h = String::new();
    for i in 0..4000 {
        let t = i as f64 / 500.0;
        let u =
            (std::f64::consts::TAU * 0.7 * t).sin() + 0.5 * (std::f64::consts::TAU * 1.9 * t).sin();
        let temp = 20.0 + 3.0 * (std::f64::consts::TAU * 0.05 * t).sin();
        let noise = ((i * 7919) % 1000) as f64 / 1000.0 - 0.5;
        let y = 3.0 * u + 0.4 * (temp - 20.0) + 0.01 * noise;
        s += &format!("{t},{u},{temp},{y}\n");
        h += &format!("{t}\t{u}\t{temp}\t{y}\n");
    }
    let f = write(dir.path(), "a.csv", &s);
    let j = identify(&[
        &f, "--output", "response", "--inputs", "drive", "--rate", "500",
    ]);
    assert_eq!(effects(&j)[0], "temperature", "{j}");
    let g = write(dir.path(), "b.dat", &h);
    let j = identify(&[&g, "--output", "c4", "--inputs", "c2", "--rate", "500"]);
    assert_eq!(effects(&j)[0], "coupling", "{j}");
    let out = dir.path().join("m.toml");
    let o = Command::new(BIN)
        .args([
            "identify", &g, "--output", "c4", "--inputs", "c2", "--rate", "500", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success());
    let t: toml::Value = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(t["term"].as_array().unwrap().len() >= 3);

    // A header with an empty first field (a spreadsheet's index column), columns by number,
    // the rate from the time column (which is then no candidate regressor).
    let indexed: String = s
        .lines()
        .enumerate()
        .map(|(i, l)| match i {
            0 => format!(",{l}\n"),
            _ => format!("{}, {l}\n", i - 1),
        })
        .collect();
    let f = write(dir.path(), "indexed.csv", &indexed);
    let j = identify(&[&f, "--output", "5", "--inputs", "3", "--time", "2"]);
    assert_eq!(effects(&j)[0], "temperature", "{j}");
    assert!(
        (j["rate_hz"].as_f64().unwrap() - 500.0).abs() < 1e-6,
        "{}",
        j["rate_hz"]
    );
    assert_eq!(j["output"], "response");
    let o = Command::new(BIN)
        .args([
            "identify", &f, "--output", "5", "--inputs", "3", "--time", "2", "--rate", "200",
        ])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("contradicts"));
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let mut ok = String::from("t,u,y,k\n");
    let mut nan = ok.clone();
    for i in 0..1000 {
        let t = i as f64 * 1e-3;
        ok += &format!("{t},{},{},1\n", t.sin(), 2.0 * t.sin());
        nan += &format!(
            "{t},{},{},1\n",
            t.sin(),
            if i == 500 {
                "NaN".into()
            } else {
                (2.0 * t.sin()).to_string()
            }
        );
    }
    let cases = [
        (
            write(dir.path(), "empty.csv", ""),
            vec!["--output", "y", "--inputs", "u"],
            "empty",
        ),
        (
            write(dir.path(), "nan.csv", &nan),
            vec!["--output", "y", "--inputs", "u"],
            "non-finite",
        ),
        (
            write(dir.path(), "ok.csv", &ok),
            vec!["--output", "y", "--inputs", "k"],
            "constant",
        ),
        (
            write(dir.path(), "ok2.csv", &ok),
            vec!["--output", "y", "--inputs", "nope"],
            "nope",
        ),
        (
            write(dir.path(), "short.csv", "t,u,y\n0,1,2\n0.1,2,3\n0.2,3,5\n"),
            vec!["--output", "y", "--inputs", "u"],
            "too few",
        ),
        (
            write(dir.path(), "text.csv", "t,u,y\n0,a,2\n"),
            vec!["--output", "y", "--inputs", "u"],
            "not a number",
        ),
        (write(dir.path(), "ok3.csv", &ok), vec![], "--output"),
        (
            write(dir.path(), "ok4.csv", &ok),
            vec!["--output", "y", "--inputs", "u", "--exclude", "nope"],
            "--exclude",
        ),
        (
            write(
                dir.path(),
                "nan_input.csv",
                &nan.replace("t,u,y,k", "t,y,u,k"),
            ),
            vec!["--output", "y", "--inputs", "u"],
            "non-finite",
        ),
    ];
    for (f, args, msg) in cases {
        let o = Command::new(BIN)
            .arg("identify")
            .arg(&f)
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{f}: {err}");
        assert!(err.contains(msg), "{f}: {err}");
        assert!(!err.contains("panicked"), "{f}: {err}");
    }
}

/// The actuator's own tracking error in a run, µm RMS: the commanded tip displacement
/// (`command.tip_offset_m`, body frame) against the displacement the manipulator really made
/// (`truth.tip_pos_m − truth.null_tip_pos_m`, world frame, rotated into the body frame) one
/// sample later, when the command has acted; after the first 0.5 s.
fn actuator_error_um(rec: &Path) -> f64 {
    use std::collections::BTreeMap;
    use steadytip_contract::{CommandSample, TruthSample};
    let (mut cmd, mut truth) = (BTreeMap::new(), BTreeMap::new());
    for m in steadytip_record::read_messages(rec).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "command" => {
                let c: CommandSample = m.decode().unwrap();
                cmd.insert(c.header.seq, c.tip_offset_m);
            }
            "truth" => {
                let t: TruthSample = m.decode().unwrap();
                truth.insert(t.header.seq, t);
            }
            _ => {}
        }
    }
    let (mut sq, mut n) = (0.0, 0usize);
    for (seq, t) in &truth {
        let Some(off) = seq.checked_sub(1).and_then(|k| cmd.get(&k)) else {
            continue;
        };
        if *seq < 1000 {
            continue;
        }
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            t.handle_quat[0],
            t.handle_quat[1],
            t.handle_quat[2],
            t.handle_quat[3],
        ));
        let made =
            q.inverse() * nalgebra::Vector3::from_fn(|i, _| t.tip_pos_m[i] - t.null_tip_pos_m[i]);
        sq += (nalgebra::Vector3::from(*off) - made).norm_squared();
        n += 1;
    }
    assert!(n > 1000, "{n} matched samples in {}", rec.display());
    (sq / n as f64).sqrt() * 1e6
}

/// Closing the loop: identify the actuator blind on an open-loop recording
/// with every stack effect of the simulator on, write the model with `--out`, and run the
/// pipeline with it as `actuation.hysteresis_file`: the actuator's tracking error (the stage
/// the model serves; the tip error also carries estimation and tremor-filter errors) falls
/// against the same run with the nominal linear actuator model.
#[test]
fn identified_actuator_model_lowers_the_tip_error() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("id.mcap");
    let o = Command::new(BIN)
        .args(["sim", "--scenario", "actuator-id", "--duration", "10", "-q"])
        .arg("--record")
        .arg(&rec)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let model = dir.path().join("actuator.toml");
    let j = identify(&[
        rec.to_str().unwrap(),
        "--model",
        "actuator",
        "--out",
        model.to_str().unwrap(),
    ]);
    assert!(!effects(&j).is_empty(), "{j}");
    let errors_um = |file: Option<&Path>| -> (f64, f64) {
        let name = if file.is_some() { "with" } else { "without" };
        let cfg = dir.path().join(format!("{name}.toml"));
        let mut text = String::from("[sim]\nseed = 3\nscenario = \"tracing\"\n");
        if let Some(f) = file {
            text += &format!(
                "\n[actuation]\nhysteresis_file = {:?}\n",
                f.to_str().unwrap()
            );
        }
        std::fs::write(&cfg, text).unwrap();
        let summary = dir.path().join(format!("{name}.json"));
        let run = dir.path().join(format!("{name}.mcap"));
        let o = Command::new(BIN)
            .args(["run", "--in-process", "--duration", "6", "-q", "--config"])
            .arg(&cfg)
            .arg("--record")
            .arg(&run)
            .arg("--summary-json")
            .arg(&summary)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
        (
            actuator_error_um(&run),
            s["tip_error_rms_um"].as_f64().unwrap(),
        )
    };
    let (nominal, identified) = (errors_um(None), errors_um(Some(&model)));
    eprintln!(
        "actuator tracking error RMS: nominal model {:.3} um, identified {:.3} um; tip error {:.3} -> {:.3} um",
        nominal.0, identified.0, nominal.1, identified.1
    );
    assert!(
        identified.0 < 0.5 * nominal.0,
        "{identified:?} vs {nominal:?}"
    );
    assert!(identified.1 < nominal.1, "{identified:?} vs {nominal:?}");
}

/// The shared real recordings, written by nobody here: the effects identify must find on the
/// PICMA stack (measured: hysteresis removes 86 % of the linear model's 3.34 µm, the record's
/// final error is 0.126 µm; on the test record's drive alone hysteresis then creep leave
/// 0.290 µm), and on the unmoved MPU6050 nothing (its gyro and accelerometer are at their
/// noise floor: a step there would be a false positive). Tolerances: 20 % on each figure.
#[test]
fn effects_found_on_the_shared_real_recordings() {
    let picma = common::data_dir("piezo-picma-p885");
    let at = |f: &str| picma.join(f).display().to_string();
    // The displacement (column 5) from the drive (column 1) at the records' 200 Hz.
    let stack = |f: &str, more: &[&str]| {
        let file = at(f);
        let args = [
            &[
                file.as_str(),
                "--output",
                "c5",
                "--inputs",
                "c1",
                "--rate",
                "200",
            ],
            more,
        ];
        identify(&args.concat())
    };
    let model = stack("Model_Vi_Do.dat", &[]);
    let found = effects(&model);
    assert_eq!(
        found.first().map(String::as_str),
        Some("hysteresis"),
        "{found:?}"
    );
    assert!(found.iter().any(|e| e == "creep"), "{found:?}");
    let r0 = model["rmse_initial"].as_f64().unwrap();
    let r1 = model["steps"][0]["rmse_after"].as_f64().unwrap();
    assert!(r1 < (1.0 - 0.8 * 0.862) * r0, "hysteresis: {r0} -> {r1}");
    let fin = model["rmse_final"].as_f64().unwrap();
    assert!(fin < 1.2 * 0.126, "final {fin} um");
    // As an actuator model: what the stage's model file has no term for (the periodic part,
    // the FIR dynamics) is said, in the report and the file, not dropped.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("actuator.toml");
    let act = stack(
        "Model_Vi_Do.dat",
        &["--model", "actuator", "--out", out.to_str().unwrap()],
    );
    let said: Vec<&str> = act["not_representable"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let file = std::fs::read_to_string(&out).unwrap();
    for kind in effects(&act)
        .iter()
        .filter(|k| ["periodic", "dynamics", "drift"].contains(&k.as_str()))
    {
        assert!(
            said.iter().any(|l| l.contains(&format!(": {kind} ("))),
            "{kind}: {said:?}"
        );
        assert!(
            file.contains(&format!(
                "# found, not representable in the actuation stage's model: {kind} ("
            )),
            "{kind}"
        );
    }
    assert!(!said.is_empty(), "{:?}", effects(&act));
    steadytip_models::hysteresis::HysteresisModelFile::from_toml_str(&file).unwrap();

    let test = stack("Test_Vi_Do_Di.dat", &["--exclude", "c2,c3,c9,c10,c11"]);
    let found = effects(&test);
    assert_eq!(&found[..2], ["hysteresis", "creep"], "{found:?}");
    let after_creep = test["steps"][1]["rmse_after"].as_f64().unwrap();
    assert!(after_creep < 1.2 * 0.290, "{after_creep} um");

    let mpu = common::data_dir("imu-static-mpu6050")
        .join("unmoved-with-x-pointing-forward-10min_mpu6050.csv.gz")
        .display()
        .to_string();
    for out in ["gx_dps", "ax_g"] {
        let j = identify(&[&mpu, "--output", out, "--rate", "99.3", "--exclude", "t_s"]);
        assert!(effects(&j).is_empty(), "{out}: {:?}", effects(&j));
        let (r, floor) = (
            j["rmse_final"].as_f64().unwrap(),
            j["noise_floor"].as_f64().unwrap(),
        );
        assert!(r < 1.05 * floor, "{out}: {r} against the floor {floor}");
    }
}
