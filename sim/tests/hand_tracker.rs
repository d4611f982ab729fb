//! Hand motion (tremor variation, angular tremor, myoclonic jerks, fixture scenarios) and the
//! optical tracker (noise, latency, dropouts).

use std::f64::consts::TAU;

use nalgebra::{UnitQuaternion, Vector3};
use steadytip_contract::CommandSample;
use steadytip_sim::{
    calibration_schedule, period_s, sample_time_s, CalMotion, Instrument, Scenario, SimConfig,
};

fn goertzel_mag(x: &[f64], fs: f64, f: f64) -> f64 {
    let c = 2.0 * (TAU * f / fs).cos();
    let (mut s1, mut s2) = (0.0, 0.0);
    for v in x {
        let s0 = v + c * s1 - s2;
        s2 = s1;
        s1 = s0;
    }
    (s1 * s1 + s2 * s2 - c * s1 * s2).max(0.0).sqrt()
}

fn peak_hz(x: &[f64], fs: f64) -> f64 {
    let (mut best_f, mut best) = (0.0, 0.0);
    let mut f = 1.0;
    while f < 40.0 {
        let m = goertzel_mag(x, fs, f);
        if m > best {
            (best_f, best) = (f, m);
        }
        f += 0.05;
    }
    best_f
}

#[test]
fn angular_tremor_is_in_the_tremor_band_and_frequency_wanders_per_axis() {
    let mut cfg = SimConfig {
        orientation_wander_rad: 0.0,
        tilt_deg: 0.0,
        ..SimConfig::default()
    };
    cfg.jerks.enabled = false;
    let inst = Instrument::new(&cfg).unwrap();
    let fs = 1.0 / period_s();
    let n = (20.0 * fs) as usize;
    let poses: Vec<_> = (0..n)
        .map(|k| inst.hand_pose(sample_time_s(k as u64)))
        .collect();
    let (lo, hi) = (
        cfg.tremor_freq_hz - cfg.tremor_freq_spread_hz - 0.05,
        cfg.tremor_freq_hz + cfg.tremor_freq_spread_hz + 0.05,
    );
    for axis in 0..3 {
        let ang: Vec<f64> = poses
            .iter()
            .map(|p| p.orientation.scaled_axis()[axis])
            .collect();
        let rms = (ang.iter().map(|a| a * a).sum::<f64>() / n as f64).sqrt();
        assert!(
            (rms / cfg.angular_tremor_rad - 1.0).abs() < 0.2,
            "axis {axis}: {rms}"
        );
        let f = peak_hz(&ang, fs);
        assert!((lo..=hi).contains(&f), "angular axis {axis}: peak {f} Hz");
    }
    // Instantaneous frequency from zero crossings in 2 s windows: it stays in the configured
    // band, varies over time, and differs between axes (each axis has its own wander).
    let mut per_axis = Vec::new();
    for axis in 0..3 {
        let x: Vec<f64> = poses.iter().map(|p| p.tremor_m[axis]).collect();
        let w = (2.0 * fs) as usize;
        let freqs: Vec<f64> = x
            .chunks(w)
            .map(|c| {
                c.windows(2)
                    .filter(|p| (p[0] < 0.0) != (p[1] < 0.0))
                    .count() as f64
                    / 4.0
            })
            .collect();
        for f in &freqs {
            // ±0.5 Hz: one crossing more or less in a 2 s window is ±0.25 Hz.
            assert!((lo - 0.5..=hi + 0.5).contains(f), "axis {axis}: {f} Hz");
        }
        let spread = freqs.iter().cloned().fold(f64::MIN, f64::max)
            - freqs.iter().cloned().fold(f64::MAX, f64::min);
        assert!(
            spread >= 0.5,
            "axis {axis}: frequency does not wander ({freqs:?})"
        );
        per_axis.push(freqs);
    }
    assert!(per_axis[0] != per_axis[1] && per_axis[1] != per_axis[2]);
}

