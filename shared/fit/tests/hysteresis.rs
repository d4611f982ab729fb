//! Hysteresis models, inverses and identification: tolerances from the math.
//!
//! - The inverse runs the same play states as the forward model and solves a piecewise-
//!   linear equation exactly, so inverse∘forward is the identity to rounding: a few hundred
//!   ulps of the ~100 µm / ~4 V signals, far below 1e-8.
//! - A classic PI is linear in its weights: from noise-free data generated on the fitter's own
//!   threshold grid, least squares must return the generating weights to solver precision;
//!   with white noise σ the prediction error against the truth is of order σ·√(p/N) ≪ σ.

use proptest::prelude::*;
use steadytip_fit::{fit, FitOptions};
use steadytip_models::hysteresis::{
    simulate, CreepSection, DeadZoneSection, Hysteresis, HysteresisModelFile, InverseHysteresis,
    ModelKind, PiOperator, PlaySection,
};
use steadytip_models::ModelError;

const DT: f64 = 1.0 / 2000.0;

fn model(kind: ModelKind, n: usize, seed: u64) -> HysteresisModelFile {
    // Deterministic pseudo-random parameters from the seed (splitmix64).
    let mut s = seed;
    let mut rnd = move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let thresholds_v: Vec<f64> = (0..n).map(|i| 1.8 * i as f64 / n as f64).collect();
    let weights_um_per_v: Vec<f64> = (0..n)
        .map(|i| {
            if i == 0 {
                5.0 + 5.0 * rnd()
            } else {
                2.0 * rnd() * rnd()
            }
        })
        .collect();
    let max_rate = 50.0;
    let mut rate_coeffs_um_s_per_v2: Vec<f64> = weights_um_per_v
        .iter()
        .map(|w| (rnd() * 0.04 - 0.01).max(-0.9 * w / max_rate))
        .collect();
    // Keep the inverse's rate loop gain (see `PlaySection::rate_filter_s`) at ≤ 0.3:
    // G ≤ Σ|c_i| · |H| · σ_max / ((τ + dt) · w_0 · σ_min), |H| ≤ 1.8 V, σ ∈ [0.2, 2].
    let g = rate_coeffs_um_s_per_v2.iter().map(|c| c.abs()).sum::<f64>() * 1.8 * 2.0
        / ((0.01 + DT) * weights_um_per_v[0] * 0.2);
    if g > 0.3 {
        rate_coeffs_um_s_per_v2
            .iter_mut()
            .for_each(|c| *c *= 0.3 / g);
    }
    let (deadzone, creep) = match kind {
        ModelKind::Mpi | ModelKind::Rdpi => (
            DeadZoneSection {
                origin_um: rnd() - 0.5,
                thresholds_um: vec![-10.0, -2.0, 5.0],
                weights: vec![1.0 + rnd(), -0.3 * rnd(), 0.2 * rnd(), -0.5 * rnd()],
            },
            CreepSection {
                time_constants_s: vec![0.5, 8.0],
                gains_um_per_v: vec![rnd() - 0.5, rnd() - 0.5],
            },
        ),
        _ => (DeadZoneSection::default(), CreepSection::default()),
    };
    HysteresisModelFile {
        format: 1,
        model: kind,
        sample_rate_hz: 2000.0,
        input_offset_v: 1.8,
        output_offset_um: -96.0,
        delay_s: 0.0,
        play: PlaySection {
            thresholds_v,
            weights_um_per_v,
            rate_coeffs_um_s_per_v2: if kind == ModelKind::Rdpi {
                rate_coeffs_um_s_per_v2
            } else {
                vec![]
            },
            max_rate_v_per_s: if kind == ModelKind::Rdpi {
                max_rate
            } else {
                0.0
            },
            rate_filter_s: 0.01,
        },
        deadzone,
        creep,
        fit: None,
    }
}

