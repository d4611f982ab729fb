//! Estimation process: calibrated measurements → estimated tip, null-tip and handle motion.

use clap::Parser;
use steadytip_contract::{CalibratedSample, Stage, StateSample};
use steadytip_models::Estimator;
use steadytip_runtime::{exit_on_error, pipe::serve, ServiceArgs};

/// steadytip estimation: subscribes `calibrated`, publishes `state` (config section `[estimation]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn main() {
    let cli = Cli::parse();
    exit_on_error(
        "estimation",
        serve::<CalibratedSample, StateSample, _, _, _>(
            &cli.svc,
            Stage::Estimation,
            Estimator::new,
            Estimator::step,
        ),
    );
}
