use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::io::{BufReader, ErrorKind, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{op, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::de::DeserializeOwned;

use crate::RecordError;

/// Opcode + length prefix of every MCAP record.
const RECORD_PREFIX: u64 = 9;
/// Records longer than this are taken as corruption even in a larger file (a torn length field
/// must not make the reader allocate the whole file at once).
const MIN_RECORD_LIMIT: u64 = 64 << 20;
/// A chunk claiming more uncompressed data than this is taken as corrupt.
const MAX_CHUNK_UNCOMPRESSED: u64 = 1 << 30;
/// How many problem descriptions [`ReadStatus::problems`] keeps.
const MAX_PROBLEMS: usize = 16;

/// A schema record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaInfo {
    pub id: u16,
    /// For steadytip logs: [`steadytip_contract::Payload::TYPE_NAME`].
    pub name: String,
    /// For steadytip logs: `jsonschema`.
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    /// 0 = no schema.
    pub schema_id: u16,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// A metadata record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetadataRecord {
    pub name: String,
    pub entries: BTreeMap<String, String>,
}

/// One logged message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogMessage {
    /// Channel name relative to the instance, e.g. `raw`, `health/sensing`.
    pub topic: String,
    /// Schema name of the channel (`""` if it has none).
    pub schema_name: String,
    /// MCAP channel id (see [`LogReader::channel`]).
    pub channel_id: u16,
    /// MCAP sequence: `header.seq` truncated to u32 for steadytip logs.
    pub seq: u32,
    /// The logger's receive time, ns.
    pub log_time_ns: u64,
    /// `header.t_sample_ns` for steadytip logs.
    pub publish_time_ns: u64,
    /// The message as written: JSON for steadytip logs.
    pub data: Vec<u8>,
    /// The file it came from, for error messages.
    pub path: Arc<Path>,
}

impl LogMessage {
    /// Decodes `data` as a JSON value.
    pub fn json(&self) -> Result<serde_json::Value, RecordError> {
        self.decode()
    }

    /// Decodes `data` as a typed payload. Floats come back bit for bit (serde_json with
    /// `float_roundtrip`), except non-finite ones, which JSON cannot represent: they were logged
    /// as `null` and decoding them into `f64` fails with [`RecordError::Decode`] (use
    /// [`LogMessage::json`] for such messages).
    pub fn decode<T: DeserializeOwned>(&self) -> Result<T, RecordError> {
        serde_json::from_slice(&self.data).map_err(|source| RecordError::Decode {
            path: self.path.to_path_buf(),
            topic: self.topic.clone(),
            seq: self.seq,
            source,
        })
    }
}

/// What reading a file found. Final once the [`LogReader`] iterator has returned `None`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ReadStatus {
    pub path: PathBuf,
    /// Size of the file (at open, or as far as it was read if it grew).
    pub file_len: u64,
    /// Bytes from the start up to the end of the last whole record read.
    pub usable_bytes: u64,
    /// `file_len - usable_bytes`: the torn tail (open chunk of a killed writer, or everything
    /// after a corrupt record framing).
    pub unusable_bytes: u64,
    /// The file ends with footer and end magic: the writer finished it.
    pub complete: bool,
    /// Records whose framing was intact but whose content was not (bad chunk CRC, unparsable
    /// record, message on an unknown channel). They are skipped; reading goes on after them.
    pub skipped_records: u64,
    /// Descriptions of why reading stopped early or records were skipped (at most 16).
    pub problems: Vec<String>,
}

impl ReadStatus {
    fn problem(&mut self, what: String) {
        if self.problems.len() < MAX_PROBLEMS {
            self.problems.push(what);
        }
    }
}

/// Schemas, channels and metadata seen so far.
#[derive(Default)]
struct Catalog {
    schemas: BTreeMap<u16, SchemaInfo>,
    channels: BTreeMap<u16, ChannelInfo>,
    metadata: Vec<MetadataRecord>,
}

