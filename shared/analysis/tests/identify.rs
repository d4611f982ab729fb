//! Each effect of the library hidden (undeclared) in synthetic data: `identify` must name it
//! first and remove at least half of its excess RMSE over the noise floor; no effect → no step.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use steadytip_analysis::identify::{identify, DataTable, Identification, Options, Spec};
use steadytip_models::hysteresis::PlayBank;

const RATE: f64 = 1000.0;
const N: usize = 20_000;
const NOISE: f64 = 0.01;

struct Data {
    t: Vec<f64>,
    x: Vec<f64>,
    other: Vec<f64>,
    temp: Vec<f64>,
    rng: ChaCha8Rng,
}

fn multisine(rng: &mut ChaCha8Rng, freqs: &[f64], amp: f64) -> Vec<f64> {
    let ph: Vec<f64> = freqs
        .iter()
        .map(|_| rng.random::<f64>() * std::f64::consts::TAU)
        .collect();
    let md: Vec<f64> = freqs
        .iter()
        .map(|_| 0.05 + 0.1 * rng.random::<f64>())
        .collect();
    (0..N)
        .map(|i| {
            let t = i as f64 / RATE;
            freqs
                .iter()
                .zip(&ph)
                .zip(&md)
                .map(|((f, p), m)| {
                    amp * (1.0 + 0.5 * (std::f64::consts::TAU * m * t).sin())
                        * (std::f64::consts::TAU * f * t + p).sin()
                })
                .sum::<f64>()
                / (freqs.len() as f64).sqrt()
        })
        .collect()
}

fn data(seed: u64) -> Data {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = multisine(&mut rng, &[0.3, 0.7, 1.3, 2.1, 3.7], 1.0);
    // A broadband part so dynamics show.
    let nrm = Normal::new(0.0, 1.0).unwrap();
    let mut lp = 0.0;
    for v in x.iter_mut() {
        lp = 0.7 * lp + 0.3 * nrm.sample(&mut rng);
        *v += 0.15 * lp;
    }
    let other = multisine(&mut rng, &[0.4, 1.1, 1.9, 2.9], 1.0);
    let temp: Vec<f64> = (0..N)
        .map(|i| {
            let t = i as f64 / RATE;
            25.0 + 2.0 * (std::f64::consts::TAU * 0.05 * t).sin()
                + 0.5 * (std::f64::consts::TAU * 0.13 * t + 1.0).sin()
        })
        .collect();
    let t = (0..N).map(|i| i as f64 / RATE).collect();
    Data {
        t,
        x,
        other,
        temp,
        rng,
    }
}

fn lag(x: &[f64], d: usize) -> Vec<f64> {
    (0..x.len()).map(|i| x[i.saturating_sub(d)]).collect()
}

fn lowpass(x: &[f64], tau: f64) -> Vec<f64> {
    let a = (-1.0 / (tau * RATE)).exp();
    let mut c = x[0];
    x.iter()
        .map(|v| {
            c = a * c + (1.0 - a) * v;
            c
        })
        .collect()
}

fn play(x: &[f64], r: f64) -> Vec<f64> {
    let mut b = PlayBank::new(vec![r], x[0]);
    x.iter()
        .map(|v| {
            b.step(*v);
            b.state_v()[0]
        })
        .collect()
}

fn resonance(x: &[f64], f: f64, zeta: f64) -> Vec<f64> {
    let w = std::f64::consts::TAU * f;
    let dt = 1.0 / RATE;
    let (mut p, mut v) = (x[0], 0.0);
    x.iter()
        .map(|u| {
            for _ in 0..10 {
                let a = w * w * (u - p) - 2.0 * zeta * w * v;
                v += a * dt / 10.0;
                p += v * dt / 10.0;
            }
            p
        })
        .collect()
}

