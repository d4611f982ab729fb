//! Frame layout (docs/wire-protocol.md is the same table in prose, for firmware).
//!
//! ```text
//! offset size field
//!  0     2    magic     0x53 0x54 ("ST")
//!  2     1    version   1
//!  3     1    type      0x01 sensor sample (device → host), 0x02 actuator command (host → device)
//!  4     2    length    payload bytes, u16 LE (96 for type 1, 24 for type 2)
//!  6     2    reserved  0 (sender), ignored (receiver)
//!  8     n    payload
//!  8+n   4    crc       CRC-32C (Castagnoli, reflected, init/xorout 0xFFFFFFFF) of bytes 0..8+n, u32 LE
//! ```
//!
//! Every multi-byte field is little-endian; floats are IEEE-754 binary32. The 8-byte header
//! and the trailing CRC keep this shape in every version, so a receiver can recognise (and
//! count, and skip) a valid frame of a version it does not speak.

/// First two bytes of every frame: "ST".
pub const MAGIC: [u8; 2] = [0x53, 0x54];
/// The protocol version this crate speaks.
pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 8;
pub const CRC_LEN: usize = 4;
/// Largest payload a frame of any version may declare: bounds how long a stream receiver
/// waits on a header it cannot validate (a frame of an unknown version or type).
pub const MAX_PAYLOAD: usize = 256;
/// Largest frame on the wire.
pub const MAX_FRAME: usize = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;

pub const TYPE_SENSOR: u8 = 0x01;
pub const TYPE_COMMAND: u8 = 0x02;
pub const SENSOR_PAYLOAD_LEN: usize = 96;
pub const COMMAND_PAYLOAD_LEN: usize = 24;
pub const SENSOR_FRAME_LEN: usize = HEADER_LEN + SENSOR_PAYLOAD_LEN + CRC_LEN;
pub const COMMAND_FRAME_LEN: usize = HEADER_LEN + COMMAND_PAYLOAD_LEN + CRC_LEN;

/// CRC-32C (iSCSI / Castagnoli): hardware CRC units on Cortex-M and x86 (SSE4.2) compute it,
/// and its Hamming distance is ≥ 4 up to ~2 kbit, more than a frame.
pub const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// [`SensorFrame::status`] bits.
pub mod sensor_status {
    /// The optical tracker saw all markers for this sample.
    pub const TRACKER_VALID: u16 = 1 << 0;
    /// The device's transmit FIFO overflowed before this sample: samples were discarded on the
    /// device (the host also sees the seq gap).
    pub const FIFO_OVERFLOW: u16 = 1 << 1;
    /// At least one accelerometer channel was at its ADC rail.
    pub const ACCEL_SATURATED: u16 = 1 << 2;
}

/// [`CommandFrame::status`] bits.
pub mod command_status {
    /// Safe output: the host side is not tracking (its pipeline stopped or is stale); the
    /// voltages are the configured safe drive (zero), not a control output.
    pub const SAFE: u16 = 1 << 0;
    /// The host's actuation stage is holding or ramping to neutral (its own safe state).
    pub const HOST_HOLD: u16 = 1 << 1;
    /// The command left the host after the next sample was due (a late command).
    pub const LATE: u16 = 1 << 2;
    /// A keep-alive: sent while the host has no samples (at start and when the device is
    /// silent); `sample_seq` is meaningless. A device starts streaming at the first frame it
    /// receives from the host.
    pub const KEEPALIVE: u16 = 1 << 3;
}

/// Device → host, one per sample period (500 µs at 2 kHz).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorFrame {
    /// Device sample counter, +1 per sample, wraps at 2³².
    pub seq: u32,
    /// [`sensor_status`] bits.
    pub status: u16,
    /// Device clock at the sampling instant, ns since any device epoch (free-running).
    pub device_time_ns: u64,
    /// Same order and units as `RawSample::accel_v`: `[s1a, s1b, s2a, s2b, s3a, s3b]`, V.
    pub accel_v: [f32; 6],
    pub mag_v: [f32; 3],
    pub temp_v: f32,
    pub tracker_tip_pos_m: [f32; 3],
    pub tracker_handle_pos_m: [f32; 3],
    /// World-from-body unit quaternion `[w, x, y, z]`.
    pub tracker_handle_quat: [f32; 4],
}

