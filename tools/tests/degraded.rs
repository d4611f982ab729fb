//! `steadytip run` exits 1 and names the reason when the run degraded, and still writes the
//! summary JSON; `steadytip summary` of the record gives the same verdict from the log alone.

mod common;

use common::BIN;
use std::process::Command;

/// No instrument publishes a sample at the very nanosecond it is due: with
/// `max_behind_periods = 0` every run has fallen behind, which must fail it, named.
#[test]
fn a_run_that_fell_behind_exits_1_naming_it() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("run.toml");
    std::fs::write(&cfg, "[run]\nmax_behind_periods = 0\n").unwrap();
    let json = d.path().join("s.json");
    let rec = d.path().join("r.mcap");
    let o = Command::new(BIN)
        .args(["run", "--duration", "1", "-q", "--config"])
        .arg(&cfg)
        .arg("--summary-json")
        .arg(&json)
        .arg("--record")
        .arg(&rec)
        .args(["--instance", &format!("degraded-{}", std::process::id())])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("fell behind real time"), "{err}");
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let reasons = s["degraded"].as_array().unwrap();
    assert!(
        reasons
            .iter()
            .any(|r| r.as_str().unwrap().contains("fell behind real time")),
        "{s}"
    );
    assert!(s["fell_behind_s"].as_f64().unwrap() > 0.0, "{s}");
    // From the record and the config kept beside it, the same verdict.
    let o = Command::new(BIN)
        .args(["summary", "--json"])
        .arg(&rec)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0));
    let off: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(off["fell_behind_s"], s["fell_behind_s"]);
    assert_eq!(off["safe_state_commands"], s["safe_state_commands"]);
    assert_eq!(off["stale_commands_acted"], s["stale_commands_acted"]);
    assert!(
        off["degraded"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r.as_str().unwrap().contains("fell behind real time")),
        "{off}"
    );
}
