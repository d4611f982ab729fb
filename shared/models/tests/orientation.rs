//! Orientation filter: quaternion algebra, TRIAD, and the Kalman filter on synthetic IMU data
//! whose noise is the filter's own configured noise (so the tolerances follow from it).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use steadytip_models::filters::orientation::{
    dcm_to_quat, orientation_flags as fl, propagate, quat_angle_between, quat_conj,
    quat_from_rotvec, quat_mul, quat_to_dcm, quat_to_rotvec, triad, ImuSample, Quat,
    STANDARD_GRAVITY_MPS2,
};
use steadytip_models::{ModelError, OrientationKf, OrientationKfConfig};

const RATE_HZ: f64 = 100.0;
/// Earth-like field, NWU world: 0.41 horizontal towards north, 0.91 down (inclination 66°).
const MAG_WORLD: [f64; 3] = [0.41, 0.0, -0.91];

fn rotate(q: &Quat, v: &[f64; 3]) -> [f64; 3] {
    let c = quat_to_dcm(q);
    [
        c[0][0] * v[0] + c[0][1] * v[1] + c[0][2] * v[2],
        c[1][0] * v[0] + c[1][1] * v[1] + c[1][2] * v[2],
        c[2][0] * v[0] + c[2][1] * v[1] + c[2][2] * v[2],
    ]
}

/// Measurements of a body with attitude `q` (body → world) turning at `omega` (body frame).
struct Synth {
    rng: ChaCha8Rng,
    cfg: OrientationKfConfig,
    gyro_bias_rad_s: [f64; 3],
}

impl Synth {
    fn new(seed: u64, gyro_bias_rad_s: [f64; 3]) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            cfg: OrientationKfConfig::default(),
            gyro_bias_rad_s,
        }
    }
    fn n(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }
    fn sample(&mut self, t_s: f64, q: &Quat, omega_rad_s: &[f64; 3]) -> ImuSample {
        let qc = quat_conj(q);
        let f_b = rotate(&qc, &[0.0, 0.0, STANDARD_GRAVITY_MPS2]);
        let m_b = rotate(&qc, &MAG_WORLD);
        // Per-sample gyro noise of a white rate noise of density N: N·√fs.
        let sg = self.cfg.gyro_arw_rad_s_sqrt_hz * RATE_HZ.sqrt();
        let sa = self.cfg.accel_noise_mps2;
        let sm = self.cfg.mag_noise;
        let mut s = ImuSample {
            t_s,
            ..Default::default()
        };
        for i in 0..3 {
            s.gyro_rad_s[i] = omega_rad_s[i] + self.gyro_bias_rad_s[i] + sg * self.n();
            s.accel_mps2[i] = f_b[i] + sa * self.n();
            s.mag[i] = m_b[i] + sm * self.n();
        }
        s
    }
}

fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

#[test]
fn quaternion_algebra_round_trips() {
    let q = quat_from_rotvec(&[0.3, -1.1, 2.0]);
    let back = quat_to_rotvec(&q);
    for (a, b) in back.iter().zip([0.3, -1.1, 2.0]) {
        assert!((a - b).abs() < 1e-12, "{back:?}");
    }
    assert!(quat_angle_between(&dcm_to_quat(&quat_to_dcm(&q)), &q) < 1e-12);
    // [NTU]'s propagation: constant rate for 1 s in 100 steps = one rotation by ω·1 s.
    let w = [0.2, 0.5, -0.7];
    let mut p = q;
    for _ in 0..100 {
        p = propagate(&p, &w, 0.01);
    }
    let expected = quat_mul(&q, &quat_from_rotvec(&w));
    assert!(quat_angle_between(&p, &expected) < 1e-12);
    // DCM of a 90° turn about z maps body x to world y.
    let c = quat_to_dcm(&quat_from_rotvec(&[0.0, 0.0, std::f64::consts::FRAC_PI_2]));
    assert!((c[1][0] - 1.0).abs() < 1e-12 && c[0][0].abs() < 1e-12);
}

