//! Round trips, truncation and recovery, chunking by log time, continuity, bad files.

mod common;

use std::path::{Path, PathBuf};

use common::{bytes_of, random_payload, Rng};
use serde::de::DeserializeOwned;
use steadytip_contract::*;
use steadytip_record::*;

const MS: u64 = 1_000_000;

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn read_all(path: &Path) -> (Vec<LogMessage>, ReadStatus) {
    let mut reader = read_messages(path).unwrap();
    let messages: Vec<LogMessage> = reader.by_ref().collect::<Result<_, _>>().unwrap();
    (messages, reader.status().clone())
}

/// Writes `n` random samples of `T` on `topic`, 0.5 ms apart in log time.
fn write_samples<T: Payload + DeserializeOwned>(
    w: &mut LogWriter,
    topic: &str,
    rng: &mut Rng,
    n: u64,
    t0: u64,
) -> Vec<T> {
    (0..n)
        .map(|i| {
            let mut s: T = random_payload(rng);
            s.header_mut().seq = i;
            w.write(topic, &s, t0 + i * PERIOD_NS).unwrap();
            s
        })
        .collect()
}

fn check_round_trip<T: Payload + DeserializeOwned>(
    messages: &[LogMessage],
    reader_schema: impl Fn(&LogMessage) -> SchemaInfo,
    topic: &str,
    written: &[T],
) {
    let got: Vec<&LogMessage> = messages.iter().filter(|m| m.topic == topic).collect();
    assert_eq!(got.len(), written.len(), "{topic}");
    let schema = reader_schema(got[0]);
    assert_eq!(schema.name, T::TYPE_NAME);
    assert_eq!(schema.encoding, "jsonschema");
    let expected: serde_json::Value = serde_json::to_value(schemars::schema_for!(T)).unwrap();
    assert_eq!(
        serde_json::from_slice::<serde_json::Value>(&schema.data).unwrap(),
        expected
    );
    for (m, w) in got.iter().zip(written) {
        assert_eq!(m.schema_name, T::TYPE_NAME);
        assert_eq!(m.seq, w.header().seq as u32);
        assert_eq!(m.publish_time_ns, w.header().t_sample_ns);
        let back: T = m.decode().unwrap();
        assert_eq!(
            bytes_of(&back),
            bytes_of(w),
            "{topic} seq {}: {back:?} != {w:?}",
            m.seq
        );
        assert!(m.json().unwrap().is_object());
    }
}

#[test]
fn every_payload_round_trips_bit_for_bit() {
    let dir = tmp();
    let path = dir.path().join("all.mcap");
    let mut rng = Rng(42);
    let options = LogOptions {
        metadata: vec![
            ("instance".into(), "test".into()),
            ("clock".into(), "lockstep".into()),
        ],
        ..LogOptions::default()
    };
    let mut w = LogWriter::create(&path, options).unwrap();
    let n = 400;
    let raw: Vec<RawSample> = write_samples(&mut w, RawSample::CHANNEL, &mut rng, n, 0);
    let cal: Vec<CalibratedSample> =
        write_samples(&mut w, CalibratedSample::CHANNEL, &mut rng, n, 0);
    let state: Vec<StateSample> = write_samples(&mut w, StateSample::CHANNEL, &mut rng, n, 0);
    let intent: Vec<IntentSample> = write_samples(&mut w, IntentSample::CHANNEL, &mut rng, n, 0);
    let cmd: Vec<CommandSample> = write_samples(&mut w, CommandSample::CHANNEL, &mut rng, n, 0);
    let truth: Vec<TruthSample> = write_samples(&mut w, TruthSample::CHANNEL, &mut rng, n, 0);
    let health: Vec<HealthSample> =
        write_samples(&mut w, &health_channel("sensing"), &mut rng, n, 0);
    assert_eq!(w.finish().unwrap(), 7 * n);

    let mut reader = read_messages(&path).unwrap();
    let messages: Vec<LogMessage> = reader.by_ref().collect::<Result<_, _>>().unwrap();
    let status = reader.status().clone();
    assert!(status.complete, "{status:?}");
    assert_eq!(status.unusable_bytes, 0);
    assert_eq!(status.skipped_records, 0);
    assert!(status.problems.is_empty(), "{status:?}");
    let meta = reader.metadata_named(METADATA_NAME).unwrap();
    assert_eq!(meta["instance"], "test");
    assert_eq!(meta["clock"], "lockstep");
    let schema_of = |m: &LogMessage| {
        let c = reader.channel(m.channel_id).unwrap();
        assert_eq!(c.message_encoding, "json");
        reader.schema(c.schema_id).unwrap().clone()
    };
    check_round_trip(&messages, schema_of, "raw", &raw);
    check_round_trip(&messages, schema_of, "calibrated", &cal);
    check_round_trip(&messages, schema_of, "state", &state);
    check_round_trip(&messages, schema_of, "intent", &intent);
    check_round_trip(&messages, schema_of, "command", &cmd);
    check_round_trip(&messages, schema_of, "truth", &truth);
    check_round_trip(&messages, schema_of, "health/sensing", &health);
    for m in &messages {
        assert_eq!(m.log_time_ns % PERIOD_NS, 0);
    }

    // The standard (seeking, summary-based) reader accepts it too.
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.stats.unwrap().message_count, 7 * n);
}

