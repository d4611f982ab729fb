//! `steadytip compare`: two logs, sample by sample.

use super::{Execute, Outcome};
use crate::CliError;
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CompareArgs {
    pub left: PathBuf,
    pub right: PathBuf,
}

impl Execute for CompareArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let c = steadytip_evaluate::compare::compare(&self.left, &self.right)?;
        let mut o = String::new();
        for (ch, d) in &c.channels {
            let _ = writeln!(
                o,
                "{ch:<11} left {:>7}  right {:>7}  identical {:>7}",
                d.left, d.right, d.identical
            );
            if let Some((seq, l, r)) = &d.first_difference {
                let _ = writeln!(
                    o,
                    "  first difference at seq {seq}:\n    left:  {l}\n    right: {r}"
                );
            }
        }
        o.push_str(if c.identical {
            "IDENTICAL\n"
        } else {
            "DIFFERENT\n"
        });
        Ok(Outcome::report(&c, o).passed(c.identical))
    }
}