#[test]
fn triad_recovers_a_known_attitude_exactly() {
    for rv in [
        [0.0, 0.0, 0.0],
        [0.4, -0.2, 2.5],
        [3.0, 0.1, -0.3],
        [-1.2, 1.4, 0.2],
    ] {
        let q = quat_from_rotvec(&rv);
        let qc = quat_conj(&q);
        let f_b = rotate(&qc, &[0.0, 0.0, 9.81]);
        let m_b = rotate(&qc, &MAG_WORLD);
        let c = triad(&f_b, &m_b).unwrap();
        let err = quat_angle_between(&dcm_to_quat(&c), &q);
        assert!(err < 1e-9, "{rv:?}: {err}");
    }
    // Collinear vectors and zeros are refused, not turned into NaN.
    let e = triad(&[0.0, 0.0, 9.81], &[0.0, 0.0, -0.5]).unwrap_err();
    assert!(matches!(e, ModelError::InvalidInput { .. }), "{e}");
    assert!(triad(&[0.0; 3], &[1.0, 0.0, 0.0]).is_err());
    assert!(triad(&[f64::NAN, 0.0, 9.8], &[1.0, 0.0, 0.0]).is_err());
}

#[test]
fn config_is_validated_with_field_names() {
    let cfg = OrientationKfConfig {
        gyro_arw_rad_s_sqrt_hz: -1.0,
        ..Default::default()
    };
    let e = OrientationKf::new(&cfg).unwrap_err().to_string();
    assert!(e.starts_with("orientation.gyro_arw_rad_s_sqrt_hz:"), "{e}");
    let cfg = OrientationKfConfig {
        accel_gate_fraction: 1.5,
        ..Default::default()
    };
    assert!(OrientationKf::new(&cfg).is_err());
}

/// 10 minutes at rest with a gyro bias of 0.02 rad/s (1.1 °/s): integration alone drifts by
/// bias·t (> 600°), the filter must stay within its own uncertainty.
#[test]
fn static_does_not_drift_while_integration_does() {
    let q_true = quat_from_rotvec(&[0.3, -0.2, 1.0]);
    let bias = [0.02, -0.015, 0.01];
    let mut syn = Synth::new(7, bias);
    let mut kf = OrientationKf::new(&OrientationKfConfig::default()).unwrap();
    let mut integrated = None;
    let mut max_err_after_settle = 0.0f64;
    let n = (600.0 * RATE_HZ) as usize;
    let mut last = None;
    for k in 0..n {
        let t = k as f64 / RATE_HZ;
        let s = syn.sample(t, &q_true, &[0.0; 3]);
        let o = kf.step(&s);
        assert_eq!(o.flags, 0, "sample {k}");
        let q_int = match integrated {
            None => o.q,
            Some(q) => propagate(&q, &s.gyro_rad_s, 1.0 / RATE_HZ),
        };
        integrated = Some(q_int);
        if t > 30.0 {
            max_err_after_settle = max_err_after_settle.max(quat_angle_between(&o.q, &q_true));
        }
        last = Some(o);
    }
    let o = last.unwrap();
    // Bound: the filter's own uncertainty. With the magnetometer modelled as 3° of heading
    // disturbance correlated over 30 s the reported heading 1σ stays near 1.4° (tilt far
    // less); the true error must be inside 3σ of that at every sample, and far below it here
    // because the synthetic field is undisturbed.
    let sigma_deg = deg(o.attitude_sigma_rad.iter().cloned().fold(0.0, f64::max));
    println!(
        "static: final 1σ {:?}°, max error after 30 s {}°",
        o.attitude_sigma_rad.map(deg),
        deg(max_err_after_settle)
    );
    assert!(sigma_deg < 2.0, "final attitude 1σ {sigma_deg}°");
    assert!(
        deg(max_err_after_settle) < (3.0 * sigma_deg).min(1.0),
        "max error after 30 s: {}° (1σ {sigma_deg}°)",
        deg(max_err_after_settle)
    );
    let drift = deg(quat_angle_between(&integrated.unwrap(), &q_true));
    assert!(drift > 90.0, "pure integration should drift, got {drift}°");
    for i in 0..3 {
        assert!(
            (o.gyro_bias_rad_s[i] - bias[i]).abs() < 1e-3,
            "bias {:?} vs {bias:?}",
            o.gyro_bias_rad_s
        );
    }
}

