//! `steadytip logcheck` counts an overlap between segments once and names every gap.

mod common;

use common::BIN;
use std::path::Path;
use std::process::Command;
use steadytip_contract::{Payload, RawSample};
use steadytip_record::{LogOptions, LogWriter};

fn segment(path: &Path, seqs: impl Iterator<Item = u64>) {
    let mut w = LogWriter::create(path, LogOptions::default()).unwrap();
    for s in seqs {
        let mut r = RawSample::default();
        r.header.seq = s;
        r.header.t_sample_ns = s * 500_000;
        w.write(RawSample::CHANNEL, &r, r.header.t_sample_ns)
            .unwrap();
    }
    w.finish().unwrap();
}

fn check(files: &[&Path]) -> (Option<i32>, serde_json::Value) {
    let mut c = Command::new(BIN);
    c.arg("logcheck").arg("--json").args(files);
    let o = c.output().unwrap();
    (o.status.code(), serde_json::from_slice(&o.stdout).unwrap())
}

#[test]
fn overlapping_segments_are_continuous_and_a_gap_is_listed() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        d.path().join("a.mcap"),
        d.path().join("b.mcap"),
        d.path().join("c.mcap"),
    );
    segment(&a, 0..100);
    // A restarted logger's history repeats the last samples before its death.
    segment(&b, 90..200);
    segment(&c, 250..300);
    let (code, r) = check(&[&a, &b]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["channels"]["raw"]["samples"], 200);
    assert_eq!(r["channels"]["raw"]["duplicates"], 10);
    let (code, r) = check(&[&c, &a, &b]);
    assert_eq!(code, Some(1), "a gap fails the check: {r}");
    assert_eq!(r["missing_samples"], 50);
    assert_eq!(r["gaps"], serde_json::json!([["raw", 200, 249]]));
}

#[test]
fn a_file_that_is_not_a_log_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("x.mcap");
    std::fs::write(&f, b"not an mcap file").unwrap();
    let o = Command::new(BIN).arg("logcheck").arg(&f).output().unwrap();
    assert_ne!(o.status.code(), Some(0));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("x.mcap") && !e.contains("panicked"), "{e}");
}
