use thiserror::Error;

/// The one error type of the evaluation: a log that cannot be read, or a file it cannot write.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error("{0}")]
    Record(#[from] steadytip_record::RecordError),
    #[error("{0}")]
    Io(String),
}