/// serde_json (with `float_roundtrip`, enabled by this crate) gives back every finite f64 bit
/// for bit, including -0.0 and subnormals.
#[test]
fn json_f64_round_trip_is_exact() {
    let mut rng = Rng(7);
    let mut values = vec![
        -0.0,
        0.0,
        5e-324,
        -5e-324,
        f64::MIN_POSITIVE / 3.0,
        f64::MAX,
        f64::MIN,
    ];
    values.extend((0..200_000).map(|_| rng.tricky_f64()));
    for v in values {
        let text = serde_json::to_string(&v).unwrap();
        let back: f64 = serde_json::from_str(&text).unwrap();
        assert_eq!(back.to_bits(), v.to_bits(), "{v:e} -> {text} -> {back:e}");
    }
}

/// JSON has no NaN or infinity: serde_json logs them as `null`. The message is still written
/// and readable as JSON; typed decoding fails with an error naming file, topic and seq.
#[test]
fn non_finite_floats_are_logged_as_null() {
    let dir = tmp();
    let path = dir.path().join("nan.mcap");
    let mut w = LogWriter::create(&path, LogOptions::default()).unwrap();
    let mut s = RawSample::default();
    s.header.seq = 3;
    s.accel_v[0] = f64::NAN;
    s.accel_v[1] = f64::INFINITY;
    w.write("raw", &s, 0).unwrap();
    w.finish().unwrap();
    let (messages, _) = read_all(&path);
    let v = messages[0].json().unwrap();
    assert!(v["accel_v"][0].is_null() && v["accel_v"][1].is_null());
    let err = messages[0].decode::<RawSample>().unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, RecordError::Decode { .. }));
    assert!(
        text.contains("nan.mcap") && text.contains("raw") && text.contains("seq 3"),
        "{text}"
    );
}

