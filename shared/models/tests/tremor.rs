//! Behaviour of the tremor filters and stage: zero phase, prediction, robustness, config.

use std::f64::consts::PI;
use steadytip_contract::{flags, StateSample};
use steadytip_models::tremor::zerophase::{interpolate, removed_pct, Reference};
use steadytip_models::{
    AxisFilter, FilterKind, PipelineConfig, TremorBank, TremorConfig, TremorFilter,
};

/// Phase of the estimate relative to the truth at `f_hz`, degrees, over samples `from..`:
/// the argument of the ratio of their complex Fourier coefficients (whole periods).
fn phase_deg(est: &[f64], truth: &[f64], f_hz: f64, rate: f64, from: usize) -> f64 {
    let (mut e, mut t) = ((0.0, 0.0), (0.0, 0.0));
    for k in from..est.len() {
        let (s, c) = (2.0 * PI * f_hz * k as f64 / rate).sin_cos();
        e = (e.0 + est[k] * c, e.1 - est[k] * s);
        t = (t.0 + truth[k] * c, t.1 - truth[k] * s);
    }
    ((e.1.atan2(e.0) - t.1.atan2(t.0) + 3.0 * PI).rem_euclid(2.0 * PI) - PI).to_degrees()
}

fn cfg(kind: FilterKind, rate: f64) -> TremorConfig {
    TremorConfig {
        rate_hz: rate,
        filter: kind,
        ..TremorConfig::default()
    }
}

/// 20 µm tremor at `f_hz` plus 1 mm of 0.5 Hz voluntary motion at 2 kHz, 8 s; returns the
/// estimate and the true tremor.
fn run_sine(kind: FilterKind, f_hz: f64, c: &TremorConfig) -> (Vec<f64>, Vec<f64>) {
    let mut c = c.clone();
    c.filter = kind;
    let mut f = AxisFilter::new(&c).unwrap();
    let rate = c.rate_hz;
    let n = (8.0 * rate) as usize;
    let (mut est, mut truth) = (vec![], vec![]);
    for k in 0..n {
        let t = k as f64 / rate;
        let tremor = 20e-6 * (2.0 * PI * f_hz * t).sin();
        let x = 0.05 + 1e-3 * (2.0 * PI * 0.5 * t).sin() + tremor;
        est.push(f.step(x).tremor);
        truth.push(tremor);
    }
    (est, truth)
}

#[test]
fn zero_phase_at_the_tremor_frequency_while_a_band_pass_lags() {
    let rate = 2000.0;
    let from = (4.0 * rate) as usize;
    // Default configuration, 10 Hz: the FLC family's only phase errors after convergence are
    // its pre-filters': the 2 Hz high-pass leads by arg(1 − H_lp(j·5)) = +0.6°, the 6–16 Hz
    // band-pass (1st-order prototype, centre 9.8 Hz, Q ≈ 1) lags by
    // atan(Q(f/f₀ − f₀/f)) = 2.3°: −1.7° in all, inside 2°.
    let c = cfg(FilterKind::Wflc, rate);
    for kind in [
        FilterKind::Flc,
        FilterKind::Wflc,
        FilterKind::WflcFlc,
        FilterKind::Apcbp,
    ] {
        let (est, truth) = run_sine(kind, 10.0, &c);
        let ph = phase_deg(&est, &truth, 10.0, rate, from);
        assert!(ph.abs() <= 2.0, "{kind:?} at 10 Hz: phase error {ph:.2}°");
    }
    // Without the band-pass (high-pass only) they are zero-phase across the band: the
    // high-pass lead is 0.6° at 10 Hz and 1.2° at 8 Hz (Butterworth 2), inside 2°, with
    // coefficients slow enough (0.3 s) that the LMS lag of a slightly-off frequency is small.
    let mut c = TremorConfig {
        prefilter_band_hz: vec![],
        ..cfg(FilterKind::Wflc, rate)
    };
    c.flc.adapt_s = 0.3;
    c.wflc.adapt_s = 0.3;
    c.wflc_flc.flc_adapt_s = 0.3;
    c.apcbp.wflc.adapt_s = 0.3;
    for (kind, f) in [
        (FilterKind::Flc, 10.0),
        (FilterKind::Wflc, 10.0),
        (FilterKind::Wflc, 8.0),
        (FilterKind::Wflc, 12.0),
        (FilterKind::WflcFlc, 12.0),
        (FilterKind::Apcbp, 8.0),
    ] {
        let (est, truth) = run_sine(kind, f, &c);
        let ph = phase_deg(&est, &truth, f, rate, from);
        assert!(ph.abs() <= 2.0, "{kind:?} at {f} Hz: phase error {ph:.2}°");
    }
    // A causal Butterworth band-pass 6–16 Hz is zero-phase only at its centre (9.8 Hz); at 8
    // and 12 Hz it is ±20–30° off (analog phase −atan(Q(f/f0 − f0/f)) per section, Q ≈ 1).
    for (f, sign) in [(8.0, 1.0), (12.0, -1.0)] {
        let (est, truth) = run_sine(FilterKind::Bandpass, f, &c);
        let ph = phase_deg(&est, &truth, f, rate, from);
        assert!(sign * ph > 10.0, "band-pass at {f} Hz: {ph:.1}°");
    }
}

