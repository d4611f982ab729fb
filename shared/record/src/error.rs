use std::path::PathBuf;

/// Every failure of this crate. Each message names the file concerned, because the logger and
/// the tools handle many files (segments, recovered copies) and an error without a path is
/// useless in a session report.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// An operating-system I/O call failed.
    #[error("{op} {}: {source}", path.display())]
    Io {
        path: PathBuf,
        /// What was being done, e.g. "create", "read", "write".
        op: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{} is not an MCAP file: {detail}", path.display())]
    NotMcap { path: PathBuf, detail: String },
    /// The mcap library rejected a write or a record.
    #[error("MCAP error in {}: {source}", path.display())]
    Mcap {
        path: PathBuf,
        #[source]
        source: mcap::McapError,
    },
    /// A sample could not be serialised to JSON.
    #[error("cannot encode a sample of topic `{topic}` for {}: {source}", path.display())]
    Encode {
        path: PathBuf,
        topic: String,
        #[source]
        source: serde_json::Error,
    },
    /// A message's data could not be decoded (not JSON, or not the requested type).
    #[error(
        "cannot decode message seq {seq} of topic `{topic}` in {}: {source}",
        path.display()
    )]
    Decode {
        path: PathBuf,
        topic: String,
        seq: u32,
        #[source]
        source: serde_json::Error,
    },
    /// A topic was first registered with one schema and then written with another.
    #[error(
        "topic `{topic}` in {} was registered with schema `{registered}`, not `{requested}`",
        path.display()
    )]
    SchemaMismatch {
        path: PathBuf,
        topic: String,
        registered: String,
        requested: String,
    },
    /// A schema could not be produced for a payload type.
    #[error("cannot produce the JSON schema of `{type_name}` for {}: {source}", path.display())]
    Schema {
        path: PathBuf,
        type_name: &'static str,
        #[source]
        source: serde_json::Error,
    },
    /// [`crate::recover`] was asked to write over its own input.
    #[error("recover: output {} is the input file; choose another output path", path.display())]
    SameFile { path: PathBuf },
}

impl RecordError {
    pub(crate) fn io(path: &std::path::Path, op: &'static str, source: std::io::Error) -> Self {
        RecordError::Io {
            path: path.to_path_buf(),
            op,
            source,
        }
    }

    pub(crate) fn mcap(path: &std::path::Path, source: mcap::McapError) -> Self {
        match source {
            mcap::McapError::Io(e) => RecordError::io(path, "write", e),
            source => RecordError::Mcap {
                path: path.to_path_buf(),
                source,
            },
        }
    }
}
