//! Corrupt output injected into every corruptible process, each mode once, during one realtime
//! run (`[[faults]] action = "corrupt"`): downstream flags it, actuation goes to its safe state
//! for the whole corruption and never sends an unsafe or non-finite command, and the clean
//! stream is acted on again afterwards.

use std::process::Command;

#[test]
fn every_corruption_mode_is_flagged_and_actuation_stays_safe() {
    let d = tempfile::tempdir().unwrap();
    let default = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/default.toml");
    // The launcher's loader makes every file the config names absolute, so the copy written
    // to a temporary folder still finds them.
    let mut run = steadytip_launcher::RunConfig::load(default.to_str()).unwrap();
    // One corruption every second, 0.3 s each, on the four processes upstream of actuation.
    let faults = [
        ("instrument", "nan"),
        ("sensing", "out_of_range"),
        ("estimation", "seq_jump"),
        ("tremor", "time_backwards"),
    ]
    .iter()
    .enumerate()
    .map(|(i, (p, m))| {
        format!(
            "\n[[faults]]\nat_s = {}\nprocess = \"{p}\"\naction = \"corrupt\"\nmode = \"{m}\"\nfor_s = 0.3\n",
            1.0 + i as f64
        )
    })
    .collect::<String>();
    let faults: toml::Table = toml::from_str(&faults).unwrap();
    run.faults = faults["faults"].clone().try_into().unwrap();
    let cfg = d.path().join("run.toml");
    std::fs::write(&cfg, toml::to_string(&run).unwrap()).unwrap();
    let summary = d.path().join("s.json");
    let o = Command::new(env!("CARGO_BIN_EXE_steadytip"))
        .arg("run")
        .arg("--config")
        .arg(&cfg)
        .args(["--duration", "6", "--quiet", "--instance"])
        .arg(format!("corrupt-ci-{}", std::process::id()))
        .arg("--summary-json")
        .arg(&summary)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(s["unsafe_commands"], 0, "{}", s["faults"]);
    let faults = s["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 4, "{}", s["faults"]);
    for f in faults {
        assert_eq!(f["skipped"], false, "{f}");
        // 0.3 s = 600 periods. Actuation answers most of them (a loaded host merges a late
        // period's safe-state steps into one command)...
        let during = f["corrupt_commands"].as_u64().unwrap();
        assert!(during >= 300, "{f}");
        // ...and flags every one but those answering samples taken before the corruption
        // began: the chain's lag, at most the run's 100 ms deadline for falling behind under
        // a loaded CI host, is a third of the window.
        let flagged = f["corrupt_flagged"].as_u64().unwrap();
        assert!(3 * flagged >= 2 * during, "{f}");
        // ...and none acted on the bad input.
        assert_eq!(f["corrupt_acted"], 0, "{f}");
    }
    // After the last corruption the pipeline tracks again: commands are not all safe-state.
    assert!(
        s["samples"]["command"].as_u64().unwrap()
            > s["safe_state_commands"].as_u64().unwrap() + 4000,
        "{s}"
    );
}