/// Chunk boundaries of a finished file: (end offset of the chunk record, messages in it).
fn chunks_of(bytes: &[u8]) -> Vec<(u64, usize)> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    summary
        .chunk_indexes
        .iter()
        .map(|ci| {
            let n = summary.stream_chunk(bytes, ci).unwrap().count();
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect()
}

fn write_small_chunk_file(path: &Path) -> Vec<RawSample> {
    let options = LogOptions {
        chunk_flush_ms: 5, // 10 samples per chunk at 2 kHz
        metadata: vec![("instance".into(), "trunc".into())],
        ..LogOptions::default()
    };
    let mut w = LogWriter::create(path, options).unwrap();
    let mut rng = Rng(1);
    let raw: Vec<RawSample> = write_samples(&mut w, "raw", &mut rng, 200, 1_000 * MS);
    for i in 0..10u64 {
        let mut h = HealthSample::default();
        h.header.seq = i;
        h.processed = i * 20;
        w.write("health/sensing", &h, 1_000 * MS + i * 10 * MS)
            .unwrap();
    }
    w.finish().unwrap();
    raw
}

#[test]
fn truncated_file_reads_complete_chunks_and_recovers() {
    let dir = tmp();
    let full_path = dir.path().join("full.mcap");
    let raw = write_small_chunk_file(&full_path);
    let bytes = std::fs::read(&full_path).unwrap();
    let chunks = chunks_of(&bytes);
    assert!(chunks.len() >= 15, "{} chunks", chunks.len());
    let total: usize = chunks.iter().map(|c| c.1).sum();
    assert_eq!(total, 210);
    let data_end = chunks.last().unwrap().0;
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let meta_end = summary.metadata_indexes[0].offset + summary.metadata_indexes[0].length;
    assert!(meta_end < chunks[0].0);

    let mut cuts: Vec<u64> = vec![
        8,
        9,
        40,
        meta_end - 1,
        meta_end,
        data_end,
        data_end + 1,
        bytes.len() as u64 - 8,
    ];
    cuts.push(bytes.len() as u64 - 1);
    for (i, &(end, _)) in chunks.iter().enumerate() {
        cuts.extend([end - 1, end, end + 1]);
        if i % 3 == 0 {
            cuts.push(end - 200);
        }
    }
    for cut in cuts {
        let prefix = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&prefix, &bytes[..cut as usize]).unwrap();
        let expected: usize = chunks.iter().filter(|c| c.0 <= cut).map(|c| c.1).sum();
        let last_chunk_end = chunks
            .iter()
            .map(|c| c.0)
            .filter(|&e| e <= cut)
            .max()
            .unwrap_or(0);

        let (messages, status) = read_all(&prefix);
        assert_eq!(messages.len(), expected, "cut {cut}: {status:?}");
        assert!(!status.complete, "cut {cut}");
        assert_eq!(status.file_len, cut);
        assert_eq!(status.usable_bytes + status.unusable_bytes, cut);
        assert!(
            status.usable_bytes >= last_chunk_end,
            "cut {cut}: {status:?}"
        );
        // Raw messages come back in order, as a prefix of what was written.
        let raws: Vec<RawSample> = messages
            .iter()
            .filter(|m| m.topic == "raw")
            .map(|m| m.decode().unwrap())
            .collect();
        for (a, b) in raws.iter().zip(&raw) {
            assert_eq!(bytes_of(a), bytes_of(b));
        }

        let out = dir.path().join(format!("rec-{cut}.mcap"));
        let report = recover(&prefix, &out).unwrap();
        assert_eq!(report.total_messages as usize, expected, "cut {cut}");
        assert_eq!(report.bytes_dropped, status.unusable_bytes);
        assert!(!report.input_complete);
        assert_eq!(
            report.messages.get("raw").copied().unwrap_or(0) as usize,
            raws.len()
        );
        let rec = std::fs::read(&out).unwrap();
        let summary = mcap::Summary::read(&rec).unwrap().expect("summary");
        assert_eq!(summary.stats.unwrap().message_count as usize, expected);
        // mcap's MessageStream insists on the end magic: the output is a finished file.
        let streamed: Vec<_> = mcap::MessageStream::new(&rec)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(streamed.len(), expected);
        for (s, m) in streamed.iter().zip(&messages) {
            assert_eq!(s.channel.topic, m.topic);
            assert_eq!(s.sequence, m.seq);
            assert_eq!(s.log_time, m.log_time_ns);
            assert_eq!(s.publish_time, m.publish_time_ns);
            assert_eq!(&*s.data, &m.data[..]);
        }
        let mut reader = read_messages(&out).unwrap();
        assert_eq!(reader.by_ref().count(), expected);
        assert!(reader.complete());
        if cut >= meta_end {
            assert_eq!(
                reader.metadata_named(METADATA_NAME).unwrap()["instance"],
                "trunc"
            );
        } else {
            assert!(reader.metadata_named(METADATA_NAME).is_none());
        }
        let prov = reader.metadata_named(RECOVER_METADATA_NAME).unwrap();
        assert_eq!(prov["bytes_dropped"], status.unusable_bytes.to_string());
    }
}

