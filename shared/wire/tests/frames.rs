//! Property tests of the protocol: round trips, corruption never accepted, the stream decoder
//! resyncs and counts exactly; and the worked example of docs/wire-protocol.md.

use proptest::prelude::*;
use steadytip_wire::frame::*;
use steadytip_wire::{receive_datagram, Frame, FrameError, RxCounters, StreamDecoder};

fn f32s<const N: usize>() -> impl Strategy<Value = [f32; N]> {
    // Any bit pattern, NaNs and infinities included: the wire carries bits, not numbers.
    proptest::array::uniform::<_, N>(any::<u32>().prop_map(f32::from_bits))
}

fn sensor() -> impl Strategy<Value = SensorFrame> {
    (
        any::<u32>(),
        any::<u16>(),
        any::<u64>(),
        f32s::<6>(),
        f32s::<3>(),
        f32s::<1>(),
        (f32s::<3>(), f32s::<3>(), f32s::<4>()),
    )
        .prop_map(
            |(seq, status, t, accel, mag, temp, (tip, handle, quat))| SensorFrame {
                seq,
                status,
                device_time_ns: t,
                accel_v: accel,
                mag_v: mag,
                temp_v: temp[0],
                tracker_tip_pos_m: tip,
                tracker_handle_pos_m: handle,
                tracker_handle_quat: quat,
            },
        )
}

fn command() -> impl Strategy<Value = CommandFrame> {
    (any::<u32>(), any::<u32>(), any::<u16>(), f32s::<3>()).prop_map(|(s, c, st, v)| CommandFrame {
        sample_seq: s,
        command_count: c,
        status: st,
        piezo_v: v,
    })
}

/// Frames compared by their encoding: NaN != NaN, but equal bits are the same frame.
fn same(a: &Frame, b: &Frame) -> bool {
    match (a, b) {
        (Frame::Sensor(x), Frame::Sensor(y)) => x.encode() == y.encode(),
        (Frame::Command(x), Frame::Command(y)) => x.encode() == y.encode(),
        _ => false,
    }
}

fn encode(f: &Frame) -> Vec<u8> {
    match f {
        Frame::Sensor(s) => s.encode().to_vec(),
        Frame::Command(c) => c.encode().to_vec(),
    }
}

