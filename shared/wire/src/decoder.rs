//! Receiving frames: one per datagram (UDP) or out of a byte stream (serial, USB-CDC, pty).
//!
//! A byte stream has no frame boundaries, so the stream decoder finds them by the magic and
//! proves them by the CRC ("magic resync", chosen over COBS because a firmware engineer can
//! send the frame bytes as they are, and a logic-analyser trace shows the fields in place).
//! After garbage or a damaged frame it slides forward to the next magic whose header checks;
//! a damaged frame that holds the start of a valid header is a frame cut short (truncated),
//! the decoder resumes at that header and loses nothing after it. Damaged payload bytes that
//! happen to form such a header (magic, and a version, type and length that check: about 2⁻²⁴
//! per byte position) are taken for a cut too: the frame counts as truncated, not a CRC error,
//! and nothing good is lost. Proving the candidate by its own CRC instead was tried and
//! miscounted what is common on a real link: two frames cut in a row (a flooded pty).

use crate::frame::{self, Frame, FrameError, CRC_LEN, HEADER_LEN, MAGIC};
use serde::{Deserialize, Serialize};

/// What a receiver saw, by kind. Every byte that is not part of a good frame is in exactly
/// one of these.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RxCounters {
    /// Good frames of this version and a known type.
    pub frames: u64,
    /// Frames whose CRC did not match (damaged in transit).
    pub crc_errors: u64,
    /// Frames cut short (a datagram shorter than its header says; in a stream, a frame whose
    /// bytes run into the next frame's header, or a partial frame followed by silence).
    pub truncated: u64,
    /// Valid frames (CRC checks) of another protocol version: dropped.
    pub wrong_version: u64,
    /// Valid frames of an unknown type: dropped.
    pub unknown_type: u64,
    /// Headers with an impossible length for their type, or above the maximum.
    pub bad_header: u64,
    /// Datagrams with bytes after their frame, or not starting with the magic.
    pub bad_datagrams: u64,
    /// Stream bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
}

impl RxCounters {
    /// Count one rejected frame or datagram by its reason.
    pub fn count(&mut self, e: &FrameError) {
        match e {
            FrameError::Truncated => self.truncated += 1,
            FrameError::Crc => self.crc_errors += 1,
            FrameError::WrongVersion(_) => self.wrong_version += 1,
            FrameError::UnknownType(_) => self.unknown_type += 1,
            FrameError::BadLength { .. } | FrameError::Oversize(_) => self.bad_header += 1,
            FrameError::BadMagic | FrameError::TrailingBytes(_) => self.bad_datagrams += 1,
            // Counted byte by byte where they are skipped.
            FrameError::Garbage(_) => {}
        }
    }

    /// The counts of two receivers of one link (a datagram check and a frame decoder), added.
    pub fn plus(&self, o: &RxCounters) -> RxCounters {
        RxCounters {
            frames: self.frames + o.frames,
            crc_errors: self.crc_errors + o.crc_errors,
            truncated: self.truncated + o.truncated,
            wrong_version: self.wrong_version + o.wrong_version,
            unknown_type: self.unknown_type + o.unknown_type,
            bad_header: self.bad_header + o.bad_header,
            bad_datagrams: self.bad_datagrams + o.bad_datagrams,
            garbage_bytes: self.garbage_bytes + o.garbage_bytes,
        }
    }

    /// Everything rejected (garbage bytes not included: they are not frames).
    pub fn rejected(&self) -> u64 {
        self.crc_errors
            + self.truncated
            + self.wrong_version
            + self.unknown_type
            + self.bad_header
            + self.bad_datagrams
    }
}

/// Decode one datagram and count the outcome.
pub fn receive_datagram(b: &[u8], counters: &mut RxCounters) -> Result<Frame, FrameError> {
    let r = frame::decode_datagram(b);
    match &r {
        Ok(_) => counters.frames += 1,
        Err(e) => counters.count(e),
    }
    r
}

