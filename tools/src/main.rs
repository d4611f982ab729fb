//! `steadytip`: one command line for the bench. Parsing, the one place that prints a
//! command's outcome, and the exit code.

use clap::{CommandFactory, FromArgMatches, Parser};
use std::io::Write;
use std::process::ExitCode;
use steadytip::command::{sim, Cmd, Execute, Outcome};

#[derive(Parser)]
#[command(
    name = "steadytip",
    version,
    about = "Realtime tremor cancellation for a handheld micro-surgical instrument: run the \
             pipeline, inspect and repair its logs, benchmark its algorithms."
)]
struct Cli {
    /// Print the command's report as JSON on stdout instead of its text (for scripts; progress
    /// and warnings stay on stderr).
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    cmd: Cmd,
}

/// Writes the outcome to stdout; a closed pipe (`| head`) is the reader's choice, not an error.
fn print(outcome: &Outcome, json: bool) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    match (&outcome.report, json) {
        (Some(r), true) => {
            let text = serde_json::to_string_pretty(r).expect("plain data");
            writeln!(out, "{text}")
        }
        _ => out.write_all(outcome.text.as_bytes()),
    }
}

fn main() -> ExitCode {
    let cmd = Cli::command().mut_subcommand("sim", |c| c.after_long_help(sim::help_text()));
    let cli = match Cli::from_arg_matches(&cmd.get_matches()) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    match cli.cmd.run() {
        Ok(outcome) => {
            if let Some(why) = &outcome.failure {
                eprintln!("steadytip: error: {why}");
            }
            if let Err(e) = print(&outcome, cli.json) {
                if e.kind() != std::io::ErrorKind::BrokenPipe {
                    eprintln!("steadytip: error: stdout: {e}");
                    return ExitCode::from(1);
                }
            }
            if outcome.ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            }
        }
        Err(e) => {
            eprintln!("steadytip: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