fn any_frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        sensor().prop_map(Frame::Sensor),
        command().prop_map(Frame::Command)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn datagram_round_trip(f in any_frame()) {
        let b = encode(&f);
        let mut c = RxCounters::default();
        let d = receive_datagram(&b, &mut c).unwrap();
        prop_assert!(same(&f, &d));
        prop_assert_eq!(c.frames, 1);
    }

    /// CRC-32C detects every error of up to 3 bits in a frame this short: a damaged frame is
    /// never accepted, whatever bits are hit (header included).
    #[test]
    fn flipped_bits_are_never_accepted(f in any_frame(), bits in proptest::collection::btree_set(0usize..(SENSOR_FRAME_LEN * 8), 1..=3)) {
        let mut b = encode(&f);
        let n = b.len() * 8;
        let mut flipped = 0;
        for bit in bits.into_iter().filter(|&x| x < n) {
            b[bit / 8] ^= 1 << (bit % 8);
            flipped += 1;
        }
        prop_assume!(flipped > 0);
        let mut c = RxCounters::default();
        prop_assert!(receive_datagram(&b, &mut c).is_err());
        prop_assert_eq!(c.frames, 0);
        let mut s = StreamDecoder::new();
        s.push(&b);
        while let Some(r) = s.next_frame() {
            prop_assert!(r.is_err());
        }
        s.flush_idle();
        prop_assert_eq!(s.counters.frames, 0);
    }

    /// Arbitrary bytes: never a panic; anything accepted re-encodes to bytes found in the input.
    #[test]
    fn arbitrary_bytes_never_panic(b in proptest::collection::vec(any::<u8>(), 0..600), split in 0usize..600) {
        let mut c = RxCounters::default();
        let _ = receive_datagram(&b, &mut c);
        let mut s = StreamDecoder::new();
        let k = split.min(b.len());
        s.push(&b[..k]);
        let mut got = Vec::new();
        while let Some(r) = s.next_frame() { got.push(r); }
        s.push(&b[k..]);
        while let Some(r) = s.next_frame() { got.push(r); }
        for f in got.into_iter().flatten() {
            let e = encode(&f);
            prop_assert!(b.windows(e.len()).any(|w| w == e.as_slice()));
        }
    }

    /// Frames with garbage between them, fed in arbitrary chunks, come out complete and in
    /// order; every garbage byte is counted.
    #[test]
    fn stream_resyncs_after_garbage(frames in proptest::collection::vec(any_frame(), 1..12),
                                    garbage in proptest::collection::vec(proptest::collection::vec(any::<u8>().prop_filter("no magic start", |b| *b != MAGIC[0]), 0..40), 12),
                                    chunk in 1usize..200) {
        let mut bytes = Vec::new();
        let mut garbage_len = 0;
        for (f, g) in frames.iter().zip(&garbage) {
            bytes.extend_from_slice(g);
            garbage_len += g.len();
            bytes.extend(encode(f));
        }
        let mut s = StreamDecoder::new();
        let mut out = Vec::new();
        for c in bytes.chunks(chunk) {
            s.push(c);
            while let Some(r) = s.next_frame() {
                if let Ok(f) = r { out.push(f) }
            }
        }
        prop_assert_eq!(out.len(), frames.len());
        for (a, b) in frames.iter().zip(&out) { prop_assert!(same(a, b)); }
        prop_assert_eq!(s.counters.garbage_bytes, garbage_len as u64);
        prop_assert_eq!(s.counters.rejected(), 0);
    }

    /// A damaged or cut frame between good ones costs only itself, and is counted as what it
    /// was: a flipped payload bit is a CRC error, a frame cut after its header is truncated.
    #[test]
    fn one_bad_frame_costs_only_itself(a in sensor(), b in sensor(), z in sensor(), bit in (HEADER_LEN * 8)..(SENSOR_FRAME_LEN * 8), cut in (HEADER_LEN + 1)..SENSOR_FRAME_LEN, truncate in any::<bool>()) {
        let mut bad = b.encode().to_vec();
        if truncate { bad.truncate(cut) } else { bad[bit / 8] ^= 1 << (bit % 8) }
        // A frame cut by a few bytes whose missing tail happens to equal the next frame's
        // first bytes is a valid frame on the wire (1 in 256 for a one-byte cut): no decoder
        // can tell, so that case proves nothing here.
        let mut joined = bad.clone();
        joined.extend(z.encode());
        prop_assume!(!truncate || receive_datagram(&joined[..SENSOR_FRAME_LEN], &mut RxCounters::default()).is_err());
        let mut bytes = a.encode().to_vec();
        bytes.extend(&bad);
        bytes.extend(z.encode());
        let mut s = StreamDecoder::new();
        s.push(&bytes);
        let mut good = Vec::new();
        while let Some(r) = s.next_frame() { if let Ok(f) = r { good.push(f) } }
        prop_assert_eq!(good.len(), 2);
        prop_assert!(same(&good[0], &Frame::Sensor(a)) && same(&good[1], &Frame::Sensor(z)));
        prop_assert_eq!(s.counters.truncated, u64::from(truncate));
        prop_assert_eq!(s.counters.crc_errors, u64::from(!truncate));
        // Datagrams: the same verdicts.
        let mut c = RxCounters::default();
        let e = receive_datagram(&bad, &mut c).unwrap_err();
        prop_assert_eq!(e, if truncate { FrameError::Truncated } else { FrameError::Crc });
    }
}

#[test]
fn wrong_version_is_recognised_counted_and_skipped() {
    let f = SensorFrame {
        seq: 7,
        ..Default::default()
    };
    let v2 = f.encode_as_version(2);
    let mut c = RxCounters::default();
    assert_eq!(
        receive_datagram(&v2, &mut c),
        Err(FrameError::WrongVersion(2))
    );
    assert_eq!(c.wrong_version, 1);
    let mut s = StreamDecoder::new();
    s.push(&v2);
    s.push(&f.encode());
    assert_eq!(s.next_frame(), Some(Err(FrameError::WrongVersion(2))));
    assert_eq!(s.next_frame(), Some(Ok(Frame::Sensor(f))));
    assert_eq!(s.counters.wrong_version, 1);
    assert_eq!(s.counters.garbage_bytes, 0);
}

#[test]
fn bad_lengths_and_trailing_bytes_are_refused() {
    let mut b = SensorFrame::default().encode().to_vec();
    let mut c = RxCounters::default();
    b.push(0);
    assert_eq!(
        receive_datagram(&b, &mut c),
        Err(FrameError::TrailingBytes(1))
    );
    b.pop();
    b[4] = 95;
    assert!(matches!(
        receive_datagram(&b, &mut c),
        Err(FrameError::BadLength { .. })
    ));
    b[4] = 0xff;
    b[5] = 0xff;
    assert_eq!(
        receive_datagram(&b, &mut c),
        Err(FrameError::Oversize(0xffff))
    );
    assert_eq!(
        receive_datagram(&b[..3], &mut c),
        Err(FrameError::Truncated)
    );
    assert_eq!(
        receive_datagram(b"XX012345", &mut c),
        Err(FrameError::BadMagic)
    );
    assert_eq!(c.bad_header, 2);
    assert_eq!(c.bad_datagrams, 2);
    assert_eq!(c.truncated, 1);
}