fn kind_of(i: u8) -> ModelKind {
    [
        ModelKind::Linear,
        ModelKind::Pi,
        ModelKind::Mpi,
        ModelKind::Rdpi,
    ][i as usize % 4]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Forward then inverse returns the drive; inverse then forward returns the target.
    #[test]
    fn inverse_composed_with_forward_is_identity(
        kind in 0u8..4,
        n in 1usize..30,
        seed in any::<u64>(),
        steps in prop::collection::vec(-0.2f64..0.2, 50..400),
        targets in prop::collection::vec(-130.0f64..-60.0, 50..400),
    ) {
        let kind = kind_of(kind);
        let n = if kind == ModelKind::Linear { 1 } else { n };
        let m = model(kind, n, seed);
        m.validate().unwrap();
        let (mut fwd, mut inv) = (Hysteresis::new(&m).unwrap(), InverseHysteresis::new(&m).unwrap());
        let mut x = 1.8;
        for d in &steps {
            x = (x + d).clamp(0.0, 3.6);
            let z = fwd.step(x, DT);
            let back = inv.step(z, DT);
            prop_assert!((back - x).abs() < 1e-8, "drive {x} -> {z} um -> {back}");
        }
        let (mut fwd, mut inv) = (Hysteresis::new(&m).unwrap(), InverseHysteresis::new(&m).unwrap());
        for &t in &targets {
            let drive = inv.step(t, DT);
            let z = fwd.step(drive, DT);
            prop_assert!((z - t).abs() < 1e-8, "target {t} -> {drive} V -> {z}");
        }
    }

    /// The closed-form inverse of a classic PI operator is a PI operator that undoes it.
    #[test]
    fn closed_form_pi_inverse(n in 1usize..30, seed in any::<u64>(),
                              steps in prop::collection::vec(-0.3f64..0.3, 10..300)) {
        let m = model(ModelKind::Pi, n, seed);
        let mut pi = PiOperator::new(m.play.thresholds_v.clone(), m.play.weights_um_per_v.clone(), 0.0).unwrap();
        let mut u = 0.0;
        // Start the inverse after some history, to test the initial-state conversion too.
        for d in steps.iter().take(5) {
            u = (u + d).clamp(-1.8, 1.8);
            pi.step(u);
        }
        let mut inv = pi.inverse();
        for d in &steps {
            u = (u + d).clamp(-1.8, 1.8);
            let y = pi.step(u);
            let back = inv.step(y);
            prop_assert!((back - u).abs() < 1e-9, "{u} -> {y} -> {back}");
        }
    }
}

/// A drive rich in reversal points: a 1 Hz sine of decaying amplitude plus a 3.7 Hz one.
fn rich_drive(n: usize, rate_hz: f64) -> Vec<f64> {
    (0..n)
        .map(|k| {
            let t = k as f64 / rate_hz;
            let a = 1.2 * (1.0 - 0.5 * (t / 20.0).fract());
            1.8 + a * (2.0 * std::f64::consts::PI * t).sin()
                + 0.5 * (2.0 * std::f64::consts::PI * 3.7 * t).sin()
        })
        .collect()
}

/// The fitter's own grid for a drive: thresholds over half its span, centred offset.
fn pi_on_grid(x: &[f64], n: usize) -> HysteresisModelFile {
    let lo = x.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let mut m = model(ModelKind::Pi, n, 7);
    m.sample_rate_hz = 200.0;
    m.input_offset_v = 0.5 * (lo + hi);
    m.play.thresholds_v = (0..n)
        .map(|i| 0.5 * (hi - lo) * i as f64 / n as f64)
        .collect();
    // Some zero weights: the non-negativity bound is active at the truth.
    m.play.weights_um_per_v[2] = 0.0;
    m.play.weights_um_per_v[5] = 0.0;
    m
}

#[test]
fn identification_recovers_known_pi_weights() {
    let x = rich_drive(4000, 200.0);
    let truth = pi_on_grid(&x, 8);
    let z = simulate(&truth, &x).unwrap();
    let mut opts = FitOptions::new(ModelKind::Pi);
    opts.operators = Some(8);
    opts.max_delay_samples = 2;
    let out = fit(&x, &z, 200.0, &opts).unwrap();
    let got = &out.model.play.weights_um_per_v;
    for (g, t) in got.iter().zip(&truth.play.weights_um_per_v) {
        assert!(
            (g - t).abs() < 1e-6 * (1.0 + t.abs()),
            "{got:?} vs {:?}",
            truth.play.weights_um_per_v
        );
    }
    assert!(got.iter().all(|w| *w >= 0.0));
    assert_eq!(out.model.delay_s, 0.0);
    assert!((out.model.output_offset_um - truth.output_offset_um).abs() < 1e-6);
    assert!(out.fit.rmse_um < 1e-6, "{:?}", out.fit);

    // With white noise σ the model's error against the truth is ~σ√(p/N) = σ/20 here.
    let sigma = 0.05;
    let mut s = 1u64;
    let noisy: Vec<f64> = z
        .iter()
        .map(|v| {
            // Sum of 12 uniforms: unit-variance, near-Gaussian, deterministic.
            let mut acc = -6.0;
            for _ in 0..12 {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                acc += (s >> 11) as f64 / (1u64 << 53) as f64;
            }
            v + sigma * acc
        })
        .collect();
    let out = fit(&x, &noisy, 200.0, &opts).unwrap();
    let pred = simulate(&out.model, &x).unwrap();
    let err = pred
        .iter()
        .zip(&z)
        .map(|(p, t)| (p - t).powi(2))
        .sum::<f64>()
        / z.len() as f64;
    assert!(
        err.sqrt() < 0.25 * sigma,
        "model error {} vs noise {sigma}",
        err.sqrt()
    );
    assert!(
        (out.fit.rmse_um - sigma).abs() < 0.1 * sigma,
        "{:?}",
        out.fit
    );
}

