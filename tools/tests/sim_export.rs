//! `steadytip sim` makes open-loop datasets and `steadytip export` turns a channel into CSV;
//! both refuse bad input with exit code 2 and a message that names the problem.

mod common;

use common::{st, stderr};
use std::path::Path;

fn sim(dir: &Path, name: &str, extra: &[&str]) -> std::path::PathBuf {
    let rec = dir.join(format!("{name}.mcap"));
    let mut args = vec![
        "sim",
        "-q",
        "--duration",
        "0.5",
        "--record",
        rec.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = st(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    rec
}

fn export(rec: &Path, channel: &str) -> String {
    let csv = rec.with_extension(format!("{channel}.csv"));
    let o = st(&[
        "export",
        rec.to_str().unwrap(),
        "--channel",
        channel,
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::read_to_string(csv).unwrap()
}

#[test]
fn sim_record_exports_one_row_per_sample_with_time_in_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let rec = sim(dir.path(), "a", &[]);
    assert!(
        rec.with_extension("sim.toml").is_file(),
        "resolved config sidecar"
    );
    let text = export(&rec, "raw");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(header[0], "t");
    for col in [
        "seq",
        "accel_v.0",
        "accel_v.5",
        "mag_v.2",
        "tracker_tip_pos_m.2",
    ] {
        assert!(header.contains(&col), "{col} missing from {header:?}");
    }
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
        .collect();
    // 0.5 s at 2 kHz.
    assert_eq!(rows.len(), 1000);
    let seq = header.iter().position(|c| *c == "seq").unwrap();
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), header.len());
        assert_eq!(r[seq], k as f64);
        assert!(
            (r[0] - k as f64 * 5e-4).abs() < 1e-12,
            "t of row {k}: {}",
            r[0]
        );
    }
}

#[test]
fn the_seed_decides_the_data() {
    let dir = tempfile::tempdir().unwrap();
    let a = export(&sim(dir.path(), "a", &["--seed", "7"]), "truth");
    let b = export(&sim(dir.path(), "b", &["--seed", "7"]), "truth");
    let c = export(&sim(dir.path(), "c", &["--seed", "8"]), "truth");
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn set_overrides_reach_the_physics() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = |extra: &[&str]| {
        let mut args = vec!["sim", "--print-config"];
        args.extend_from_slice(extra);
        let o = st(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    assert!(cfg(&["--set", "seed=42"]).contains("seed = 42"));
    assert!(cfg(&["--scenario", "tracing"]).contains("scenario = \"circle\""));
    let file = dir.path().join("mine.toml");
    std::fs::write(
        &file,
        "# mine: a file scenario\n[sim]\nscenario = \"pointing\"\n",
    )
    .unwrap();
    assert!(cfg(&["--scenario", file.to_str().unwrap()]).contains("scenario = \"pointing\""));
}

#[test]
fn bad_input_is_refused_with_the_problem_named() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("x.mcap");
    let r = rec.to_str().unwrap();
    for (args, needle) in [
        (vec!["sim", "--scenario", "nosuch", "--record", r], "nosuch"),
        (
            vec!["sim", "--set", "no_such_key=1", "--record", r],
            "no_such_key",
        ),
        (vec!["sim", "--set", "seed", "--record", r], "KEY=VALUE"),
        (vec!["sim", "--duration=-1", "--record", r], "--duration"),
        (vec!["sim", "--duration", "1"], "--record"),
    ] {
        let o = st(&args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(
            e.contains(needle) && !e.contains("panicked"),
            "{args:?}: {e}"
        );
    }
    let rec = sim(dir.path(), "ok", &[]);
    let o = st(&[
        "sim",
        "--duration",
        "0.1",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert_ne!(
        o.status.code(),
        Some(0),
        "an existing recording is never overwritten"
    );
    let csv = dir.path().join("out.csv");
    let o = st(&[
        "export",
        rec.to_str().unwrap(),
        "--channel",
        "nosuch",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("raw") && e.contains("truth"),
        "lists the channels: {e}"
    );
    assert!(!csv.exists(), "no half-written CSV");
    let o = st(&[
        "export",
        "/nonexistent.mcap",
        "--channel",
        "raw",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert_ne!(o.status.code(), Some(0));
    assert!(stderr(&o).contains("nonexistent"), "{}", stderr(&o));
}