/// Rotating at 1 rad/s about a tilted axis for 20 s then holding: the attitude follows within
/// the accelerometer-motion model's tilt uncertainty.
#[test]
fn known_rotation_is_recovered() {
    let mut syn = Synth::new(11, [0.01, 0.0, -0.01]);
    let mut kf = OrientationKf::new(&OrientationKfConfig::default()).unwrap();
    let mut q_true = quat_from_rotvec(&[0.1, 0.2, 0.3]);
    let dt = 1.0 / RATE_HZ;
    let mut max_err = 0.0f64;
    let mut sum_sq = 0.0;
    let mut count = 0;
    for k in 0..(40.0 * RATE_HZ) as usize {
        let t = k as f64 * dt;
        let w = if (5.0..25.0).contains(&t) {
            [0.6, -0.5, 0.62] // |ω| ≈ 1 rad/s
        } else {
            [0.0; 3]
        };
        // Truth moves over the interval ending at this sample with this sample's rate, as the
        // filter assumes.
        if k > 0 {
            q_true = propagate(&q_true, &w, dt);
        }
        let o = kf.step(&syn.sample(t, &q_true, &w));
        if t > 3.0 {
            let e = quat_angle_between(&o.q, &q_true);
            max_err = max_err.max(e);
            sum_sq += e * e;
            count += 1;
        }
    }
    let rms = (sum_sq / count as f64).sqrt();
    let sigma = kf
        .step(&syn.sample(40.0, &q_true, &[0.0; 3]))
        .attitude_sigma_rad;
    let sigma_norm_deg = deg((sigma[0].powi(2) + sigma[1].powi(2) + sigma[2].powi(2)).sqrt());
    println!(
        "rotation: rms {}°, max {}°, final 1σ {:?}°",
        deg(rms),
        deg(max_err),
        sigma.map(deg)
    );
    // 20 s at 1 rad/s = 3.2 turns. The filter weighs the (here exact) gravity and field as if
    // hand motion and room disturbances were present, so it leans on the gyro; its error must
    // stay within its own 3σ, and under 1° (a gyro-only solution with this bias would be off by
    // 0.01 rad/s × 20 s = 11°).
    assert!(deg(rms) < sigma_norm_deg.min(1.0), "rms {}°", deg(rms));
    assert!(
        deg(max_err) < (3.0 * sigma_norm_deg).min(2.0),
        "max {}°",
        deg(max_err)
    );
}

/// NaN gyro / accelerometer / magnetometer samples, a non-increasing stamp and a 60 ms gap:
/// each is flagged, the output stays finite, and the attitude is back within bounds after.
#[test]
fn bad_samples_are_flagged_and_coasted() {
    let q_true = quat_from_rotvec(&[-0.4, 0.3, 2.0]);
    let mut syn = Synth::new(3, [0.0; 3]);
    let mut kf = OrientationKf::new(&OrientationKfConfig::default()).unwrap();
    let mut t = 0.0;
    for _ in 0..3000 {
        kf.step(&syn.sample(t, &q_true, &[0.0; 3]));
        t += 0.01;
    }
    let before = quat_angle_between(&kf.quat(), &q_true);
    let check = |o: steadytip_models::OrientationOutput, bit: u32, what: &str| {
        assert_ne!(o.flags & bit, 0, "{what}: flags {:#x}", o.flags);
        assert!(o.q.iter().all(|v| v.is_finite()), "{what}: {:?}", o.q);
        assert!(
            o.gyro_bias_rad_s.iter().all(|v| v.is_finite()),
            "{what}: {:?}",
            o.gyro_bias_rad_s
        );
    };
    let mut s = syn.sample(t, &q_true, &[0.0; 3]);
    s.gyro_rad_s[1] = f64::NAN;
    check(kf.step(&s), fl::GYRO_INVALID, "NaN gyro");
    t += 0.01;
    let mut s = syn.sample(t, &q_true, &[0.0; 3]);
    s.accel_mps2 = [f64::NAN; 3];
    check(kf.step(&s), fl::ACCEL_REJECTED, "NaN accel");
    t += 0.01;
    let mut s = syn.sample(t, &q_true, &[0.0; 3]);
    s.accel_mps2 = [0.0, 0.0, 40.0]; // impact: 4 g
    check(kf.step(&s), fl::ACCEL_REJECTED, "impact");
    t += 0.01;
    let mut s = syn.sample(t, &q_true, &[0.0; 3]);
    s.mag = [f64::INFINITY, 0.0, 0.0];
    let o = kf.step(&s);
    check(o, fl::MAG_REJECTED, "Inf mag");
    assert_eq!(
        o.flags & fl::ACCEL_REJECTED,
        0,
        "tilt still used without the field"
    );
    // Same stamp again: not propagated.
    let s = syn.sample(t, &q_true, &[0.0; 3]);
    check(kf.step(&s), fl::TIME_INVALID, "repeated stamp");
    let mut s = syn.sample(t, &q_true, &[0.0; 3]);
    s.t_s = f64::NAN;
    check(kf.step(&s), fl::TIME_INVALID, "NaN stamp");
    // 60 ms gap (> max_dt_s = 50 ms).
    t += 0.06;
    check(
        kf.step(&syn.sample(t, &q_true, &[0.0; 3])),
        fl::TIME_GAP,
        "gap",
    );
    let during = quat_angle_between(&kf.quat(), &q_true);
    assert!(
        deg(during) < deg(before) + 0.5,
        "bad samples moved the attitude from {}° to {}°",
        deg(before),
        deg(during)
    );
    for _ in 0..1000 {
        t += 0.01;
        let o = kf.step(&syn.sample(t, &q_true, &[0.0; 3]));
        assert_eq!(o.flags, 0);
    }
    let after = deg(quat_angle_between(&kf.quat(), &q_true));
    assert!(after < 0.5, "after recovery {after}°");
}

