//! `steadytip estimate`: orientation on the real RepoIMU recording vs Vicon, side by side with
//! Python `ahrs` (must beat Mahony's RMS in the same run), static MPU6050 without drift, bad
//! rows coasted, bad files refused.

mod common;

use common::{data_dir, root, BIN};
use std::path::PathBuf;
use std::process::Command;

fn repoimu() -> PathBuf {
    data_dir("").join("imu-repoimu-vicon/repoIMU.csv")
}

fn estimate(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(BIN)
        .arg("estimate")
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn quats(csv: &str) -> Vec<[f64; 5]> {
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("t,qw,qx,qy,qz"));
    lines
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|f| f.parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3], v[4]]
        })
        .collect()
}

fn angle_deg(a: &[f64; 5], b: &[f64; 5]) -> f64 {
    let dot = (a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4]).abs();
    2.0 * dot.min(1.0).acos().to_degrees()
}

#[test]
fn beats_ahrs_on_repoimu_in_the_same_run() {
    let script = root().join("tests/python/ahrs_compare.py");
    let o = match Command::new("python3")
        .arg(&script)
        .args([
            "--bin",
            BIN,
            "--data",
            repoimu().to_str().unwrap(),
            "--assert-better",
        ])
        .output()
    {
        Ok(o) => o,
        Err(e) => {
            eprintln!("SKIP beats_ahrs: python3 not runnable ({e})");
            return;
        }
    };
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    if o.status.code() == Some(77) {
        eprintln!("SKIP beats_ahrs: {err}");
        return;
    }
    println!("{out}");
    assert!(o.status.success(), "{out}\n{err}");
    for name in ["steadytip QKF", "ahrs EKF", "ahrs Madgwick", "ahrs Mahony"] {
        assert!(out.contains(name), "{out}");
    }
}

/// 655 s at rest: after the first 30 s the attitude stays within a degree of where it was
/// (gyro bias ~0.08 rad/s on x would integrate to > 3000°).
#[test]
fn static_mpu6050_does_not_drift() {
    let f = data_dir("")
        .join("imu-static-mpu6050/unmoved-with-x-pointing-forward-10min_mpu6050.csv.gz");
    let (code, out, err) = estimate(&["--imu-csv", f.to_str().unwrap(), "--format", "mpu6050"]);
    assert_eq!(code, Some(0), "{err}");
    let q = quats(&out);
    assert!(q.len() > 60_000);
    let t0 = q[0][0];
    let reference = q.iter().find(|r| r[0] - t0 >= 30.0).unwrap();
    let worst = q
        .iter()
        .filter(|r| r[0] - t0 >= 30.0)
        .map(|r| angle_deg(r, reference))
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "moved {worst}° while at rest");
    assert!(err.contains("mag rejected"), "{err}");
}

/// NaN rows, an empty field and a 0.2 s gap in a copy of the real file: every row is written,
/// all finite, the bad ones are counted, and the attitude after the damage matches the clean
/// run's within a degree.
#[test]
fn bad_rows_are_flagged_and_coasted() {
    let text = std::fs::read_to_string(repoimu()).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let data = 2; // two header rows
    let mut fields = |i: usize, f: &dyn Fn(&mut Vec<String>)| {
        let mut v: Vec<String> = lines[data + i].split(';').map(String::from).collect();
        f(&mut v);
        lines[data + i] = v.join(";");
    };
    fields(1000, &|v| v[8] = "NaN".into()); // gyro x
    fields(1500, &|v| v[6] = String::new()); // empty accel y
    fields(2000, &|v| v[12] = "nan".into()); // mag y
                                             // 0.2 s gap: drop 20 rows.
    lines.drain(data + 3000..data + 3020);
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, lines.join("\n") + "\n").unwrap();
    let (code, out, err) = estimate(&["--imu-csv", bad.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    let q = quats(&out);
    assert_eq!(q.len(), lines.len() - data);
    assert!(q.iter().all(|r| r.iter().all(|v| v.is_finite())));
    for needle in [
        "gyro invalid 1",
        "accel rejected 1",
        "mag rejected 2",
        "time gap 1",
    ] {
        assert!(err.contains(needle), "{needle}: {err}");
    }
    let (_, clean, _) = estimate(&["--imu-csv", repoimu().to_str().unwrap()]);
    let clean = quats(&clean);
    let last_bad = q.last().unwrap();
    let last_clean = clean.last().unwrap();
    assert!((last_bad[0] - last_clean[0]).abs() < 1e-9);
    let d = angle_deg(last_bad, last_clean);
    assert!(d < 1.0, "final attitude differs by {d}° from the clean run");
}

#[test]
fn bad_files_are_refused_without_panic() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let cases = [
        (
            vec!["--imu-csv".to_string(), "/nonexistent.csv".into()],
            "No such file",
        ),
        (vec!["--imu-csv".into(), write("e.csv", "")], "no data rows"),
        (
            vec![
                "--imu-csv".into(),
                write("x.csv", "Time (s);a\n;W\n0.1;zz;1;1;1;1;1;1;1;1;1;1;1;1\n"),
            ],
            "not a number",
        ),
        (
            vec![
                "--imu-csv".into(),
                write("s.csv", "Time (s);a\n;W\n0.1;1;2\n"),
            ],
            "expected 14",
        ),
        (
            vec![
                "--imu-csv".into(),
                write("m.csv", "t_s,ax_g\n0,1\n"),
                "--format".into(),
                "mpu6050".into(),
            ],
            "no column named",
        ),
        (
            vec![
                "--imu-csv".into(),
                repoimu().to_str().unwrap().into(),
                "--config".into(),
                write("c.toml", "gyro_arw_rad_s_sqrt_hz = -1.0\n"),
            ],
            "gyro_arw_rad_s_sqrt_hz",
        ),
    ];
    for (args, needle) in cases {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, err) = estimate(&refs);
        assert!(matches!(code, Some(c) if c != 0), "{args:?}: {code:?}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            err.contains(needle),
            "{args:?}: expected {needle:?} in {err}"
        );
    }
}

