//! `steadytip recover`: a truncated log made valid again.

use super::{Execute, Outcome};
use crate::CliError;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct RecoverArgs {
    /// The truncated MCAP file (a killed logger's segment, a cut copy).
    pub input: PathBuf,
    /// Where to write the recovered file.
    pub output: PathBuf,
}

impl Execute for RecoverArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = steadytip_record::recover(&self.input, &self.output)?;
        // What was kept and lost is the whole report: the text is the JSON too.
        let text = serde_json::to_string_pretty(&r).expect("plain data") + "\n";
        Ok(Outcome::report(&r, text))
    }
}
