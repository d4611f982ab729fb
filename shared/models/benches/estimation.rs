//! Cost of one sample of the estimation stage (tracker KFs + the inertial chain: differential
//! kinematics, quaternion KF with TRIAD, augmented-state KFs), for each differential solver,
//! and of the inertial chain alone: `cargo bench -p steadytip-models --bench estimation`.

use criterion::{criterion_group, criterion_main, Criterion};
use std::f64::consts::PI;
use std::hint::black_box;
use steadytip_contract::{CalibratedSample, Header, ACCEL_AXES, VALID_ALL};
use steadytip_models::estimation::TrackerFilter;
use steadytip_models::kinematics::KinematicsSolver;
use steadytip_models::{Estimator, EstimatorConfig};

/// A handle held still with 8 Hz angular tremor: exact specific forces of the default
/// geometry (small-angle attitude, enough to exercise every branch), field, tracker pose.
fn sample(k: u64) -> CalibratedSample {
    let t = k as f64 / 2000.0;
    let w0 = 2.0 * PI * 8.0;
    let w = [
        0.05 * (w0 * t).sin(),
        0.08 * (w0 * t).cos(),
        0.03 * (w0 * t).sin(),
    ];
    let wd = [
        0.05 * w0 * (w0 * t).cos(),
        -0.08 * w0 * (w0 * t).sin(),
        0.03 * w0 * (w0 * t).cos(),
    ];
    let pos = steadytip_models::kinematics::DEFAULT_ACCEL_POS_BODY_M;
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let mut accel = [0.0; 6];
    for c in 0..6 {
        let p = pos[c / 2];
        let tang = cross(wd, p);
        let cent = cross(w, cross(w, p));
        let ax = ACCEL_AXES[c];
        accel[c] = [0.0, 0.0, 9.80665][ax] + tang[ax] + cent[ax];
    }
    let x = 20e-6 * (2.0 * PI * 10.0 * t).sin();
    CalibratedSample {
        header: Header {
            seq: k,
            t_sample_ns: k * 500_000,
            ..Default::default()
        },
        accel_mps2: accel,
        mag_ut: [25.0, 0.0, -43.3],
        temp_c: 25.0,
        tip_pos_m: [x, 0.0, 0.18],
        handle_pos_m: [x, 0.0, 0.0],
        handle_quat: [1.0, 0.0, 0.0, 0.0],
        valid_mask: VALID_ALL,
        reserved: 0,
        gyro_rad_s: [0.0; 3],
    }
}

fn stage(c: &mut Criterion) {
    for (name, solver, tracker) in [
        (
            "gauss_newton",
            KinematicsSolver::GaussNewton,
            TrackerFilter::Ca,
        ),
        ("analytic", KinematicsSolver::Analytic, TrackerFilter::Ca),
        (
            "levenberg_marquardt",
            KinematicsSolver::LevenbergMarquardt,
            TrackerFilter::Ca,
        ),
        // The [Micron] 15-state tip and handle filters in place of the CA ones.
        (
            "gauss_newton_seed15",
            KinematicsSolver::GaussNewton,
            TrackerFilter::Seed15State,
        ),
    ] {
        let mut cfg = EstimatorConfig::default();
        cfg.inertial.kinematics.solver = solver;
        cfg.tracker_filter = tracker;
        let mut est = Estimator::new(&cfg).unwrap();
        let samples: Vec<CalibratedSample> = (0..4000).map(sample).collect();
        // Past the start-up (filters initialised).
        for s in &samples {
            est.step(s);
        }
        let mut k = 4000u64;
        c.bench_function(&format!("estimation_stage/{name}"), |b| {
            b.iter(|| {
                let mut s = samples[(k % 4000) as usize];
                s.header.seq = k;
                k += 1;
                black_box(est.step(black_box(&s)))
            })
        });
    }
}

criterion_group!(benches, stage);
criterion_main!(benches);
