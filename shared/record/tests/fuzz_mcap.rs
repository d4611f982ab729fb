//! Fuzz the MCAP reader (`read_messages`) and `recover`: random bytes, the MCAP magic followed by
//! random bytes, and truncations, bit flips, byte overwrites and spliced copies of a valid small
//! log written with `LogWriter`. Reading must iterate to an end with `Ok`/`Err` items (bounded:
//! never more items than a generous limit, so a reader that loops forever fails), never panic;
//! `recover` must return `Ok` or `Err`, never panic.

use proptest::prelude::*;
use std::path::Path;
use std::sync::OnceLock;
use steadytip_contract::{CommandSample, Header, Payload, RawSample, PERIOD_NS};
use steadytip_record::{read_messages, recover, Compression, LogOptions, LogWriter};

/// Far more than any input here can hold (the valid logs have 60 messages): a reader still
/// yielding after this many items is looping.
const MAX_ITEMS: usize = 10_000;

fn write_log(path: &Path, compression: Compression, finish: bool) {
    let mut w = LogWriter::create(
        path,
        LogOptions {
            chunk_flush_ms: 5,
            compression,
            metadata: vec![("instance".into(), "fuzz".into())],
        },
    )
    .unwrap();
    for k in 0..40u64 {
        let h = Header {
            seq: k,
            t_sample_ns: k * PERIOD_NS,
            ..Default::default()
        };
        let mut raw = RawSample {
            header: h,
            accel_v: [k as f64 * 0.1; 6],
            ..Default::default()
        };
        raw.header_mut().flags = k as u32;
        w.write("raw", &raw, k * PERIOD_NS).unwrap();
        if k % 2 == 0 {
            let cmd = CommandSample {
                header: h,
                piezo_v: [50.0; 3],
                ..Default::default()
            };
            w.write("command", &cmd, k * PERIOD_NS + 1).unwrap();
        }
    }
    if finish {
        w.finish().unwrap();
    } else {
        // A writer killed mid-run: the file is left as the OS has it.
        w.flush().unwrap();
        std::mem::forget(w);
    }
}

/// Valid logs (no compression, zstd, lz4; finished and unfinished), written once.
fn valid_logs() -> &'static [Vec<u8>] {
    static LOGS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    LOGS.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut out = Vec::new();
        for (i, c) in [Compression::None, Compression::Zstd, Compression::Lz4]
            .into_iter()
            .enumerate()
        {
            for finish in [true, false] {
                let p = dir.path().join(format!("v{i}{finish}.mcap"));
                write_log(&p, c, finish);
                out.push(std::fs::read(&p).unwrap());
            }
        }
        out
    })
}

/// Reads the whole file; returns (Ok items, Err items) or the open error.
fn read_all(path: &Path) -> Option<(usize, usize)> {
    let mut reader = match read_messages(path) {
        Ok(r) => r,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return None;
        }
    };
    let (mut ok, mut err) = (0, 0);
    for item in reader.by_ref() {
        match item {
            Ok(m) => {
                ok += 1;
                // Decoding a damaged message is an error, not a panic.
                let _ = m.json();
            }
            Err(e) => {
                assert!(!e.to_string().is_empty());
                err += 1;
            }
        }
        assert!(ok + err <= MAX_ITEMS, "reader does not end");
    }
    let _ = reader.status();
    let _ = reader.complete();
    let _ = reader.channels().count();
    Some((ok, err))
}

fn check(bytes: &[u8]) {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.mcap");
    std::fs::write(&input, bytes).unwrap();
    read_all(&input);
    let output = dir.path().join("out.mcap");
    match recover(&input, &output) {
        Ok(rep) => {
            // What recover wrote must read back cleanly and completely.
            let (ok, err) = read_all(&output).expect("recovered file opens");
            assert_eq!(err, 0, "recovered file has errors");
            assert_eq!(ok as u64, rep.total_messages);
        }
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

/// A mutation of a valid log.
#[derive(Debug, Clone)]
enum Mutation {
    Truncate(prop::sample::Index),
    FlipBit(prop::sample::Index, u8),
    Overwrite(prop::sample::Index, Vec<u8>),
    /// Drop a range (a lost page).
    Cut(prop::sample::Index, usize),
    /// Duplicate a range (a replayed write).
    Repeat(prop::sample::Index, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let i = any::<prop::sample::Index>;
    prop_oneof![
        2 => i().prop_map(Mutation::Truncate),
        4 => (i(), 0u8..8).prop_map(|(p, b)| Mutation::FlipBit(p, b)),
        2 => (i(), prop::collection::vec(any::<u8>(), 1..9)).prop_map(|(p, v)| Mutation::Overwrite(p, v)),
        1 => (i(), 1usize..64).prop_map(|(p, n)| Mutation::Cut(p, n)),
        1 => (i(), 1usize..64).prop_map(|(p, n)| Mutation::Repeat(p, n)),
    ]
}

fn apply(mut b: Vec<u8>, muts: &[Mutation]) -> Vec<u8> {
    for m in muts {
        if b.is_empty() {
            break;
        }
        match m {
            Mutation::Truncate(i) => b.truncate(i.index(b.len())),
            Mutation::FlipBit(i, bit) => {
                let k = i.index(b.len());
                b[k] ^= 1 << bit;
            }
            Mutation::Overwrite(i, v) => {
                let k = i.index(b.len());
                for (j, x) in v.iter().enumerate() {
                    if let Some(y) = b.get_mut(k + j) {
                        *y = *x;
                    }
                }
            }
            Mutation::Cut(i, n) => {
                let k = i.index(b.len());
                let end = (k + n).min(b.len());
                b.drain(k..end);
            }
            Mutation::Repeat(i, n) => {
                let k = i.index(b.len());
                let end = (k + n).min(b.len());
                let piece = b[k..end].to_vec();
                b.splice(k..k, piece);
            }
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        check(&bytes);
    }

    #[test]
    fn magic_then_random_bytes_never_panic(tail in prop::collection::vec(any::<u8>(), 0..512)) {
        check(&[mcap::MAGIC, &tail].concat());
    }

    #[test]
    fn damaged_logs_never_panic(
        which in any::<prop::sample::Index>(),
        muts in prop::collection::vec(mutation(), 1..6),
    ) {
        let logs = valid_logs();
        let b = apply(logs[which.index(logs.len())].clone(), &muts);
        check(&b);
    }
}

#[test]
fn the_valid_logs_read_back_whole() {
    for b in valid_logs() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("v.mcap");
        std::fs::write(&p, b).unwrap();
        assert_eq!(read_all(&p), Some((60, 0)));
    }
}