/// What a SIGKILL leaves: the writer is alive (never finished) while the file is read.
#[test]
fn live_file_of_unfinished_writer_is_readable() {
    let dir = tmp();
    let path = dir.path().join("live.mcap");
    let mut w = LogWriter::create(&path, LogOptions::default()).unwrap();
    let mut rng = Rng(3);
    // 1000 samples = 500 ms of log time: chunks end at 100, 200, 300, 400 ms.
    let _: Vec<RawSample> = write_samples(&mut w, "raw", &mut rng, 1000, 0);
    let copy = dir.path().join("copy.mcap");
    std::fs::copy(&path, &copy).unwrap();
    let (messages, status) = read_all(&copy);
    assert_eq!(messages.len(), 800, "{status:?}");
    assert!(!status.complete);
    w.finish().unwrap();
    let (messages, status) = read_all(&path);
    assert_eq!(messages.len(), 1000);
    assert!(status.complete);
}

#[test]
fn chunks_end_by_log_time() {
    let dir = tmp();
    let path = dir.path().join("chunks.mcap");
    let mut w = LogWriter::create(&path, LogOptions::default()).unwrap();
    let mut h = HealthSample::default();
    // 0..=90 ms: one chunk. 150 ms (>100 ms after 0): a new chunk. 250 ms: exactly 100 ms
    // after 150 ms: a new chunk.
    for (i, t) in [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 150, 160, 250]
        .iter()
        .enumerate()
    {
        h.header.seq = i as u64;
        w.write("health/x", &h, t * MS).unwrap();
    }
    // Timer-driven flush: not due at 300 ms (chunk opened at 250), due at 350 ms.
    assert!(!w.flush_if_due(300 * MS).unwrap());
    assert!(w.flush_if_due(350 * MS).unwrap());
    assert!(!w.flush_if_due(900 * MS).unwrap());
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let spans: Vec<(u64, u64)> = summary
        .chunk_indexes
        .iter()
        .map(|c| (c.message_start_time / MS, c.message_end_time / MS))
        .collect();
    assert_eq!(spans, vec![(0, 90), (150, 160), (250, 250)]);
    let counts: Vec<usize> = chunks_of(&bytes).iter().map(|c| c.1).collect();
    assert_eq!(counts, vec![10, 2, 1]);
}

#[test]
fn write_json_low_level() {
    let dir = tmp();
    let path = dir.path().join("json.mcap");
    let mut w = LogWriter::create(&path, LogOptions::default()).unwrap();
    let schema = br#"{"type":"object","properties":{"x":{"type":"number"}}}"#;
    for i in 0..5u32 {
        let json = format!(r#"{{"x":{i}.5}}"#);
        w.write_json(
            "custom/x",
            "test.X",
            schema,
            json.as_bytes(),
            i,
            u64::from(i) * MS,
            7,
        )
        .unwrap();
    }
    let err = w
        .write_json("custom/x", "test.Y", schema, b"{}", 9, 9 * MS, 9)
        .unwrap_err();
    assert!(matches!(err, RecordError::SchemaMismatch { .. }), "{err}");
    let err = w
        .write("custom/x", &RawSample::default(), 10 * MS)
        .unwrap_err();
    assert!(err.to_string().contains("json.mcap"), "{err}");
    w.finish().unwrap();
    let mut reader = read_messages(&path).unwrap();
    let messages: Vec<LogMessage> = reader.by_ref().map(Result::unwrap).collect();
    assert_eq!(messages.len(), 5);
    assert_eq!(messages[2].seq, 2);
    assert_eq!(messages[2].publish_time_ns, 7);
    assert_eq!(messages[2].json().unwrap()["x"], 2.5);
    let c = reader.channel(messages[0].channel_id).unwrap();
    assert_eq!(reader.schema(c.schema_id).unwrap().data, schema);
}

#[test]
fn create_refuses_to_overwrite() {
    let dir = tmp();
    let path = dir.path().join("exists.mcap");
    std::fs::write(&path, b"precious").unwrap();
    let err = LogWriter::create(&path, LogOptions::default())
        .err()
        .unwrap();
    assert!(err.to_string().contains("exists.mcap"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"precious");
}

#[test]
fn other_compressions_work() {
    for compression in [Compression::None, Compression::Lz4] {
        let dir = tmp();
        let path = dir.path().join("c.mcap");
        let options = LogOptions {
            compression,
            ..LogOptions::default()
        };
        let mut w = LogWriter::create(&path, options).unwrap();
        let mut rng = Rng(9);
        let raw: Vec<RawSample> = write_samples(&mut w, "raw", &mut rng, 500, 0);
        w.finish().unwrap();
        let (messages, status) = read_all(&path);
        assert!(status.complete);
        assert_eq!(messages.len(), raw.len());
        let back: RawSample = messages[123].decode().unwrap();
        assert_eq!(bytes_of(&back), bytes_of(&raw[123]));
    }
}

fn expect_not_mcap(path: &Path) {
    let err = read_messages(path).err().expect("error");
    assert!(matches!(err, RecordError::NotMcap { .. }), "{err}");
    let text = err.to_string();
    assert!(text.contains(&path.display().to_string()), "{text}");
    assert!(text.contains("not an MCAP file"), "{text}");
}

#[test]
fn non_mcap_files_give_a_clear_error() {
    let dir = tmp();
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "this is a text file, long enough\n").unwrap();
    expect_not_mcap(&text);
    let short = dir.path().join("short.mcap");
    std::fs::write(&short, [0x89, b'M', b'C']).unwrap();
    expect_not_mcap(&short);
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, []).unwrap();
    expect_not_mcap(&empty);
    let err = recover(&text, dir.path().join("out.mcap")).unwrap_err();
    assert!(matches!(err, RecordError::NotMcap { .. }), "{err}");
    assert!(!dir.path().join("out.mcap").exists());
    let missing: PathBuf = dir.path().join("missing.mcap");
    let err = read_messages(&missing).err().unwrap();
    assert!(matches!(err, RecordError::Io { .. }));
    assert!(err.to_string().contains("missing.mcap"), "{err}");
}

