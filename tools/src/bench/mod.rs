//! `steadytip bench …`: algorithm benchmarks on real recordings and on the simulator, printed
//! beside the seed's and the issues' anchor figures (ARCHITECTURE.md, principle 5).

pub mod tremor;

use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Every tremor filter on every recording (M2S2 layout CSV files or folders of them) and on
    /// simulated scenarios: % of tremor RMS removed at 0 ms and at the actuation latency,
    /// delay, voluntary distortion, cost; beside issue 5's anchors.
    Tremor(tremor::TremorArgs),
}

/// Runs a bench; `Err` is a message for the user (bad input, unreadable file).
pub fn run(cmd: BenchCmd) -> Result<(), String> {
    match cmd {
        BenchCmd::Tremor(a) => tremor::run(&a),
    }
}