/// Host → device, one per sample answered (plus keep-alives).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandFrame {
    /// The device `seq` of the sample this command answers.
    pub sample_seq: u32,
    /// Host count of command frames sent, +1 per frame, wraps (the device sees lost commands).
    pub command_count: u32,
    /// [`command_status`] bits.
    pub status: u16,
    /// Drive voltage of each piezo stack, V.
    pub piezo_v: [f32; 3],
}

/// A decoded frame of this version.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Frame {
    Sensor(SensorFrame),
    Command(CommandFrame),
}

/// Why bytes were not a valid frame. Each maps to one receiver counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Fewer bytes than the header declares (or than a header).
    Truncated,
    /// The first two bytes are not [`MAGIC`].
    BadMagic,
    /// A frame (its CRC checks) of a version other than [`VERSION`].
    WrongVersion(u8),
    /// A frame (its CRC checks) of a type this version does not define.
    UnknownType(u8),
    /// Version 1 and a known type, but the declared length is not that type's.
    BadLength { frame_type: u8, length: u16 },
    /// Declared length above [`MAX_PAYLOAD`].
    Oversize(u16),
    /// The CRC does not match: the bytes were damaged.
    Crc,
    /// A datagram longer than the frame it holds.
    TrailingBytes(usize),
    /// Stream only: this many bytes were skipped before the next frame start.
    Garbage(usize),
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FrameError::Truncated => write!(f, "truncated frame"),
            FrameError::BadMagic => write!(f, "bad magic (not a frame start)"),
            FrameError::WrongVersion(v) => {
                write!(f, "protocol version {v} (this host speaks {VERSION})")
            }
            FrameError::UnknownType(t) => write!(f, "unknown frame type {t:#04x}"),
            FrameError::BadLength { frame_type, length } => write!(
                f,
                "frame type {frame_type:#04x} declares length {length}, expected {}",
                payload_len(*frame_type).unwrap_or(0)
            ),
            FrameError::Oversize(l) => write!(f, "declared length {l} > {MAX_PAYLOAD}"),
            FrameError::Crc => write!(f, "CRC mismatch"),
            FrameError::TrailingBytes(n) => write!(f, "{n} bytes after the frame"),
            FrameError::Garbage(n) => write!(f, "{n} bytes that are no frame skipped"),
        }
    }
}

/// Payload length of a type of this version.
pub fn payload_len(frame_type: u8) -> Option<usize> {
    match frame_type {
        TYPE_SENSOR => Some(SENSOR_PAYLOAD_LEN),
        TYPE_COMMAND => Some(COMMAND_PAYLOAD_LEN),
        _ => None,
    }
}

/// Little-endian writer over a fixed buffer (lengths are constants, so no bounds can fail).
struct Put<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Put<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f32s(&mut self, v: &[f32]) {
        for x in v {
            self.bytes(&x.to_le_bytes());
        }
    }
}

/// Little-endian reader; the caller checked the length.
struct Get<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Get<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut a = [0u8; N];
        a.copy_from_slice(&self.buf[self.at..self.at + N]);
        self.at += N;
        a
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32s<const N: usize>(&mut self) -> [f32; N] {
        std::array::from_fn(|_| f32::from_le_bytes(self.take()))
    }
}

