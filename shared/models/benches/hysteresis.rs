//! Per-sample cost of the hysteresis inverse: the actuation stage runs it at 2 kHz on three
//! axes, so the budget is ≤ 1 µs per axis and sample. Prints the figure against that budget.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use steadytip_models::hysteresis::{
    CreepSection, DeadZoneSection, HysteresisModelFile, InverseHysteresis, ModelKind, PiOperator,
    PlaySection,
};

/// A model of the size of the real-data fits (25 operators; the auto choice is up to 40, 4
/// dead-zone segments, creep), with
/// weights shaped like a piezo's (largest linear term, decaying play weights).
fn model(kind: ModelKind, n: usize) -> HysteresisModelFile {
    let thresholds_v: Vec<f64> = (0..n).map(|i| 1.8 * i as f64 / n as f64).collect();
    let weights_um_per_v: Vec<f64> = (0..n)
        .map(|i| if i == 0 { 9.0 } else { 0.8 / (1.0 + i as f64) })
        .collect();
    HysteresisModelFile {
        format: 1,
        model: kind,
        sample_rate_hz: 2000.0,
        input_offset_v: 1.8,
        output_offset_um: -96.0,
        delay_s: 0.0,
        play: PlaySection {
            thresholds_v,
            rate_coeffs_um_s_per_v2: (0..n).map(|i| 0.002 / (1.0 + i as f64)).collect(),
            weights_um_per_v,
            max_rate_v_per_s: 200.0,
            rate_filter_s: 0.01,
        },
        deadzone: DeadZoneSection {
            origin_um: 0.0,
            thresholds_um: vec![-10.0, 0.0, 10.0],
            weights: vec![1.05, -0.03, -0.02, -0.05],
        },
        // The fitted real model's creep: four lags.
        creep: CreepSection {
            time_constants_s: vec![0.5, 2.0, 8.0, 32.0],
            gains_um_per_v: vec![0.035, 0.196, -0.034, 0.375],
        },
        fit: None,
    }
}

fn bench(c: &mut Criterion) {
    let dt = 1.0 / 2000.0;
    // A 10 Hz tremor-like target, 40 µm p-p, sampled at 2 kHz.
    let target: Vec<f64> = (0..2000)
        .map(|k| -96.0 + 20.0 * (2.0 * std::f64::consts::PI * 10.0 * k as f64 * dt).sin())
        .collect();
    for (kind, n) in [
        (ModelKind::Pi, 25),
        (ModelKind::Mpi, 25),
        (ModelKind::Rdpi, 25),
        (ModelKind::Mpi, 40),
    ] {
        let mut inv = InverseHysteresis::new(&model(kind, n)).expect("valid bench model");
        let mut k = 0usize;
        c.bench_function(
            &format!("inverse {} {n} ops, per sample", kind.name()),
            |b| {
                b.iter(|| {
                    k = (k + 1) % target.len();
                    black_box(inv.step(black_box(target[k]), dt))
                })
            },
        );
    }
    let m = model(ModelKind::Pi, 25);
    let mut pi = PiOperator::new(
        m.play.thresholds_v.clone(),
        m.play.weights_um_per_v.clone(),
        0.0,
    )
    .expect("valid bench model")
    .inverse();
    let mut k = 0usize;
    c.bench_function("closed-form PI inverse 25 ops, per sample", |b| {
        b.iter(|| {
            k = (k + 1) % target.len();
            black_box(pi.step(black_box(target[k] + 96.0)))
        })
    });
    println!("budget: 1 µs per axis and sample (2 kHz × 3 axes)");
}

criterion_group!(benches, bench);
criterion_main!(benches);