#[test]
fn wflc_survives_jerks_steps_and_silence_and_stays_in_band() {
    for rate in [250.0, 2000.0] {
        // High-pass only, so that the phase check below measures the WFLC, not the lag of
        // the default band-pass pre-filter off its centre.
        let c = TremorConfig {
            prefilter_band_hz: vec![],
            ..cfg(FilterKind::Wflc, rate)
        };
        let [lo, hi] = c.wflc.band_hz;
        let mut f = AxisFilter::new(&c).unwrap();
        let n = (30.0 * rate) as usize;
        let mut freqs = vec![];
        let mut est = vec![];
        let mut truth = vec![];
        for k in 0..n {
            let t = k as f64 / rate;
            let mut tremor = 15e-6 * (2.0 * PI * 9.0 * t).sin();
            let mut x = 0.02;
            match t {
                // A jerk: 2 mm for one sample.
                t if (5.0..5.0 + 1.0 / rate).contains(&t) => x += 2e-3,
                // A 1 mm step of the hand.
                t if t >= 10.0 => x += 1e-3,
                _ => {}
            }
            // Silence (a hand at rest on a support) from 14 to 20 s.
            if (14.0..20.0).contains(&t) {
                tremor = 0.0;
            }
            let e = f.step(x + tremor);
            assert!(e.tremor.is_finite() && e.pred.is_finite(), "{rate}: {t}");
            freqs.push(e.freq_hz);
            est.push(e.tremor);
            truth.push(tremor);
        }
        assert!(
            freqs.iter().all(|f| (lo..=hi).contains(f)),
            "{rate}: out of band"
        );
        // It locks again after all three: tracks the 9 Hz tremor in the last 5 s.
        let last = (25.0 * rate) as usize;
        let ph = phase_deg(&est, &truth, 9.0, rate, last);
        assert!(ph.abs() < 2.0, "{rate}: phase {ph}");
        assert!((freqs[n - 1] - 9.0).abs() < 0.3, "{rate}: {}", freqs[n - 1]);
        // And the frequency of the silent stretch stayed where it was (held, not wandering).
        let (s0, s1) = ((14.5 * rate) as usize, (19.9 * rate) as usize);
        assert!(
            (freqs[s1] - freqs[s0]).abs() < 0.5,
            "{rate}: drifted in silence"
        );
    }
}

/// 20 s at 250 Hz of a 10 µm 10 Hz tremor on 300 µm of 0.3 Hz motion at 5 mm: the positions
/// (m) and their zero-phase reference tremor (µm).
fn tremor_on_slow_motion_250hz() -> (Vec<f64>, Vec<f64>) {
    let rate = 250.0;
    let x: Vec<f64> = (0..(20.0 * rate) as usize)
        .map(|k| {
            let t = k as f64 / rate;
            (5e3 + 300.0 * (2.0 * PI * 0.3 * t).sin() + 10.0 * (2.0 * PI * 10.0 * t).sin()) * 1e-6
        })
        .collect();
    let xu: Vec<f64> = x.iter().map(|v| v * 1e6).collect();
    let r = Reference::new(rate).unwrap().tremor(&xu).unwrap();
    (x, r)
}

