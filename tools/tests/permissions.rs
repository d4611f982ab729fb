//! Locked-down files: everything a run creates is owner-only — the shared memory of its
//! channels (every segment the launcher maps), the run folder and its MCAP segments, the
//! record and its config copy.

use std::os::unix::fs::PermissionsExt;
use std::process::Command;
use std::time::{Duration, Instant};

fn mode(p: &std::path::Path) -> u32 {
    std::fs::metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .permissions()
        .mode()
        & 0o777
}

#[test]
fn shared_memory_segments_and_logs_are_owner_only() {
    let d = tempfile::tempdir().unwrap();
    let record = d.path().join("r.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_steadytip"))
        .args(["run", "--duration", "4", "--quiet", "--instance"])
        .arg(format!("perm-ci-{}", std::process::id()))
        .arg("--record")
        .arg(&record)
        .spawn()
        .unwrap();
    let parts = d.path().join("r.mcap.parts");
    // While it runs: the launcher maps the data segment of every channel it listens to.
    let t0 = Instant::now();
    let mut shm: Vec<String> = Vec::new();
    let mut segments = Vec::new();
    while t0.elapsed() < Duration::from_secs(20) && (shm.len() < 6 || segments.is_empty()) {
        std::thread::sleep(Duration::from_millis(200));
        let maps =
            std::fs::read_to_string(format!("/proc/{}/maps", child.id())).unwrap_or_default();
        // An unlinked segment (a connection closed since) shows as "path (deleted)": nobody
        // can open it any more.
        shm = maps
            .lines()
            .filter(|l| !l.ends_with("(deleted)"))
            .filter_map(|l| l.split_whitespace().nth(5))
            .filter(|p| p.starts_with("/dev/shm/"))
            .map(str::to_string)
            .collect();
        shm.sort();
        shm.dedup();
        segments = std::fs::read_dir(&parts)
            .map(|r| {
                r.filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                    .collect()
            })
            .unwrap_or_default();
    }
    assert!(shm.len() >= 6, "launcher maps {shm:?}");
    let mut checked = 0;
    for p in &shm {
        // A connection segment may be unlinked between the look at the maps and this one (a
        // CI run saw it): what is gone cannot be opened by anyone either.
        match std::fs::metadata(p) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            _ => {}
        }
        let m = mode(std::path::Path::new(p));
        assert_eq!(m & 0o077, 0, "{p}: mode {m:o}");
        checked += 1;
    }
    assert!(
        checked >= 6,
        "only {checked} of {shm:?} still there to check"
    );
    assert_eq!(mode(&parts), 0o700, "{}", parts.display());
    assert!(!segments.is_empty());
    for s in &segments {
        assert_eq!(mode(s), 0o600, "{}", s.display());
    }
    assert!(child.wait().unwrap().success());
    assert_eq!(mode(&record), 0o600);
    assert_eq!(mode(&d.path().join("r.mcap.config.toml")), 0o600);
}
