//! Cost of one sample on one axis for every tremor filter, at the pipeline's 2 kHz and at the
//! recordings' 250 Hz, and of the whole 3-axis stage with the default filter.

use criterion::{criterion_group, criterion_main, Criterion};
use std::f64::consts::PI;
use std::hint::black_box;
use steadytip_contract::StateSample;
use steadytip_models::{AxisFilter, FilterKind, TremorBank, TremorConfig, TremorFilter};

fn signal(k: usize, rate: f64) -> f64 {
    let t = k as f64 / rate;
    0.05 + 1e-3 * (2.0 * PI * 0.5 * t).sin() + 20e-6 * (2.0 * PI * 10.0 * t).sin()
}

fn per_axis(c: &mut Criterion) {
    for rate in [2000.0, 250.0] {
        // awf3 filters the three axes jointly: measured in `joint` below.
        for kind in FilterKind::ALL
            .into_iter()
            .filter(|k| *k != FilterKind::Awf3)
        {
            let cfg = TremorConfig {
                rate_hz: rate,
                filter: kind,
                ..TremorConfig::default()
            };
            let mut f = AxisFilter::new(&cfg).unwrap();
            // Past the start-up, so every buffer is full and every update runs.
            let mut k = 0;
            while k < (3.0 * rate) as usize {
                f.step(signal(k, rate));
                k += 1;
            }
            c.bench_function(&format!("axis/{}/{rate}Hz", kind.name()), |b| {
                b.iter(|| {
                    k += 1;
                    black_box(f.step(black_box(signal(k, rate))))
                })
            });
        }
    }
}

/// Both AWF forms on three axes: per sample of all three axes.
fn joint(c: &mut Criterion) {
    for rate in [2000.0, 250.0] {
        for kind in [FilterKind::Awf, FilterKind::Awf3] {
            let cfg = TremorConfig {
                rate_hz: rate,
                filter: kind,
                ..TremorConfig::default()
            };
            let mut f = TremorBank::new(&cfg).unwrap();
            let mut k = 0;
            while k < (3.0 * rate) as usize {
                let x = signal(k, rate);
                f.step([x, x + 0.1, x + 0.2]);
                k += 1;
            }
            c.bench_function(&format!("bank3/{}/{rate}Hz", kind.name()), |b| {
                b.iter(|| {
                    k += 1;
                    let x = signal(k, rate);
                    black_box(f.step(black_box([x, x + 0.1, x + 0.2])))
                })
            });
        }
    }
}

fn stage(c: &mut Criterion) {
    let cfg = TremorConfig::default();
    let mut tf = TremorFilter::new(&cfg).unwrap();
    let mut k = 0usize;
    let mut st = StateSample::default();
    while k < 6000 {
        st.null_tip_pos_m = [signal(k, 2000.0), 0.1, 0.2];
        tf.step(&st);
        k += 1;
    }
    c.bench_function("stage/default/3axes/2000Hz", |b| {
        b.iter(|| {
            k += 1;
            let x = signal(k, 2000.0);
            st.null_tip_pos_m = [x, x + 0.1, x + 0.2];
            black_box(tf.step(black_box(&st)))
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_millis(800));
    targets = per_axis, joint, stage
}
criterion_main!(benches);