impl Catalog {
    fn apply(
        &mut self,
        record: Record<'_>,
        path: &Arc<Path>,
        out: &mut VecDeque<LogMessage>,
    ) -> Result<(), String> {
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    SchemaInfo {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Record::Channel(c) => {
                self.channels.insert(
                    c.id,
                    ChannelInfo {
                        id: c.id,
                        topic: c.topic,
                        schema_id: c.schema_id,
                        message_encoding: c.message_encoding,
                        metadata: c.metadata,
                    },
                );
            }
            Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id) else {
                    return Err(format!(
                        "message seq {} on unknown channel {}",
                        header.sequence, header.channel_id
                    ));
                };
                let schema_name = self
                    .schemas
                    .get(&channel.schema_id)
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                out.push_back(LogMessage {
                    topic: channel.topic.clone(),
                    schema_name,
                    channel_id: header.channel_id,
                    seq: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                    path: path.clone(),
                });
            }
            Record::Metadata(m) => self.metadata.push(MetadataRecord {
                name: m.name,
                entries: m.metadata,
            }),
            _ => {}
        }
        Ok(())
    }
}

/// Iterator over the messages of a log, in file order, that tolerates a truncated file.
///
/// It uses mcap's linear reader without requiring the end magic, so it reads a file whose
/// writer was killed: every *complete* chunk is returned; the torn open chunk is not (chunks are
/// decoded whole and checked against their CRC before any of their messages is yielded). Once
/// the iterator returns `None`, [`LogReader::status`] tells whether the file was complete and
/// how many trailing bytes were unusable. Items are `Err` only for I/O errors; damage in the
/// file ends or skips quietly and is described in the status.
///
/// Memory: one chunk at a time (~100 ms of data), not the file.
pub struct LogReader {
    path: Arc<Path>,
    file: BufReader<File>,
    reader: LinearReader,
    catalog: Catalog,
    pending: VecDeque<LogMessage>,
    status: ReadStatus,
    footer_seen: bool,
    done: bool,
}

/// Opens a log for reading; see [`LogReader`]. Fails at once if the file cannot be opened or
/// does not start with the MCAP magic.
pub fn read_messages(path: impl AsRef<Path>) -> Result<LogReader, RecordError> {
    let path = path.as_ref();
    let mut file = File::open(path).map_err(|e| RecordError::io(path, "open", e))?;
    let file_len = file
        .metadata()
        .map_err(|e| RecordError::io(path, "stat", e))?
        .len();
    let mut magic = [0u8; 8];
    let mut got = 0;
    while got < magic.len() {
        match file.read(&mut magic[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(RecordError::io(path, "read", e)),
        }
    }
    if got < magic.len() || magic != mcap::MAGIC {
        let detail = if got < magic.len() {
            format!("it is only {file_len} bytes long")
        } else {
            format!("it starts with {:02x?}, not the MCAP magic", &magic[..got])
        };
        return Err(RecordError::NotMcap {
            path: path.to_path_buf(),
            detail,
        });
    }
    file.seek(SeekFrom::Start(0))
        .map_err(|e| RecordError::io(path, "seek", e))?;
    let limit = file_len.max(MIN_RECORD_LIMIT).min(usize::MAX as u64) as usize;
    let reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(limit),
    );
    Ok(LogReader {
        path: Arc::from(path),
        file: BufReader::with_capacity(256 * 1024, file),
        reader,
        catalog: Catalog::default(),
        pending: VecDeque::new(),
        status: ReadStatus {
            path: path.to_path_buf(),
            file_len,
            usable_bytes: mcap::MAGIC.len() as u64,
            unusable_bytes: 0,
            complete: false,
            skipped_records: 0,
            problems: Vec::new(),
        },
        footer_seen: false,
        done: false,
    })
}

impl LogReader {
    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What reading found so far; final after the iterator returned `None`.
    pub fn status(&self) -> &ReadStatus {
        &self.status
    }

