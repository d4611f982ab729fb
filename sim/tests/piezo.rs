//! Physics of the piezo stacks and the manipulator. Expected values come from the model's
//! closed forms (play-operator branches after a full-range reversal, exact exponentials of the
//! lags, the damped frequency of a 2nd-order mode), not from printed outputs; tolerances from
//! the sampling (interpolation over one sample of a piecewise-linear curve, zero crossings of a
//! sampled sinusoid).

use proptest::prelude::*;
use steadytip_contract::CommandSample;
use steadytip_sim::{
    period_s, DriveConfig, HysteresisConfig, Instrument, Manipulator, ManipulatorConfig, SimConfig,
    Waveform,
};

/// Every effect off: an ideal linear stack behind an ideal amplifier.
fn ideal() -> ManipulatorConfig {
    let mut m = ManipulatorConfig::default();
    m.amplifier.enabled = false;
    m.hysteresis.enabled = false;
    m.creep.enabled = false;
    m.dynamics.enabled = false;
    m.delay.enabled = false;
    m
}

fn only_hysteresis() -> ManipulatorConfig {
    let mut m = ideal();
    m.hysteresis.enabled = true;
    m
}

fn triangle(freq_hz: f64) -> DriveConfig {
    DriveConfig {
        enabled: true,
        waveform: Waveform::Triangle,
        center_v: 50.0,
        amplitude_v: 50.0,
        frequency_hz: freq_hz,
        fade_in_s: 0.0,
        ..DriveConfig::default()
    }
}

fn cmd(v: [f64; 3]) -> CommandSample {
    CommandSample {
        piezo_v: v,
        ..CommandSample::default()
    }
}

fn lin(m: &ManipulatorConfig, v: f64) -> f64 {
    let a = &m.amplifier;
    m.stroke_m * (v.clamp(a.min_v, a.max_v) - a.min_v) / (a.max_v - a.min_v)
}

/// [NTU]'s dead-zone sum `Σ ws_j S_{d_j}[y]`, written out independently of the crate.
fn s_of(h: &HysteresisConfig, y: f64) -> f64 {
    h.deadzone_thresholds_v
        .iter()
        .zip(&h.deadzone_weights)
        .map(|(d, ws)| ws * if *d > 0.0 { (y - d).max(0.0) } else { y })
        .sum()
}

/// Extension on the major loop's ascending (after a reversal at 0 V) or descending (after a
/// reversal at the top) branch at stack voltage `x` above the lower rail and rate `|ẋ|`:
/// play operator i sits at `max(x − r, r)` going up and `min(x + r, span − r)` going down.
fn branch_m(m: &ManipulatorConfig, x: f64, rate: f64, ascending: bool) -> f64 {
    let h = &m.hysteresis;
    let span = m.amplifier.max_v - m.amplifier.min_v;
    let y = |rate: f64, up: bool, x: f64| -> f64 {
        h.thresholds_v
            .iter()
            .zip(&h.weights)
            .zip(&h.rate_coefficients_s_per_v)
            .map(|((r, w), c)| {
                let p = if up {
                    (x - r).max(*r)
                } else {
                    (x + r).min(span - r)
                };
                (w + c * rate.min(h.max_rate_v_per_s)) * p
            })
            .sum()
    };
    let bot = s_of(h, y(0.0, true, 0.0));
    let top = s_of(h, y(0.0, true, span));
    m.stroke_m * (s_of(h, y(rate, ascending, x)) - bot) / (top - bot)
}

/// Largest descending − ascending difference on a 0.25 V grid inside 2..98 V.
fn max_width(asc: impl Fn(f64) -> f64, desc: impl Fn(f64) -> f64) -> f64 {
    (8..=392)
        .map(|i| f64::from(i) * 0.25)
        .map(|x| desc(x) - asc(x))
        .fold(f64::MIN, f64::max)
}

