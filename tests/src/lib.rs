//! Helpers for the integration tests: find the workspace binaries, run `steadytip`, find a
//! service's pid, run the Python outside clients.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// `target/<profile>`: where cargo put the binaries this test was built with.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let mut dir = exe
        .parent()
        .expect("test executable has a folder")
        .to_path_buf();
    if dir.ends_with("deps") {
        dir.pop();
    }
    dir
}

/// Path of a workspace binary; panics with the fix if it was not built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} missing: build the workspace first (cargo build --release --workspace)",
        p.display()
    );
    p
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ is in the repo")
        .to_path_buf()
}

/// An instance name unique to this test process and label, so tests can run side by side.
pub fn instance(label: &str) -> String {
    format!("t{}-{label}", std::process::id())
}

/// Run `steadytip ARGS` to completion.
pub fn steadytip(args: &[&str]) -> Output {
    Command::new(bin("steadytip"))
        .args(args)
        .output()
        .expect("steadytip runs")
}

pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The pid of the running process whose command line contains every word of `needles`.
pub fn find_pid(needles: &[&str]) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if needles.iter().all(|n| cmd.contains(n)) {
            return Some(pid);
        }
    }
    None
}

/// Python 3 with the given modules, or a panic saying what to install.
pub fn python(modules: &[&str]) -> Command {
    let check = format!("import {}", modules.join(", "));
    let ok = Command::new("python3")
        .args(["-c", &check])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "python3 with {modules:?} is needed: pip install mcap iceoryx2==0.10.0 (.ci/run does)"
    );
    Command::new("python3")
}

pub fn json(path: &Path) -> serde_json::Value {
    let t =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()))
}

/// Pipelines started by tests run one at a time: on a 2-core machine two pipelines side by
/// side stall each other, and the tests check realtime behaviour.
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// The outside contract every service binary keeps: it explains itself, and refuses a bad
/// config section naming the field, without panicking and before touching the bus.
pub mod service_cli {
    use std::process::Command;

    pub fn help_names_section(bin: &str, section: &str) {
        let o = Command::new(bin)
            .arg("--help")
            .output()
            .expect("binary runs");
        assert!(o.status.success());
        assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("[{section}]")));
    }

    pub fn refuses_unknown_key(bin: &str, section: &str) {
        let dir = tempfile::tempdir().expect("temp dir");
        let cfg = dir.path().join("bad.toml");
        std::fs::write(&cfg, format!("[{section}]\nno_such_field = 1\n")).expect("write");
        let o = Command::new(bin)
            .args(["--instance", "cli-test", "--config"])
            .arg(&cfg)
            .output()
            .expect("binary runs");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(
            err.contains(&format!("steadytip-{section}: error")) && err.contains("no_such_field"),
            "{err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}
