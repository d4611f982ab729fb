//! `tools/python/causal_bound.py` on a recorded closed-loop replay of a real M2S2 hand: it
//! reads the run's own log with the official `mcap` reader and prints the best fixed causal
//! linear tremor estimate's share of the tremor, at the tremor stage's own horizon.

mod common;

use common::{data_dir, root, run};
use std::process::Command;

#[test]
fn the_causal_bound_is_read_from_a_replayed_run() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("replay.toml");
    let recording = data_dir("tremor-m2s2").join("S_pointingxyzAI_mag1_force01_de02.csv");
    std::fs::write(
        &cfg,
        format!(
            "[sim]\nscenario = \"hold\"\n\n[sim.replay]\nenabled = true\nfile = {:?}\n",
            recording.to_str().unwrap()
        ),
    )
    .unwrap();
    let log = dir.path().join("replay.mcap");
    let (code, _, err) = run(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--clock",
        "lockstep",
        "--duration",
        "6",
        "--instance",
        &format!("bound{}", std::process::id()),
        "--record",
        log.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(code, Some(0), "{err}");
    let o = Command::new("python3")
        .arg(root().join("tools/python/causal_bound.py"))
        .arg(&log)
        .args(["--warmup-s", "1", "--json"])
        .output()
        .expect("python3");
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{out}\n{err}");
    let r: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(r["samples"], 12_000, "{r}");
    let horizon = r["stage_horizon_ms"].as_f64().unwrap();
    assert!(horizon > 0.0, "{r}");
    let rows = r["rows"].as_array().unwrap();
    let horizons: Vec<f64> = rows
        .iter()
        .map(|x| x["horizon_ms"].as_f64().unwrap())
        .collect();
    assert_eq!(horizons, vec![0.0, horizon, 2.0 * horizon], "{r}");
    for row in rows {
        for k in ["bound_estimated_null_tip_pct", "bound_true_null_tip_pct"] {
            let b = row[k].as_f64().unwrap();
            // Least squares can always choose the zero filter: it never removes less than
            // nothing; and a real tremor is not predicted exactly.
            assert!((0.0..100.0).contains(&b), "{k} {b}: {r}");
        }
    }

    // Not a log of the pipeline: a clear message and a non-zero exit.
    let bad = dir.path().join("not.mcap");
    std::fs::write(&bad, b"not an mcap file").unwrap();
    let o = Command::new("python3")
        .arg(root().join("tools/python/causal_bound.py"))
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not a readable MCAP log"), "{err}");
    assert!(!err.contains("Traceback"), "{err}");
}
