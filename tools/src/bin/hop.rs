//! `steadytip-hop`: one hop of a `steadytip latency --baseline` chain, started by it, never by
//! a person. It forwards every sample at once, so that the chain prices its transport alone.

use clap::{Parser, Subcommand};
use std::process::ExitCode;
use steadytip::baseline;

#[derive(Parser)]
#[command(
    version,
    about = "One hop of a `steadytip latency --baseline` chain (started by it)."
)]
struct Cli {
    #[command(subcommand)]
    hop: Hop,
}

#[derive(Subcommand)]
enum Hop {
    /// A hop of the UDP loopback chain: receive on `listen`, forward to `forward`.
    Udp {
        #[arg(long)]
        listen: String,
        #[arg(long)]
        forward: String,
        /// This hop's place in the chain (1 = sensing … 4 = actuation): its publish stamp.
        #[arg(long)]
        stage: usize,
        #[arg(long)]
        cpu: Option<usize>,
    },
    /// A hop of the stage-less iceoryx2 chain of instance `instance`.
    Ipc {
        #[arg(long)]
        instance: String,
        /// This hop's place in the chain (1 = sensing … 4 = actuation).
        #[arg(long)]
        stage: usize,
        #[arg(long)]
        cpu: Option<usize>,
    },
}

fn main() -> ExitCode {
    let r = match Cli::parse().hop {
        Hop::Udp {
            listen,
            forward,
            stage,
            cpu,
        } => baseline::hop(&listen, &forward, stage, cpu),
        Hop::Ipc {
            instance,
            stage,
            cpu,
        } => baseline::ipc_hop(&instance, stage, cpu),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("steadytip-hop: error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
