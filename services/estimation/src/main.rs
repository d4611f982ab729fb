//! Estimation process: calibrated measurements → estimated tip, null-tip and handle motion.

use clap::Parser;
use steadytip_contract::{CalibratedSample, CommandSample, Stage, StateSample};
use steadytip_models::Estimator;
use steadytip_runtime::{exit_on_error, pipe::serve_with_side, ServiceArgs};

/// steadytip estimation: subscribes `calibrated` (wakes on it) and `command` (the commanded
/// displacement, for the tip fusion), publishes `state` (config section `[estimation]`); the
/// inertial chain runs after each publish, so its fields in `state` are the previous sample's.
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
        serve_with_side::<CalibratedSample, CommandSample, StateSample, _, _, _>(
            &cli.svc,
            Stage::Estimation,
            Estimator::new,
            Estimator::step,
            Estimator::observe_command,
            |e: &mut Estimator, cal: &CalibratedSample| {
                e.step_inertial(cal);
            },
        ),
    );
}
