use thiserror::Error;

/// The one error type of the launcher.
#[derive(Debug, Error)]
pub enum LaunchError {
    /// Refused at start; names the file and the field.
    #[error("{0}")]
    Config(String),
    #[error("{0}")]
    Runtime(#[from] steadytip_runtime::RuntimeError),
    #[error("{0}")]
    Record(#[from] steadytip_record::RecordError),
    #[error("{0}")]
    Eval(#[from] steadytip_evaluate::EvalError),
    #[error("{0}")]
    Process(String),
    #[error("{0}")]
    Io(String),
    /// The run ended because a process died for good; the summary is still written.
    #[error("run failed: {0}")]
    RunFailed(String),
}
