//! `steadytip contract`: the payloads' byte layouts, for programs outside Rust.

use super::{Execute, Outcome};
use crate::CliError;
use std::fmt::Write as _;

#[derive(clap::Args)]
pub struct ContractArgs {
    /// Print the Markdown tables of docs/contract.md.
    #[arg(long)]
    pub markdown: bool,
}

impl Execute for ContractArgs {
    fn run(self) -> Result<Outcome, CliError> {
        if self.markdown {
            return Ok(Outcome::text(steadytip_contract::layout::markdown()));
        }
        let mut o = String::new();
        for l in steadytip_contract::layout::all() {
            let _ = writeln!(o, "{} on `{}`: {} bytes", l.type_name, l.channel, l.size);
        }
        Ok(Outcome::text(o))
    }
}
