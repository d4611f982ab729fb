//! End-to-end check of the simulated instrument binary's outside contract.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_steadytip-sim");

#[test]
fn help_explains_the_clock() {
    let o = Command::new(BIN).arg("--help").output().unwrap();
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("[sim]") && out.contains("FIFO"), "{out}");
}

#[test]
fn bad_sim_value_is_refused_naming_the_field() {
    let dir = std::env::temp_dir().join(format!("steadytip-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[sim]\ntremor_amp_m = -1.0\n").unwrap();
    let o = Command::new(BIN)
        .args(["--instance", "cli-test-sim", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("sim.tremor_amp_m"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(dir);
}
