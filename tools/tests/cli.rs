//! The `steadytip` command line refuses bad configuration with the field named, exit code 2,
//! and no panic — before any process starts.

mod common;

use common::BIN;
use std::process::Command;

fn run_with(config_text: Option<&str>, extra: &[&str]) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    // A run that wrongly got past validation still ends after 1 s.
    let mut args: Vec<String> = vec!["run".into()];
    if !extra.iter().any(|a| a.starts_with("--duration")) {
        args.extend(["--duration".into(), "1".into()]);
    }
    if let Some(t) = config_text {
        std::fs::write(&cfg, t).unwrap();
        args.extend(["--config".into(), cfg.display().to_string()]);
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = Command::new(BIN).args(&args).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn unknown_key_is_named() {
    let (code, err) = run_with(Some("[run]\nduraton_s = 3.0\n"), &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("duraton_s") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn missing_file_is_named() {
    let (code, err) = run_with(None, &["--config", "/nonexistent/steadytip.toml"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/nonexistent/steadytip.toml"), "{err}");
}

#[test]
fn out_of_range_rate_is_named() {
    let (code, err) = run_with(Some("[run]\nrate_hz = 50000.0\n"), &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("run.rate_hz") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn out_of_range_stage_value_is_named() {
    let (code, err) = run_with(Some("[tremor]\ncutoff_hz = -4.0\n"), &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("tremor.cutoff_hz"), "{err}");
}

#[test]
fn negative_duration_on_the_command_line_is_named() {
    let (code, err) = run_with(None, &["--duration=-5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("run.duration_s"), "{err}");
}

#[test]
fn every_subcommand_has_help() {
    for sub in ["run", "recover", "compare", "summary", "contract"] {
        let o = Command::new(BIN).args([sub, "--help"]).output().unwrap();
        assert!(o.status.success(), "{sub} --help");
        assert!(!o.stdout.is_empty());
    }
}

#[test]
fn recover_refuses_a_file_that_is_not_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("x.mcap");
    std::fs::write(&bad, "not an mcap file at all").unwrap();
    let o = Command::new(BIN)
        .arg("recover")
        .arg(&bad)
        .arg(dir.path().join("y.mcap"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("x.mcap") && !err.contains("panicked"), "{err}");
}

#[test]
fn a_second_run_with_the_same_instance_is_refused_and_the_first_is_undisturbed() {
    let inst = format!("dup-{}", std::process::id());
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("first.json");
    let first = Command::new(BIN)
        .args([
            "run",
            "-q",
            "--duration",
            "3",
            "--instance",
            &inst,
            "--summary-json",
        ])
        .arg(&json)
        .spawn()
        .unwrap();
    // Wait until the first launcher's node exists.
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let second = Command::new(BIN)
        .args(["run", "-q", "--duration", "1", "--instance", &inst])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(
        err.contains("already running") && err.contains(&inst),
        "{err}"
    );
    let out = first.wait_with_output().unwrap();
    assert!(out.status.success());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["samples"]["raw"], 6000, "{s}");
    assert_eq!(s["failure"], serde_json::Value::Null, "{s}");
}
