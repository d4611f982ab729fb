//! Physics tests of the simulated instrument. Tolerances come from the physics (noise σ, the
//! finite-difference truncation error, the exact lag solution), not from printed outputs.

use std::f64::consts::TAU;

use nalgebra::{UnitQuaternion, Vector3};
use steadytip_contract::{CommandSample, RawSample, TruthSample};
use steadytip_sim::{
    period_s, sample_time_s, second_difference, Instrument, Scenario, SimConfig, G_MPS2,
};

/// An ideal IMU: nominal bias and scale, no error effect except the white noise.
fn ideal_imu(mut cfg: SimConfig) -> SimConfig {
    let imu = &mut cfg.imu;
    imu.bias_scale.enabled = false;
    imu.cross_axis.enabled = false;
    imu.nonlinearity.enabled = false;
    imu.temperature.enabled = false;
    imu.misalignment.enabled = false;
    imu.quantisation.enabled = false;
    imu.mag_iron.enabled = false;
    imu.noise.arw_mps2_per_sqrt_s = 0.0;
    imu.noise.bias_instability_mps2 = 0.0;
    cfg
}

/// A hand that does not move at all: identity orientation, no tremor, jerks or drift; an
/// ideal IMU.
fn still_cfg() -> SimConfig {
    let mut cfg = ideal_imu(SimConfig {
        tremor_amp_m: 0.0,
        angular_tremor_rad: 0.0,
        drift_m: 0.0,
        tilt_deg: 0.0,
        orientation_wander_rad: 0.0,
        ..SimConfig::default()
    });
    cfg.jerks.enabled = false;
    cfg
}

fn noiseless(mut cfg: SimConfig) -> SimConfig {
    cfg = ideal_imu(cfg);
    cfg.imu.noise.enabled = false;
    cfg.tracker.noise.enabled = false;
    cfg
}

/// White accelerometer noise per sample, V.
fn accel_sigma_v(cfg: &SimConfig) -> f64 {
    cfg.imu.noise.vrw_mps2_per_sqrt_hz / period_s().sqrt() / G_MPS2 * cfg.imu.accel_scale_v_per_g
}