/// No usable gravity: uninitialised. Gravity without a field: tilt now, heading unknown
/// (about π of 1σ) until a field arrives, then the heading converges to the truth.
#[test]
fn starts_without_a_field_and_finds_heading_later() {
    let mut kf = OrientationKf::new(&OrientationKfConfig::default()).unwrap();
    let o = kf.step(&ImuSample {
        t_s: 0.0,
        accel_mps2: [f64::NAN; 3],
        ..Default::default()
    });
    assert_ne!(o.flags & fl::UNINITIALISED, 0);
    assert!(!kf.is_initialised());
    let q_true = quat_from_rotvec(&[0.2, -0.1, 1.8]); // heading ≈ 103°
    let mut syn = Synth::new(9, [0.0; 3]);
    let mut s = syn.sample(0.01, &q_true, &[0.0; 3]);
    s.mag = [f64::NAN; 3];
    let o = kf.step(&s);
    assert_eq!(o.flags & fl::UNINITIALISED, 0);
    assert_ne!(o.flags & fl::MAG_REJECTED, 0);
    assert!(o.attitude_sigma_rad.iter().cloned().fold(0.0, f64::max) > 2.0);
    // Tilt is right at once: the body's up vector matches.
    let up = |q: &Quat| rotate(&quat_conj(q), &[0.0, 0.0, 1.0]);
    let (a, b) = (up(&o.q), up(&q_true));
    let cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    assert!(cos.min(1.0).acos().to_degrees() < 2.0);
    let mut o = o;
    for k in 2..6000 {
        o = kf.step(&syn.sample(k as f64 * 0.01, &q_true, &[0.0; 3]));
    }
    let err = deg(quat_angle_between(&o.q, &q_true));
    let sigma = deg(o.attitude_sigma_rad.iter().cloned().fold(0.0, f64::max));
    println!("heading found: error {err}°, 1σ {sigma}°");
    assert!(err < 3.0 * sigma && err < 5.0, "error {err}° (1σ {sigma}°)");
}

/// Raised-cosine envelope of a disturbance from 10 s to 14 s.
fn pass_envelope(t_s: f64) -> f64 {
    let u = (t_s - 10.0) / 4.0;
    if (0.0..=1.0).contains(&u) {
        0.5 * (1.0 - (2.0 * std::f64::consts::PI * u).cos())
    } else {
        0.0
    }
}

