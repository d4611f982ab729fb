//! `steadytip`: one command line for the bench.

mod allan;
mod baseline;
mod bench;
mod calibrate;
mod device_emulator;
mod error;
mod estimate;
mod export;
mod fit_hysteresis;
mod identify;
mod inject;
mod latency;
mod logcheck;
mod rogue;
mod sim;
mod soak;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
pub use error::CliError;
use std::path::PathBuf;
use std::process::ExitCode;
use steadytip_evaluate::compare;
use steadytip_launcher::supervise::{self, LaunchOptions};
use steadytip_launcher::{inprocess, RunConfig};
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
    /// Overlapping Allan deviation of recorded channels, with fitted noise terms (white noise
    /// N, bias instability B, rate random walk K) and an optional log-log SVG plot.
    Allan(allan::AllanArgs),
    /// Run the orientation Kalman filter (gyro + TRIAD of gravity and magnetic north) offline
    /// on a recorded IMU file; writes `t,qw,qx,qy,qz`.
    Estimate(estimate::EstimateArgs),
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
    /// Make a dataset with the simulated instrument, open loop (no pipeline): a scenario,
    /// every sensor and actuator effect switchable with --set. Writes raw + truth to MCAP.
    Sim(sim::SimArgs),
    /// Write one channel of a log as CSV (header row, one column per field, `t` in s first).
    Export(export::ExportArgs),
    /// Latency per hop and end to end (p50 … max), deadline misses and clock jitter, of a log
    /// or a fresh realtime run (--live); --baseline adds the bare timer and a UDP chain.
    Latency(latency::LatencyArgs),
    /// Check a run's log segments for lost samples: per-channel seq continuity across
    /// segments (overlap counted once), every gap listed. Exit code 1 if anything is missing.
    Logcheck(logcheck::LogcheckArgs),
    /// A realtime run with random kills and stalls of every process; reports recovery
    /// times, unsafe commands, logger losses and crashes. Exit code 1 if any check fails.
    Soak(soak::SoakArgs),
    /// Kill or stall one process of a running pipeline (found by its health channel).
    Inject(inject::InjectArgs),
    /// An outside process that keeps trying to publish full-stroke commands on `command`
    /// (started by `soak --rogue`). Prints `{"pid", "sent"}` on exit.
    #[command(hide = true)]
    Rogue(rogue::RogueArgs),
    /// One hop of the UDP baseline chain (started by `latency --baseline`).
    #[command(hide = true)]
    UdpHop {
        #[arg(long)]
        listen: String,
        #[arg(long)]
        forward: String,
        #[arg(long)]
        stage: usize,
        #[arg(long)]
        cpu: Option<usize>,
    },
    /// One hop of the iceoryx2 baseline chain (started by `latency --baseline`).
    #[command(hide = true)]
    IpcHop {
        #[arg(long)]
        instance: String,
        #[arg(long)]
        stage: usize,
        #[arg(long)]
        cpu: Option<usize>,
    },
    /// Identify the piezo hysteresis model (linear, PI, modified PI, rate-dependent PI) from
    /// a drive/displacement record: fit on the first half, report RMSE and max error on the
    /// second, write the model file for the actuation stage.
    FitHysteresis(fit_hysteresis::Args),
    /// Find the residual of a model on validation data, trace it to the effect the model
    /// lacks (delay, rate, hysteresis, saturation, creep, drift, temperature, coupling,
    /// periodic, harmonic, dynamics), add it, report the error before and after each step.
    Identify(identify::IdentifyArgs),
    /// Fit the accelerometer (linear, phenomenological) and magnetometer calibration from a
    /// recorded calibration procedure; prints RMSE per model, writes the sensing stage's
    /// calibration file.
    Calibrate(calibrate::CalibrateArgs),
    /// An instrument front end on the wire protocol (docs/wire-protocol.md) over UDP or a
    /// pseudo-terminal, from the simulator's physics, with its own clock (offset, drift,
    /// jitter) and injected faults (loss, corruption, truncation, wrong version, reordering,
    /// a flood). Point a pipeline with `instrument = "bridge"` at it.
    DeviceEmulator(steadytip_bridge::emulator::EmulatorArgs),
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

fn run(a: RunArgs) -> Result<bool, CliError> {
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
            .ok_or_else(|| CliError::Usage("--in-process needs --record FILE.mcap".into()))?;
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
            .map_err(|e| CliError::Io(format!("write {}: {e}", p.display())))?;
    }
    if !s.degraded.is_empty() {
        eprintln!("steadytip run: the run degraded:");
        for d in &s.degraded {
            eprintln!("  - {d}");
        }
    }
    Ok(s.failure.is_none() && s.degraded.is_empty())
}

