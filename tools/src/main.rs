//! `steadytip`: one command line for the bench.

mod bench;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use steadytip_launcher::supervise::{self, LaunchOptions};
use steadytip_launcher::{compare, inprocess, summary, LaunchError, RunConfig};
use steadytip_runtime::ClockMode;

#[derive(Parser)]
#[command(
    name = "steadytip",
    version,
    about = "Realtime tremor cancellation for a handheld micro-surgical instrument: run the \
             pipeline, inspect and repair its logs."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the pipeline: the instrument (simulated by default), sensing, estimation, tremor,
    /// actuation and the logger as separate processes on iceoryx2, supervised. Prints a
    /// summary at the end (Ctrl-C ends a run without --duration).
    Run(RunArgs),
    /// Make a truncated MCAP log (a killed logger) valid again: every complete chunk is kept.
    Recover { input: PathBuf, output: PathBuf },
    /// Compare the stage outputs of two logs sample by sample (wall-clock fields ignored).
    /// Exit code 0 only if they are bit-identical.
    Compare {
        left: PathBuf,
        right: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Summarise recorded logs (segments of one run are merged): counts, gaps, latency, error.
    Summary {
        #[arg(required = true)]
        files: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Benchmark algorithms on real recordings and on the simulator, beside their anchors.
    Bench {
        #[command(subcommand)]
        cmd: bench::BenchCmd,
    },
    /// Print the wire contract: every payload's byte layout, for programs outside Rust.
    Contract {
        /// Print the Markdown tables of docs/contract.md.
        #[arg(long)]
        markdown: bool,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Run configuration (TOML). Default: built-in defaults (simulated instrument).
    #[arg(long)]
    config: Option<String>,
    /// Seconds to run (overrides run.duration_s). Default: until Ctrl-C.
    #[arg(long)]
    duration: Option<f64>,
    /// Clock mode (overrides run.clock): realtime = 2 kHz wall clock; lockstep = as fast as
    /// possible, each sample waits for the previous command, deterministic.
    #[arg(long, value_enum)]
    clock: Option<ClockMode>,
    /// Keep the log of every channel here (MCAP).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write the summary as JSON here.
    #[arg(long)]
    summary_json: Option<PathBuf>,
    /// Instance name: prefixes every service (overrides run.instance).
    #[arg(long)]
    instance: Option<String>,
    /// Run the same stages in this one process, no IPC (needs --duration and --record).
    #[arg(long)]
    in_process: bool,
    /// Folder of the service binaries. Default: next to this executable.
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Do not print process events.
    #[arg(long, short)]
    quiet: bool,
}

fn run(a: RunArgs) -> Result<bool, LaunchError> {
    let mut cfg = RunConfig::load(a.config.as_deref())?;
    if let Some(d) = a.duration {
        cfg.run.duration_s = d;
    }
    if let Some(c) = a.clock {
        cfg.run.clock = c;
    }
    if let Some(i) = a.instance {
        cfg.run.instance = i;
    }
    cfg.validate()?;
    let s = if a.in_process {
        let rec = a
            .record
            .ok_or_else(|| LaunchError::Config("--in-process needs --record FILE.mcap".into()))?;
        inprocess::run(&cfg, &rec)?
    } else {
        supervise::run(LaunchOptions {
            config: cfg,
            record: a.record,
            bin_dir: a.bin_dir.unwrap_or_else(supervise::default_bin_dir),
            verbose: !a.quiet,
        })?
    };
    print!("{}", s.table());
    if let Some(p) = a.summary_json {
        let text = serde_json::to_string_pretty(&s).expect("the summary is plain data");
        std::fs::write(&p, text + "\n")
            .map_err(|e| LaunchError::Io(format!("write {}: {e}", p.display())))?;
    }
    Ok(s.failure.is_none())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Cmd::Bench { cmd } = cli.cmd {
        // Bad input (a missing file, a bad row, a too-short recording) is the user's to fix:
        // exit code 2 like a bad config.
        return match bench::run(cmd) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("steadytip: error: {e}");
                ExitCode::from(2)
            }
        };
    }
    let r: Result<bool, LaunchError> = match cli.cmd {
        Cmd::Run(a) => run(a),
        Cmd::Recover { input, output } => steadytip_record::recover(&input, &output)
            .map(|r| {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
                true
            })
            .map_err(LaunchError::from),
        Cmd::Compare { left, right, json } => compare::compare(&left, &right).map(|c| {
            if json {
                println!("{}", serde_json::to_string_pretty(&c).unwrap_or_default());
            } else {
                for (ch, d) in &c.channels {
                    println!(
                        "{ch:<11} left {:>7}  right {:>7}  identical {:>7}",
                        d.left, d.right, d.identical
                    );
                    if let Some((seq, l, r)) = &d.first_difference {
                        println!(
                            "  first difference at seq {seq}:\n    left:  {l}\n    right: {r}"
                        );
                    }
                }
                println!(
                    "{}",
                    if c.identical {
                        "IDENTICAL"
                    } else {
                        "DIFFERENT"
                    }
                );
            }
            c.identical
        }),
        Cmd::Summary { files, json } => summary::analyze(&files).map(|s| {
            if json {
                println!("{}", serde_json::to_string_pretty(&s).unwrap_or_default());
            } else {
                print!("{}", s.table());
            }
            true
        }),
        // Returned early above; nothing to do here.
        Cmd::Bench { .. } => Ok(true),
        Cmd::Contract { markdown } => {
            if markdown {
                print!("{}", steadytip_contract::layout::markdown());
            } else {
                for l in steadytip_contract::layout::all() {
                    println!("{} on `{}`: {} bytes", l.type_name, l.channel, l.size);
                }
            }
            Ok(true)
        }
    };
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("steadytip: error: {e}");
            ExitCode::from(match e {
                LaunchError::Config(_) => 2,
                _ => 1,
            })
        }
    }
}
