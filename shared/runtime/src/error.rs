use thiserror::Error;

/// The one error type of the runtime. Every message names what failed and where.
#[derive(Debug, Error)]
pub enum RuntimeError {
    #[error("bus: {0}")]
    Bus(String),
    #[error("config {path}: {msg}")]
    Config { path: String, msg: String },
    #[error("{0}")]
    Io(String),
}

impl RuntimeError {
    pub fn bus(what: impl std::fmt::Display, e: impl std::fmt::Debug) -> Self {
        RuntimeError::Bus(format!("{what}: {e:?}"))
    }
}
