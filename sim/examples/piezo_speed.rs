//! Cost of the manipulator physics: 60 s at 2 kHz (120 000 samples, 1.2 M sub-steps of three
//! stacks) with every effect on, closed-loop style (a new command every sample) and open loop
//! (the multisine drive), plus the whole instrument (hand, sensors, tracker) for comparison.
//!
//! `cargo run --release -p steadytip-sim --example piezo_speed`

use std::hint::black_box;
use std::time::Instant;

use steadytip_contract::CommandSample;
use steadytip_sim::{period_s, Instrument, Manipulator, SimConfig};

const SAMPLES: u64 = 120_000;

fn main() {
    let cfg = SimConfig::default();
    let m = &cfg.manipulator;
    println!(
        "manipulator: {} sub-steps/sample ({:.0} kHz), 60 s = {SAMPLES} samples",
        m.substeps_per_sample,
        m.substeps_per_sample as f64 / period_s() / 1e3
    );

    let mut man = Manipulator::new(m, &cfg.drive, period_s()).expect("default config is valid");
    let t0 = Instant::now();
    for k in 0..SAMPLES {
        man.advance_to(k);
        let v = 50.0 + 30.0 * (k as f64 * 0.0314).sin();
        man.command_after_sample(&[v, 100.0 - v, 0.5 * v + 25.0], k);
        black_box(man.displacement_body_m());
    }
    let closed_s = t0.elapsed().as_secs_f64();
    println!("manipulator, a command every sample: {closed_s:.3} s wall for 60 s");

    let mut drive = cfg.drive.clone();
    drive.enabled = true;
    let mut man = Manipulator::new(m, &drive, period_s()).expect("valid");
    let t0 = Instant::now();
    for k in 0..SAMPLES {
        man.advance_to(k);
        black_box(man.extension_m());
    }
    let open_s = t0.elapsed().as_secs_f64();
    println!("manipulator, open-loop multisine drive: {open_s:.3} s wall for 60 s");

    let mut inst = Instrument::new(&cfg).expect("valid");
    let t0 = Instant::now();
    for k in 0..SAMPLES {
        let (raw, _) = inst.sample(k);
        let v = 50.0 + 10.0 * (raw.accel_v[0] - 2.5);
        inst.apply(&CommandSample {
            piezo_v: [v; 3],
            ..CommandSample::default()
        });
    }
    let inst_s = t0.elapsed().as_secs_f64();
    println!("whole instrument (sample + apply): {inst_s:.3} s wall for 60 s");
}