#[test]
fn modified_and_rate_dependent_fits_reproduce_their_truth() {
    // Data from a known rate-dependent MPI at two rates; an rdpi fit must track it to a small
    // fraction of the p-p, and do clearly better than a rate-independent mpi fit.
    let rate = 200.0;
    let slow = rich_drive(3000, rate);
    let fast: Vec<f64> = (0..3000)
        .map(|k| {
            let t = k as f64 / rate;
            1.8 + 1.2 * (2.0 * std::f64::consts::PI * 4.0 * t).sin()
        })
        .collect();
    let x: Vec<f64> = slow.iter().chain(&fast).chain(&slow).cloned().collect();
    let mut truth = model(ModelKind::Rdpi, 10, 3);
    truth.creep = CreepSection::default();
    truth.sample_rate_hz = rate;
    truth.input_offset_v = 1.8;
    truth.play.thresholds_v = (0..10).map(|i| 1.5 * i as f64 / 10.0).collect();
    truth.play.max_rate_v_per_s = 40.0;
    // Strong widening with rate on the hysteretic operators.
    truth.play.rate_coeffs_um_s_per_v2 = (0..10).map(|i| if i == 0 { 0.0 } else { 0.02 }).collect();
    truth.validate().unwrap();
    let z = simulate(&truth, &x).unwrap();
    let pp = 80.0;
    let mut err = vec![];
    for kind in [ModelKind::Mpi, ModelKind::Rdpi] {
        let mut opts = FitOptions::new(kind);
        opts.operators = Some(10);
        opts.deadzones = Some(4);
        opts.max_delay_samples = 0;
        let out = fit(&x, &z, rate, &opts).unwrap();
        let m = &out.model;
        assert!(m.play.weights_um_per_v.iter().all(|w| *w >= 0.0));
        if kind == ModelKind::Rdpi {
            for (w, c) in m
                .play
                .weights_um_per_v
                .iter()
                .zip(&m.play.rate_coeffs_um_s_per_v2)
            {
                assert!(w + c * m.play.max_rate_v_per_s >= 0.0);
            }
        }
        let mut cum = 0.0;
        for s in &m.deadzone.weights {
            cum += s;
            assert!(cum > 0.0, "{:?}", m.deadzone.weights);
        }
        err.push(out.fit.rmse_um);
    }
    assert!(err[1] < 0.005 * pp, "rdpi {} um", err[1]);
    assert!(err[1] < 0.5 * err[0], "rdpi {} vs mpi {}", err[1], err[0]);
}

/// Loop width at the centre: output on the way down minus on the way up, for a sine of
/// `cycles_per_s` sampled with the same number of samples per cycle.
fn loop_width(m: &HysteresisModelFile, cycles_per_s: f64) -> f64 {
    let per_cycle = 400usize;
    let dt = 1.0 / (cycles_per_s * per_cycle as f64);
    let mut h = Hysteresis::new(m).unwrap();
    let (mut up, mut down) = (0.0, 0.0);
    for k in 0..(3 * per_cycle + 1) {
        let phase = 2.0 * std::f64::consts::PI * k as f64 / per_cycle as f64;
        let z = h.step(1.8 + 1.5 * phase.sin(), dt);
        if k == 2 * per_cycle {
            up = z;
        }
        if k == 2 * per_cycle + per_cycle / 2 {
            down = z;
        }
    }
    down - up
}