fn interp(pts: &[(f64, f64)], x: f64) -> f64 {
    let i = pts.partition_point(|p| p.0 < x).clamp(1, pts.len() - 1);
    let (a, b) = (pts[i - 1], pts[i]);
    a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0)
}

/// Drive stack 0 with a full-range triangle for two periods and return the measured loop of
/// the second period: (ascending, descending) points (drive V, extension m) sorted by voltage.
/// With the amplifier and the delay off, the extension at sample k+1 is the response to the
/// drive written at sample k.
type Branch = Vec<(f64, f64)>;
fn measure_loop(m: &ManipulatorConfig, freq_hz: f64) -> (Branch, Branch) {
    let mut man = Manipulator::new(m, &triangle(freq_hz), period_s()).unwrap();
    let per = (1.0 / (freq_hz * period_s())).round() as u64;
    let (mut asc, mut desc) = (Vec::new(), Vec::new());
    let mut prev_v = f64::NAN;
    for k in 0..2 * per {
        let v = man.drive_voltages(k).unwrap()[0];
        man.advance_to(k + 1);
        if k >= per {
            let p = (v, man.extension_m()[0]);
            if v > prev_v {
                asc.push(p);
            } else if v < prev_v {
                desc.push(p);
            }
        }
        prev_v = v;
    }
    asc.sort_by(|a, b| a.0.total_cmp(&b.0));
    desc.sort_by(|a, b| a.0.total_cmp(&b.0));
    (asc, desc)
}

fn measured_width(m: &ManipulatorConfig, freq_hz: f64) -> f64 {
    let (asc, desc) = measure_loop(m, freq_hz);
    max_width(|x| interp(&asc, x), |x| interp(&desc, x))
}

fn analytic_width(m: &ManipulatorConfig, rate: f64) -> f64 {
    max_width(
        |x| branch_m(m, x, rate, true),
        |x| branch_m(m, x, rate, false),
    )
}

#[test]
fn slow_loop_width_matches_the_operator_model_and_is_the_seeds_15_percent() {
    let m = only_hysteresis();
    // 0.05 Hz full-range triangle: |ẋ| = 4·50 V·0.05 Hz = 10 V/s on both branches.
    let f = 0.05;
    let measured = measured_width(&m, f);
    let expect = analytic_width(&m, 4.0 * 50.0 * f);
    // The branches are piecewise linear and sampled every 5 mV: interpolation is exact but at
    // the kinks, where it errs by < slope jump × 5 mV — far below 0.1 %.
    assert!(
        (measured / expect - 1.0).abs() < 1e-3,
        "{measured} vs {expect}"
    );
    let pct = 100.0 * measured / m.stroke_m;
    assert!((14.5..15.5).contains(&pct), "loop width {pct} % of stroke");

    // And the branches themselves, point by point, away from the reversals.
    let (asc, desc) = measure_loop(&m, f);
    for (pts, up) in [(&asc, true), (&desc, false)] {
        for &(x, z) in pts.iter().filter(|p| (1.0..99.0).contains(&p.0)) {
            let e = branch_m(&m, x, 10.0, up);
            assert!((z - e).abs() < 1e-9 * m.stroke_m, "x {x}: {z} vs {e}");
        }
    }
}

#[test]
fn loop_width_grows_with_rate_as_configured() {
    let m = only_hysteresis();
    let slow = analytic_width(&m, 10.0);
    for f in [2.0, 5.0, 10.0] {
        let rate = 4.0 * 50.0 * f;
        let measured = measured_width(&m, f);
        let expect = analytic_width(&m, rate);
        // One sample moves the voltage by up to 1 V at 10 Hz: interpolation across a kink of
        // the piecewise-linear branch errs by < slope jump · 1 V / 4 (< 0.3 % of the width).
        assert!(
            (measured / expect - 1.0).abs() < 0.01,
            "{f} Hz: {measured} vs {expect}"
        );
    }
    // The configured dependence is strong enough to matter: > 20 % wider at 10 Hz.
    let fast = analytic_width(&m, 2000.0);
    assert!(fast > 1.2 * slow, "{fast} vs {slow}");
    // With the rate coefficients zeroed the loop is rate independent.
    let mut ri = m.clone();
    ri.hysteresis.rate_coefficients_s_per_v.fill(0.0);
    let w10 = measured_width(&ri, 10.0);
    let w_slow = measured_width(&ri, 0.05);
    assert!((w10 / w_slow - 1.0).abs() < 0.01, "{w10} vs {w_slow}");
}

