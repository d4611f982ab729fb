//! Cross-check with the official Python `mcap` reader (tests/check_mcap.py).

mod common;

use std::path::Path;
use std::process::Command;

use common::{random_payload, Rng};
use serde_json::Value;
use steadytip_contract::{HealthSample, Payload, RawSample, PERIOD_NS};
use steadytip_record::{read_messages, LogOptions, LogWriter};

fn python_mcap_available() {
    let ok = Command::new("python3")
        .args(["-c", "import mcap"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "the Python `mcap` package is needed for this test: `pip install mcap` \
         (and make sure `python3` is on PATH)"
    );
}

fn check(path: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/check_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "check_mcap.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("bad output {e}: {}", String::from_utf8_lossy(&out.stdout)))
}

#[test]
fn python_mcap_reads_our_logs() {
    python_mcap_available();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("py.mcap");
    let options = LogOptions {
        chunk_flush_ms: 10,
        ..LogOptions::default()
    };
    let mut w = LogWriter::create(&path, options).unwrap();
    let mut rng = Rng(11);
    for i in 0..300u64 {
        let mut s: RawSample = random_payload(&mut rng);
        s.header.seq = 1000 + i;
        w.write("raw", &s, i * PERIOD_NS).unwrap();
    }
    // Health with a gap (seq 3 missing).
    for (i, seq) in [0u64, 1, 2, 4, 5].iter().enumerate() {
        let mut h = HealthSample::default();
        h.header.seq = *seq;
        w.write("health/sensing", &h, i as u64 * 30_000_000)
            .unwrap();
    }
    w.finish().unwrap();

    let v = check(&path);
    assert_eq!(v["raw"]["count"], 300);
    assert_eq!(v["raw"]["seq_min"], 1000);
    assert_eq!(v["raw"]["seq_max"], 1299);
    assert_eq!(v["raw"]["contiguous"], true);
    let raw_fields = serde_json::to_value(RawSample::default()).unwrap();
    let mut keys: Vec<&String> = raw_fields.as_object().unwrap().keys().collect();
    keys.sort();
    assert_eq!(v["raw"]["fields"], serde_json::json!(keys));
    assert_eq!(v["health/sensing"]["count"], 5);
    assert_eq!(v["health/sensing"]["contiguous"], false);
    assert_eq!(v["health/sensing"]["seq_max"], 5);
    assert_eq!(HealthSample::TYPE_NAME, "steadytip.HealthSample");

    // A truncated copy (killed writer): Python's linear reader gets the same messages as the Rust reader.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let rust_n = read_messages(&cut)
        .unwrap()
        .filter(|m| m.as_ref().unwrap().topic == "raw")
        .count();
    assert!(rust_n > 0 && rust_n < 300, "{rust_n}");
    let v = check(&cut);
    assert_eq!(v["raw"]["count"], rust_n);
    assert_eq!(v["raw"]["contiguous"], true);
}
