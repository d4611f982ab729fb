//! `steadytip logcheck` counts an overlap between segments once and names every gap.

mod common;

use common::BIN;
use std::path::Path;
use std::process::Command;
use steadytip_contract::{Payload, RawSample};
use steadytip_record::{LogOptions, LogWriter};

fn segment(path: &Path, seqs: impl Iterator<Item = u64>) {
    segment_with(path, seqs, LogOptions::default());
}

fn segment_with(path: &Path, seqs: impl Iterator<Item = u64>, options: LogOptions) {
    let mut w = LogWriter::create(path, options).unwrap();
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

/// A whole log of 2 000 raw samples, chunked every 10 ms of log time, so cutting it leaves
/// complete chunks to read.
fn whole_log(path: &Path) {
    let options = LogOptions {
        chunk_flush_ms: 10,
        ..LogOptions::default()
    };
    segment_with(path, 0..2_000u64, options);
}

/// The first `n` bytes of `from`, as `to`.
fn cut(from: &Path, to: &Path, n: usize) {
    let bytes = std::fs::read(from).unwrap();
    std::fs::write(to, &bytes[..n.min(bytes.len())]).unwrap();
}

#[test]
fn a_header_only_file_and_a_truncated_file_are_reported_as_such() {
    let d = tempfile::tempdir().unwrap();
    let whole = d.path().join("whole.mcap");
    whole_log(&whole);
    let (code, r) = check(&[&whole]);
    assert_eq!(code, Some(0), "{r}");

    let header = d.path().join("header.mcap");
    cut(&whole, &header, 100);
    let (code, r) = check(&[&header]);
    assert_eq!(code, Some(1), "a header-only file is no log: {r}");
    assert_eq!(r["ok"], false);
    assert!(
        r["problems"][0].as_str().unwrap().contains("no messages"),
        "{r}"
    );
    let o = Command::new(BIN)
        .arg("logcheck")
        .arg(&header)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("header-only") && !out.contains("\nOK"),
        "{out}"
    );

    let len = std::fs::metadata(&whole).unwrap().len() as usize;
    let torn = d.path().join("torn.mcap");
    cut(&whole, &torn, len / 2);
    let (code, r) = check(&[&torn]);
    assert_eq!(code, Some(1), "a truncated file fails: {r}");
    assert_eq!(r["segments"][0]["complete"], false, "{r}");
    assert!(
        r["problems"][0].as_str().unwrap().contains("truncated"),
        "{r}"
    );
    // What it has is still read and checked.
    assert!(
        r["channels"]["raw"]["samples"].as_u64().unwrap() > 100,
        "{r}"
    );
}

#[test]
fn summary_and_export_warn_on_truncated_input_and_refuse_an_empty_one() {
    let d = tempfile::tempdir().unwrap();
    let whole = d.path().join("whole.mcap");
    whole_log(&whole);
    let len = std::fs::metadata(&whole).unwrap().len() as usize;
    let torn = d.path().join("torn.mcap");
    cut(&whole, &torn, len / 2);
    let header = d.path().join("header.mcap");
    cut(&whole, &header, 100);

    let o = Command::new(BIN)
        .arg("summary")
        .arg(&whole)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("truncated"));

    let o = Command::new(BIN)
        .arg("summary")
        .arg(&torn)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{e}");
    assert!(
        e.contains("warning") && e.contains("torn.mcap") && e.contains("truncated"),
        "{e}"
    );

    let o = Command::new(BIN)
        .arg("summary")
        .arg(&header)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "nothing readable: {e}");
    assert!(e.contains("no samples"), "{e}");

    let csv = d.path().join("torn.csv");
    let o = Command::new(BIN)
        .arg("export")
        .arg(&torn)
        .args(["--channel", "raw", "--csv"])
        .arg(&csv)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{e}");
    assert!(e.contains("warning") && e.contains("truncated"), "{e}");
    assert!(csv.exists());

    let o = Command::new(BIN)
        .arg("export")
        .arg(&header)
        .args(["--channel", "raw", "--csv"])
        .arg(d.path().join("header.csv"))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The record of a run whose logger was killed twice: three overlapping segments merged, with
/// safe-state commands that repeat the last tracking command's seq and sample time. Merging
/// them used to drop every safe-state command, which left holes in actuation's publish count:
/// logcheck said "logger lost" what the merge had thrown away, while the Python reader, which
/// looks at seqs only, saw them contiguous. Now nothing is lost, and logcheck's counts are the
/// Python reader's.
#[test]
fn a_merged_record_with_safe_state_commands_agrees_with_the_python_reader() {
    use steadytip_contract::{flags, CommandSample, Stage};
    let d = tempfile::tempdir().unwrap();
    let mut all = Vec::new();
    let mut count = 0u32;
    // One command per period; a safe-state step repeats the last tracking header.
    let at = |count: u32| 1_000_000_000 + u64::from(count) * 500_000;
    for seq in 0..600u64 {
        let mut c = CommandSample::default();
        c.header.seq = seq;
        c.header.t_sample_ns = at(count) - 40_000;
        c.header.t_pub_ns[Stage::Actuation as usize] = at(count);
        c.header.pub_count = count;
        count += 1;
        all.push(c);
        if seq % 150 == 75 {
            for _ in 1..=4 {
                let mut s = c;
                s.header.flags |= flags::STALE_INPUT | flags::HOLD;
                s.header.t_pub_ns[Stage::Actuation as usize] = at(count);
                s.header.pub_count = count;
                count += 1;
                all.push(s);
            }
        }
    }
    let n = all.len();
    let seg = |name: &str, part: &[CommandSample]| {
        let p = d.path().join(name);
        let mut w = LogWriter::create(&p, LogOptions::default()).unwrap();
        for c in part {
            w.write(CommandSample::CHANNEL, c, 0).unwrap();
        }
        w.finish().unwrap();
        p
    };
    let segs = [
        seg("s0.mcap", &all[..250]),
        seg("s1.mcap", &all[200..450]),
        seg("s2.mcap", &all[400..]),
    ];
    let merged = d.path().join("merged.mcap");
    steadytip_evaluate::segments::merge_segments(&segs, &merged).unwrap();
    let (code, r) = check(&[&merged]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["logger_lost"], 0, "{r}");
    let command = &r["channels"]["command"];
    assert_eq!(command["samples"], 600, "{r}");
    assert_eq!(command["duplicates"], (n - 600) as u64, "{r}");

    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/record/tests/check_mcap.py");
    let o = Command::new("python3")
        .arg(&script)
        .arg(&merged)
        .output()
        .expect("python3 with `pip install mcap`");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let py: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let theirs = &py["command"];
    assert_eq!(theirs["count"], n as u64, "{py}");
    assert_eq!(theirs["unique"], command["samples"], "{py}");
    assert_eq!(theirs["gapless"], true, "{py}");
    assert_eq!(command["gaps"], 0, "{r}");
}
