use std::collections::{BTreeMap, HashMap};
use std::fs::{self, File};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};

use crate::write::{finish_file, mcap_options};
use crate::{read_messages, Compression, RecordError, RECOVER_METADATA_NAME};

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RecoverReport {
    pub input: PathBuf,
    pub output: PathBuf,
    /// The input was already a finished file (recovering it just rewrites it).
    pub input_complete: bool,
    /// Messages recovered per topic.
    pub messages: BTreeMap<String, u64>,
    pub total_messages: u64,
    /// Trailing bytes of the input that held no usable record (the torn open chunk).
    pub bytes_dropped: u64,
    /// Damaged records skipped inside the input (see [`crate::ReadStatus::skipped_records`]).
    pub skipped_records: u64,
    /// Metadata records copied (the input's, plus one named [`RECOVER_METADATA_NAME`]).
    pub metadata_records: usize,
}

/// Writes every message that can be read from `input` (all complete chunks of a file whose
/// writer was killed), with its schemas, channels and metadata, into a new finished MCAP at
/// `output` that seeking readers (mcap's summary reader, Foxglove, Python's `SeekingReader`)
/// accept. Message headers (sequence, log and publish time) and data are copied unchanged.
///
/// The output is written to a temporary file beside it and renamed into place at the end, so
/// `output` is never left half-written; an existing `output` is replaced. `input == output`
/// (also through links) is refused: the input is the only copy of the data.
pub fn recover(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
) -> Result<RecoverReport, RecordError> {
    let input = input.as_ref();
    let output = output.as_ref();
    if same_file(input, output) {
        return Err(RecordError::SameFile {
            path: output.to_path_buf(),
        });
    }
    let mut reader = read_messages(input)?;

    let file_name = output
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recovered.mcap".to_string());
    let tmp = output.with_file_name(format!(".{file_name}.recovering-{}", std::process::id()));
    let file = File::create(&tmp).map_err(|e| RecordError::io(&tmp, "create", e))?;
    let result = (|| {
        let mut writer = mcap_options(Compression::Zstd)
            .create(BufWriter::with_capacity(256 * 1024, file))
            .map_err(|e| RecordError::mcap(&tmp, e))?;
        // input channel id -> output channel id
        let mut channel_map: HashMap<u16, u16> = HashMap::new();
        let mut messages: BTreeMap<String, u64> = BTreeMap::new();
        let mut total = 0u64;
        while let Some(message) = reader.next() {
            let message = message?;
            let out_channel = match channel_map.get(&message.channel_id) {
                Some(&id) => id,
                None => {
                    let channel = reader
                        .channel(message.channel_id)
                        .expect("the reader yields messages of known channels only")
                        .clone();
                    let schema_id = match reader.schema(channel.schema_id) {
                        Some(s) => writer
                            .add_schema(&s.name, &s.encoding, &s.data)
                            .map_err(|e| RecordError::mcap(&tmp, e))?,
                        None => 0,
                    };
                    let id = writer
                        .add_channel(
                            schema_id,
                            &channel.topic,
                            &channel.message_encoding,
                            &channel.metadata,
                        )
                        .map_err(|e| RecordError::mcap(&tmp, e))?;
                    channel_map.insert(message.channel_id, id);
                    id
                }
            };
            writer
                .write_to_known_channel(
                    &MessageHeader {
                        channel_id: out_channel,
                        sequence: message.seq,
                        log_time: message.log_time_ns,
                        publish_time: message.publish_time_ns,
                    },
                    &message.data,
                )
                .map_err(|e| RecordError::mcap(&tmp, e))?;
            *messages.entry(message.topic).or_insert(0) += 1;
            total += 1;
        }
        let status = reader.status().clone();
        let mut metadata_records = 0;
        for m in reader.metadata() {
            writer
                .write_metadata(&Metadata {
                    name: m.name.clone(),
                    metadata: m.entries.clone(),
                })
                .map_err(|e| RecordError::mcap(&tmp, e))?;
            metadata_records += 1;
        }
        let provenance = [
            ("source", input.display().to_string()),
            ("source_bytes", status.file_len.to_string()),
            ("source_complete", status.complete.to_string()),
            ("bytes_dropped", status.unusable_bytes.to_string()),
            ("skipped_records", status.skipped_records.to_string()),
            ("messages", total.to_string()),
        ];
        writer
            .write_metadata(&Metadata {
                name: RECOVER_METADATA_NAME.to_string(),
                metadata: provenance
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), v))
                    .collect(),
            })
            .map_err(|e| RecordError::mcap(&tmp, e))?;
        metadata_records += 1;
        finish_file(&tmp, writer)?;
        Ok(RecoverReport {
            input: input.to_path_buf(),
            output: output.to_path_buf(),
            input_complete: status.complete,
            messages,
            total_messages: total,
            bytes_dropped: status.unusable_bytes,
            skipped_records: status.skipped_records,
            metadata_records,
        })
    })();
    match result {
        Ok(report) => {
            fs::rename(&tmp, output).map_err(|e| {
                let _ = fs::remove_file(&tmp);
                RecordError::io(output, "rename into", e)
            })?;
            Ok(report)
        }
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Whether `a` and `b` name the same file (same path, or same inode through links).
fn same_file(a: &Path, b: &Path) -> bool {
    if a == b {
        return true;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(ma), Ok(mb)) = (fs::metadata(a), fs::metadata(b)) {
            return ma.dev() == mb.dev() && ma.ino() == mb.ino();
        }
    }
    match (fs::canonicalize(a), fs::canonicalize(b)) {
        (Ok(ca), Ok(cb)) => ca == cb,
        _ => false,
    }
}
