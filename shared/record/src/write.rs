use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use steadytip_contract::Payload;

use crate::{RecordError, MESSAGE_ENCODING, METADATA_NAME, SCHEMA_ENCODING};

/// Chunk compression of a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Uncompressed chunks.
    None,
    /// zstd, always single-threaded (see [`LogOptions::compression`]).
    #[default]
    Zstd,
    /// lz4 frame compression.
    Lz4,
}

/// How a [`LogWriter`] writes its file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogOptions {
    /// A chunk is ended (and flushed to the OS) once this much *log time* has passed since its
    /// first message, so a SIGKILLed logger loses at most about this much data. Ending chunks
    /// often costs some compression ratio; 100 ms is the project's choice. 0 = one chunk per
    /// message. Chunks are also ended at 1 MiB of uncompressed data (mcap's default).
    pub chunk_flush_ms: u64,
    /// Chunk compression. zstd is used with `compression_threads(0)`: mcap 0.26 otherwise gives
    /// every zstd context one worker thread per physical CPU, which would compete with the
    /// realtime stages for cores. Single-threaded zstd at level 0 (= zstd's default, 3)
    /// compresses ~100 ms of 2 kHz JSON in well under a millisecond of one core.
    pub compression: Compression,
    /// Key/value pairs written as the MCAP metadata record named [`METADATA_NAME`] at the start
    /// of the file (so that even a truncated file keeps them): instance, git revision, clock
    /// mode, …
    pub metadata: Vec<(String, String)>,
}

impl Default for LogOptions {
    fn default() -> Self {
        LogOptions {
            chunk_flush_ms: 100,
            compression: Compression::Zstd,
            metadata: Vec::new(),
        }
    }
}

/// A registered topic: its MCAP channel and the schema name it was registered with.
struct Topic {
    channel_id: u16,
    schema_name: String,
}

/// Writes one MCAP log: JSON messages with JSON Schema, one channel per topic.
///
/// Crash tolerance: the file header and metadata are flushed at creation and every chunk is
/// ended and handed to the OS at most `chunk_flush_ms` of log time after it was opened, so after
/// a SIGKILL [`crate::read_messages`] and [`crate::recover`] get back everything but the open
/// chunk. Data is not `fsync`ed except by [`LogWriter::finish`]: a killed process does not lose
/// the page cache, and an fsync every 100 ms would only add latency jitter on the host.
///
/// Dropping a `LogWriter` without [`LogWriter::finish`] still finishes the file (mcap's `Drop`),
/// but errors are then lost.
pub struct LogWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    topics: HashMap<String, Topic>,
    flush_period_ns: u64,
    /// Log time of the first message of the open chunk; `None` when no chunk is open.
    chunk_opened_ns: Option<u64>,
    buf: Vec<u8>,
    messages: u64,
}

pub(crate) fn mcap_options(compression: Compression) -> mcap::WriteOptions {
    let compression = match compression {
        Compression::None => None,
        Compression::Zstd => Some(mcap::Compression::Zstd),
        Compression::Lz4 => Some(mcap::Compression::Lz4),
    };
    mcap::WriteOptions::new()
        .compression(compression)
        // 0 disables zstd's worker threads (default: one per physical CPU).
        .compression_threads(0)
        .library(format!(
            "steadytip-record/{} {}",
            env!("CARGO_PKG_VERSION"),
            mcap::LIBRARY_IDENTIFIER
        ))
}

/// JSON Schema of a payload type, serialised, as stored in the MCAP schema record.
pub(crate) fn schema_json<T: Payload>(path: &Path) -> Result<Vec<u8>, RecordError> {
    serde_json::to_vec(&schemars::schema_for!(T)).map_err(|source| RecordError::Schema {
        path: path.to_path_buf(),
        type_name: T::TYPE_NAME,
        source,
    })
}