#[test]
fn awf_prediction_beats_last_value_on_a_tremor() {
    // At 250 Hz a 2 ms latency is 1 sample (4 ms). Holding the last value of a 10 Hz sinusoid
    // for 4 ms errs by 2 sin(π·10·0.004) = 25 % of its amplitude: at most 75 % removed. A
    // predictor of a sinusoid has no such floor.
    let rate = 250.0;
    let mut c = cfg(FilterKind::Awf, rate);
    c.latency_ms = 4.0;
    let mut f = AxisFilter::new(&c).unwrap();
    let (x, r) = tremor_on_slow_motion_250hz();
    let n = x.len();
    let (mut est, mut pred) = (vec![0.0; n], vec![0.0; n]);
    for k in 0..n {
        let e = f.step(x[k]);
        est[k] = e.tremor * 1e6;
        if k + 1 < n {
            pred[k + 1] = e.pred * 1e6;
        }
    }
    let mut last = vec![0.0; n];
    last[1..].copy_from_slice(&est[..n - 1]);
    let from = (5.0 * rate) as usize;
    let p_pred = removed_pct(&r, &pred, from).unwrap();
    let p_last = removed_pct(&r, &last, from).unwrap();
    let p_now = removed_pct(&r, &est, from).unwrap();
    assert!(p_last < 76.0, "{p_last}");
    assert!(
        p_pred > 90.0 && p_now > 90.0,
        "pred {p_pred} now {p_now} last {p_last}"
    );
}

#[test]
fn predictions_cover_a_latency_between_two_samples() {
    // 2 ms at 250 Hz is half a sample. Reusing the estimate for 2 ms errs by
    // 2 sin(π·10·0.002) = 12.5 % of a 10 Hz sinusoid: at most 87.5 % removed. Predicting over
    // the half sample, scored against the reference interpolated there, has no such floor.
    let rate = 250.0;
    let (x, r) = tremor_on_slow_motion_250hz();
    let n = x.len();
    let ahead: Vec<f64> = (1..n - 2)
        .map(|k| interpolate([r[k - 1], r[k], r[k + 1], r[k + 2]], 0.5))
        .collect();
    let from = (5.0 * rate) as usize;
    for kind in [FilterKind::Awf, FilterKind::Flc, FilterKind::Wflc] {
        let mut c = cfg(kind, rate);
        c.latency_ms = 2.0;
        let mut f = AxisFilter::new(&c).unwrap();
        let (mut est, mut pred) = (vec![], vec![]);
        for (k, v) in x.iter().enumerate() {
            let e = f.step(*v);
            if k >= 1 && k < n - 2 {
                est.push(e.tremor * 1e6);
                pred.push(e.pred * 1e6);
            }
        }
        let p_pred = removed_pct(&ahead, &pred, from).unwrap();
        let p_last = removed_pct(&ahead, &est, from).unwrap();
        assert!(p_last < 88.0, "{kind:?}: last value {p_last}");
        assert!(
            p_pred > 90.0,
            "{kind:?}: pred {p_pred}, last value {p_last}"
        );
    }
}

fn state(k: u64, x: [f64; 3]) -> StateSample {
    let mut s = StateSample {
        null_tip_pos_m: x,
        ..Default::default()
    };
    s.header.seq = k;
    s
}

