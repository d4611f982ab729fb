//! MCAP recording for steadytip.
//!
//! Every channel is logged as JSON messages (`message_encoding = "json"`) described by a JSON
//! Schema (`schema encoding = "jsonschema"`, schema name = [`Payload::TYPE_NAME`]). JSON is not
//! the most compact choice, but the official Python `mcap` reader and Foxglove decode it with no
//! generated code, which is what evaluation scripts and people debugging a session need.
//!
//! The logger may be killed at any moment (SIGKILL, power loss of the host process), so:
//! * [`LogWriter`] ends a chunk every `chunk_flush_ms` of log time: a kill loses at most the
//!   open chunk;
//! * [`read_messages`] reads with mcap's *linear* reader without requiring the end magic, so a
//!   truncated file yields every message of its complete chunks and says what was lost;
//! * [`recover`] turns a truncated file into a finished one that seeking readers accept.
//!
//! [`SeqTracker`] checks per-topic sequence continuity (gaps, duplicates, reordering) for the
//! logger and for offline checks of one or several (possibly overlapping) log segments.
//!
//! [`Payload::TYPE_NAME`]: steadytip_contract::Payload::TYPE_NAME

mod columns;
mod error;
mod read;
mod recover;
mod seq;
mod write;

pub use columns::flatten_columns;
pub use error::RecordError;
pub use read::{
    read_messages, ChannelInfo, LogMessage, LogReader, MetadataRecord, ReadStatus, SchemaInfo,
};
pub use recover::{recover, RecoverReport};
pub use seq::{SeqTracker, TopicStats};
pub use write::{Compression, LogOptions, LogWriter};

/// Message encoding of every channel written by this crate.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every schema written by this crate.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Name of the per-file MCAP metadata record holding [`LogOptions::metadata`].
pub const METADATA_NAME: &str = "steadytip";
/// Name of the metadata record [`recover`] adds to describe where a recovered file came from.
pub const RECOVER_METADATA_NAME: &str = "steadytip.recover";
