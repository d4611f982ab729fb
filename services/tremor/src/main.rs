//! Tremor process: estimated hand motion → intended tip position (set point) and tremor.

use clap::Parser;
use steadytip_contract::{IntentSample, Stage, StateSample};
use steadytip_models::{TremorConfig, TremorFilter};
use steadytip_runtime::{exit_on_error, pipe::run_pipe, ServiceArgs, Shell};

/// steadytip tremor: subscribes `state`, publishes `intent` (config section `[tremor]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: TremorConfig = cli.svc.section("tremor")?;
    let mut stage = TremorFilter::new(&cfg)?;
    let mut shell = Shell::start("tremor", &cli.svc)?;
    run_pipe::<StateSample, IntentSample>(&mut shell, Stage::Tremor, |s| stage.step(s))?;
    Ok(())
}

fn main() {
    exit_on_error("tremor", run(Cli::parse()));
}