/// y = 2 + 1.5 x (or the hidden variant) + extra + noise.
fn run(seed: u64, hidden: &[&str]) -> Identification {
    let mut d = data(seed);
    let mut base = d.x.clone();
    let mut extra = vec![0.0; N];
    let add = |e: &mut Vec<f64>, k: f64, s: &[f64]| {
        e.iter_mut().zip(s).for_each(|(a, b)| *a += k * b);
    };
    for h in hidden {
        match *h {
            "delay" => base = lag(&d.x, 7),
            "dynamics" => base = resonance(&d.x, 40.0, 0.3),
            "rate" => {
                let dx = steadytip_analysis::identify::effects::derivative(&d.x, RATE);
                let s: Vec<f64> = dx.iter().zip(&d.x).map(|(a, b)| a.abs() * b).collect();
                add(&mut extra, 0.02, &s);
            }
            "hysteresis" => add(&mut extra, 0.6, &play(&d.x, 0.4)),
            "delayed-hysteresis" => {
                base = lag(&d.x, 7);
                add(&mut extra, 0.6, &play(&base, 0.4));
            }
            "saturation" => {
                let s: Vec<f64> = d.x.iter().map(|v| (v - 0.5).max(0.0)).collect();
                add(&mut extra, -0.8, &s);
            }
            "creep" => add(&mut extra, 0.5, &lowpass(&d.x, 1.5)),
            "drift" => add(&mut extra, 0.02, &d.t.clone()),
            "temperature" => {
                let s: Vec<f64> = d.temp.iter().map(|v| v - 25.0).collect();
                add(&mut extra, 0.1, &s)
            }
            "coupling" => add(&mut extra, 0.3, &d.other.clone()),
            // A gain that changes with temperature (on the input as delayed so far).
            "temperature-gain" => {
                let s: Vec<f64> = d
                    .temp
                    .iter()
                    .zip(&base)
                    .map(|(t, b)| (t - 25.0) * b)
                    .collect();
                add(&mut extra, 0.1, &s)
            }
            "periodic" => {
                let s: Vec<f64> =
                    d.t.iter()
                        .map(|t| (std::f64::consts::TAU * 7.3 * t + 0.4).sin())
                        .collect();
                add(&mut extra, 0.2, &s)
            }
            "harmonic" => {
                let s: Vec<f64> = d.x.iter().map(|v| v * v).collect();
                add(&mut extra, 0.25, &s)
            }
            "small-periodic" => {
                let s: Vec<f64> =
                    d.t.iter()
                        .map(|t| (std::f64::consts::TAU * 11.1 * t).sin())
                        .collect();
                add(&mut extra, 0.06, &s)
            }
            other => panic!("unknown effect {other}"),
        }
    }
    let nrm = Normal::new(0.0, NOISE).unwrap();
    let y: Vec<f64> = (0..N)
        .map(|i| 2.0 + 1.5 * base[i] + extra[i] + nrm.sample(&mut d.rng))
        .collect();
    let table = DataTable::new(
        vec![
            "t".into(),
            "u".into(),
            "y".into(),
            "other".into(),
            "temp_c".into(),
        ],
        vec![d.t, d.x, y, d.other, d.temp],
        None,
    )
    .unwrap();
    let spec = Spec {
        model: "generic".into(),
        output: "y".into(),
        inputs: vec!["u".into()],
        autoregressive: false,
    };
    identify(&table, &spec, &Options::default(), &mut |_, _, _, _| {}).unwrap()
}

fn check_first(effect: &str) {
    let id = run(3, &[effect]);
    let names: Vec<&str> = id.steps.iter().map(|s| s.effect.as_str()).collect();
    assert!(!id.steps.is_empty(), "{effect}: nothing found {:?}", id);
    assert_eq!(
        names[0], effect,
        "{effect}: found {names:?} ({:?})",
        id.steps[0].ranking
    );
    let excess = id.rmse_initial - NOISE;
    let fall = id.rmse_initial - id.steps[0].rmse_after;
    assert!(
        fall >= 0.5 * excess,
        "{effect}: RMSE {} -> {} (noise {NOISE})",
        id.rmse_initial,
        id.steps[0].rmse_after
    );
    eprintln!(
        "{effect}: {names:?} rmse {:.4} -> {:.4}, floor {:.4}",
        id.rmse_initial, id.rmse_final, id.noise_floor
    );
}

#[test]
fn delay() {
    check_first("delay");
}
#[test]
fn rate() {
    check_first("rate");
}
#[test]
fn hysteresis() {
    check_first("hysteresis");
}
#[test]
fn saturation() {
    check_first("saturation");
}
#[test]
fn creep() {
    check_first("creep");
}
#[test]
fn drift() {
    check_first("drift");
}
#[test]
fn temperature() {
    check_first("temperature");
}
#[test]
fn coupling() {
    check_first("coupling");
}
#[test]
fn periodic() {
    check_first("periodic");
}
#[test]
fn harmonic() {
    check_first("harmonic");
}
#[test]
fn dynamics() {
    check_first("dynamics");
}

#[test]
fn no_false_positives() {
    for seed in [1, 2, 3, 4, 5] {
        let id = run(seed, &[]);
        assert!(
            id.steps.is_empty(),
            "seed {seed}: {:?}",
            id.steps.iter().map(|s| &s.description).collect::<Vec<_>>()
        );
        assert!(
            (id.noise_floor - NOISE).abs() < 0.2 * NOISE,
            "{}",
            id.noise_floor
        );
    }
}

