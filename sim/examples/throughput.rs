//! Open-loop simulator throughput: 60 s of the default instrument at 2 kHz (120 000 samples with
//! `Instrument::sample` and `apply`, every effect at its default), timed on the wall clock.
//!
//! `cargo run --release -p steadytip-sim --example throughput [-- SCENARIO]`
//! (it must take < 10 s; SCENARIO is hold, pointing, circle, calibration or clamped).

use std::time::Instant;

use steadytip_contract::CommandSample;
use steadytip_sim::{Instrument, Scenario, SimConfig};

fn main() {
    let scenario = match std::env::args().nth(1).as_deref() {
        None | Some("hold") => Scenario::Hold,
        Some("pointing") => Scenario::Pointing,
        Some("circle") | Some("tracing") => Scenario::Circle,
        Some("calibration") => Scenario::Calibration,
        Some("clamped") => Scenario::Clamped,
        Some(other) => {
            eprintln!("unknown scenario {other:?}");
            std::process::exit(2);
        }
    };
    let cfg = SimConfig {
        scenario,
        ..SimConfig::default()
    };
    let mut inst = match Instrument::new(&cfg) {
        Ok(i) => i,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let n: u64 = 120_000;
    let t0 = Instant::now();
    // A checksum of the outputs keeps the optimiser from discarding the work.
    let mut checksum = 0.0;
    for k in 0..n {
        let (raw, truth) = inst.sample(k);
        checksum += raw.accel_v[0] + truth.tip_pos_m[0];
        // A drive that changes every sample, like a controller's.
        let v = 50.0 + 10.0 * (k as f64 * 0.063).sin();
        inst.apply(&CommandSample {
            piezo_v: [v, 100.0 - v, 50.0],
            ..CommandSample::default()
        });
    }
    let wall_s = t0.elapsed().as_secs_f64();
    println!(
        "scenario {scenario:?}: {n} samples (60 s at 2 kHz) in {wall_s:.3} s wall = {:.0} samples/s \
         ({:.1}× realtime; checksum {checksum:.6})",
        n as f64 / wall_s,
        60.0 / wall_s
    );
}