#[test]
fn saturation_is_asymmetric_as_the_dead_zones_say() {
    let m = only_hysteresis();
    let (asc, desc) = measure_loop(&m, 0.05);
    let slope = |pts: &[(f64, f64)], a: f64, b: f64| (interp(pts, b) - interp(pts, a)) / (b - a);
    // Near the top of the ascending branch every play operator is active (x > 2·r_max) and the
    // play sum is above every dead zone; at the bottom of the descending branch every operator
    // is active too but no dead zone is: the slope ratio is Σ ws_j.
    let top = slope(&asc, 92.0, 98.0);
    let bottom = slope(&desc, 2.0, 8.0);
    let ratio: f64 = m.hysteresis.deadzone_weights.iter().sum();
    assert!(
        (top / bottom - ratio).abs() < 1e-6,
        "{top} / {bottom} vs {ratio}"
    );
    assert!(ratio < 0.9, "the defaults saturate");

    // Without dead zones the loop is point-symmetric about its centre.
    let mut sym = m.clone();
    sym.hysteresis.deadzone_thresholds_v = vec![0.0];
    sym.hysteresis.deadzone_weights = vec![1.0];
    let (asc, desc) = measure_loop(&sym, 0.05);
    for x in [10.0, 30.0, 50.0, 70.0] {
        let d = interp(&asc, x) + interp(&desc, 100.0 - x) - sym.stroke_m;
        assert!(d.abs() < 1e-9 * sym.stroke_m, "x {x}: {d}");
    }
}

/// Step the drive of every stack at sample 0 and record stack 0's extension for `n` samples.
fn step_response(m: &ManipulatorConfig, v: f64, n: u64) -> Vec<f64> {
    let mut man = Manipulator::new(m, &DriveConfig::default(), period_s()).unwrap();
    man.command_at(&[v; 3], 0.0);
    (1..=n)
        .map(|k| {
            man.advance_to(k);
            man.extension_m()[0]
        })
        .collect()
}