#[test]
fn myoclonic_jerks_are_poisson_short_and_over_100_um() {
    let cfg = SimConfig::default();
    let j = cfg.jerks.clone();
    let inst = Instrument::new(&cfg).unwrap();
    let duration_s = 300.0;
    let n = (duration_s / period_s()) as u64;
    let (mut episodes, mut start, mut peak) = (Vec::new(), None, 0.0f64);
    for k in 0..n {
        let p = inst.hand_pose(sample_time_s(k));
        let a = p.jerk_m.norm();
        match (a > 0.0, start) {
            (true, None) => {
                start = Some(k);
                peak = a;
            }
            (true, Some(_)) => peak = peak.max(a),
            (false, Some(s)) => {
                episodes.push((s, k, peak));
                start = None;
            }
            (false, None) => {}
        }
        // Jerks are part of the truth's involuntary motion, on top of the tremor.
        if k % 997 == 0 {
            let truth_tremor = p.null_tip_pos_m - p.intent_pos_m - p.drift_m;
            assert!((truth_tremor - p.tremor_m - p.jerk_m).norm() < 1e-15);
        }
    }
    let expected = j.rate_per_s * duration_s;
    // Poisson count: ±4σ around the mean.
    let tol = 4.0 * expected.sqrt();
    let count = episodes.len() as f64;
    assert!(
        (count - expected).abs() < tol,
        "{count} jerks, expected {expected}"
    );
    let max_len = (j.duration_s / period_s()).ceil() as u64 + 1;
    let mut checked = 0;
    for (s, e, peak) in episodes {
        if e - s > max_len {
            continue; // two overlapping jerks
        }
        checked += 1;
        // Sampling the sin⁴ peak at 2 kHz loses < 10⁻⁴ of it.
        assert!(peak > 100e-6 && peak >= 0.999 * j.amp_min_m, "peak {peak}");
        assert!(peak <= j.amp_max_m * (1.0 + 1e-12));
    }
    assert!(checked as f64 > 0.8 * count);
}

#[test]
fn clamped_and_calibration_have_no_hand_motion() {
    let clamped = Instrument::new(&SimConfig {
        scenario: Scenario::Clamped,
        ..SimConfig::default()
    })
    .unwrap();
    let p0 = clamped.hand_pose(0.0);
    for k in (0..200_000u64).step_by(101) {
        let p = clamped.hand_pose(sample_time_s(k));
        assert_eq!(p.null_tip_pos_m, p0.null_tip_pos_m);
        assert_eq!(p.orientation, p0.orientation);
        assert_eq!(p.tremor_m + p.jerk_m + p.drift_m, Vector3::zeros());
    }
    let cfg = SimConfig {
        scenario: Scenario::Calibration,
        ..SimConfig::default()
    };
    let cal = Instrument::new(&cfg).unwrap();
    for seg in calibration_schedule(&cfg.calibration) {
        let t_mid = seg.start_s + 0.5 * seg.duration_s;
        let p = cal.hand_pose(t_mid);
        assert_eq!(p.null_tip_pos_m, Vector3::from(cfg.tip_home_m));
        if let CalMotion::Hold {
            up_axis, up_sign, ..
        } = seg.motion
        {
            // The body axis named up points up, and the pose does not move during the hold.
            let up_body = p.orientation.inverse() * Vector3::z();
            assert!((up_body[up_axis] - up_sign).abs() < 1e-12, "{seg:?}");
            let q_end = cal
                .hand_pose(seg.start_s + seg.duration_s - 1e-3)
                .orientation;
            assert!(q_end.angle_to(&p.orientation) < 1e-12);
        }
        if let CalMotion::Sweep { tilt_rad } = seg.motion {
            // The tool axis keeps its tilt α from vertical while it rolls.
            let tool = p.orientation * Vector3::z();
            assert!((tool.z.acos() - tilt_rad.abs()).abs() < 1e-9, "{seg:?}");
        }
    }
}

fn quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

#[test]
fn tracker_reports_the_pose_latency_samples_ago() {
    let mut cfg = SimConfig {
        scenario: Scenario::Pointing,
        ..SimConfig::default()
    };
    // A slow amplifier keeps the stacks moving for many samples after each command.
    cfg.manipulator.amplifier.time_constant_s = 0.002;
    cfg.tracker.noise.enabled = false;
    cfg.tracker.latency_samples = 7;
    let mut inst = Instrument::new(&cfg).unwrap();
    let mut truths = Vec::new();
    for k in 0..3000u64 {
        let (r, t) = inst.sample(k);
        truths.push(t);
        let seen = &truths[k.saturating_sub(7) as usize];
        assert_eq!(r.tracker_tip_pos_m, seen.tip_pos_m, "seq {k}");
        assert_eq!(r.tracker_handle_pos_m, seen.handle_pos_m, "seq {k}");
        assert!(quat(r.tracker_handle_quat).angle_to(&quat(seen.handle_quat)) < 1e-12);
        // The manipulator moves, so a stale tip really differs from the current one.
        let v = 50.0 + 40.0 * (k as f64 * 0.01).sin();
        inst.apply(&CommandSample {
            piezo_v: [v, 100.0 - v, v],
            ..CommandSample::default()
        });
    }
}

