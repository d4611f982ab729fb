//! `steadytip export`: one channel of a log as CSV, so outside tools read our data.
//!
//! Columns: `t` (s since the first exported sample, from `t_sample_ns`), then every field of the
//! payload in declaration order, the header's fields first without a `header.` prefix. Arrays are
//! flattened as `name.0`, `name.1`, … (no brackets: column names go on command lines unquoted).
//! A non-finite value (logged as JSON `null`) is written `NaN`. Segments of one run may be given
//! together in order; a sample whose `seq` is not above the last one written (the overlap a
//! restarted logger leaves) is skipped, so each `seq` appears once.

use super::{warn_truncated, Execute, Outcome};
use crate::CliError;
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ExportArgs {
    /// Log files (MCAP) of one run, in order.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Channel to export (raw, calibrated, state, intent, command, truth, health/NAME).
    #[arg(long)]
    pub channel: String,
    /// Write the CSV here (refused if it exists, unless --force).
    #[arg(long)]
    pub csv: PathBuf,
    /// Overwrite an existing CSV.
    #[arg(long)]
    pub force: bool,
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct ExportReport {
    pub rows: u64,
    pub columns: usize,
    /// Samples skipped because their `seq` was already written (segment overlap).
    pub duplicates: u64,
}

fn header_u64(v: &Value, field: &str) -> Option<u64> {
    v.get("header")?.get(field)?.as_u64()
}

pub fn export(a: &ExportArgs) -> Result<ExportReport, CliError> {
    if a.csv.exists() && !a.force {
        return Err(CliError::Usage(format!(
            "{} exists (use --force to overwrite)",
            a.csv.display()
        )));
    }
    let tmp = a.csv.with_extension("csv.partial");
    let r = write_csv(&a.files, &a.channel, &tmp);
    match r {
        Ok(rep) => {
            std::fs::rename(&tmp, &a.csv)
                .map_err(|e| CliError::Io(format!("rename to {}: {e}", a.csv.display())))?;
            Ok(rep)
        }
        Err(e) => {
            // A half-written CSV would be mistaken for data.
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn write_csv(files: &[PathBuf], channel: &str, out: &Path) -> Result<ExportReport, CliError> {
    let mut w = csv::Writer::from_path(out)
        .map_err(|e| CliError::Io(format!("create {}: {e}", out.display())))?;
    let mut names: Option<Vec<String>> = None;
    let mut t0_ns = 0u64;
    let mut last_seq: Option<u64> = None;
    let mut rep = ExportReport {
        rows: 0,
        columns: 0,
        duplicates: 0,
    };
    let mut seen_topics = std::collections::BTreeSet::new();
    for f in files {
        for m in steadytip_record::read_messages(f)? {
            let m = m?;
            if m.topic != channel {
                seen_topics.insert(m.topic);
                continue;
            }
            let v = m.json()?;
            let seq = header_u64(&v, "seq").unwrap_or(m.seq as u64);
            if last_seq.is_some_and(|l| seq <= l) {
                rep.duplicates += 1;
                continue;
            }
            last_seq = Some(seq);
            let mut cells = Vec::new();
            steadytip_record::flatten_columns("", &v, &mut cells);
            let t_ns = header_u64(&v, "t_sample_ns").unwrap_or(m.publish_time_ns);
            let header = names.get_or_insert_with(|| {
                t0_ns = t_ns;
                std::iter::once("t".to_string())
                    .chain(cells.iter().map(|(n, _)| n.clone()))
                    .collect()
            });
            if header.len() != cells.len() + 1 {
                return Err(CliError::Input(format!(
                    "{}: {channel} seq {seq} has {} fields, the first sample had {}",
                    f.display(),
                    cells.len(),
                    header.len() - 1
                )));
            }
            if rep.rows == 0 {
                w.write_record(header.iter())
                    .map_err(|e| CliError::Io(format!("write {}: {e}", out.display())))?;
            }
            let t_s = (t_ns as i128 - t0_ns as i128) as f64 * 1e-9;
            w.write_record(std::iter::once(t_s.to_string()).chain(cells.into_iter().map(|c| c.1)))
                .map_err(|e| CliError::Io(format!("write {}: {e}", out.display())))?;
            rep.rows += 1;
        }
    }
    w.flush()
        .map_err(|e| CliError::Io(format!("write {}: {e}", out.display())))?;
    match names {
        Some(n) => {
            rep.columns = n.len();
            Ok(rep)
        }
        None => Err(CliError::Input(format!(
            "no `{channel}` samples in {} (channels present: {})",
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            seen_topics.into_iter().collect::<Vec<_>>().join(", ")
        ))),
    }
}

impl Execute for ExportArgs {
    fn run(self) -> Result<Outcome, CliError> {
        warn_truncated("export", &self.files);
        let r = export(&self)?;
        // The CSV is the product; the count goes to stderr, so stdout stays empty for a pipe.
        eprintln!(
            "{} rows x {} columns -> {}{}",
            r.rows,
            r.columns,
            self.csv.display(),
            if r.duplicates > 0 {
                format!(" ({} overlapping samples skipped)", r.duplicates)
            } else {
                String::new()
            }
        );
        Ok(Outcome::report(&r, String::new()))
    }
}