#[test]
fn resonance_rings_at_the_configured_frequency() {
    for (f_n, zeta) in [(120.0, 0.2), (300.0, 0.05)] {
        let mut m = ideal();
        m.dynamics.enabled = true;
        m.dynamics.natural_freq_hz = f_n;
        m.dynamics.damping_ratio = zeta;
        let fin = lin(&m, 60.0);
        let ext = step_response(&m, 60.0, 400);
        // Zero crossings of the ringing, linearly interpolated between samples.
        let t = period_s();
        let mut crossings = Vec::new();
        for k in 1..ext.len() {
            let (a, b) = (ext[k - 1] - fin, ext[k] - fin);
            if a != 0.0 && a.signum() != b.signum() && (a - b).abs() > 1e-4 * m.stroke_m {
                crossings.push((k as f64 - 1.0 + a / (a - b)) * t);
            }
        }
        assert!(crossings.len() >= 4, "{f_n} Hz: {crossings:?}");
        let half_periods = (crossings.len() - 1) as f64;
        let f_d = half_periods / (2.0 * (crossings.last().unwrap() - crossings[0]));
        let f_est = f_d / (1.0 - zeta * zeta).sqrt();
        assert!(
            (f_est / f_n - 1.0).abs() < 0.05,
            "{f_n} Hz: measured {f_est}"
        );
        // Unit DC gain: it settles on the static extension.
        assert!((ext.last().unwrap() - fin).abs() < 1e-9 * m.stroke_m);
        // And it does ring: the first overshoot is the 2nd-order one, exp(−πζ/√(1−ζ²)),
        // within what 2 kHz sampling of the peak loses (cos of half a sample of phase).
        let over = ext.iter().fold(f64::MIN, |a, e| a.max(*e)) - fin;
        let step = fin - lin(&m, 50.0);
        let expect = (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        let sampling = (std::f64::consts::PI * f_n * t).cos();
        assert!(
            over / step <= expect * 1.000_001 && over / step >= expect * sampling * 0.99,
            "{f_n} Hz: overshoot {} vs {expect}",
            over / step
        );
    }
}

#[test]
fn delay_and_arrival_are_exact_to_the_substep() {
    // Only the amplifier lag: the extension at a sample time is the exact exponential of the
    // number of sub-steps since the command acted, which makes that number observable.
    let mut m = ideal();
    m.amplifier.enabled = true;
    m.amplifier.slew_rate_v_per_s = 0.0;
    m.amplifier.time_constant_s = 1e-4;
    m.delay.enabled = true;
    let h = period_s() / f64::from(m.substeps_per_sample);
    for delay_substeps in [0u64, 1, 7, 23] {
        m.delay.delay_s = delay_substeps as f64 * h;
        for arrival_substeps in [0.0, 0.3, 1.0, 4.5, 9.99] {
            let mut man = Manipulator::new(&m, &DriveConfig::default(), period_s()).unwrap();
            man.advance_to(100);
            let t_arr = (1000.0 + arrival_substeps) * h;
            man.command_at(&[90.0; 3], t_arr);
            let acts = 1000 + arrival_substeps.ceil() as u64 + delay_substeps;
            for k in 101..110 {
                man.advance_to(k);
                let n = (k * 10).saturating_sub(acts);
                let keep = (-(n as f64) * h / 1e-4).exp();
                let v = 90.0 + (50.0 - 90.0) * keep;
                let e = man.extension_m()[0];
                assert!(
                    (e - lin(&m, v)).abs() < 1e-12 * m.stroke_m,
                    "delay {delay_substeps}, arrival {arrival_substeps}, k {k}: {e} vs {}",
                    lin(&m, v)
                );
            }
        }
    }
}

#[test]
fn lockstep_command_acts_after_the_configured_latency() {
    let mut cfg = SimConfig {
        manipulator: ideal(),
        ..SimConfig::default()
    };
    cfg.manipulator.amplifier.enabled = true;
    cfg.manipulator.amplifier.slew_rate_v_per_s = 0.0;
    cfg.manipulator.lockstep_latency_s = 1.5e-4; // 3 sub-steps
    let tau = cfg.manipulator.amplifier.time_constant_s;
    let h = period_s() / 10.0;
    let mut inst = Instrument::new(&cfg).unwrap();
    for k in 0..=20 {
        inst.sample(k);
    }
    inst.apply(&cmd([80.0; 3]));
    let (_, t) = inst.sample(21);
    let keep = (-7.0 * h / tau).exp(); // 10 sub-steps in the period, 3 of them before it acts
    let e = lin(&cfg.manipulator, 80.0 + (50.0 - 80.0) * keep);
    assert!((t.piezo_ext_m[0] - e).abs() < 1e-12 * cfg.manipulator.stroke_m);
}

#[test]
fn creep_continues_in_the_direction_of_the_step_with_its_time_constant() {
    let mut m = ideal();
    m.creep.enabled = true;
    m.creep.time_constants_s = vec![0.2];
    m.creep.fractions = vec![0.05];
    for v in [70.0, 20.0] {
        let ext = step_response(&m, v, 2000);
        let (e0, e1) = (lin(&m, 50.0), lin(&m, v));
        let step = e1 - e0;
        for (k, e) in ext.iter().enumerate() {
            let t = (k + 1) as f64 * period_s();
            // Jump by (1 − g) of the step, then the rest with exp(−t/τ) (exact: the mode is
            // discretised exactly for a held input).
            let expect = e1 - 0.05 * step * (-t / 0.2).exp();
            assert!(
                (e - expect).abs() < 1e-12 * m.stroke_m,
                "k {k}: {e} vs {expect}"
            );
        }
        // Direction: still moving the way of the step at 1 s.
        assert!((ext[1999] - ext[1000]) * step > 0.0);
    }
    // The default modes creep ≈ 1 % of a step per decade between 0.1 s and 10 s.
    let mut d = ideal();
    d.creep.enabled = true;
    let ext = step_response(&d, 90.0, 20_000);
    let step = lin(&d, 90.0) - lin(&d, 50.0);
    let at = |t_s: f64| ext[(t_s / period_s()) as usize - 1];
    for (a, b) in [(0.1, 1.0), (1.0, 9.0)] {
        let per_decade = (at(b) - at(a)) / step / (b / a).log10();
        assert!(
            (0.005..0.02).contains(&per_decade),
            "{a}→{b} s: {per_decade}"
        );
    }
    assert!(ext.windows(2).all(|w| w[1] >= w[0]));
}

#[test]
fn effects_off_give_an_ideal_linear_stack() {
    let m = ideal();
    let mut man = Manipulator::new(&m, &DriveConfig::default(), period_s()).unwrap();
    assert_eq!(man.rest_extension_m(), 0.5 * m.stroke_m);
    for (k, v) in [(0u64, 80.0), (1, 20.0), (2, 100.0), (3, 0.0), (4, 33.3)] {
        man.command_after_sample(&[v, 100.0 - v, 50.0], k);
        man.advance_to(k + 1);
        let e = man.extension_m();
        assert_eq!(e, [lin(&m, v), lin(&m, 100.0 - v), lin(&m, 50.0)], "{v} V");
    }
    // Kinematics (the shared tilt-and-heave mechanism): equal extensions move the tip axially
    // by A·e; one stack tilts the platform, swinging the tip away from that leg by the lever
    // L/r·⅔·A·e laterally (to first order) while the centre rises by ⅓·A·e.
    let n = man.rest_extension_m();
    let e = 1e-6;
    let d = man.kinematics([n + e; 3]);
    assert!(d.x.abs() < 1e-18 && d.y.abs() < 1e-18 && (d.z - 9.4 * e).abs() < 1e-18);
    let lever = m.tip_length_m / m.joint_radius_m;
    for (i, a) in m.actuator_angles_deg.iter().enumerate() {
        let mut ext = [n; 3];
        ext[i] += e;
        let d = man.kinematics(ext);
        let r = a.to_radians();
        let lat = -lever * 2.0 / 3.0 * 9.4 * e;
        // Second order: the tilt (~8e-4 rad) changes the lateral figure by ~3e-7 relative and
        // lowers the tip by L·tilt²/2 ~ 1.4e-8 m.
        assert!(
            (d.x - lat * r.cos()).abs() < 1e-6 * lat.abs(),
            "stack {i}: {d:?}"
        );
        assert!(
            (d.y - lat * r.sin()).abs() < 1e-6 * lat.abs(),
            "stack {i}: {d:?}"
        );
        assert!((d.z - 9.4 * e / 3.0).abs() < 2e-8, "stack {i}: {d:?}");
        // And it is the same struct the actuation stage inverts.
        let back = man.geometry().inverse(&[d.x, d.y, d.z]);
        assert!(
            (back[i] - e).abs() < 1e-18 && back.iter().map(|b| b.abs()).sum::<f64>() < e + 1e-17
        );
    }
    // Workspace: full stroke axially is 9.4 × 12.5 µm ≈ 117 µm ([NTU]'s "> 100 µm").
    let span = man.kinematics([m.stroke_m; 3]).z - man.kinematics([0.0; 3]).z;
    assert!((span - 9.4 * 12.5e-6).abs() < 1e-15);
    // Laterally [NTU]'s X_max = Y_max = 650 µm: stacks at 330° and 210° pushed apart reach
    // 2/√3·D·L/r ≈ 383 µm along x (a corner of the hexagon); a ⌀650 µm disc fits in every
    // direction.
    let mut ext = [n; 3];
    ext[2] = m.stroke_m;
    ext[1] = 0.0;
    let d = man.kinematics(ext);
    assert!(d.x < -380e-6 && d.x > -386e-6, "{}", d.x);
    assert!((2.0 * man.geometry().lateral_reach_m() - 650e-6).abs() < 2e-6);
}

#[test]
fn neutral_commands_keep_the_tip_on_the_null_tip_with_every_effect_on() {
    let mut inst = Instrument::new(&SimConfig::default()).unwrap();
    for k in 0..500 {
        let (_, t) = inst.sample(k);
        assert_eq!(t.tip_pos_m, t.null_tip_pos_m, "seq {k}");
        inst.apply(&cmd([50.0; 3]));
    }
    // Non-finite voltages are taken as neutral.
    inst.apply(&cmd([f64::NAN, f64::INFINITY, f64::NEG_INFINITY]));
    for k in 500..600 {
        let (_, t) = inst.sample(k);
        assert_eq!(t.tip_pos_m, t.null_tip_pos_m, "seq {k}");
    }
}

#[test]
fn out_of_range_voltages_hit_the_rails_and_the_stops() {
    let cfg = SimConfig::default();
    let s = cfg.manipulator.stroke_m;
    let mut inst = Instrument::new(&cfg).unwrap();
    inst.sample(0);
    inst.apply(&cmd([-50.0, 1e6, 100.0]));
    inst.fast_forward(4000);
    let m = inst.manipulator();
    assert_eq!(m.held_drive_v(), [0.0, 100.0, 100.0]);
    let e = m.extension_m();
    // 2 s after the step: creep (1 % per decade, τ up to 10 s) still owes < 1.5 % of it.
    assert!(e[0] >= 0.0 && e[0] < 0.015 * s, "{e:?}");
    assert!(e[1] <= s && e[1] > 0.985 * s, "{e:?}");
    assert_eq!(e[1], e[2]);
}

#[test]
fn open_loop_drive_overrides_commands_and_is_what_the_stacks_get() {
    let mut cfg = SimConfig {
        manipulator: ideal(),
        ..SimConfig::default()
    };
    cfg.drive.enabled = true;
    let mut inst = Instrument::new(&cfg).unwrap();
    let mut prev = None;
    let mut spread = 0.0_f64;
    for k in 0..4000 {
        let (_, t) = inst.sample(k);
        if let Some(c) = prev {
            let c: CommandSample = c;
            assert_eq!(c.header.seq, k - 1);
            let want = c.piezo_v.map(|v| lin(&cfg.manipulator, v));
            assert_eq!(t.piezo_ext_m, want, "seq {k}");
        }
        let c = inst.open_loop_command(k).unwrap();
        for v in c.piezo_v {
            assert!((v - 50.0).abs() <= cfg.drive.amplitude_v + 1e-9);
            spread = spread.max((v - 50.0).abs());
        }
        inst.apply(&cmd([0.0; 3])); // ignored
        prev = Some(c);
    }
    assert!(spread > 0.3 * cfg.drive.amplitude_v, "{spread}");
    assert!(Instrument::new(&SimConfig::default())
        .unwrap()
        .open_loop_command(3)
        .is_none());
}

fn driven_run(cfg: &SimConfig, n: u64) -> Vec<[f64; 3]> {
    let mut inst = Instrument::new(cfg).unwrap();
    (0..n).map(|k| inst.sample(k).1.piezo_ext_m).collect()
}

#[test]
fn same_config_same_physics_bit_for_bit() {
    let mut cfg = SimConfig::default();
    cfg.drive.enabled = true;
    let a = driven_run(&cfg, 6000);
    assert_eq!(a, driven_run(&cfg, 6000));
    let mut other = cfg.clone();
    other.drive.seed = 2;
    assert_ne!(a, driven_run(&other, 6000));

    // Closed loop with commands between samples, latency pending across samples.
    let mut c = SimConfig::default();
    c.manipulator.lockstep_latency_s = 7e-4;
    let run = |c: &SimConfig| {
        let mut inst = Instrument::new(c).unwrap();
        (0..3000)
            .map(|k| {
                let (raw, t) = inst.sample(k);
                let v = 50.0 + 30.0 * (k as f64 * 0.05).sin() + raw.accel_v[0];
                inst.apply(&cmd([v, 100.0 - v, 60.0]));
                t
            })
            .collect::<Vec<_>>()
    };
    assert!(run(&c) == run(&c));
}

#[test]
fn fast_forward_equals_sampling_with_pending_commands_and_drive() {
    let mut c = SimConfig::default();
    c.manipulator.lockstep_latency_s = 1.2e-3; // acts 2.4 samples later
    for k in [1u64, 2, 3, 50, 4000] {
        let mut a = Instrument::new(&c).unwrap();
        a.sample(0);
        a.apply(&cmd([90.0, 10.0, 64.0]));
        let mut last = None;
        for s in 1..=k {
            last = Some(a.sample(s));
        }
        let mut b = Instrument::new(&c).unwrap();
        b.sample(0);
        b.apply(&cmd([90.0, 10.0, 64.0]));
        b.fast_forward(k);
        assert!(Some(b.sample(k)) == last, "k {k}");
    }
    let mut d = SimConfig::default();
    d.drive.enabled = true;
    let mut a = Instrument::new(&d).unwrap();
    let mut b = Instrument::new(&d).unwrap();
    let last = (0..=3000).map(|s| a.sample(s)).last();
    b.fast_forward(3000);
    assert!(Some(b.sample(3000)) == last);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// Whatever arrives — NaN, ±∞, huge voltages, arrival stamps anywhere — the stacks stay on
    /// their rails and stops and nothing becomes non-finite.
    #[test]
    fn any_voltages_and_stamps_stay_physical(
        volts in prop::collection::vec(prop::array::uniform3(prop::num::f64::ANY), 1..60),
        stamps in prop::collection::vec(prop::num::f64::ANY, 1..60),
        realtime in any::<bool>(),
    ) {
        let cfg = SimConfig::default();
        let m = &cfg.manipulator;
        let mut inst = Instrument::new(&cfg).unwrap();
        for (k, v) in volts.iter().enumerate() {
            let (_, t) = inst.sample(k as u64);
            for e in t.piezo_ext_m {
                prop_assert!((0.0..=m.stroke_m).contains(&e));
            }
            for x in t.tip_pos_m {
                prop_assert!(x.is_finite());
            }
            for s in inst.manipulator().stack_states() {
                prop_assert!((m.amplifier.min_v..=m.amplifier.max_v).contains(&s.stack_v));
                prop_assert!(s.vel_mps.is_finite() && s.rate_v_per_s.is_finite());
            }
            let c = cmd(*v);
            if realtime {
                let stamp = stamps[k % stamps.len()];
                inst.apply_at(&c, stamp);
            } else {
                inst.apply(&c);
            }
        }
    }
}

#[test]
fn scenario_file_parses_and_drives_open_loop() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/scenarios/actuator-id.toml"
    );
    let text = std::fs::read_to_string(path).unwrap();
    let table: toml::Table = toml::from_str(&text).unwrap();
    let sim: SimConfig = table["sim"].clone().try_into().unwrap();
    sim.validate().unwrap();
    assert!(sim.drive.enabled);
    assert_eq!(sim.tremor_amp_m, 0.0);
    assert!(sim.manipulator.hysteresis.enabled && sim.manipulator.creep.enabled);
    let inst = Instrument::new(&sim).unwrap();
    assert!(inst.open_loop_command(0).is_some());
}

