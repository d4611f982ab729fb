//! End-to-end check of the binary's outside contract: it explains itself and refuses a bad
//! `[estimation]` section naming the field, without panicking and before touching the bus.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_steadytip-estimation");

#[test]
fn help_names_the_config_section() {
    let o = Command::new(BIN).arg("--help").output().unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("[estimation]"));
}

#[test]
fn unknown_key_in_its_section_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[estimation]\nno_such_field = 1\n").unwrap();
    let o = Command::new(BIN)
        .args(["--instance", "cli-test", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("steadytip-estimation: error") && err.contains("no_such_field"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