impl LogWriter {
    /// Creates a new log at `path`. Refuses to overwrite an existing file: a log is the record
    /// of a session, and a restarted logger must not silently truncate the previous one.
    pub fn create(path: impl AsRef<Path>, options: LogOptions) -> Result<Self, RecordError> {
        let path = path.as_ref().to_path_buf();
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| RecordError::io(&path, "create", e))?;
        let mut writer = mcap_options(options.compression)
            .create(BufWriter::with_capacity(256 * 1024, file))
            .map_err(|e| RecordError::mcap(&path, e))?;
        let metadata = Metadata {
            name: METADATA_NAME.to_string(),
            metadata: options.metadata.iter().cloned().collect::<BTreeMap<_, _>>(),
        };
        writer
            .write_metadata(&metadata)
            .map_err(|e| RecordError::mcap(&path, e))?;
        // Header and metadata reach the OS now, so a file killed at any later point is an MCAP
        // prefix the readers accept.
        writer.flush().map_err(|e| RecordError::mcap(&path, e))?;
        Ok(LogWriter {
            path,
            writer: Some(writer),
            topics: HashMap::new(),
            flush_period_ns: options.chunk_flush_ms.saturating_mul(1_000_000),
            chunk_opened_ns: None,
            buf: Vec::with_capacity(4096),
            messages: 0,
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Logs one sample on `topic` (the channel name relative to the instance, e.g. `raw` or
    /// `health/sensing`). The first write of a topic registers its schema
    /// (`schemars::schema_for!(T)`, named [`Payload::TYPE_NAME`]) and channel.
    ///
    /// MCAP header: `sequence` = `header.seq` truncated to u32 (wraps after 2³² samples, ~25 days
    /// at 2 kHz; the full seq is in the JSON), `log_time` = `log_time_ns` (the logger's receive
    /// time), `publish_time` = `header.t_sample_ns`.
    pub fn write<T: Payload>(
        &mut self,
        topic: &str,
        sample: &T,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let channel_id = match self.topics.get(topic) {
            Some(t) => self.check_schema(topic, t, T::TYPE_NAME)?,
            None => {
                let schema = schema_json::<T>(&self.path)?;
                self.register(topic, T::TYPE_NAME, &schema)?
            }
        };
        let mut buf = std::mem::take(&mut self.buf);
        buf.clear();
        let encoded =
            serde_json::to_writer(&mut buf, sample).map_err(|source| RecordError::Encode {
                path: self.path.clone(),
                topic: topic.to_string(),
                source,
            });
        let header = sample.header();
        let result = encoded.and_then(|()| {
            self.write_to_channel(
                channel_id,
                &buf,
                header.seq as u32,
                log_time_ns,
                header.t_sample_ns,
            )
        });
        self.buf = buf;
        result
    }

    /// Low-level variant of [`LogWriter::write`] for code that already has JSON: `json` is
    /// written as is (it is not validated). `schema_name` and `schema_json` (a JSON Schema
    /// document) are used only on the first write of `topic`; later writes must give the same
    /// `schema_name`.
    #[allow(clippy::too_many_arguments)]
    pub fn write_json(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_json: &[u8],
        json: &[u8],
        seq: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        let channel_id = match self.topics.get(topic) {
            Some(t) => self.check_schema(topic, t, schema_name)?,
            None => self.register(topic, schema_name, schema_json)?,
        };
        self.write_to_channel(channel_id, json, seq, log_time_ns, publish_time_ns)
    }

    /// Ends the open chunk if it was opened at least `chunk_flush_ms` of log time before
    /// `now_log_ns`. Writes do this by themselves; a logger calls it from a timer so that the
    /// last chunk before a quiet period is not held back. Returns whether a chunk was ended.
    pub fn flush_if_due(&mut self, now_log_ns: u64) -> Result<bool, RecordError> {
        match self.chunk_opened_ns {
            Some(opened) if now_log_ns.saturating_sub(opened) >= self.flush_period_ns => {
                self.flush()?;
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// Ends the open chunk (if any) and hands everything written to the OS.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        let path = &self.path;
        let writer = self.writer.as_mut().expect("writer present until finish");
        writer.flush().map_err(|e| RecordError::mcap(path, e))?;
        self.chunk_opened_ns = None;
        Ok(())
    }

    /// Writes the summary section (indexes, statistics), footer and end magic, then fsyncs.
    /// Returns the number of messages written.
    pub fn finish(mut self) -> Result<u64, RecordError> {
        let writer = self.writer.take().expect("writer present until finish");
        finish_file(&self.path, writer)?;
        Ok(self.messages)
    }

    fn check_schema(&self, topic: &str, t: &Topic, schema_name: &str) -> Result<u16, RecordError> {
        if t.schema_name == schema_name {
            Ok(t.channel_id)
        } else {
            Err(RecordError::SchemaMismatch {
                path: self.path.clone(),
                topic: topic.to_string(),
                registered: t.schema_name.clone(),
                requested: schema_name.to_string(),
            })
        }
    }

    fn register(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_json: &[u8],
    ) -> Result<u16, RecordError> {
        let path = &self.path;
        let writer = self.writer.as_mut().expect("writer present until finish");
        let schema_id = writer
            .add_schema(schema_name, SCHEMA_ENCODING, schema_json)
            .map_err(|e| RecordError::mcap(path, e))?;
        let channel_id = writer
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(|e| RecordError::mcap(path, e))?;
        self.topics.insert(
            topic.to_string(),
            Topic {
                channel_id,
                schema_name: schema_name.to_string(),
            },
        );
        Ok(channel_id)
    }

    fn write_to_channel(
        &mut self,
        channel_id: u16,
        data: &[u8],
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<(), RecordError> {
        // End the open chunk *before* a message that falls outside its time window, so that a
        // chunk never spans more than `chunk_flush_ms` of log time.
        self.flush_if_due(log_time_ns)?;
        let path = &self.path;
        let writer = self.writer.as_mut().expect("writer present until finish");
        writer
            .write_to_known_channel(
                &MessageHeader {
                    channel_id,
                    sequence,
                    log_time: log_time_ns,
                    publish_time: publish_time_ns,
                },
                data,
            )
            .map_err(|e| RecordError::mcap(path, e))?;
        if self.chunk_opened_ns.is_none() {
            self.chunk_opened_ns = Some(log_time_ns);
        }
        self.messages += 1;
        Ok(())
    }
}

/// Writes the summary and footer of `writer`, flushes it and fsyncs the file.
pub(crate) fn finish_file(
    path: &Path,
    mut writer: mcap::Writer<BufWriter<File>>,
) -> Result<(), RecordError> {
    writer.finish().map_err(|e| RecordError::mcap(path, e))?;
    let mut buf = writer.into_inner();
    buf.flush().map_err(|e| RecordError::io(path, "write", e))?;
    let file = buf
        .into_inner()
        .map_err(|e| RecordError::io(path, "write", e.into_error()))?;
    file.sync_all()
        .map_err(|e| RecordError::io(path, "sync", e))
}