#[test]
fn pi_loop_is_rate_independent_rdpi_widens_with_rate() {
    let mut pi = model(ModelKind::Mpi, 10, 11);
    pi.creep = CreepSection::default();
    let (w1, w10) = (loop_width(&pi, 1.0), loop_width(&pi, 10.0));
    assert!(w1 > 1.0, "a hysteresis loop: {w1}");
    assert!((w1 - w10).abs() < 1e-12, "{w1} vs {w10}");
    let mut rd = pi.clone();
    rd.model = ModelKind::Rdpi;
    rd.play.max_rate_v_per_s = 200.0;
    rd.play.rate_coeffs_um_s_per_v2 = (0..10).map(|i| if i == 0 { 0.0 } else { 0.01 }).collect();
    let (r1, r10) = (loop_width(&rd, 1.0), loop_width(&rd, 10.0));
    assert!(
        r10 > 1.2 * r1 && r1 > w1,
        "rdpi {r1} at 1 Hz, {r10} at 10 Hz; pi {w1}"
    );
}

#[test]
fn bad_data_is_refused() {
    let x = rich_drive(1000, 200.0);
    let z: Vec<f64> = x.iter().map(|v| 10.0 * v).collect();
    let opts = FitOptions::new(ModelKind::Mpi);
    let err = |x: &[f64], z: &[f64]| fit(x, z, 200.0, &opts).unwrap_err();
    assert!(
        matches!(err(&x[..100], &z[..100]), ModelError::InvalidData(m) if m.contains("too short"))
    );
    assert!(
        matches!(err(&vec![1.0; 1000], &z), ModelError::InvalidData(m) if m.contains("constant"))
    );
    let mut nan = z.clone();
    nan[500] = f64::NAN;
    assert!(matches!(err(&x, &nan), ModelError::InvalidData(m) if m.contains("sample 500")));
    assert!(matches!(err(&x, &z[..999]), ModelError::InvalidData(m) if m.contains("length")));
    assert!(fit(&x, &z, 0.0, &opts).is_err());
    let mut o = opts.clone();
    o.operators = Some(0);
    assert!(fit(&x, &z, 200.0, &o).is_err());
}

#[test]
fn model_file_round_trips_and_refuses_unphysical_values() {
    let m = model(ModelKind::Rdpi, 6, 5);
    let text = m.to_toml_string().unwrap();
    assert!(text.starts_with("# steadytip piezo hysteresis model"));
    let back = HysteresisModelFile::from_toml_str(&text).unwrap();
    assert_eq!(back, m);
    let bad = |edit: &dyn Fn(&mut HysteresisModelFile), field: &str| {
        let mut b = m.clone();
        edit(&mut b);
        let e = HysteresisModelFile::from_toml_str(&b.to_toml_string().unwrap()).unwrap_err();
        assert!(e.to_string().starts_with(field), "{e}");
    };
    bad(
        &|b| b.play.weights_um_per_v[3] = -0.1,
        "play.weights_um_per_v",
    );
    bad(
        &|b| b.play.weights_um_per_v[0] = 0.0,
        "play.weights_um_per_v",
    );
    bad(
        &|b| b.play.thresholds_v[2] = b.play.thresholds_v[1],
        "play.thresholds_v",
    );
    bad(
        &|b| b.play.rate_coeffs_um_s_per_v2[1] = -1.0,
        "play.rate_coeffs_um_s_per_v2",
    );
    bad(
        &|b| b.deadzone.weights = vec![1.0, -1.0, 0.5, 0.5],
        "deadzone.weights",
    );
    bad(
        &|b| b.creep.time_constants_s[0] = 0.0,
        "creep.time_constants_s",
    );
    bad(&|b| b.format = 2, "format");
    let e = HysteresisModelFile::from_toml_str(&text.replace("delay_s", "delai_s")).unwrap_err();
    assert!(e.to_string().contains("delai_s"), "{e}");
}

#[test]
fn inverse_holds_on_non_finite_target_and_clamps_consistently() {
    let m = model(ModelKind::Mpi, 10, 9);
    let (mut fwd, mut inv) = (
        Hysteresis::new(&m).unwrap(),
        InverseHysteresis::new(&m).unwrap(),
    );
    let v0 = inv.step(-90.0, DT);
    fwd.step(v0, DT);
    assert_eq!(inv.step(f64::NAN, DT), v0);
    fwd.step(v0, DT);
    // A target far beyond the stroke: the drive is clamped and the inverse's state follows the
    // clamped drive, so afterwards it still inverts the plant exactly.
    let v = inv.step_clamped(1e4, DT, 0.0, 3.6);
    assert_eq!(v, 3.6);
    fwd.step(v, DT);
    let v = inv.step(-95.0, DT);
    assert!((fwd.step(v, DT) + 95.0).abs() < 1e-9);
    assert!(fwd.step(f64::INFINITY, DT).is_nan());
}
