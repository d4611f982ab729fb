use super::*;
use crate::hysteresis::Hysteresis;
use proptest::prelude::*;
use std::f64::consts::PI;

const FS: f64 = 2000.0;

fn intent(k: u64, pos: [f64; 3]) -> IntentSample {
    IntentSample {
        header: Header {
            seq: k,
            t_sample_ns: k * 500_000,
            ..Default::default()
        },
        intent_pos_m: pos,
        ..Default::default()
    }
}

fn quat_arr(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion();
    [c.w, c.i, c.j, c.k]
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// A restarted stage resumes from the displacement the stacks still hold: its first
/// commands move from there at most one period's slew, where a fresh controller would
/// send the tip back toward neutral in one jump.
#[test]
fn a_resumed_controller_hands_over_without_a_jump() {
    let cfg = ControllerConfig {
        controller: ControllerKind::None,
        ..Default::default()
    };
    let held = [40e-6, -30e-6, 0.0];
    let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
    let mut c = Controller::new(&cfg).unwrap();
    c.resume_from(held);
    let state = StateSample {
        header: intent(0, [0.0; 3]).header,
        handle_quat: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    let first = c.step(&intent(0, [0.0; 3]), &state);
    for a in 0..3 {
        let moved = (first.tip_offset_m[a] - held[a]).abs();
        assert!(
            moved <= max_step + 1e-12,
            "axis {a} moved {moved} m in one period"
        );
    }
    assert!(
        first.tip_offset_m[0] > 0.0,
        "it starts where the stacks are, not at neutral"
    );
    // The check can fail: without the hand-over the same command is the full jump.
    let fresh = Controller::new(&cfg)
        .unwrap()
        .step(&intent(0, [0.0; 3]), &state);
    assert!((fresh.tip_offset_m[0] - held[0]).abs() > max_step);
    // Garbage is ignored: a non-finite hand-over leaves the controller at neutral.
    let mut g = Controller::new(&cfg).unwrap();
    g.resume_from([f64::NAN, 0.0, 0.0]);
    assert_eq!(
        g.step(&intent(0, [0.0; 3]), &state).tip_offset_m,
        fresh.tip_offset_m
    );
}

/// The slew limit holds on the wall clock too: two commands published 9 µs apart share
/// one period's travel; a period later the budget is full again. Lockstep (`step`) keeps
/// its per-sample limit untouched.
#[test]
fn commands_published_faster_than_the_sample_rate_share_one_periods_travel() {
    let cfg = ControllerConfig {
        controller: ControllerKind::None,
        ..Default::default()
    };
    let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
    let v = cfg.max_slew_m_per_s;
    let state = |k: u64| StateSample {
        header: intent(k, [0.0; 3]).header,
        handle_quat: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    };
    let mut c = Controller::new(&cfg).unwrap();
    c.resume_from([100e-6, 0.0, 0.0]);
    let t = |k: u64| k * 500_000 + 100_000;
    let a = c.step_at(&intent(0, [0.0; 3]), &state(0), t(0)).unwrap();
    let b = c
        .step_at(&intent(1, [0.0; 3]), &state(1), t(0) + 9_000)
        .unwrap();
    let first = 100e-6 - a.tip_offset_m[0];
    let second = a.tip_offset_m[0] - b.tip_offset_m[0];
    assert!((first - max_step).abs() < 1e-12, "{first}");
    assert!(second <= v * 9e-6 + 1e-12, "{second} m in 9 µs");
    let later = c
        .step_at(&intent(2, [0.0; 3]), &state(2), t(0) + 9_000 + 500_000)
        .unwrap();
    let third = b.tip_offset_m[0] - later.tip_offset_m[0];
    assert!((third - max_step).abs() < 1e-9, "a period later: {third}");
    // The same inputs through `step` (lockstep): a period's travel each, as before.
    let mut l = Controller::new(&cfg).unwrap();
    l.resume_from([100e-6, 0.0, 0.0]);
    let la = l.step(&intent(0, [0.0; 3]), &state(0));
    let lb = l.step(&intent(1, [0.0; 3]), &state(1));
    assert!(((la.tip_offset_m[0] - lb.tip_offset_m[0]) - max_step).abs() < 1e-12);
}

/// Closed loop with a one-period actuation delay: the tip at k+1 is the null tip at k+1
/// plus the displacement commanded at k (piezos reproduce `volts` exactly). Returns
/// (tip error RMS, null-tip tremor RMS) over the last second, norms over the 3 axes.
fn simulate(cfg: &ControllerConfig) -> (f64, f64) {
    let mut c = Controller::new(cfg).unwrap();
    let manip = c.manipulator().clone();
    let q = UnitQuaternion::from_euler_angles(0.2, -0.3, 0.5);
    let target = [0.01, 0.02, 0.2];
    let (f, amp) = (10.0, 30e-6);
    let dir = [1.0 / 3f64.sqrt(); 3];
    let mut ext = [0.0; 3];
    let (mut err, mut trem) = (Vec::new(), Vec::new());
    for k in 0..4000u64 {
        let t = k as f64 / FS;
        let w = 2.0 * PI * f;
        let null = [0, 1, 2].map(|i| target[i] + dir[i] * amp * (w * t).sin());
        let null_vel = [0, 1, 2].map(|i| dir[i] * amp * w * (w * t).cos());
        let d_b = manip.forward(&ext);
        let d_w = q * Vector3::from(d_b);
        let tip = [0, 1, 2].map(|i| null[i] + d_w[i]);
        let state = StateSample {
            header: intent(k, target).header,
            tip_pos_m: tip,
            null_tip_pos_m: null,
            null_tip_vel_mps: null_vel,
            handle_quat: quat_arr(&q),
            ..Default::default()
        };
        let cmd = c.step(&intent(k, target), &state);
        assert_eq!(cmd.header.seq, k);
        ext = manip.ext_from_volts(&cmd.piezo_v);
        if k >= 2000 {
            let e = [0, 1, 2].map(|i| tip[i] - target[i]);
            err.push((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
            trem.push(amp * (w * t).sin());
        }
    }
    (rms(&err), rms(&trem))
}

#[test]
fn cancels_tremor_with_one_period_latency() {
    // Tip error at k+1 = null(k+1) − null(k) − v(k)·lead ≈ tremor·[ωT(1 − lead/T)] in
    // phase quadrature plus ½(ωT)² from curvature; the integral term adds O(ki·T) of it.
    let t_s = 1.0 / FS;
    let wt = 2.0 * PI * 10.0 * t_s;
    for lead_s in [0.0, 0.5 * t_s, t_s] {
        let cfg = ControllerConfig {
            lead_s,
            ..Default::default()
        };
        let (e, tremor) = simulate(&cfg);
        let bound = tremor * (wt * (1.0 - lead_s / t_s) + 0.5 * wt * wt) * 1.2 + 1e-9;
        assert!(
            e < bound,
            "lead {lead_s}: err {e} tremor {tremor} bound {bound}"
        );
        assert!(e < 0.05 * tremor);
    }
}

#[test]
fn integral_removes_offset() {
    // The tip is off by a constant the feedforward does not know about (wrong tip offset):
    // the integral must remove it.
    let mut c = Controller::new(&ControllerConfig::default()).unwrap();
    let manip = c.manipulator().clone();
    let bias = [5e-6, -3e-6, 2e-6];
    let mut ext = [0.0; 3];
    let mut e = [0.0; 3];
    let cfg = ControllerConfig::default();
    let n = 8000;
    for k in 0..n {
        let d = manip.forward(&ext);
        let tip = [0, 1, 2].map(|i| bias[i] + d[i]);
        e = tip;
        let state = StateSample {
            tip_pos_m: tip,
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let cmd = c.step(&intent(k, [0.0; 3]), &state);
        ext = manip.ext_from_volts(&cmd.piezo_v);
    }
    // Integral loop with gain ki: the error decays as exp(−ki·t) (ki·T ≪ 1).
    let decay = (-cfg.ki_per_s * n as f64 / FS).exp();
    for (got, b) in e.iter().zip(bias) {
        assert!(
            got.abs() <= 2.0 * b.abs() * decay + 1e-15,
            "{e:?} vs {decay}"
        );
    }
}

fn tracking_state() -> StateSample {
    StateSample {
        tip_pos_m: [0.0; 3],
        null_tip_pos_m: [-20e-6, 0.0, 0.0],
        handle_quat: [1.0, 0.0, 0.0, 0.0],
        ..Default::default()
    }
}

#[test]
fn stale_holds_then_ramps_then_resumes_without_jump() {
    let cfg = ControllerConfig {
        ki_per_s: 0.0,
        ..Default::default()
    };
    let mut c = Controller::new(&cfg).unwrap();
    let mut last = CommandSample::default();
    for k in 0..10 {
        last = c.step(&intent(k, [0.0; 3]), &tracking_state());
    }
    assert!((last.tip_offset_m[0] - 20e-6).abs() < 1e-15);
    assert_eq!(last.header.flags, 0);

    for _ in 0..2 {
        let h = c.on_stale();
        assert_eq!(h.piezo_v, last.piezo_v);
        assert_eq!(h.tip_offset_m, last.tip_offset_m);
        assert_eq!(h.header.seq, 9);
        assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
    }
    let ramp_periods = 100; // 0.05 s at 2 kHz
    let mut prev = last.tip_offset_m[0];
    for j in 1..=ramp_periods {
        let r = c.on_stale();
        assert_eq!(r.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
        assert_eq!(r.header.seq, 9);
        let want = 20e-6 * (1.0 - j as f64 / ramp_periods as f64);
        assert!((r.tip_offset_m[0] - want).abs() < 1e-15, "{j}");
        assert!(r.tip_offset_m[0] <= prev);
        prev = r.tip_offset_m[0];
    }
    let n = c.on_stale();
    assert_eq!(n.tip_offset_m, [0.0; 3]);
    assert_eq!(n.piezo_v, [50.0; 3]);

    // Resume: 20 µm requested, 25 µm per period allowed → one step; with a tighter slew it
    // must take several.
    let cfg = ControllerConfig {
        ki_per_s: 0.0,
        max_slew_m_per_s: 0.004, // 2 µm per period
        ..Default::default()
    };
    let mut c = Controller::new(&cfg).unwrap();
    for _ in 0..200 {
        c.on_stale();
    }
    let r = c.step(&intent(300, [0.0; 3]), &tracking_state());
    assert!((r.tip_offset_m[0] - 2e-6).abs() < 1e-15);
    assert_ne!(r.header.flags & flags::SATURATED, 0);
    assert_eq!(r.header.seq, 300);
}

/// Intent and state of sample `k` (sample time `k` periods) that `predictive` can act on.
fn pair(k: u64) -> (IntentSample, StateSample) {
    let i = intent(k, [0.0; 3]);
    let s = StateSample {
        header: i.header,
        ..tracking_state()
    };
    (i, s)
}

const P: u64 = 500_000;

#[test]
fn an_input_is_acted_on_up_to_two_periods_after_its_sample_time_and_never_after() {
    let mut c = Controller::new(&ControllerConfig::default()).unwrap();
    assert_eq!(c.stale_after_ns(), 2 * P);
    let (i, s) = pair(10);
    let t = i.header.t_sample_ns;
    // Exactly at the deadline: still fresh, and the same command as the lockstep step.
    let mut lockstep = c.clone();
    let cmd = c.step_at(&i, &s, t + 2 * P).expect("fresh at 2 periods");
    assert_eq!(cmd, lockstep.step(&i, &s));
    assert_eq!(cmd.header.flags & flags::STALE_INPUT, 0);
    // One nanosecond over, whichever input is the old one: refused, nothing computed.
    let (i, s) = pair(11);
    let t = i.header.t_sample_ns;
    let before = c.clone();
    assert_eq!(c.step_at(&i, &s, t + 2 * P + 1), None);
    let old_state = pair(8).1;
    assert_eq!(c.step_at(&i, &old_state, t + P), None);
    assert_eq!(c, before, "a refused input leaves the controller as it was");
    // An input an upstream stage flagged stale is refused however young it looks here.
    let mut flagged = i;
    flagged.header.flags |= flags::STALE_INPUT;
    assert_eq!(c.step_at(&flagged, &s, t), None);
    // Just under the deadline: acted on.
    assert!(c.step_at(&i, &s, t + 2 * P - 1).is_some());
}

#[test]
fn a_stall_holds_then_ramps_one_step_per_period_and_fresh_input_resumes_tracking() {
    let cfg = ControllerConfig {
        ki_per_s: 0.0,
        ..Default::default()
    };
    let mut c = Controller::new(&cfg).unwrap();
    assert_eq!(c.tick(0), None, "nothing to hold before the first input");
    assert_eq!(c.next_tick_ns(), None);
    let mut last = CommandSample::default();
    for k in 0..10 {
        let (i, s) = pair(k);
        last = c.step_at(&i, &s, k * P + 100_000).unwrap();
        assert_eq!(c.tick(k * P + 200_000), None, "fresh: no safe-state step");
    }
    let t9 = 9 * P;
    // Sample 10 never comes (a stage upstream is stopped). The deadline of sample 9 is
    // t9 + 2 periods: nothing due at it, the first hold one nanosecond after.
    assert_eq!(c.next_tick_ns(), Some(t9 + 2 * P + 1));
    assert_eq!(c.tick(t9 + 2 * P), None);
    let h = c.tick(t9 + 2 * P + 1).expect("first hold");
    assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
    assert_eq!(h.header.seq, 9);
    assert_eq!(h.piezo_v, last.piezo_v);
    assert_eq!(c.tick(t9 + 3 * P), None, "one step per period");
    assert_eq!(c.next_tick_ns(), Some(t9 + 3 * P + 1));
    let h = c.tick(t9 + 3 * P + 1).unwrap();
    assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
    let r = c.tick(t9 + 4 * P + 1).unwrap();
    assert_eq!(r.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
    // A late wake-up (the caller was stopped 10 periods): the ramp is where the clock
    // says, 11 ramp steps in, not 2.
    let r = c.tick(t9 + 14 * P + 1).unwrap();
    let ramp_periods = 100.0; // 0.05 s at 2 kHz
    let want = 20e-6 * (1.0 - 11.0 / ramp_periods);
    assert!((r.tip_offset_m[0] - want).abs() < 1e-15, "{r:?}");
    // The backlog that a stall leaves in the queues arrives now: every sample of it older
    // than two periods is refused, and the safe state goes on.
    let now = t9 + 14 * P + 2;
    for k in 10..=20 {
        let (i, s) = pair(k);
        assert_eq!(c.step_at(&i, &s, now), None, "sample {k}");
    }
    // A whole second of stall: the ramp is over, the tip at neutral.
    let n = c.tick(t9 + 2000 * P).unwrap();
    assert_eq!(n.tip_offset_m, [0.0; 3]);
    assert_eq!(n.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
    // Fresh input again: tracking resumes at once, and the clock starts over from it.
    let k = 2010;
    let (i, s) = pair(k);
    let cmd = c.step_at(&i, &s, k * P + 50_000).expect("fresh again");
    assert_eq!(cmd.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL), 0);
    assert!((cmd.tip_offset_m[0] - 20e-6).abs() < 1e-15);
    assert_eq!(c.tick(k * P + 2 * P), None);
    assert_eq!(c.next_tick_ns(), Some(k * P + 2 * P + 1));
}

#[test]
fn silence_after_the_end_of_the_run_is_not_a_stall() {
    let mut c = Controller::new(&ControllerConfig::default()).unwrap();
    let (mut i, s) = pair(5);
    i.header.flags |= flags::END_OF_RUN;
    assert!(c.step_at(&i, &s, 5 * P).is_some());
    assert_eq!(c.tick(5 * P + 1_000 * P), None);
    assert_eq!(c.next_tick_ns(), None);
}

#[test]
fn invalid_input_degrades_like_stale() {
    let mut c = Controller::new(&ControllerConfig::default()).unwrap();
    let good = c.step(&intent(0, [0.0; 3]), &tracking_state());
    let mut bad = tracking_state();
    bad.null_tip_vel_mps[2] = f64::NAN;
    let h = c.step(&intent(1, [0.0; 3]), &bad);
    assert_eq!(h.header.seq, 1);
    assert_eq!(h.header.flags, flags::HOLD | flags::INVALID_INPUT);
    assert_eq!(h.piezo_v, good.piezo_v);
    let mut lost = tracking_state();
    lost.header.flags = flags::TRACKER_LOST;
    let h = c.step(&intent(2, [0.0; 3]), &lost);
    assert_ne!(h.header.flags & flags::HOLD, 0);
    let mut zero_q = tracking_state();
    zero_q.handle_quat = [0.0; 4];
    let r = c.step(&intent(3, [0.0; 3]), &zero_q);
    assert_ne!(r.header.flags & flags::RAMP_TO_NEUTRAL, 0);
    // An input a shell's guard refused is never acted on, though its values look fine.
    let mut c = Controller::new(&ControllerConfig::default()).unwrap();
    let good = c.step(&intent(0, [0.0; 3]), &tracking_state());
    let mut refused = intent(1, [30e-6, 0.0, 0.0]);
    refused.header.flags |= flags::CORRUPT_INPUT;
    let h = c.step(&refused, &tracking_state());
    assert_ne!(h.header.flags & flags::HOLD, 0);
    assert_ne!(h.header.flags & flags::CORRUPT_INPUT, 0);
    assert_eq!(h.piezo_v, good.piezo_v);
    let mut refused_state = tracking_state();
    refused_state.header.flags |= flags::CORRUPT_INPUT;
    let h = c.step(&intent(2, [30e-6, 0.0, 0.0]), &refused_state);
    assert_ne!(h.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL), 0);
    assert_ne!(h.header.flags & flags::CORRUPT_INPUT, 0);
}

#[test]
fn rejects_bad_config() {
    let mut cfg = ControllerConfig::default();
    cfg.manipulator.amplification = f64::NAN;
    let e = Controller::new(&cfg).unwrap_err().to_string();
    assert!(e.starts_with("actuation.manipulator.amplification:"), "{e}");
    let cfg = ControllerConfig {
        max_slew_m_per_s: 0.0,
        ..Default::default()
    };
    assert!(cfg.validate().is_err());
}

fn real_stack() -> HysteresisModelFile {
    HysteresisModelFile::from_toml_str(include_str!("../../../../config/actuator.toml")).unwrap()
}

/// A linear "stack" of this instrument: 12.5 µm over 0–100 V, 0 µm at 0 V.
fn linear_stack() -> HysteresisModelFile {
    HysteresisModelFile::from_toml_str(
        "format = 1\nmodel = \"linear\"\nsample_rate_hz = 2000.0\ninput_offset_v = 0.0\n\
         output_offset_um = 0.0\n[play]\nthresholds_v = [0.0]\nweights_um_per_v = [0.125]\n\
         rate_coeffs_um_s_per_v2 = []\nmax_rate_v_per_s = 0.0\n",
    )
    .unwrap()
}

/// Sinusoidal null-tip motion along x on a plant whose tip at k+1 is the null tip plus
/// the displacement commanded at k; returns the tip error RMS over the last second divided
/// by the disturbance RMS.
fn residual_ratio(cfg: &ControllerConfig, f: f64, oracle_tremor: Option<f64>) -> f64 {
    let mut c = Controller::new(cfg).unwrap();
    let manip = c.manipulator().clone();
    let amp = 20e-6;
    let w = 2.0 * PI * f;
    let n_at = |k: u64| amp * (w * k as f64 / FS).sin();
    let mut d = [0.0; 3];
    let (mut err, mut dist) = (Vec::new(), Vec::new());
    for k in 0..6000u64 {
        let t = k as f64 / FS;
        let null = [n_at(k), 0.0, 0.0];
        let tip = [null[0] + d[0], d[1], d[2]];
        let mut i = intent(k, [0.0; 3]);
        if let Some(h) = oracle_tremor {
            i.tremor_m = null;
            i.tremor_pred_m = [amp * (w * (t + h)).sin(), 0.0, 0.0];
            i.freq_hz = [f; 3];
            i.prediction_horizon_ns = (h * 1e9).round() as u64;
        }
        let state = StateSample {
            tip_pos_m: tip,
            tip_vel_mps: [0.0; 3],
            null_tip_pos_m: null,
            null_tip_vel_mps: [amp * w * (w * t).cos(), 0.0, 0.0],
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        let cmd = c.step(&i, &state);
        d = manip.forward(&manip.ext_from_volts(&cmd.piezo_v));
        if k >= 4000 {
            err.push(tip[0]);
            dist.push(null[0]);
        }
    }
    rms(&err) / rms(&dist)
}

/// Complex helpers for the frequency responses below.
fn cmul(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}
fn cdiv(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let n = b.0 * b.0 + b.1 * b.1;
    ((a.0 * b.0 + a.1 * b.1) / n, (a.1 * b.0 - a.0 * b.1) / n)
}
fn cabs(a: (f64, f64)) -> f64 {
    a.0.hypot(a.1)
}

#[test]
fn feedback_integral_matches_the_sensitivity_of_the_loop() {
    // d[k] = d[k−1] + Ki·T·e[k], e[k] = −tip[k], tip[k] = n[k] + d[k−1]:
    // tip = S·n with S(z) = (1 − z⁻¹)/(1 − z⁻¹ + Ki·T·z⁻¹), at z = e^{jωT}.
    let t_s = 1.0 / FS;
    for (ki, f) in [(150.0, 10.0), (300.0, 5.0), (60.0, 12.0)] {
        let cfg = ControllerConfig {
            controller: ControllerKind::Feedback,
            pid: PidConfig {
                kp: 0.0,
                ki_per_s: ki,
                kd_s: 0.0,
            },
            ..Default::default()
        };
        let wt = 2.0 * PI * f * t_s;
        let zi = (wt.cos(), -wt.sin());
        let one_minus = (1.0 - zi.0, -zi.1);
        let s =
            cabs(one_minus) / cabs((one_minus.0 + ki * t_s * zi.0, one_minus.1 + ki * t_s * zi.1));
        let got = residual_ratio(&cfg, f, None);
        assert!(
            (got - s).abs() < 0.03 * s,
            "ki {ki} f {f}: {got} vs |S| {s}"
        );
    }
}

#[test]
fn feedforward_matches_its_frequency_response() {
    // Feedforward only: tip = n + z⁻¹·α·d_ff, d_ff = −(kp_s·v_hp + ∫leaky v_hp),
    // v = jω·n, v_hp = (1 − LP₂(split))·v, ∫leaky = 1/(jω + ω_l): residual
    // |1 − α·e^{−jωT}·HP·(kp_s·jω + jω/(jω + ω_l))| (the low-pass in continuous time: ±10 %).
    // α = 1 is the law alone: it then nearly cancels the hand.
    let t_s = 1.0 / FS;
    for (kp_s, f, alpha) in [
        (0.0, 10.0, 1.0),
        (0.0005, 10.0, 1.0),
        (0.001, 8.0, 1.0),
        (0.001, 10.0, FeedforwardConfig::default().aggressiveness),
    ] {
        let ff = FeedforwardConfig {
            kp_s,
            aggressiveness: alpha,
            ..Default::default()
        };
        let cfg = ControllerConfig {
            controller: ControllerKind::FeedbackFf,
            pid: PidConfig {
                kp: 0.0,
                ki_per_s: 0.0,
                kd_s: 0.0,
            },
            feedforward: ff.clone(),
            ..Default::default()
        };
        let w = 2.0 * PI * f;
        let wc = 2.0 * PI * ff.split_hz;
        let wl = 2.0 * PI * ff.leak_hz;
        let jw = (0.0, w);
        let s2 = cmul(jw, jw);
        // v_hp = v − LP₂(v): the complement of the Butterworth low-pass.
        let lp = cdiv(
            (wc * wc, 0.0),
            (s2.0 + wc * wc, s2.1 + 2f64.sqrt() * wc * w),
        );
        let hp = (1.0 - lp.0, -lp.1);
        // The leaky sum T·Σ leakʲ v[k−j] = T/(1 − leak·z⁻¹) (the discrete form: its half
        // sample of lead matters at this precision).
        let leak = 1.0 - wl * t_s;
        let zi = ((w * t_s).cos(), -(w * t_s).sin());
        let integ = cmul(jw, cdiv((t_s, 0.0), (1.0 - leak * zi.0, -leak * zi.1)));
        let g = cmul(hp, (integ.0, integ.1 + kp_s * w));
        let g = cmul(g, ((w * t_s).cos() * alpha, -(w * t_s).sin() * alpha));
        let want = cabs((1.0 - g.0, -g.1));
        let got = residual_ratio(&cfg, f, None);
        assert!(
            (got - want).abs() < 0.1 * want + 0.005,
            "kp_s {kp_s} f {f} α {alpha}: {got} vs {want}"
        );
        assert!(got < 0.25 + (1.0 - alpha), "α {alpha}: {got}");
    }
}

#[test]
fn ours_cancels_a_predicted_tremor_exactly() {
    // The tremor stage predicts x(t + H) exactly; with the latency set to the plant's one
    // period and no actuator dynamics, the sinusoid through x(t), x(t + H) evaluated at
    // t + T is the tremor at the moment the command acts: no residual but rounding.
    let t_s = 1.0 / FS;
    let cfg = ControllerConfig {
        ki_per_s: 0.0,
        predictive: PredictiveConfig {
            latency_s: t_s,
            natural_freq_hz: 0.0,
            damping_ratio: 0.0,
            amplifier_lag_s: 0.0,
        },
        ..Default::default()
    };
    for (f, h) in [(10.0, 0.002), (8.0, 0.004), (12.0, 0.0005)] {
        let r = residual_ratio(&cfg, f, Some(h));
        assert!(r < 1e-6, "f {f} H {h}: {r}");
    }
    // With the actuator model on, the command is the tremor over the longer horizon,
    // divided by the gain: on this ideal plant, the residual is the model's own phase
    // and gain, |1 − e^{−jωΔ}/|G||, Δ = lag/ω.
    let mut cfg2 = cfg.clone();
    cfg2.predictive.natural_freq_hz = 120.0;
    cfg2.predictive.damping_ratio = 0.2;
    let (g, lag) = cfg2.predictive.response(10.0);
    let want = cabs((1.0 - lag.cos() / g, lag.sin() / g));
    let got = residual_ratio(&cfg2, 10.0, Some(0.002));
    assert!((got - want).abs() < 1e-3 * want, "{got} vs {want}");
}

#[test]
fn none_stays_at_neutral() {
    let cfg = ControllerConfig {
        controller: ControllerKind::None,
        ..Default::default()
    };
    assert!((residual_ratio(&cfg, 10.0, None) - 1.0).abs() < 1e-12);
    let mut c = Controller::with_actuator_model(&cfg, Some(&linear_stack())).unwrap();
    let cmd = c.step(&intent(0, [0.0; 3]), &tracking_state());
    assert_eq!(cmd.piezo_v, [50.0; 3]);
    assert_eq!(cmd.tip_offset_m, [0.0; 3]);
}

#[test]
fn actuator_model_inverts_the_scaled_stack() {
    // A linear model of this instrument's stack gives the linear drive.
    let cfg = ControllerConfig::default();
    let lin = linear_stack();
    let mut a = ActuatorModel::new(&lin, None, &cfg.manipulator, 2000.0).unwrap();
    let manip = Manipulator::new(&cfg.manipulator).unwrap();
    for e in [[0.0; 3], [1e-6, -2e-6, 3e-6], [6.25e-6, -6.25e-6, 0.0]] {
        let v = a.volts(&e);
        let want = manip.volts_from_ext(&e);
        for i in 0..3 {
            assert!((v[i] - want[i]).abs() < 1e-9, "{e:?}: {v:?} vs {want:?}");
        }
    }
    // The real stack (µm/V of a 45 µm, 0–3.6 V actuator) scaled to this stroke: the
    // forward model fed the inverse's drive reproduces the wanted extension.
    let real = real_stack();
    let mut a = ActuatorModel::new(&real, Some([0.0, 3.6]), &cfg.manipulator, 2000.0).unwrap();
    assert!((a.um_per_m * 12.5e-6 - 45.0).abs() < 10.0, "{}", a.um_per_m);
    let mut fwd = Hysteresis::new(&real).unwrap();
    fwd.reset(1.8);
    for k in 0..2000 {
        let t = k as f64 / FS;
        let e = 4e-6 * (2.0 * PI * 3.0 * t).sin() + 1e-6 * (2.0 * PI * 11.0 * t).sin();
        let v = a.volts(&[e, 0.0, 0.0])[0];
        let z = fwd.step(a.u_lo + v * a.u_per_v, 1.0 / FS);
        let back = (z - a.z_neutral_um) / a.um_per_m;
        assert!((back - e).abs() < 1e-12, "k {k}: {back} vs {e}");
    }
}

#[test]
fn controller_names_and_config() {
    let cfg: ControllerConfig =
        toml::from_str("controller = \"feedback_ff\"\n[pid]\nki_per_s = 100.0\n").unwrap();
    assert_eq!(cfg.controller, ControllerKind::FeedbackFf);
    assert!(toml::from_str::<ControllerConfig>("controller = \"pid\"\n").is_err());
    let bad = ControllerConfig {
        pid: PidConfig {
            kp: -1.0,
            ..Default::default()
        },
        ..Default::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .starts_with("actuation.pid.kp:"));
    let bad = ControllerConfig {
        hysteresis_file: Some("x.toml".into()),
        ..Default::default()
    };
    assert!(Controller::new(&bad)
        .unwrap_err()
        .to_string()
        .starts_with("actuation.hysteresis_file:"));
    let bad = ControllerConfig {
        hysteresis_input_range_v: Some([1.0, 1.0]),
        ..Default::default()
    };
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .starts_with("actuation.hysteresis_input_range_v:"));
    for k in ControllerKind::ALL {
        let s = serde_json::to_string(&k).unwrap();
        assert_eq!(s, format!("\"{}\"", k.name()));
    }
}

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -1e-4..1e-4f64,
        2 => 0.15..0.25f64,
        2 => proptest::num::f64::ANY,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(1e300),
    ]
}

fn arr3() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(any_f64())
}

fn quat() -> impl Strategy<Value = [f64; 4]> {
    prop_oneof![
        3 => (-PI..PI, -1.5..1.5f64, -PI..PI).prop_map(|(r, p, y)| {
            quat_arr(&UnitQuaternion::from_euler_angles(r, p, y))
        }),
        1 => prop::array::uniform4(any_f64()),
    ]
}

#[derive(Debug, Clone)]
enum Input {
    Step(Box<(IntentSample, StateSample)>),
    Stale,
}

fn input() -> impl Strategy<Value = Input> {
    let step = (
        arr3(),
        arr3(),
        arr3(),
        arr3(),
        quat(),
        any::<u32>(),
        any::<u64>(),
    )
        .prop_map(|(ip, tp, np, nv, q, fl, seq)| {
            let mut i = intent(seq, ip);
            i.header.flags = fl & 0x1ff;
            let s = StateSample {
                header: i.header,
                tip_pos_m: tp,
                tip_vel_mps: nv,
                null_tip_pos_m: np,
                null_tip_vel_mps: nv,
                null_tip_acc_mps2: ip,
                handle_quat: q,
                ..Default::default()
            };
            i.tremor_m = np;
            i.tremor_pred_m = tp;
            i.freq_hz = [10.0, f64::from(fl % 40), f64::NAN];
            i.prediction_horizon_ns = u64::from(fl % 3) * 1_000_000;
            Input::Step(Box::new((i, s)))
        });
    prop_oneof![4 => step, 1 => Just(Input::Stale)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]
    #[test]
    fn outputs_are_always_safe(
        inputs in prop::collection::vec(input(), 1..60),
        kind in prop::sample::select(ControllerKind::ALL.to_vec()),
        with_model in any::<bool>(),
    ) {
        let cfg = ControllerConfig {
            controller: kind,
            hysteresis_input_range_v: with_model.then_some([0.0, 3.6]),
            ..Default::default()
        };
        let model = with_model.then(real_stack);
        let mut c = Controller::with_actuator_model(&cfg, model.as_ref()).unwrap();
        let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
        let mut prev = [0.0; 3];
        for inp in &inputs {
            let cmd = match inp {
                Input::Step(b) => {
                    let (i, s) = &**b;
                    let cmd = c.step(i, s);
                    prop_assert_eq!(cmd.header.seq, i.header.seq);
                    cmd
                }
                Input::Stale => c.on_stale(),
            };
            prop_assert!(cmd.piezo_v.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v)),
                "{:?}", cmd);
            prop_assert!(c.manipulator().in_workspace(&cmd.tip_offset_m), "{:?}", cmd);
            for i in 0..3 {
                prop_assert!((cmd.tip_offset_m[i] - prev[i]).abs() <= max_step * (1.0 + 1e-9),
                    "slew {:?} → {:?}", prev, cmd.tip_offset_m);
            }
            prev = cmd.tip_offset_m;
        }
    }
}
