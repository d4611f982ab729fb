//! `steadytip bench experiments`: one row per experiment of both documents with the documented
//! JSON shape, `better` as the experiment's own sense says, measured figures on every row (the
//! reason, on a row that is not better), and bad arguments refused.

mod common;

use common::{root, BIN};
use std::process::Command;

fn experiments(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .current_dir(root())
        .args(["bench", "experiments"])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn every_experiment_has_a_row_beside_its_published_figure() {
    let listed = experiments(&["--list", "--json"]);
    assert!(
        listed.status.success(),
        "{}",
        String::from_utf8_lossy(&listed.stderr)
    );
    let names: Vec<String> = serde_json::from_slice::<serde_json::Value>(&listed.stdout).unwrap()
        ["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap().to_string())
        .collect();
    assert!(names.len() >= 13, "{names:?}");
    for doc in ["micron-", "ntu-"] {
        assert!(names.iter().any(|n| n.starts_with(doc)), "{names:?}");
    }

    // Short closed-loop runs: 6 s, 3 s scored.
    let o = experiments(&["--json", "--duration", "6"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), names.len(), "{v}");
    for r in rows {
        let name = r["name"].as_str().unwrap();
        for k in ["document", "setup", "scored", "unit", "depends_on"] {
            assert!(r.get(k).is_some(), "{name} lacks {k}");
        }
        let (ours, published) = (
            r["ours"].as_f64().unwrap(),
            r["published"].as_f64().unwrap(),
        );
        assert!(ours.is_finite(), "{name}: {ours}");
        let better = if r["lower_is_better"].as_bool().unwrap() {
            ours <= published
        } else {
            ours >= published
        };
        assert_eq!(r["better"].as_bool(), Some(better), "{name}: {r}");
        let note = r["note"]
            .as_str()
            .unwrap_or_else(|| panic!("{name}: no measured figures"));
        assert!(note.chars().any(|c| c.is_ascii_digit()), "{name}: {note}");
    }
    // Margins a short run keeps (20 s, seed 1: 90.8 % vs 47 %, 79.1 % vs 52 %, 89.4 % vs
    // 34.3 %; 88.9 % vs 75 % at the 0.29 px floor of whole-pixel rounding, 0.29 ≪ 0.66 px;
    // 1.17 vs 12.1 µm, whose test span does not depend on --duration).
    let get = |n: &str| rows.iter().find(|r| r["name"] == n).unwrap();
    for n in [
        "micron-hand-tremor",
        "micron-hand-tremor-range",
        "ntu-translation-9hz",
        "ntu-apcbp-2hz-video",
        "ntu-circle-3dof",
    ] {
        assert_eq!(get(n)["better"], true, "{}", get(n));
    }
}

#[test]
fn bad_arguments_are_refused() {
    let o = experiments(&["--only", "no-such-experiment"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("micron-table-i-feedback"));
    let o = experiments(&[
        "--only",
        "ntu-translation",
        "--imu-config",
        "/nonexistent.toml",
    ]);
    assert_ne!(o.status.code(), Some(0));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--imu-config"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