/// The RepoIMU trial rewritten as another lab might store it (tab-separated, one header row,
/// time in ms, rate in °/s, specific force in g, the magnetometer addressed by column number)
/// and read by column names and units: the same attitude as the RepoIMU reader's, to rounding.
/// A rate that contradicts the time column, and a column that is not there, are refused.
#[test]
fn any_delimited_file_reads_by_column_names_and_units() {
    let text = std::fs::read_to_string(repoimu()).unwrap();
    let mut out = String::from("time_ms\tgz_dps\tgy_dps\tgx_dps\tax_g\tay_g\taz_g\tm1\tm2\tm3\n");
    for line in text.lines().skip(2) {
        let v: Vec<f64> = line.split(';').map(|f| f.trim().parse().unwrap()).collect();
        let g = 9.80665;
        let d = 180.0 / std::f64::consts::PI;
        out.push_str(&format!(
            "{:e}\t{:e}\t{:e}\t{:e}\t{:e}\t{:e}\t{:e}\t{:e}\t{:e}\t{:e}\n",
            v[0] * 1e3,
            v[10] * d,
            v[9] * d,
            v[8] * d,
            v[5] / g,
            v[6] / g,
            v[7] / g,
            v[11],
            v[12],
            v[13]
        ));
    }
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("lab.tsv");
    std::fs::write(&f, out).unwrap();
    let f = f.to_str().unwrap();
    let columns = [
        "--format",
        "columns",
        "--time",
        "time_ms",
        "--time-unit",
        "ms",
        "--gyro",
        "gx_dps,gy_dps,gz_dps",
        "--gyro-unit",
        "deg/s",
        "--accel",
        "ax_g,ay_g,az_g",
        "--accel-unit",
        "g",
        "--mag",
        "8,9,10",
    ];
    let (code, got, err) = estimate(&[&["--imu-csv", f][..], &columns].concat());
    assert_eq!(code, Some(0), "{err}");
    let (_, want, _) = estimate(&["--imu-csv", repoimu().to_str().unwrap()]);
    let (got, want) = (quats(&got), quats(&want));
    assert_eq!(got.len(), want.len());
    // Compared component by component: the output has 9 decimals, and the angle between two
    // quaternions rounded there cannot resolve less than ~0.007°.
    let worst = got
        .iter()
        .zip(&want)
        .map(|(a, b)| {
            assert!((a[0] - b[0]).abs() < 1e-9, "time {} vs {}", a[0], b[0]);
            (1..5).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    assert!(
        worst < 3e-9,
        "differs from the RepoIMU reader by {worst} in a component"
    );

    let (code, _, err) = estimate(&[&["--imu-csv", f][..], &columns, &["--rate", "50"]].concat());
    assert_eq!(code, Some(2));
    assert!(err.contains("contradicts"), "{err}");
    let mut wrong = columns.to_vec();
    wrong[7] = "gx_dps,gy_dps,no_such";
    let (code, _, err) = estimate(&[&["--imu-csv", f][..], &wrong].concat());
    assert_eq!(code, Some(2));
    assert!(
        err.contains("no column \"no_such\"") && err.contains("gz_dps"),
        "{err}"
    );
}