#[test]
fn nested_config_refuses_unknown_keys_and_names_bad_fields() {
    let e = toml::from_str::<SimConfig>("[manipulator.hysteresis]\nenabld = false\n").unwrap_err();
    assert!(e.to_string().contains("enabld"), "{e}");
    let c: SimConfig = toml::from_str(
        "[manipulator.dynamics]\nnatural_freq_hz = 250.0\n[drive]\nenabled = true\n",
    )
    .unwrap();
    assert_eq!(c.manipulator.dynamics.natural_freq_hz, 250.0);
    assert!(c.manipulator.dynamics.enabled && c.drive.enabled);

    type Edit = fn(&mut SimConfig);
    let cases: &[(Edit, &str)] = &[
        (
            |c| c.manipulator.hysteresis.weights.push(0.1),
            "sim.manipulator.hysteresis.weights",
        ),
        (
            |c| c.manipulator.hysteresis.weights[0] = 0.0,
            "sim.manipulator.hysteresis.weights",
        ),
        (
            |c| c.manipulator.hysteresis.thresholds_v[3] = 60.0,
            "sim.manipulator.hysteresis.thresholds_v",
        ),
        (
            |c| c.manipulator.hysteresis.rate_coefficients_s_per_v[0] = -1.0,
            "sim.manipulator.hysteresis.rate_coefficients_s_per_v",
        ),
        (
            |c| c.manipulator.hysteresis.deadzone_weights = vec![1.0, -0.6, -0.6],
            "sim.manipulator.hysteresis.deadzone_weights",
        ),
        (
            |c| c.manipulator.creep.fractions = vec![0.5, 0.5, 0.5],
            "sim.manipulator.creep.fractions",
        ),
        (
            |c| c.manipulator.creep.time_constants_s[1] = 0.0,
            "sim.manipulator.creep.time_constants_s",
        ),
        (
            |c| c.manipulator.dynamics.natural_freq_hz = f64::NAN,
            "sim.manipulator.dynamics.natural_freq_hz",
        ),
        (
            |c| c.manipulator.delay.delay_s = -1e-4,
            "sim.manipulator.delay.delay_s",
        ),
        (
            |c| c.manipulator.substeps_per_sample = 4,
            "sim.manipulator.substeps_per_sample",
        ),
        (
            |c| c.manipulator.lockstep_latency_s = 1.0,
            "sim.manipulator.lockstep_latency_s",
        ),
        (
            |c| c.manipulator.actuator_angles_deg = [0.0, 90.0, 180.0],
            "sim.manipulator.actuator_angles_deg",
        ),
        (|c| c.drive.amplitude_v = 60.0, "sim.drive.amplitude_v"),
        (|c| c.drive.band_hz = [5.0, 1.0], "sim.drive.band_hz"),
        (|c| c.drive.components = 0, "sim.drive.components"),
    ];
    for (edit, field) in cases {
        let mut c = SimConfig::default();
        edit(&mut c);
        let e = c.validate().unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with(&format!("{field}:")), "{field}: {msg}");
        assert!(Instrument::new(&c).is_err());
    }
}

#[test]
fn far_future_or_absurd_stamps_neither_hang_nor_break_determinism() {
    let cfg = SimConfig::default();
    let mut a = Instrument::new(&cfg).unwrap();
    a.sample(0);
    a.apply_at(&cmd([70.0; 3]), 1e300);
    a.apply_at(&cmd([f64::NAN; 3]), f64::NAN);
    let (_, t) = a.sample(u64::MAX);
    assert!(t.piezo_ext_m.iter().all(|e| e.is_finite()));
    // A command due 3 s ahead acts then, whether we step there or jump.
    let mut b = Instrument::new(&cfg).unwrap();
    let mut c = Instrument::new(&cfg).unwrap();
    for i in [&mut b, &mut c] {
        i.sample(0);
        i.apply_at(&cmd([70.0, 30.0, 55.0]), 3.0);
    }
    let last = (1..=8000).map(|k| b.sample(k)).last();
    c.fast_forward(8000);
    assert!(Some(c.sample(8000)) == last);
    assert!(b.manipulator().held_drive_v() == [70.0, 30.0, 55.0]);
}