/// A delay behind a hysteresis: the delay found after the hysteresis must delay the play
/// operators too, or the hysteresis of the undelayed input leaves the delay's error in the
/// residual. Joint, the final error is that of the same hysteresis with no delay (the play
/// bank's own approximation of the one operator, about 2× the noise).
#[test]
fn a_delay_applies_to_every_term_of_its_input() {
    let undelayed = run(5, &["hysteresis"]).rmse_final;
    let id = run(5, &["delayed-hysteresis"]);
    let names: Vec<&str> = id.steps.iter().map(|s| s.effect.as_str()).collect();
    assert!(
        names.contains(&"hysteresis") && names.contains(&"delay"),
        "{names:?}"
    );
    let d = id.steps.iter().find(|s| s.effect == "delay").unwrap();
    assert!(
        matches!(d.params.get("lag_samples"), Some(steadytip_analysis::identify::Param::Num(v)) if *v == 7.0),
        "{:?}",
        d.params
    );
    assert!(
        id.rmse_final <= 1.1 * undelayed,
        "final {} against {undelayed} undelayed: {names:?}",
        id.rmse_final
    );
}

/// A delay and a temperature-dependent gain on the delayed input: both found, the gain's
/// product with the input delayed with it, and the final error at the noise floor.
#[test]
fn a_delay_and_a_temperature_gain_end_at_the_noise_floor() {
    for seed in [3, 8] {
        let id = run(seed, &["delay", "temperature-gain"]);
        let names: Vec<&str> = id.steps.iter().map(|s| s.effect.as_str()).collect();
        eprintln!("seed {seed}: {names:?} final {:.5}", id.rmse_final);
        assert!(
            names.contains(&"delay") && names.contains(&"temperature"),
            "seed {seed}: {names:?}"
        );
        assert!(
            id.rmse_final <= 1.2 * NOISE,
            "seed {seed}: final {} against noise {NOISE}: {names:?}",
            id.rmse_final
        );
    }
}

/// A periodic pick-up is fitted at the least-squares frequency of the training residual, not
/// the Welch peak's (a fraction of a bin off, whose phase drifts across the validation half):
/// the model family holds the truth, so the final error is the noise's.
#[test]
fn a_periodic_pick_up_ends_at_the_noise_floor() {
    for seed in [3, 8] {
        let id = run(seed, &["periodic"]);
        assert!(
            id.rmse_final <= 1.2 * NOISE,
            "seed {seed}: final {} against noise {NOISE}",
            id.rmse_final
        );
    }
}

#[test]
fn two_effects_in_order_of_size() {
    let id = run(7, &["hysteresis", "small-periodic"]);
    let names: Vec<&str> = id.steps.iter().map(|s| s.effect.as_str()).collect();
    assert!(names.len() >= 2, "{names:?}");
    assert_eq!(&names[..2], &["hysteresis", "periodic"], "{names:?}");
}

#[test]
fn bad_input_is_an_error() {
    let spec = Spec {
        model: "generic".into(),
        output: "y".into(),
        inputs: vec!["u".into()],
        autoregressive: false,
    };
    let o = Options::default();
    let t: Vec<f64> = (0..1000).map(|i| i as f64 * 1e-3).collect();
    let u: Vec<f64> = t.iter().map(|v| v.sin()).collect();
    let mk = |u: Vec<f64>, y: Vec<f64>| {
        DataTable::new(
            vec!["t".into(), "u".into(), "y".into()],
            vec![t.clone(), u, y],
            None,
        )
        .unwrap()
    };
    let mut y = u.clone();
    y[10] = f64::NAN;
    let e = identify(&mk(u.clone(), y), &spec, &o, &mut |_, _, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    let e = identify(
        &mk(vec![1.0; 1000], u.clone()),
        &spec,
        &o,
        &mut |_, _, _, _| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("constant"), "{e}");
    let mut s2 = spec.clone();
    s2.inputs = vec!["nope".into()];
    let e = identify(&mk(u.clone(), u.clone()), &s2, &o, &mut |_, _, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    let short = DataTable::new(
        vec!["u".into(), "y".into()],
        vec![vec![1.0, 2.0, 3.0], vec![1.0, 2.0, 4.0]],
        Some(10.0),
    )
    .unwrap();
    let e = identify(&short, &spec, &o, &mut |_, _, _, _| {}).unwrap_err();
    assert!(e.to_string().contains("too few"), "{e}");
    assert!(DataTable::new(vec![], vec![], Some(1.0)).is_err());
}
