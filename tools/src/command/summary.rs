//! `steadytip summary`: a recorded run scored from its log alone.

use super::{warn_truncated, Execute, Outcome};
use crate::CliError;
use std::path::PathBuf;
use steadytip_launcher::RunConfig;

#[derive(clap::Args)]
pub struct SummaryArgs {
    /// The log, or the segments of one run (their overlap is counted once).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
}

/// `steadytip summary`: the run's figures from its log, with the same verdict a live run
/// gives (the launcher's failure and pids aside, which the log does not hold).
impl Execute for SummaryArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let files = &self.files;
        warn_truncated("summary", files);
        // `run --record FILE` keeps the run's config beside the log: judge by its limits.
        let cfg = match files.as_slice() {
            [one] => {
                let kept = PathBuf::from(format!("{}.config.toml", one.display()));
                if kept.exists() {
                    RunConfig::load(Some(&kept.display().to_string()))?
                } else {
                    RunConfig::default()
                }
            }
            _ => RunConfig::default(),
        };
        let limits = cfg.limits();
        let mut s = steadytip_evaluate::evaluate(files, &limits, Vec::new())?;
        let messages: u64 =
            s.samples.values().sum::<u64>() + s.foreign_samples.values().sum::<u64>();
        if messages == 0 {
            return Err(CliError::Input(format!(
                "no samples could be read from {}",
                files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        s.judge(limits.max_behind_s);
        Ok(Outcome::report(&s, s.table()))
    }
}
