//! The one error type of the command line, and its exit codes.

use thiserror::Error;

/// Every command returns this. Exit codes: 0 success; 1 the work ran and failed (a run that
/// ended in failure, logs that differ, an I/O error); 2 refused before any work (bad
/// arguments, configuration or input data) — the message names the file, field or column.
#[derive(Debug, Error)]
pub enum CliError {
    /// Bad arguments or configuration.
    #[error("{0}")]
    Usage(String),
    /// Input data that cannot be used as given.
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Io(String),
    /// The work ran and a check it makes failed (e.g. two figures that must agree do not).
    #[error("{0}")]
    Failed(String),
    #[error("{0}")]
    Launch(steadytip_launcher::LaunchError),
    #[error("{0}")]
    Record(#[from] steadytip_record::RecordError),
    #[error("{0}")]
    Eval(#[from] steadytip_evaluate::EvalError),
}

impl From<steadytip_launcher::LaunchError> for CliError {
    fn from(e: steadytip_launcher::LaunchError) -> Self {
        match e {
            steadytip_launcher::LaunchError::Config(m) => CliError::Usage(m),
            e => CliError::Launch(e),
        }
    }
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Usage(_) | CliError::Input(_) => 2,
            _ => 1,
        }
    }
}
