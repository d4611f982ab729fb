//! End-to-end check of the logger binary's outside contract.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_steadytip-logger");

#[test]
fn help_explains_segments() {
    let o = Command::new(BIN).arg("--help").output().unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("segment"));
}

#[test]
fn unusable_output_folder_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    let o = Command::new(BIN)
        .args(["--instance", "cli-test-logger", "--out-dir"])
        .arg(file.join("sub"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("steadytip-logger: error") && err.contains("a-file"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}