/// The filter, trusting its magnetometer as the pipeline's does (3 mrad per 1 s correlation
/// time), on a slowly waving body in the world field `field(t)`: the worst attitude error over
/// 10–16 s and the times flagged `MAG_DISTURBED`.
fn through_a_disturbed_field(gates_open: bool, field: impl Fn(f64) -> [f64; 3]) -> (f64, Vec<f64>) {
    let mut cfg = OrientationKfConfig {
        mag_disturbance_rad: 0.003,
        mag_disturbance_corr_s: 1.0,
        ..OrientationKfConfig::default()
    };
    if gates_open {
        (cfg.mag_gate_fraction, cfg.mag_dip_gate_rad) = (1e9, 1e9);
    }
    let mut syn = Synth::new(5, [0.01, 0.0, -0.01]);
    let mut kf = OrientationKf::new(&cfg).unwrap();
    let mut q_true = quat_from_rotvec(&[0.1, 0.2, 0.3]);
    let dt = 1.0 / RATE_HZ;
    let (mut worst_rad, mut flagged) = (0.0f64, Vec::new());
    for k in 0..(25.0 * RATE_HZ) as usize {
        let t = k as f64 * dt;
        let w = [0.0, 0.0, 0.2 * (0.5 * t).sin()];
        if k > 0 {
            q_true = propagate(&q_true, &w, dt);
        }
        let mut s = syn.sample(t, &q_true, &w);
        let f = field(t);
        let d = rotate(
            &quat_conj(&q_true),
            &[
                f[0] - MAG_WORLD[0],
                f[1] - MAG_WORLD[1],
                f[2] - MAG_WORLD[2],
            ],
        );
        for (m, d) in s.mag.iter_mut().zip(d) {
            *m += d;
        }
        let o = kf.step(&s);
        if (10.0..16.0).contains(&t) {
            worst_rad = worst_rad.max(quat_angle_between(&o.q, &q_true));
        }
        if o.flags & fl::MAG_DISTURBED != 0 {
            flagged.push(t);
        }
    }
    (worst_rad, flagged)
}

/// A steel tool carried past the sensor, 10–14 s: its field (half the Earth's) makes the
/// field 1.33× as large at closest approach and turns north by 44°. The size gate sees it, the
/// heading coasts on the gyro, and the field is used again before and after. (The size-led
/// de-weighting alone already holds the heading here: the gates must not do worse.)
#[test]
fn a_passing_ferrous_tool_is_seen_in_the_fields_size() {
    let field = |t: f64| {
        let e = pass_envelope(t);
        [MAG_WORLD[0], MAG_WORLD[1] + 0.4 * e, MAG_WORLD[2] - 0.3 * e]
    };
    let (worst, flagged) = through_a_disturbed_field(false, field);
    let (worst_open, flagged_open) = through_a_disturbed_field(true, field);
    println!(
        "size-changing pass: worst {:.3}°, gates open {:.3}°; flagged {:.2}–{:.2} s",
        deg(worst),
        deg(worst_open),
        flagged[0],
        flagged[flagged.len() - 1],
    );
    assert!(flagged_open.is_empty());
    // The 7 % size gate opens where the envelope passes ~0.2 and closes where it falls back.
    assert!(flagged.contains(&12.0), "not flagged at closest approach");
    assert!(
        flagged.iter().all(|t| (10.0..14.0).contains(t)),
        "flagged outside the pass: {flagged:?}"
    );
    assert!(
        worst <= worst_open * 1.05 && deg(worst) < 1.0,
        "{}°",
        deg(worst)
    );
}

/// A disturbance that turns the field by up to 30° about north, keeping its size: the
/// size-led de-weighting cannot see it, north turns by up to 53°, and only the dip gate holds
/// the heading: under half the error with the gates opened.
#[test]
fn a_field_turned_at_constant_size_is_seen_in_its_dip() {
    let field = |t: f64| {
        let a = 30f64.to_radians() * pass_envelope(t);
        let (c, s) = (a.cos(), a.sin());
        [MAG_WORLD[0], -MAG_WORLD[2] * s, MAG_WORLD[2] * c]
    };
    let (worst, flagged) = through_a_disturbed_field(false, field);
    let (worst_open, _) = through_a_disturbed_field(true, field);
    println!(
        "dip-changing turn: worst {:.3}°, gates open {:.3}°; flagged {} samples",
        deg(worst),
        deg(worst_open),
        flagged.len()
    );
    assert!(flagged.contains(&12.0), "not flagged at the largest turn");
    assert!(flagged.iter().all(|t| (10.0..14.0).contains(t)));
    assert!(
        worst < 0.5 * worst_open,
        "{}° vs {}°",
        deg(worst),
        deg(worst_open)
    );
}