fn cmd(v: [f64; 3]) -> CommandSample {
    CommandSample {
        piezo_v: v,
        ..CommandSample::default()
    }
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

fn quat(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

fn run(inst: &mut Instrument, n: u64) -> Vec<(RawSample, TruthSample)> {
    (0..n).map(|k| inst.sample(k)).collect()
}

#[test]
fn sensor_at_rest_reads_one_g_up() {
    let cfg = still_cfg();
    let sigma_v = accel_sigma_v(&cfg);
    assert!(
        (sigma_v * G_MPS2 - 0.0221).abs() < 1e-9,
        "default: 22.1 mm/s² per sample"
    );
    let mut inst = Instrument::new(&cfg).unwrap();
    let n = 4000;
    let out = run(&mut inst, n);
    for ch in 0..6 {
        // Body z is up: the z channels (1 and 3) read bias + 1 g, the others the bias.
        let expect = if ch == 1 || ch == 3 { 3.5 } else { 2.5 };
        let vals: Vec<f64> = out.iter().map(|(r, _)| r.accel_v[ch]).collect();
        let mean = vals.iter().sum::<f64>() / n as f64;
        let sd = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        assert!(
            (mean - expect).abs() < 4.0 * sigma_v / (n as f64).sqrt(),
            "ch {ch}: mean {mean} vs {expect}"
        );
        // Sample std of n Gaussians has relative spread 1/√(2n) ≈ 1.1 %: ±10 % is > 8σ.
        assert!(
            (sd / sigma_v - 1.0).abs() < 0.1,
            "ch {ch}: sd {sd} vs {sigma_v}"
        );
        // A single reading is within 4σ of the expected value with probability 0.99994; with
        // 4000 readings allow the 5.5σ bound for each.
        for v in &vals {
            assert!((v - expect).abs() < 5.5 * sigma_v, "ch {ch}: {v}");
        }
    }
    let (r, _) = inst.sample(n);
    assert!((r.accel_v[1] - 3.5).abs() < 5.5 * sigma_v);
}

#[test]
fn magnetometer_and_temperature_read_the_nominal_model() {
    let cfg = noiseless(still_cfg());
    let mut inst = Instrument::new(&cfg).unwrap();
    let (r, _) = inst.sample(0);
    fn t_handle(inst: &Instrument) -> [f64; 3] {
        let p = inst.hand_pose(0.0).handle_pos_m;
        [p.x, p.y, p.z]
    }
    let inc = 60f64.to_radians();
    let expect = [
        2.5 + 0.01 * 50.0 * inc.cos(),
        2.5,
        2.5 - 0.01 * 50.0 * inc.sin(),
    ];
    for (v, e) in r.mag_v.iter().zip(expect) {
        assert!((v - e).abs() < 1e-12, "{:?}", r.mag_v);
    }
    assert!((r.temp_v - 0.75).abs() < 1e-12);
    assert_eq!(r.tracker_valid, 1);
    // With the hand still, the one-sample tracker latency changes nothing.
    assert_eq!(r.tracker_handle_pos_m, t_handle(&inst));
    assert_eq!(r.header.t_sample_ns, 0);
    assert_eq!(r.header.flags, 0);
}

#[test]
fn second_difference_matches_analytic_sinusoid() {
    let w = TAU * 10.0;
    let f = |t: f64| Vector3::new((w * t).sin(), (w * t + 1.0).cos(), 0.0) * 28e-6;
    for k in 0..200 {
        let t = k as f64 * 1.37e-3;
        let fd = second_difference(f, t, 1e-3);
        let exact = -w * w * f(t);
        assert!(
            (fd - exact).norm() < 1e-3 * w * w * 28e-6,
            "{fd:?} vs {exact:?}"
        );
    }
}

#[test]
fn accelerometer_sees_analytic_tremor_acceleration() {
    // A pure sinusoidal tremor (no frequency or amplitude wander, no rotation): the true
    // acceleration is −ω²·tremor exactly, so the accelerometer must read that through its scale.
    let cfg = noiseless(SimConfig {
        tremor_freq_spread_hz: 0.0,
        tremor_amp_modulation: 0.0,
        tremor_amp_m: 20e-6,
        ..still_cfg()
    });
    let w = TAU * cfg.tremor_freq_hz;
    let peak_acc = w * w * cfg.tremor_amp_m * 2f64.sqrt();
    let mut inst = Instrument::new(&cfg).unwrap();
    for k in 0..2000 {
        let (r, t) = inst.sample(k);
        let acc = -w * w * v3(t.tremor_m);
        // Sensors 1 and 3 sense x on channels 0 and 4, sensor 2 senses y on channel 2; the z
        // channels carry +1 g on top.
        let meas = [
            (r.accel_v[0] - 2.5) * G_MPS2,
            (r.accel_v[2] - 2.5) * G_MPS2,
            (r.accel_v[1] - 3.5) * G_MPS2,
            (r.accel_v[4] - 2.5) * G_MPS2,
        ];
        let exact = [acc.x, acc.y, acc.z, acc.x];
        for (m, e) in meas.iter().zip(exact) {
            assert!((m - e).abs() < 1e-3 * peak_acc, "seq {k}: {m} vs {e}");
        }
    }
}

#[test]
fn rigid_body_sensors_obey_differential_kinematics() {
    // With the handle rotating (angular tremor + wander), the difference between two sensors'
    // specific forces is the rotation-induced term (Ω×Ω× + Ω̇×)·(P_j − P_i) in the body frame.
    let mut cfg = noiseless(SimConfig {
        angular_tremor_rad: 5e-3,
        ..SimConfig::default()
    });
    cfg.jerks.enabled = false;
    let inst = Instrument::new(&cfg).unwrap();
    let h = 1e-4;
    // Body angular rate from the quaternion: Ω = 2·Im(q⁻¹ q̇), by central differences.
    let omega = |t: f64| {
        let q0 = inst.hand_pose(t - h).orientation;
        let q1 = inst.hand_pose(t + h).orientation;
        (q0.inverse() * q1).scaled_axis() / (2.0 * h)
    };
    let mut inst = inst.clone();
    let p = cfg.imu.accel_pos_body_m.map(v3);
    let mut worst: f64 = 0.0;
    let mut scale: f64 = 0.0;
    for k in (0..4000).step_by(7) {
        let t = sample_time_s(k);
        let (r, _) = inst.sample(k);
        let w = omega(t);
        let wdot = (omega(t + 1e-4) - omega(t - 1e-4)) / 2e-4;
        let rot = |d: Vector3<f64>| w.cross(&w.cross(&d)) + wdot.cross(&d);
        // z: sensors 1 (ch 1) and 2 (ch 3); x: sensors 1 (ch 0) and 3 (ch 4).
        let a12z = (r.accel_v[3] - r.accel_v[1]) * G_MPS2;
        let a13x = (r.accel_v[4] - r.accel_v[0]) * G_MPS2;
        let e12z = rot(p[1] - p[0]).z;
        let e13x = rot(p[2] - p[0]).x;
        worst = worst.max((a12z - e12z).abs()).max((a13x - e13x).abs());
        scale = scale.max(e13x.abs()).max(e12z.abs());
    }
    // The tangential term is ~ω²·θ·|P| ≈ 4000·5e-3·0.05 ≈ 1 m/s²: the model must agree to the
    // finite-difference accuracy (≲ 0.1 % of that, plus the ~1e-3 of the Ω estimate).
    assert!(scale > 0.1, "rotation too small to test: {scale}");
    assert!(worst < 5e-3 * scale, "worst {worst} of {scale}");
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Magnitude of the DFT of `x` (sampled at `fs`) at frequency `f`, by the Goertzel recurrence
/// (one multiply-add per sample instead of two trigonometric calls).
fn dft_mag(x: &[f64], fs: f64, f: f64) -> f64 {
    let w = TAU * f / fs;
    let c = 2.0 * w.cos();
    let (mut s1, mut s2) = (0.0, 0.0);
    for v in x {
        let s0 = v + c * s1 - s2;
        s2 = s1;
        s1 = s0;
    }
    (s1 * s1 + s2 * s2 - c * s1 * s2).max(0.0).sqrt()
}

#[test]
fn tremor_rms_and_spectrum_match_config() {
    for seed in [1, 2, 3] {
        // Jerks off: truth tremor carries them too, and they are not periodic.
        let mut cfg = SimConfig {
            seed,
            ..SimConfig::default()
        };
        cfg.jerks.enabled = false;
        let mut inst = Instrument::new(&cfg).unwrap();
        let fs = 1.0 / period_s();
        let n = (20.0 * fs) as u64;
        let out = run(&mut inst, n);
        for axis in 0..3 {
            let x: Vec<f64> = out.iter().map(|(_, t)| t.tremor_m[axis]).collect();
            let r = rms(&x);
            assert!(
                (r / cfg.tremor_amp_m - 1.0).abs() < 0.2,
                "seed {seed} axis {axis}: rms {r}"
            );
            // Spectrum peak over 1–40 Hz in 0.05 Hz bins (the resolution of 20 s).
            let (mut best_f, mut best) = (0.0, 0.0);
            let mut f = 1.0;
            while f < 40.0 {
                let m = dft_mag(&x, fs, f);
                if m > best {
                    (best_f, best) = (f, m);
                }
                f += 0.05;
            }
            let lo = cfg.tremor_freq_hz - cfg.tremor_freq_spread_hz - 0.05;
            let hi = cfg.tremor_freq_hz + cfg.tremor_freq_spread_hz + 0.05;
            assert!(
                (lo..=hi).contains(&best_f),
                "seed {seed} axis {axis}: peak at {best_f} Hz"
            );
        }
    }
}

#[test]
fn truth_decomposition_is_consistent() {
    for scenario in [Scenario::Hold, Scenario::Pointing, Scenario::Circle] {
        let cfg = SimConfig {
            scenario,
            ..SimConfig::default()
        };
        let mut inst = Instrument::new(&cfg).unwrap();
        for k in (0..20_000).step_by(13) {
            let (_, t) = inst.sample(k);
            // Drift is what is left after intent and tremor; its peak is drift_m per axis.
            let drift = v3(t.null_tip_pos_m) - v3(t.intent_pos_m) - v3(t.tremor_m);
            assert!(drift.amax() <= cfg.drift_m * (1.0 + 1e-9), "{drift:?}");
            // Handle marker is the tip offset back along the tool.
            let q = quat(t.handle_quat);
            let handle = v3(t.null_tip_pos_m) - q * v3(cfg.tip_offset_body_m);
            assert!((handle - v3(t.handle_pos_m)).norm() < 1e-12);
            assert!((q.norm() - 1.0).abs() < 1e-12);
            // ~10° tilt plus tiny wander and tremor.
            assert!((q.angle().to_degrees() - 10.0).abs() < 1.0);
        }
    }
}

#[test]
fn scenarios_move_as_described() {
    let circle = Instrument::new(&SimConfig {
        scenario: Scenario::Circle,
        ..SimConfig::default()
    })
    .unwrap();
    let centre = Vector3::new(-100e-6, 0.0, 0.0);
    for k in 0..100 {
        let p = circle.hand_pose(k as f64 * 0.04).intent_pos_m;
        assert!(((p - centre).norm() - 100e-6).abs() < 1e-12);
    }
    // Quarter period (1 s at 0.25 Hz) takes the intent a quarter turn around.
    let p = circle.hand_pose(1.0).intent_pos_m;
    assert!((p - Vector3::new(-100e-6, 100e-6, 0.0)).norm() < 1e-12);

    let pointing = Instrument::new(&SimConfig {
        scenario: Scenario::Pointing,
        ..SimConfig::default()
    })
    .unwrap();
    for seg in 0..50u64 {
        let t0 = seg as f64 * 2.0;
        let a = pointing.hand_pose(t0).intent_pos_m;
        let b = pointing.hand_pose(t0 + 1.5).intent_pos_m;
        let c = pointing.hand_pose(t0 + 1.999).intent_pos_m;
        let len = (b - a).norm();
        let (lo, hi) = if seg == 0 {
            (0.49e-3, 0.51e-3)
        } else {
            (0.7e-3, 1.0e-3)
        };
        assert!((lo..=hi).contains(&len), "seg {seg}: move {len}");
        // Dwell after the move.
        assert!((c - b).norm() < 1e-15);
        // Continuous at the segment boundary.
        let d = pointing.hand_pose(t0 + 2.0 - 1e-9).intent_pos_m;
        let e = pointing.hand_pose(t0 + 2.0).intent_pos_m;
        assert!((d - e).norm() < 1e-12);
    }
}

// The piezo and manipulator physics (lag, hysteresis, creep, resonance, delay, kinematics,
// clamping, neutral) is tested in `tests/piezo.rs`.

/// Drive with a command that depends on the sample, the way a controller would.
fn drive_sequence(inst: &mut Instrument, n: u64) -> Vec<(RawSample, TruthSample)> {
    let mut out = Vec::new();
    for k in 0..n {
        let s = inst.sample(k);
        let v = 50.0 + 30.0 * (k as f64 * 0.05).sin();
        inst.apply(&cmd([v, 100.0 - v, 50.0 + s.0.accel_v[0]]));
        out.push(s);
    }
    out
}

#[test]
fn same_seed_same_output() {
    for scenario in [Scenario::Hold, Scenario::Pointing, Scenario::Circle] {
        let cfg = SimConfig {
            scenario,
            seed: 42,
            ..SimConfig::default()
        };
        let a = drive_sequence(&mut Instrument::new(&cfg).unwrap(), 3000);
        let b = drive_sequence(&mut Instrument::new(&cfg).unwrap(), 3000);
        assert!(a == b, "{scenario:?}: outputs differ");
        let other = SimConfig { seed: 43, ..cfg };
        let c = drive_sequence(&mut Instrument::new(&other).unwrap(), 3000);
        assert!(a != c, "{scenario:?}: seed does not matter");
    }
}

#[test]
fn fast_forward_equals_sampling() {
    let cfg = SimConfig::default();
    for k in [0u64, 1, 2, 7, 1234] {
        // From a fresh instrument.
        let mut a = Instrument::new(&cfg).unwrap();
        let last_a = run(&mut a, k + 1).pop().unwrap();
        let mut b = Instrument::new(&cfg).unwrap();
        b.fast_forward(k);
        assert!(b.sample(k) == last_a, "fresh, k {k}");

        // With a command held from sample 0 on.
        let mut a = Instrument::new(&cfg).unwrap();
        a.sample(0);
        a.apply(&cmd([90.0, 10.0, 64.0]));
        let mut last_a = None;
        for s in 1..=k {
            last_a = Some(a.sample(s));
        }
        let mut b = Instrument::new(&cfg).unwrap();
        b.sample(0);
        b.apply(&cmd([90.0, 10.0, 64.0]));
        b.fast_forward(k);
        if k > 0 {
            assert!(Some(b.sample(k)) == last_a, "commanded, k {k}");
        }
    }
}

#[test]
fn long_fast_forward_stops_early_but_stays_bit_identical() {
    // A slow creep mode (τ = 0.5 s) takes ~10⁵ samples to reach its floating-point fixed point.
    let mut cfg = SimConfig::default();
    cfg.manipulator.creep.time_constants_s = vec![0.05, 0.5];
    cfg.manipulator.creep.fractions = vec![0.02, 0.02];
    let mut a = Instrument::new(&cfg).unwrap();
    let mut b = Instrument::new(&cfg).unwrap();
    a.apply(&cmd([3.0, 97.0, 51.0]));
    b.apply(&cmd([3.0, 97.0, 51.0]));
    let k = 400_000;
    a.fast_forward(k);
    for s in 1..=k {
        b.fast_forward(s);
    }
    assert!(a.sample(k) == b.sample(k));
    // And an absurd seq neither hangs nor panics.
    let (r, t) = a.sample(u64::MAX);
    assert!(r.accel_v.iter().chain(&t.tip_pos_m).all(|v| v.is_finite()));
}

#[test]
fn out_of_order_seq_does_not_panic() {
    let mut inst = Instrument::new(&SimConfig::default()).unwrap();
    inst.sample(10);
    let (r, _) = inst.sample(3);
    assert_eq!(r.header.seq, 3);
    inst.sample(3);
}