#[test]
fn tracker_noise_is_ten_micrometres_rms() {
    let mut cfg = SimConfig {
        scenario: Scenario::Clamped,
        ..SimConfig::default()
    };
    cfg.tracker.latency_samples = 0;
    let mut inst = Instrument::new(&cfg).unwrap();
    let n = 20_000;
    let (mut s2, mut count) = (0.0, 0.0);
    for k in 0..n {
        let (r, t) = inst.sample(k);
        for i in 0..3 {
            for e in [
                r.tracker_tip_pos_m[i] - t.tip_pos_m[i],
                r.tracker_handle_pos_m[i] - t.handle_pos_m[i],
            ] {
                s2 += e * e;
                count += 1.0;
            }
        }
    }
    let rms = (s2 / count).sqrt();
    // 120 000 Gaussian draws: the RMS is within ±1 % of σ at > 5σ.
    assert!((rms / cfg.tracker.noise.pos_m - 1.0).abs() < 0.01, "{rms}");
}

#[test]
fn tracker_dropouts_flag_invalid_and_report_nothing() {
    let mut cfg = SimConfig::default();
    let d = &mut cfg.tracker.dropout;
    d.enabled = true;
    d.rate_per_s = 2.0;
    d.duration_min_s = 0.01;
    d.duration_max_s = 0.05;
    let mut inst = Instrument::new(&cfg).unwrap();
    let n = 200_000u64;
    let mut lost = 0u64;
    for k in 0..n {
        let (r, _) = inst.sample(k);
        let vals = r
            .tracker_tip_pos_m
            .iter()
            .chain(&r.tracker_handle_pos_m)
            .chain(&r.tracker_handle_quat);
        if r.tracker_valid == 0 {
            lost += 1;
            assert!(vals.clone().all(|v| v.is_nan()));
        } else {
            assert!(vals.clone().all(|v| v.is_finite()));
        }
    }
    // Covered fraction of a Poisson process of rate λ with mean duration d̄: 1 − e^{−λ·d̄}
    // = 5.8 %; over 100 s (200 dropouts) the count's ±4σ is ±28 %.
    let frac = lost as f64 / n as f64;
    let want = 1.0 - (-2.0f64 * 0.03).exp();
    assert!((frac / want - 1.0).abs() < 0.3, "{frac} vs {want}");
}

#[test]
fn fast_forward_is_exact_with_latency_dropouts_and_commands() {
    let mut cfg = SimConfig {
        scenario: Scenario::Pointing,
        ..SimConfig::default()
    };
    cfg.manipulator.amplifier.time_constant_s = 0.002;
    cfg.tracker.latency_samples = 5;
    cfg.tracker.dropout.enabled = true;
    cfg.tracker.dropout.rate_per_s = 5.0;
    let cmd = CommandSample {
        piezo_v: [90.0, 10.0, 64.0],
        ..CommandSample::default()
    };
    for k in [1u64, 3, 5, 6, 20, 21, 1234, 40_001] {
        let mut a = Instrument::new(&cfg).unwrap();
        a.sample(0);
        a.apply(&cmd);
        let mut last = None;
        for s in 1..=k {
            last = Some(a.sample(s));
        }
        let mut b = Instrument::new(&cfg).unwrap();
        b.sample(0);
        b.apply(&cmd);
        b.fast_forward(k);
        let got = b.sample(k);
        // NaN ≠ NaN: compare the bit patterns.
        let bits = |s: &(
            steadytip_contract::RawSample,
            steadytip_contract::TruthSample,
        )| { format!("{:?}", s) };
        assert_eq!(bits(&got), bits(last.as_ref().unwrap()), "k {k}");
    }
}