#[test]
fn a_partial_frame_before_silence_is_truncated() {
    let b = CommandFrame::default().encode();
    let mut s = StreamDecoder::new();
    s.push(&b[..20]);
    assert_eq!(s.next_frame(), None);
    assert_eq!(s.flush_idle(), Some(FrameError::Truncated));
    assert_eq!(s.counters.truncated, 1);
    s.push(&b);
    assert!(matches!(s.next_frame(), Some(Ok(Frame::Command(_)))));
}

fn hex(b: &[u8]) -> String {
    b.chunks(16)
        .map(|row| {
            row.iter()
                .map(|x| format!("{x:02x}"))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The worked examples of docs/wire-protocol.md are these frames' bytes. The doc holds them
/// between markers; `UPDATE_WIRE_DOC=1 cargo test -p steadytip-wire --test frames` rewrites them.
#[test]
fn documented_example_frames_are_current() {
    let sensor = SensorFrame {
        seq: 1000,
        status: sensor_status::TRACKER_VALID,
        device_time_ns: 500_000_000,
        accel_v: [2.5, 2.5, 2.5, 2.5, 2.5, 2.75],
        mag_v: [1.25, 1.5, 1.75],
        temp_v: 0.75,
        tracker_tip_pos_m: [0.0, 0.0, 0.125],
        tracker_handle_pos_m: [0.0, 0.0, 0.0],
        tracker_handle_quat: [1.0, 0.0, 0.0, 0.0],
    };
    let command = CommandFrame {
        sample_seq: 1000,
        command_count: 998,
        status: 0,
        piezo_v: [50.0, 62.5, 37.5],
    };
    let block = format!(
        "<!-- example-frames:begin (generated by shared/wire/tests/frames.rs) -->\n\
         Sensor frame: seq 1000, status TRACKER_VALID, device time 0.5 s, accel \
         [2.5, 2.5, 2.5, 2.5, 2.5, 2.75] V, mag [1.25, 1.5, 1.75] V, temp 0.75 V, tip \
         [0, 0, 0.125] m, handle [0, 0, 0] m, quaternion [1, 0, 0, 0] ({} bytes, CRC {:#010x}):\n\n\
         ```\n{}\n```\n\n\
         Command frame: answers seq 1000, command count 998, status 0, piezo [50, 62.5, 37.5] V \
         ({} bytes, CRC {:#010x}):\n\n```\n{}\n```\n\
         <!-- example-frames:end -->",
        SENSOR_FRAME_LEN,
        u32::from_le_bytes(sensor.encode()[SENSOR_FRAME_LEN - 4..].try_into().unwrap()),
        hex(&sensor.encode()),
        COMMAND_FRAME_LEN,
        u32::from_le_bytes(
            command.encode()[COMMAND_FRAME_LEN - 4..]
                .try_into()
                .unwrap()
        ),
        hex(&command.encode()),
    );
    // The CRC parameters, checked against the standard check value of CRC-32C.
    assert_eq!(CRC32C.checksum(b"123456789"), 0xe306_9283);
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/wire-protocol.md");
    let doc = std::fs::read_to_string(path).unwrap_or_default();
    let (begin, end) = ("<!-- example-frames:begin", "<!-- example-frames:end -->");
    let current = match (doc.find(begin), doc.find(end)) {
        (Some(a), Some(b)) => &doc[a..b + end.len()],
        _ => "",
    };
    if current != block {
        if std::env::var_os("UPDATE_WIRE_DOC").is_some() {
            let new = match (doc.find(begin), doc.find(end)) {
                (Some(a), Some(b)) => format!("{}{}{}", &doc[..a], block, &doc[b + end.len()..]),
                _ => format!("{doc}\n{block}\n"),
            };
            std::fs::write(path, new).unwrap();
        } else {
            panic!("docs/wire-protocol.md example frames are stale; rerun with UPDATE_WIRE_DOC=1:\n{block}");
        }
    }
}

/// Fed byte by byte, the same damaged stream gives the same frames and counts: a resync
/// candidate whose bytes have not arrived is waited for, not guessed.
#[test]
fn byte_by_byte_a_cut_frame_resumes_at_the_next_one() {
    let frames: Vec<SensorFrame> = (0..4)
        .map(|k| SensorFrame {
            seq: k,
            ..Default::default()
        })
        .collect();
    let mut bytes = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let e = f.encode();
        bytes.extend(if k == 1 { &e[..50] } else { &e[..] });
    }
    let mut s = StreamDecoder::new();
    let mut good = Vec::new();
    for b in &bytes {
        s.push(std::slice::from_ref(b));
        while let Some(r) = s.next_frame() {
            good.extend(r.ok());
        }
    }
    assert_eq!(good.len(), 3);
    assert_eq!(s.counters.truncated, 1);
    assert_eq!(s.pending(), 0);
}