#[test]
fn stage_outputs_warm_up_and_recover_from_a_jump() {
    let c = TremorConfig::default();
    let mut tf = TremorFilter::new(&c).unwrap();
    let rate = c.rate_hz;
    let warm = (c.warmup_s * rate) as u64;
    let mut last = None;
    for k in 0..(6.0 * rate) as u64 {
        let t = k as f64 / rate;
        let tremor = 20e-6 * (2.0 * PI * 10.0 * t).sin();
        // A 5 mm tracker jump on y at 4 s: more than any tremor, so that axis restarts.
        let y = if t >= 4.0 { 5e-3 } else { 0.0 };
        let out = tf.step(&state(k, [0.1 + tremor, 0.2 + y, 0.18]));
        assert_eq!(out.header.seq, k);
        assert_eq!(out.prediction_horizon_ns, 2_000_000);
        let warming = out.header.flags & flags::WARMING_UP != 0;
        // Sample k is the (k+1)-th the axes have run.
        if k + 1 < warm {
            assert!(warming, "{k}");
        }
        if (warm + 10..(4.0 * rate) as u64).contains(&k) {
            assert!(!warming, "{k}");
        }
        for i in 0..3 {
            assert!(
                (out.intent_pos_m[i] + out.tremor_m[i] - [0.1 + tremor, 0.2 + y, 0.18][i]).abs()
                    < 1e-12
            );
            assert!(out.tremor_m[i].abs() <= c.max_tremor_m);
        }
        if k == (4.0 * rate) as u64 + 5 {
            assert!(warming, "the jumped axis warms up again");
        }
        last = Some((out, tremor));
    }
    let (out, tremor) = last.unwrap();
    // The x tremor is tracked to within a few µm, and its amplitude is ≈ 20 µm.
    assert!(
        (out.tremor_m[0] - tremor).abs() < 5e-6,
        "{} vs {tremor}",
        out.tremor_m[0]
    );
    assert!((out.amp_m[0] - 20e-6).abs() < 4e-6, "{}", out.amp_m[0]);
    assert!(out.amp_m[2] < 1e-9);
    // Non-finite input holds the last output and says so.
    let bad = tf.step(&state(99_999, [f64::NAN, 0.0, 0.0]));
    assert_ne!(bad.header.flags & flags::INVALID_INPUT, 0);
    assert_eq!(bad.intent_pos_m, out.intent_pos_m);
}

#[test]
fn every_filter_builds_and_runs_at_both_rates() {
    for rate in [250.0, 2000.0] {
        for kind in FilterKind::ALL {
            let mut f = TremorBank::new(&cfg(kind, rate)).unwrap();
            for k in 0..(3.0 * rate) as usize {
                let x = 0.01 + 1e-5 * (2.0 * PI * 10.0 * k as f64 / rate).sin();
                for e in f.step([x, -x, 0.2]) {
                    assert!(e.tremor.is_finite() && e.pred.is_finite() && e.freq_hz.is_finite());
                }
            }
            assert_eq!(FilterKind::from_name(kind.name()), Some(kind));
        }
    }
}

#[test]
fn config_is_validated_with_field_names() {
    let p: PipelineConfig = toml::from_str(
        "[tremor]\nfilter = \"kf\"\nlatency_ms = 1.0\n[tremor.kf]\nresonators = 5\n",
    )
    .unwrap();
    assert_eq!(p.tremor.filter, FilterKind::Kf);
    assert!(TremorFilter::new(&p.tremor).is_ok());
    assert!(toml::from_str::<PipelineConfig>("[tremor]\nfilter = \"magic\"\n").is_err());
    assert!(toml::from_str::<PipelineConfig>("[tremor.awf]\ntapz = 3\n").is_err());
    for (text, field) in [
        ("[tremor]\nlatency_ms = -1.0\n", "tremor.latency_ms"),
        (
            "[tremor]\nfilter = \"wflc\"\n[tremor.wflc]\nband_hz = [14.0, 6.0]\n",
            "tremor.wflc.band_hz",
        ),
        (
            "[tremor]\nfilter = \"awf\"\n[tremor.awf]\ntaps = 1\n",
            "tremor.awf.taps",
        ),
        (
            "[tremor]\nfilter = \"flc\"\n[tremor.flc]\nharmonics = 0\n",
            "tremor.flc.harmonics",
        ),
        (
            "[tremor]\nfilter = \"apcbp\"\n[tremor.apcbp]\nspread = 0.5\n",
            "tremor.apcbp.spread",
        ),
    ] {
        let p: PipelineConfig = toml::from_str(text).unwrap();
        let e = p.validate().unwrap_err().to_string();
        assert!(e.starts_with(&format!("{field}:")), "{text}: {e}");
    }
}