/// Frames out of a byte stream; never panics and never accepts bytes whose CRC fails.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    buf: Vec<u8>,
    /// Start of the bytes not consumed yet.
    pos: usize,
    /// Garbage skipped since the last frame start (reported once, when the run ends).
    garbage_run: usize,
    pub counters: RxCounters,
}

/// Compact the buffer once this much has been consumed.
const COMPACT_AT: usize = 8192;

impl StreamDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Bytes received and not yet consumed.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Forget buffered bytes (the link was reopened: they belong to no frame now); the
    /// counters stay.
    pub fn discard_pending(&mut self) {
        self.buf.clear();
        self.pos = 0;
        self.garbage_run = 0;
    }

    /// Append received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.pos >= COMPACT_AT {
            self.buf.drain(..self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    fn skip_garbage(&mut self, n: usize) {
        self.pos += n;
        self.garbage_run += n;
        self.counters.garbage_bytes += n as u64;
    }

    /// The next frame, or the next reason bytes were dropped (`Err`, already counted), or
    /// `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Result<Frame, FrameError>> {
        loop {
            let avail = &self.buf[self.pos..];
            if avail.len() < MAGIC.len() {
                if avail.len() == 1 && avail[0] != MAGIC[0] {
                    self.skip_garbage(1);
                }
                return None;
            }
            if avail[..2] != MAGIC {
                match avail.windows(2).position(|w| w == MAGIC) {
                    Some(i) => self.skip_garbage(i),
                    None => {
                        // Keep a last byte that may be the first half of a magic.
                        let keep = usize::from(avail[avail.len() - 1] == MAGIC[0]);
                        self.skip_garbage(avail.len() - keep);
                        return None;
                    }
                }
                continue;
            }
            if self.garbage_run > 0 {
                let n = std::mem::take(&mut self.garbage_run);
                return Some(Err(FrameError::Garbage(n)));
            }
            if avail.len() < HEADER_LEN {
                return None;
            }
            let h = match frame::parse_header(avail) {
                Ok(h) => h,
                Err(e) => {
                    // Not a frame start after all: slide past this magic.
                    self.counters.count(&e);
                    self.pos += 1;
                    return Some(Err(e));
                }
            };
            let len = HEADER_LEN + h.length as usize + CRC_LEN;
            if avail.len() < len {
                return None;
            }
            return Some(match frame::decode_checked(h, &avail[..len]) {
                Ok(f) => {
                    self.pos += len;
                    self.counters.frames += 1;
                    Ok(f)
                }
                Err(FrameError::Crc) => {
                    // A header that starts inside this frame's bytes means this frame was cut
                    // short and the next one began: resume there.
                    match (1..len).find(|&i| header_starts_at(&avail[i..])) {
                        Some(i) => {
                            self.pos += i;
                            self.counters.truncated += 1;
                            Err(FrameError::Truncated)
                        }
                        None => {
                            self.pos += len;
                            self.counters.crc_errors += 1;
                            Err(FrameError::Crc)
                        }
                    }
                }
                Err(e) => {
                    // A valid frame of another version or type: skip it whole.
                    self.pos += len;
                    self.counters.count(&e);
                    Err(e)
                }
            });
        }
    }

    /// The link went quiet: a partial frame still buffered was cut short (counted as
    /// truncated), anything else buffered is garbage. Returns what was dropped.
    pub fn flush_idle(&mut self) -> Option<FrameError> {
        let avail = &self.buf[self.pos..];
        if avail.is_empty() {
            return None;
        }
        let e = if avail.starts_with(&MAGIC) {
            self.counters.truncated += 1;
            FrameError::Truncated
        } else {
            self.counters.garbage_bytes += avail.len() as u64;
            FrameError::Garbage(avail.len() + std::mem::take(&mut self.garbage_run))
        };
        self.pos = self.buf.len();
        Some(e)
    }
}

/// Whether `b` starts with a magic and a header that passes the checks possible without a
/// CRC (with fewer than 8 bytes, the magic alone counts).
fn header_starts_at(b: &[u8]) -> bool {
    if !b.starts_with(&MAGIC) {
        return false;
    }
    b.len() < HEADER_LEN || frame::parse_header(b).is_ok()
}