/// Garbage after the MCAP magic: no panic, nothing read, the damage described.
#[test]
fn garbage_after_magic_is_not_a_panic() {
    let dir = tmp();
    let mut rng = Rng(5);
    for (i, len) in [1usize, 9, 100, 5000].iter().enumerate() {
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.extend((0..*len).map(|_| rng.next_u64() as u8));
        let path = dir.path().join(format!("garbage-{i}.mcap"));
        std::fs::write(&path, &bytes).unwrap();
        let mut reader = read_messages(&path).unwrap();
        assert!(reader.by_ref().all(|m| m.is_ok()));
        let status = reader.status();
        assert!(!status.complete);
        assert_eq!(
            status.usable_bytes + status.unusable_bytes,
            bytes.len() as u64
        );
    }
    // Zeros, as a host crash can leave.
    let path = dir.path().join("zeros.mcap");
    let mut bytes = mcap::MAGIC.to_vec();
    bytes.extend([0u8; 4096]);
    std::fs::write(&path, &bytes).unwrap();
    let (messages, status) = read_all(&path);
    assert!(messages.is_empty());
    assert_eq!(status.unusable_bytes, 4096);
}

/// A flipped byte inside one chunk: that chunk is skipped, the others are read.
#[test]
fn corrupt_chunk_is_skipped() {
    let dir = tmp();
    let full = dir.path().join("full.mcap");
    write_small_chunk_file(&full);
    let mut bytes = std::fs::read(&full).unwrap();
    let chunks = chunks_of(&bytes);
    let (end, n) = chunks[5];
    bytes[end as usize - 20] ^= 0x55;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let (messages, status) = read_all(&bad);
    assert_eq!(status.skipped_records, 1, "{status:?}");
    assert_eq!(messages.len(), 210 - n);
    assert!(status.complete);
}

#[test]
fn recover_refuses_its_input_as_output() {
    let dir = tmp();
    let path = dir.path().join("in.mcap");
    write_small_chunk_file(&path);
    let before = std::fs::read(&path).unwrap();
    let err = recover(&path, &path).unwrap_err();
    assert!(matches!(err, RecordError::SameFile { .. }), "{err}");
    assert!(err.to_string().contains("in.mcap"));
    // The same file under another name.
    let other = dir.path().join("sub/../in.mcap");
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    assert!(matches!(
        recover(&path, &other),
        Err(RecordError::SameFile { .. })
    ));
    let link = dir.path().join("link.mcap");
    std::os::unix::fs::symlink(&path, &link).unwrap();
    assert!(matches!(
        recover(&path, &link),
        Err(RecordError::SameFile { .. })
    ));
    assert_eq!(std::fs::read(&path).unwrap(), before);
    // A finished file recovers to an equivalent one.
    let out = dir.path().join("out.mcap");
    let report = recover(&path, &out).unwrap();
    assert!(report.input_complete);
    assert_eq!(report.total_messages, 210);
    assert_eq!(report.messages["raw"], 200);
    assert_eq!(report.messages["health/sensing"], 10);
    assert_eq!(report.bytes_dropped, 0);
}