    /// The file ended with footer and end magic (known once iteration ended).
    pub fn complete(&self) -> bool {
        self.status.complete
    }

    /// Trailing bytes that could not be used (known once iteration ended).
    pub fn unusable_bytes(&self) -> u64 {
        self.status.unusable_bytes
    }

    /// Channels seen so far, by id.
    pub fn channels(&self) -> impl Iterator<Item = &ChannelInfo> {
        self.catalog.channels.values()
    }

    pub fn channel(&self, id: u16) -> Option<&ChannelInfo> {
        self.catalog.channels.get(&id)
    }

    pub fn schema(&self, id: u16) -> Option<&SchemaInfo> {
        self.catalog.schemas.get(&id)
    }

    /// Metadata records seen so far, in file order. steadytip's own is named
    /// [`crate::METADATA_NAME`]; writers put it at the start, so it survives truncation.
    pub fn metadata(&self) -> &[MetadataRecord] {
        &self.catalog.metadata
    }

    /// Entries of the first metadata record named `name`.
    pub fn metadata_named(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.catalog
            .metadata
            .iter()
            .find(|m| m.name == name)
            .map(|m| &m.entries)
    }

    /// Advances the linear reader by one event.
    fn step(&mut self) -> Result<(), RecordError> {
        let event = match self.reader.next_event() {
            None => {
                self.end(None);
                return Ok(());
            }
            Some(Err(e)) => {
                self.end(Some(e.to_string()));
                return Ok(());
            }
            Some(Ok(event)) => event,
        };
        match event {
            LinearReadEvent::ReadRequest(n) => {
                let buf = self.reader.insert(n);
                let got = loop {
                    match self.file.read(buf) {
                        Ok(got) => break got,
                        Err(e) if e.kind() == ErrorKind::Interrupted => {}
                        Err(e) => return Err(RecordError::io(&self.path, "read", e)),
                    }
                };
                self.reader.notify_read(got);
            }
            LinearReadEvent::Record { opcode, data } => {
                let offset = self.status.usable_bytes;
                if opcode == 0 {
                    // Opcode 0 is reserved; a run of zero bytes (a file extended but never
                    // written, e.g. after a host crash) would otherwise parse as empty records.
                    self.end(Some(format!("invalid opcode 0x00 at offset {offset}")));
                    return Ok(());
                }
                self.status.usable_bytes += RECORD_PREFIX + data.len() as u64;
                let result = match opcode {
                    op::FOOTER => {
                        self.footer_seen = true;
                        Ok(())
                    }
                    op::CHUNK => {
                        decode_chunk(data, &self.path, &mut self.catalog, &mut self.pending)
                    }
                    op::SCHEMA | op::CHANNEL | op::MESSAGE | op::METADATA => {
                        match mcap::parse_record(opcode, data) {
                            Ok(record) => self.catalog.apply(record, &self.path, &mut self.pending),
                            Err(e) => Err(e.to_string()),
                        }
                    }
                    // Header, indexes, statistics, attachments, data end, unknown: not needed.
                    _ => Ok(()),
                };
                if let Err(what) = result {
                    self.status.skipped_records += 1;
                    self.status.problem(format!(
                        "skipped record (opcode {opcode:#04x}) at offset {offset}: {what}"
                    ));
                }
            }
        }
        Ok(())
    }

