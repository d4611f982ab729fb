//! Sensing process: raw volts from the instrument → calibrated SI with validity flags.

use clap::Parser;
use steadytip_contract::{CalibratedSample, RawSample, Stage};
use steadytip_models::{files, ModelError, Sensing, SensingConfig};
use steadytip_runtime::{exit_on_error, pipe::serve, ServiceArgs};

/// steadytip sensing: subscribes `raw`, publishes `calibrated` (config section `[sensing]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn main() {
    let cli = Cli::parse();
    exit_on_error(
        "sensing",
        serve::<RawSample, CalibratedSample, _, _, _>(
            &cli.svc,
            Stage::Sensing,
            // The stage does no I/O: the shell reads the optional calibration file.
            |cfg: &SensingConfig| -> Result<Sensing, ModelError> {
                Sensing::with_calibration(cfg, files::calibration(cfg)?)
            },
            Sensing::step,
        ),
    );
}
