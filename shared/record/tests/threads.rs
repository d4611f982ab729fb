//! zstd must not start worker threads (mcap 0.26 defaults to one per physical CPU): the logger
//! shares the machine with realtime stages. Alone in its binary so that no other test's threads
//! disturb the count.

use steadytip_contract::{RawSample, PERIOD_NS};
use steadytip_record::{Compression, LogOptions, LogWriter};

fn threads() -> usize {
    std::fs::read_dir("/proc/self/task").unwrap().count()
}

#[test]
fn zstd_compression_starts_no_threads() {
    let dir = tempfile::tempdir().unwrap();
    let before = threads();
    let options = LogOptions {
        compression: Compression::Zstd,
        ..LogOptions::default()
    };
    let mut w = LogWriter::create(dir.path().join("t.mcap"), options).unwrap();
    let mut s = RawSample::default();
    for i in 0..2_000u64 {
        s.header.seq = i;
        s.accel_v[0] = i as f64 * 1e-3;
        w.write("raw", &s, i * PERIOD_NS).unwrap();
        if i % 500 == 250 {
            // Several chunks are open and compressed by now.
            assert_eq!(threads(), before, "zstd started worker threads");
        }
    }
    w.finish().unwrap();
    assert_eq!(threads(), before);
}
