//! Tremor process: estimated hand motion → intended tip position (set point) and tremor.

use clap::Parser;
use steadytip_contract::{IntentSample, Stage, StateSample};
use steadytip_models::TremorFilter;
use steadytip_runtime::{exit_on_error, pipe::serve, ServiceArgs};

/// steadytip tremor: subscribes `state`, publishes `intent` (config section `[tremor]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn main() {
    let cli = Cli::parse();
    exit_on_error(
        "tremor",
        serve::<StateSample, IntentSample, _, _, _>(
            &cli.svc,
            Stage::Tremor,
            TremorFilter::new,
            TremorFilter::step,
        ),
    );
}