#[test]
fn seq_tracker_contiguous_and_gaps() {
    let mut t = SeqTracker::new();
    for s in 0..100 {
        t.observe("raw", s);
    }
    for s in (0..10).chain(15..20).chain(21..30) {
        t.observe("state", s);
    }
    let sum = t.summary();
    assert_eq!(
        sum["raw"],
        TopicStats {
            samples: 100,
            first_seq: 0,
            last_seq: 99,
            ..TopicStats::default()
        }
    );
    let st = &sum["state"];
    assert_eq!(st.samples, 24);
    assert_eq!(st.gaps, 6);
    assert_eq!(st.gap_ranges, vec![(10, 14), (20, 20)]);
    assert_eq!(
        t.gaps(),
        vec![("state".to_string(), 10, 14), ("state".to_string(), 20, 20)]
    );
    assert_eq!(t.total_gaps(), 6);
    let json = serde_json::to_value(&sum).unwrap();
    assert_eq!(json["state"]["gap_ranges"][0], serde_json::json!([10, 14]));
    assert_eq!(json["raw"]["samples"], 100);
}

#[test]
fn seq_tracker_overlapping_segments_and_duplicates() {
    let mut t = SeqTracker::new();
    // Segment 1: 0..=1000; segment 2 overlaps its last 51 samples: 950..=2000.
    for s in (0..=1000).chain(950..=2000) {
        t.observe("raw", s);
    }
    t.observe("raw", 5); // a stray repeat, long after
    let st = t.topic("raw").unwrap();
    assert_eq!(st.samples, 2001);
    assert_eq!(st.duplicates, 52);
    assert_eq!(st.gaps, 0);
    assert_eq!((st.first_seq, st.last_seq), (0, 2000));
    // Segments read in the wrong order: same result, counted as late, not as gaps.
    let mut t = SeqTracker::new();
    for s in (950..=2000).chain(0..=1000) {
        t.observe("raw", s);
    }
    let st = t.topic("raw").unwrap();
    assert_eq!((st.samples, st.duplicates, st.gaps), (2001, 51, 0));
    assert!(st.late > 0);
}

#[test]
fn seq_tracker_out_of_order() {
    let mut t = SeqTracker::with_window(8);
    for s in [0, 1, 3, 2, 4, 7, 5, 6, 8] {
        t.observe("a", s);
    }
    let st = t.topic("a").unwrap();
    assert_eq!(
        (st.samples, st.gaps, st.reordered, st.late, st.duplicates),
        (9, 0, 3, 0, 0)
    );
    // A fill far behind the newest sample is late.
    let mut t = SeqTracker::with_window(8);
    for s in (0..100).filter(|&s| s != 50) {
        t.observe("a", s);
    }
    assert_eq!(t.topic("a").unwrap().gap_ranges, vec![(50, 50)]);
    t.observe("a", 50);
    let st = t.topic("a").unwrap();
    assert_eq!((st.gaps, st.late, st.samples), (0, 1, 100));
    // Before the first sample seen.
    let mut t = SeqTracker::new();
    for s in [10, 11, 12, 8] {
        t.observe("b", s);
    }
    let st = t.topic("b").unwrap();
    assert_eq!((st.first_seq, st.gap_ranges.clone()), (8, vec![(9, 9)]));
    t.observe("b", 9);
    t.observe("b", 9);
    let st = t.topic("b").unwrap();
    assert_eq!((st.samples, st.gaps, st.duplicates), (5, 0, 1));
    // Splitting a range from the middle.
    let mut t = SeqTracker::new();
    t.observe("c", 0);
    t.observe("c", 10);
    t.observe("c", 5);
    assert_eq!(t.topic("c").unwrap().gap_ranges, vec![(1, 4), (6, 9)]);
    t.observe("c", 1);
    t.observe("c", 9);
    assert_eq!(t.topic("c").unwrap().gap_ranges, vec![(2, 4), (6, 8)]);
    assert!(t.topic("zzz").is_none());
}