    /// Reading ended, normally (`None`) or at damage (`Some(why)`): settle the status.
    fn end(&mut self, why: Option<String>) {
        self.done = true;
        let end = self.status.usable_bytes;
        let magic_len = mcap::MAGIC.len() as u64;
        self.status.file_len = self.status.file_len.max(end);
        if why.is_none() && self.footer_seen {
            // The linear reader stops after the footer; the end magic must follow it and end
            // the file.
            let mut tail = [0u8; 8];
            let file = self.file.get_mut();
            let len = file
                .metadata()
                .map(|m| m.len())
                .unwrap_or(self.status.file_len);
            let magic_ok = len == end + magic_len
                && file.seek(SeekFrom::Start(end)).is_ok()
                && file.read_exact(&mut tail).is_ok()
                && tail == mcap::MAGIC;
            if magic_ok {
                self.status.file_len = len;
                self.status.usable_bytes = len;
                self.status.complete = true;
            } else {
                self.status.problem(format!(
                    "footer at offset {} is not followed by the end magic and the end of the file",
                    end.saturating_sub(RECORD_PREFIX)
                ));
            }
        } else if let Some(why) = why {
            self.status
                .problem(format!("reading stopped at offset {end}: {why}"));
        } else if end < self.status.file_len {
            self.status.problem(format!(
                "reading stopped at offset {end} before the end of the file"
            ));
        }
        self.status.unusable_bytes = self.status.file_len - self.status.usable_bytes;
    }
}

/// Decodes a whole chunk record; only if all of it decodes (incl. the CRC of its records) are
/// its records applied, so a damaged chunk contributes nothing.
/// The records of a chunk. Decompressed and split here, every record length checked against
/// what is left of the chunk: mcap's `ChunkReader` trusts an inner length, and one flipped bit
/// there made it allocate exabytes and abort the process (found by `tests/fuzz_mcap.rs`).
fn chunk_records(
    header: &mcap::records::ChunkHeader,
    data: &[u8],
) -> Result<Vec<Record<'static>>, String> {
    let size = header.uncompressed_size as usize;
    let owned;
    let raw: &[u8] = match header.compression.as_str() {
        "" => data,
        "zstd" => {
            owned = zstd::bulk::decompress(data, size).map_err(|e| format!("zstd: {e}"))?;
            &owned
        }
        "lz4" => {
            use std::io::Read;
            let mut out = Vec::with_capacity(size.min(MAX_CHUNK_UNCOMPRESSED as usize));
            lz4::Decoder::new(data)
                .map_err(|e| format!("lz4: {e}"))?
                .take(size as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| format!("lz4: {e}"))?;
            owned = out;
            &owned
        }
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    if raw.len() != size {
        return Err(format!(
            "chunk decompressed to {} bytes, its header says {size}",
            raw.len()
        ));
    }
    let mut records = Vec::new();
    let mut rest = raw;
    while !rest.is_empty() {
        if rest.len() < 9 {
            return Err(format!("{} stray bytes at the end of a chunk", rest.len()));
        }
        let op = rest[0];
        let len = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
        let body_len = usize::try_from(len)
            .ok()
            .filter(|l| *l <= rest.len() - 9)
            .ok_or_else(|| format!("record of {len} bytes in a chunk of {size}"))?;
        let body = &rest[9..9 + body_len];
        let record = mcap::parse_record(op, body).map_err(|e| e.to_string())?;
        records.push(record.into_owned());
        rest = &rest[9 + body_len..];
    }
    Ok(records)
}

fn decode_chunk(
    data: &[u8],
    path: &Arc<Path>,
    catalog: &mut Catalog,
    out: &mut VecDeque<LogMessage>,
) -> Result<(), String> {
    let Record::Chunk { header, data } =
        mcap::parse_record(op::CHUNK, data).map_err(|e| e.to_string())?
    else {
        return Err("not a chunk".to_string());
    };
    if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED {
        return Err(format!(
            "chunk claims {} uncompressed bytes",
            header.uncompressed_size
        ));
    }
    let records = chunk_records(&header, &data)?;
    let mut messages = VecDeque::new();
    let mut first_error = None;
    for record in records {
        if let Err(e) = catalog.apply(record, path, &mut messages) {
            first_error.get_or_insert(e);
        }
    }
    out.append(&mut messages);
    match first_error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

impl Iterator for LogReader {
    type Item = Result<LogMessage, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(message) = self.pending.pop_front() {
                return Some(Ok(message));
            }
            if self.done {
                return None;
            }
            if let Err(e) = self.step() {
                self.done = true;
                return Some(Err(e));
            }
        }
    }
}
