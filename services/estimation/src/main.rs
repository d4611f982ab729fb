//! Estimation process: calibrated measurements → estimated tip, null-tip and handle motion.

use clap::Parser;
use steadytip_contract::{CalibratedSample, Stage, StateSample};
use steadytip_models::{Estimator, EstimatorConfig};
use steadytip_runtime::{exit_on_error, pipe::run_pipe, ServiceArgs, Shell};

/// steadytip estimation: subscribes `calibrated`, publishes `state` (config section `[estimation]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: EstimatorConfig = cli.svc.section("estimation")?;
    let mut stage = Estimator::new(&cfg)?;
    let mut shell = Shell::start("estimation", &cli.svc)?;
    run_pipe::<CalibratedSample, StateSample>(&mut shell, Stage::Estimation, |s| stage.step(s))?;
    Ok(())
}

fn main() {
    exit_on_error("estimation", run(Cli::parse()));
}