/// How far behind real time a run may fall before it counts as degraded, s.
/// Warn on stderr about every input file that ends without its footer (a killed writer, a
/// cut copy): what follows was read up to its last complete chunk.
fn warn_truncated(command: &str, files: &[PathBuf]) {
    for f in files {
        let Ok(mut r) = steadytip_record::read_messages(f) else {
            continue;
        };
        let n = r.by_ref().filter(|m| m.is_ok()).count();
        let st = r.status();
        if !st.complete {
            eprintln!(
                "steadytip {command}: warning: {} is truncated ({} of {} bytes unreadable, \
                 {n} messages read up to the last complete chunk){}",
                f.display(),
                st.unusable_bytes,
                st.file_len,
                st.problems
                    .first()
                    .map_or(String::new(), |p| format!(": {p}"))
            );
        }
    }
}

/// `steadytip summary`: the run's figures from its log, with the same verdict a live run
/// gives (the launcher's failure and pids aside, which the log does not hold).
fn summary_cmd(files: &[PathBuf], json: bool) -> Result<bool, CliError> {
    warn_truncated("summary", files);
    // `run --record FILE` keeps the run's config beside the log: judge by its limits.
    let cfg = match files {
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
    let messages: u64 = s.samples.values().sum::<u64>() + s.foreign_samples.values().sum::<u64>();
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
    if json {
        println!("{}", serde_json::to_string_pretty(&s).unwrap_or_default());
    } else {
        print!("{}", s.table());
    }
    Ok(true)
}

fn main() -> ExitCode {
    let cmd = Cli::command().mut_subcommand("sim", |c| c.after_long_help(sim::help_text()));
    let cli = match Cli::from_arg_matches(&cmd.get_matches()) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    let r: Result<bool, CliError> = match cli.cmd {
        Cmd::Run(a) => run(a),
        Cmd::Recover { input, output } => steadytip_record::recover(&input, &output)
            .map(|r| {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
                true
            })
            .map_err(CliError::from),
        Cmd::Compare { left, right, json } => compare::compare(&left, &right)
            .map_err(CliError::from)
            .map(|c| {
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
        Cmd::Summary { files, json } => summary_cmd(&files, json),
        Cmd::Rogue(a) => rogue::run(&a),
        Cmd::Allan(a) => allan::run(a),
        Cmd::Estimate(a) => estimate::run(a),
        Cmd::FitHysteresis(a) => fit_hysteresis::run(a),
        Cmd::Identify(a) => identify::run(a),
        Cmd::Calibrate(a) => calibrate::run(a),
        Cmd::DeviceEmulator(a) => device_emulator::run(&a),
        Cmd::Bench { cmd } => bench::run(cmd).map(|_| true),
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
        Cmd::Sim(a) => sim::run(&a).map(|r| {
            if let Some(rec) = &r.record {
                println!(
                    "{} samples ({:.1} s simulated) in {:.2} s wall -> {rec}",
                    r.samples, r.sim_s, r.wall_s
                );
            }
            true
        }),
        Cmd::Latency(a) => latency::run(&a).and_then(|(rep, series)| {
            if a.json {
                println!("{}", serde_json::to_string_pretty(&rep).unwrap_or_default());
            } else {
                print!("{}", rep.table());
            }
            if let Some(dir) = &a.plot {
                for p in latency::plot(dir, &series)? {
                    eprintln!("wrote {}", p.display());
                }
            }
            Ok(true)
        }),
        Cmd::Soak(a) => soak::run(&a).map(|r| {
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                print!("{}", r.table());
            }
            r.passed()
        }),
        Cmd::Inject(a) => inject::run(&a).map(|m| {
            println!("{m}");
            true
        }),
        Cmd::Logcheck(a) => logcheck::run(&a).map(|r| {
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
            } else {
                print!("{}", r.table());
            }
            r.ok
        }),
        Cmd::UdpHop {
            listen,
            forward,
            stage,
            cpu,
        } => baseline::hop(&listen, &forward, stage, cpu).map(|_| true),
        Cmd::IpcHop {
            instance,
            stage,
            cpu,
        } => baseline::ipc_hop(&instance, stage, cpu).map(|_| true),
        Cmd::Export(a) => {
            warn_truncated("export", &a.files);
            export::export(&a).map(|r| {
                eprintln!(
                    "{} rows x {} columns -> {}{}",
                    r.rows,
                    r.columns,
                    a.csv.display(),
                    if r.duplicates > 0 {
                        format!(" ({} overlapping samples skipped)", r.duplicates)
                    } else {
                        String::new()
                    }
                );
                true
            })
        }
    };
    match r {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("steadytip: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
