//! Sensing process: raw volts from the instrument → calibrated SI with validity flags.

use clap::Parser;
use steadytip_contract::{CalibratedSample, RawSample, Stage};
use steadytip_models::{Sensing, SensingConfig};
use steadytip_runtime::{exit_on_error, pipe::run_pipe, ServiceArgs, Shell};

/// steadytip sensing: subscribes `raw`, publishes `calibrated` (config section `[sensing]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: SensingConfig = cli.svc.section("sensing")?;
    let mut stage = Sensing::new(&cfg)?;
    let mut shell = Shell::start("sensing", &cli.svc)?;
    run_pipe::<RawSample, CalibratedSample>(&mut shell, Stage::Sensing, |s| stage.step(s))?;
    Ok(())
}

fn main() {
    exit_on_error("sensing", run(Cli::parse()));
}