fn finish_frame(buf: &mut [u8], frame_type: u8, payload_len: usize, version: u8) {
    buf[0..2].copy_from_slice(&MAGIC);
    buf[2] = version;
    buf[3] = frame_type;
    buf[4..6].copy_from_slice(&(payload_len as u16).to_le_bytes());
    buf[6..8].copy_from_slice(&[0, 0]);
    let end = HEADER_LEN + payload_len;
    let crc = CRC32C.checksum(&buf[..end]);
    buf[end..end + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
}

impl SensorFrame {
    pub fn encode(&self) -> [u8; SENSOR_FRAME_LEN] {
        self.encode_as_version(VERSION)
    }

    /// The same bytes labelled with another version (for tests and the emulator's
    /// wrong-version fault); the CRC is valid.
    pub fn encode_as_version(&self, version: u8) -> [u8; SENSOR_FRAME_LEN] {
        let mut buf = [0u8; SENSOR_FRAME_LEN];
        let mut p = Put {
            buf: &mut buf[HEADER_LEN..],
            at: 0,
        };
        p.u32(self.seq);
        p.u16(self.status);
        p.u16(0);
        p.u64(self.device_time_ns);
        p.f32s(&self.accel_v);
        p.f32s(&self.mag_v);
        p.f32s(&[self.temp_v]);
        p.f32s(&self.tracker_tip_pos_m);
        p.f32s(&self.tracker_handle_pos_m);
        p.f32s(&self.tracker_handle_quat);
        debug_assert_eq!(p.at, SENSOR_PAYLOAD_LEN);
        finish_frame(&mut buf, TYPE_SENSOR, SENSOR_PAYLOAD_LEN, version);
        buf
    }

    fn decode_payload(b: &[u8]) -> SensorFrame {
        let mut g = Get { buf: b, at: 0 };
        let seq = g.u32();
        let status = g.u16();
        let _reserved = g.u16();
        SensorFrame {
            seq,
            status,
            device_time_ns: g.u64(),
            accel_v: g.f32s(),
            mag_v: g.f32s(),
            temp_v: g.f32s::<1>()[0],
            tracker_tip_pos_m: g.f32s(),
            tracker_handle_pos_m: g.f32s(),
            tracker_handle_quat: g.f32s(),
        }
    }
}

impl CommandFrame {
    pub fn encode(&self) -> [u8; COMMAND_FRAME_LEN] {
        let mut buf = [0u8; COMMAND_FRAME_LEN];
        let mut p = Put {
            buf: &mut buf[HEADER_LEN..],
            at: 0,
        };
        p.u32(self.sample_seq);
        p.u32(self.command_count);
        p.u16(self.status);
        p.u16(0);
        p.f32s(&self.piezo_v);
        debug_assert_eq!(p.at, COMMAND_PAYLOAD_LEN);
        finish_frame(&mut buf, TYPE_COMMAND, COMMAND_PAYLOAD_LEN, VERSION);
        buf
    }

    fn decode_payload(b: &[u8]) -> CommandFrame {
        let mut g = Get { buf: b, at: 0 };
        CommandFrame {
            sample_seq: g.u32(),
            command_count: g.u32(),
            status: g.u16(),
            piezo_v: {
                let _reserved = g.u16();
                g.f32s()
            },
        }
    }
}

/// What the 8 header bytes say, before the CRC is known.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct HeaderView {
    pub version: u8,
    pub frame_type: u8,
    pub length: u16,
}

/// Check magic and what can be checked of a header without its CRC. `Ok` means: wait for
/// `HEADER_LEN + length + CRC_LEN` bytes and check the CRC.
pub(crate) fn parse_header(b: &[u8]) -> Result<HeaderView, FrameError> {
    if b.len() < HEADER_LEN {
        return Err(FrameError::Truncated);
    }
    if b[0..2] != MAGIC {
        return Err(FrameError::BadMagic);
    }
    let h = HeaderView {
        version: b[2],
        frame_type: b[3],
        length: u16::from_le_bytes([b[4], b[5]]),
    };
    if h.length as usize > MAX_PAYLOAD {
        return Err(FrameError::Oversize(h.length));
    }
    if h.version == VERSION {
        if let Some(n) = payload_len(h.frame_type) {
            if n != h.length as usize {
                return Err(FrameError::BadLength {
                    frame_type: h.frame_type,
                    length: h.length,
                });
            }
        }
    }
    Ok(h)
}

/// Decode one complete frame whose header passed [`parse_header`]; `b` holds exactly the
/// frame.
pub(crate) fn decode_checked(h: HeaderView, b: &[u8]) -> Result<Frame, FrameError> {
    let end = HEADER_LEN + h.length as usize;
    let crc = u32::from_le_bytes([b[end], b[end + 1], b[end + 2], b[end + 3]]);
    if CRC32C.checksum(&b[..end]) != crc {
        return Err(FrameError::Crc);
    }
    if h.version != VERSION {
        return Err(FrameError::WrongVersion(h.version));
    }
    let payload = &b[HEADER_LEN..end];
    match h.frame_type {
        TYPE_SENSOR => Ok(Frame::Sensor(SensorFrame::decode_payload(payload))),
        TYPE_COMMAND => Ok(Frame::Command(CommandFrame::decode_payload(payload))),
        t => Err(FrameError::UnknownType(t)),
    }
}

/// Decode a datagram holding exactly one frame (UDP).
pub fn decode_datagram(b: &[u8]) -> Result<Frame, FrameError> {
    let h = parse_header(b)?;
    let len = HEADER_LEN + h.length as usize + CRC_LEN;
    if b.len() < len {
        return Err(FrameError::Truncated);
    }
    let frame = decode_checked(h, &b[..len])?;
    if b.len() > len {
        return Err(FrameError::TrailingBytes(b.len() - len));
    }
    Ok(frame)
}
