//! IMU physics: Allan-variance noise recovery, rotation-induced differential accelerations,
//! temperature warm-up, magnetometer iron, and that every error effect is gated by its switch.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use steadytip_contract::{RawSample, TruthSample, ACCEL_AXES};
use steadytip_sim::imu::BIAS_INSTABILITY_FLOOR;
use steadytip_sim::{period_s, sample_time_s, Instrument, Scenario, SimConfig, G_MPS2};

/// Every IMU and tracker effect off (nominal read-out, no noise).
fn all_off(mut cfg: SimConfig) -> SimConfig {
    let i = &mut cfg.imu;
    i.bias_scale.enabled = false;
    i.cross_axis.enabled = false;
    i.nonlinearity.enabled = false;
    i.noise.enabled = false;
    i.temperature.enabled = false;
    i.misalignment.enabled = false;
    i.quantisation.enabled = false;
    i.saturation.enabled = false;
    i.mag_iron.enabled = false;
    i.gyro.enabled = false;
    cfg.tracker.noise.enabled = false;
    cfg.tracker.dropout.enabled = false;
    cfg
}

fn clamped() -> SimConfig {
    all_off(SimConfig {
        scenario: Scenario::Clamped,
        ..SimConfig::default()
    })
}

fn run(cfg: &SimConfig, n: u64) -> Vec<(RawSample, TruthSample)> {
    let mut inst = Instrument::new(cfg).unwrap();
    (0..n).map(|k| inst.sample(k)).collect()
}

/// Overlapping Allan deviation of rate samples `y` (period `t0_s`) at cluster size `m`:
/// `σ²(τ) = Σ (x[k+2m] − 2x[k+m] + x[k])² / (2τ²(N − 2m))`, `x` the running integral.
fn overlapping_adev(y: &[f64], t0_s: f64, m: usize) -> f64 {
    let mut x = Vec::with_capacity(y.len() + 1);
    x.push(0.0);
    let mut acc = 0.0;
    for v in y {
        acc += v * t0_s;
        x.push(acc);
    }
    let n = x.len() - 1;
    let tau = m as f64 * t0_s;
    let terms = n + 1 - 2 * m;
    let s: f64 = (0..terms)
        .map(|k| {
            let d = x[k + 2 * m] - 2.0 * x[k + m] + x[k];
            d * d
        })
        .sum();
    (s / (2.0 * tau * tau * terms as f64)).sqrt()
}

/// Accelerometer channels of a static recording, m/s² about their mean.
fn static_channels(cfg: &SimConfig, n: u64) -> Vec<Vec<f64>> {
    let mut inst = Instrument::new(cfg).unwrap();
    let mut ch: Vec<Vec<f64>> = (0..6).map(|_| Vec::with_capacity(n as usize)).collect();
    for k in 0..n {
        let (r, _) = inst.sample(k);
        for (c, v) in r.accel_v.iter().enumerate() {
            ch[c].push((v - cfg.imu.accel_bias_v) / cfg.imu.accel_scale_v_per_g * G_MPS2);
        }
    }
    ch
}

/// Allan deviation averaged (in variance) over the six independent channels.
fn adev6(ch: &[Vec<f64>], tau_s: f64) -> f64 {
    let m = (tau_s / period_s()).round() as usize;
    let v: f64 = ch
        .iter()
        .map(|y| overlapping_adev(y, period_s(), m).powi(2))
        .sum::<f64>()
        / ch.len() as f64;
    v.sqrt()
}

fn noise_only(vrw: f64, arw: f64, bias: f64) -> SimConfig {
    let mut cfg = clamped();
    let n = &mut cfg.imu.noise;
    n.enabled = true;
    n.vrw_mps2_per_sqrt_hz = vrw;
    n.arw_mps2_per_sqrt_s = arw;
    n.bias_instability_mps2 = bias;
    cfg
}

#[test]
fn allan_deviation_recovers_velocity_random_walk() {
    let d = SimConfig::default().imu.noise;
    let cfg = noise_only(d.vrw_mps2_per_sqrt_hz, 0.0, 0.0);
    let ch = static_channels(&cfg, 40_000);
    // White acceleration: σ(τ) = N/√τ. Six channels × 20 s give ≥ 400 clusters at 50 ms: the
    // estimate's relative spread is a few percent.
    for tau in [0.005, 0.05] {
        let n_est = adev6(&ch, tau) * f64::sqrt(tau);
        let err = n_est / d.vrw_mps2_per_sqrt_hz - 1.0;
        println!(
            "VRW at τ = {tau} s: {n_est:.3e} vs {:.3e} ({:+.1} %)",
            d.vrw_mps2_per_sqrt_hz,
            err * 100.0
        );
        assert!(err.abs() < 0.1, "τ {tau}: {n_est}");
    }
}

#[test]
fn allan_deviation_recovers_acceleration_random_walk() {
    let d = SimConfig::default().imu.noise;
    let cfg = noise_only(0.0, d.arw_mps2_per_sqrt_s, 0.0);
    let ch = static_channels(&cfg, 600_000);
    // Random walk: σ(τ) = K·√(τ/3). τ ≥ 25 blocks keeps the block interpolation negligible;
    // 300 s gives ≥ 300 clusters per channel at 1 s.
    for tau in [0.25, 0.5, 1.0] {
        let k_est = adev6(&ch, tau) / f64::sqrt(tau / 3.0);
        let err = k_est / d.arw_mps2_per_sqrt_s - 1.0;
        println!(
            "ARW at τ = {tau} s: {k_est:.3e} vs {:.3e} ({:+.1} %)",
            d.arw_mps2_per_sqrt_s,
            err * 100.0
        );
        assert!(err.abs() < 0.1, "τ {tau}: {k_est}");
    }
}

#[test]
fn allan_deviation_recovers_bias_instability_floor() {
    let d = SimConfig::default().imu.noise;
    let cfg = noise_only(0.0, 0.0, d.bias_instability_mps2);
    let ch = static_channels(&cfg, 600_000);
    // The floor 0.664·B holds well inside the bank's correlation times (0.3–300 s), i.e. from
    // ~3·τ_min = 1 s on (at 1 s it is still ~5 % low).
    for tau in [2.0, 4.0, 8.0] {
        let b_est = adev6(&ch, tau) / BIAS_INSTABILITY_FLOOR;
        let err = b_est / d.bias_instability_mps2 - 1.0;
        println!(
            "bias instability at τ = {tau} s: {b_est:.3e} vs {:.3e} ({:+.1} %)",
            d.bias_instability_mps2,
            err * 100.0
        );
        assert!(err.abs() < 0.1, "τ {tau}: {b_est}");
    }
}

#[test]
fn default_noise_is_white_at_short_times_and_drifts_at_long_ones() {
    // All three terms together: at 5 ms the white term dominates; the random walk and
    // instability push σ(τ) above the white-only line N/√τ by τ = 2 s.
    let d = SimConfig::default().imu.noise;
    let cfg = noise_only(
        d.vrw_mps2_per_sqrt_hz,
        d.arw_mps2_per_sqrt_s,
        d.bias_instability_mps2,
    );
    let ch = static_channels(&cfg, 200_000);
    let white = |tau: f64| d.vrw_mps2_per_sqrt_hz / tau.sqrt();
    assert!((adev6(&ch, 0.005) / white(0.005) - 1.0).abs() < 0.1);
    let floor = BIAS_INSTABILITY_FLOOR * d.bias_instability_mps2;
    let expect =
        (white(2.0).powi(2) + d.arw_mps2_per_sqrt_s.powi(2) * 2.0 / 3.0 + floor * floor).sqrt();
    let got = adev6(&ch, 2.0);
    assert!((got / expect - 1.0).abs() < 0.15, "{got} vs {expect}");
    assert!(got > 1.5 * white(2.0));
}

#[test]
fn rotation_induced_differential_accelerations_match_truth_pose() {
    // The calibration fixture rotates the instrument through 90° and 180° turns in 2 s: large
    // Ω and Ω̇. With an ideal IMU, A_j − A_i = ([Ω×][Ω×] + [Ω̇×])·(P_j − P_i) ([NTU],
    // "Differential sensing kinematics") with Ω, Ω̇ from finite differences of the truth
    // quaternions sampled at 2 kHz.
    let cfg = all_off(SimConfig {
        scenario: Scenario::Calibration,
        ..SimConfig::default()
    });
    let n = 30_000; // 15 s: +z hold, turn, +x hold, turn, −z hold, turn.
    let out = run(&cfg, n);
    let rates = truth_rates(&out);
    let t0 = period_s();
    let omega = |k: usize| rates[k - 1];
    let p = cfg.imu.accel_pos_body_m.map(Vector3::from);
    let volts_to_mps2 = |v: f64| (v - 2.5) * G_MPS2;
    let (mut worst, mut scale): (f64, f64) = (0.0, 0.0);
    for k in (2..n as usize - 2).step_by(3) {
        let w = omega(k);
        let wdot = (omega(k + 1) - omega(k - 1)) / (2.0 * t0);
        let rot = |d: Vector3<f64>| w.cross(&w.cross(&d)) + wdot.cross(&d);
        let v = out[k].0.accel_v;
        // Sensors 1 and 2 both sense z (channels 1, 3); 1 and 3 both sense x (0, 4); 2 and 3
        // both sense y (2, 5).
        let pairs = [(1, 3, 0, 1, 2), (0, 4, 0, 2, 0), (2, 5, 1, 2, 1)];
        for (ci, cj, si, sj, axis) in pairs {
            let meas = volts_to_mps2(v[cj]) - volts_to_mps2(v[ci]);
            let expect = rot(p[sj] - p[si])[axis];
            worst = worst.max((meas - expect).abs());
            scale = scale.max(expect.abs());
        }
    }
    // Peak angular rate of a 180° minimum-jerk turn in 2 s is 1.875·π/2 ≈ 2.9 rad/s: the
    // rotation terms reach ~0.5 m/s². Finite-difference errors (O(T²) of Ω and Ω̇, and the 1 ms
    // step of the simulator's own second difference) are ≲ 10⁻³ of that.
    assert!(scale > 0.2, "rotation too small to test: {scale}");
    assert!(worst < 2e-3 * scale, "worst {worst} of {scale}");
}

#[test]
fn temperature_warms_up_exponentially_and_drives_the_bias() {
    let mut cfg = clamped();
    cfg.tilt_deg = 0.0;
    let t = &mut cfg.imu.temperature;
    t.enabled = true;
    // One hour of warm-up per simulated second.
    t.time_scale = 3600.0;
    t.warmup_tau_s = 3600.0;
    let tc = cfg.imu.temperature.clone();
    let mut inst = Instrument::new(&cfg).unwrap();
    for (seq, frac) in [
        (0u64, 0.0),
        (2000, 1.0 - (-1.0f64).exp()),
        (10_000, 1.0 - (-5.0f64).exp()),
    ] {
        let (r, _) = inst.sample(seq);
        let want = tc.ambient_c + tc.warmup_rise_c * frac;
        let got = (r.temp_v - cfg.imu.temp_offset_v) / cfg.imu.temp_scale_v_per_c;
        assert!((got - want).abs() < 1e-9, "seq {seq}: {got} vs {want}");
        // Channel 0 senses body x (horizontal): bias + tempco·ΔT, scale irrelevant at 0 g.
        let d_t = want - tc.reference_c;
        let v0 = cfg.imu.accel_bias_v + tc.bias_tempco_v_per_c[0] * d_t;
        assert!(
            (r.accel_v[0] - v0).abs() < 1e-9,
            "seq {seq}: {}",
            r.accel_v[0]
        );
        // Channel 1 senses +z at +1 g: the scale factor's tempco shows.
        let v1 = cfg.imu.accel_bias_v
            + tc.bias_tempco_v_per_c[1] * d_t
            + cfg.imu.accel_scale_v_per_g * (1.0 + tc.scale_tempco_per_c[1] * d_t);
        assert!(
            (r.accel_v[1] - v1).abs() < 1e-9,
            "seq {seq}: {}",
            r.accel_v[1]
        );
    }
}

#[test]
fn magnetometer_sees_earth_field_through_hard_and_soft_iron() {
    let mut cfg = clamped();
    cfg.imu.mag_iron.enabled = true;
    let m = cfg.imu.mag_iron.clone();
    let (r, t) = run(&cfg, 1).pop().unwrap();
    let h = t.handle_quat;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(h[0], h[1], h[2], h[3]));
    let inc = cfg.imu.mag_inclination_deg.to_radians();
    let world = cfg.imu.mag_field_ut * Vector3::new(inc.cos(), 0.0, -inc.sin());
    let s = Matrix3::from_fn(|i, j| m.soft_iron[i][j]);
    let want = s * (q.inverse() * world) + Vector3::from(m.hard_iron_ut);
    for j in 0..3 {
        let got = (r.mag_v[j] - cfg.imu.mag_bias_v) / cfg.imu.mag_scale_v_per_ut;
        assert!(
            (got - want[j]).abs() < 1e-9,
            "axis {j}: {got} vs {}",
            want[j]
        );
    }
    // Without iron the field magnitude is the configured one and its dip below the horizontal
    // plane (seen through the known orientation) is the inclination.
    let (r, _) = run(&clamped(), 1).pop().unwrap();
    let b = Vector3::from_fn(|j, _| (r.mag_v[j] - 2.5) / 0.01);
    assert!((b.norm() - cfg.imu.mag_field_ut).abs() < 1e-9);
    let bw = q * b;
    assert!(((-bw.z / bw.norm()).asin() - inc).abs() < 1e-9);
}

/// A ferrous tool passing 0.1–0.3 s: the magnetometer reads the Earth's field before and
/// after, the tool's whole field added at closest approach (0.2 s), half of it a quarter of the
/// way in; the field in the world frame, so it turns with the handle like the Earth's.
#[test]
fn a_passing_ferrous_tool_adds_its_field_only_while_it_passes() {
    let mut cfg = clamped();
    let f = &mut cfg.imu.ferrous_pass;
    (f.enabled, f.start_s, f.duration_s) = (true, 0.1, 0.2);
    let tool = Vector3::from(f.field_ut);
    let out = run(&cfg, 800);
    let clean = run(&clamped(), 800);
    let field = |r: &RawSample| Vector3::from_fn(|j, _| (r.mag_v[j] - 2.5) / 0.01);
    let at = |t_s: f64| (t_s / period_s()).round() as usize;
    for (k, ((r, t), (c, _))) in out.iter().zip(&clean).enumerate() {
        let h = t.handle_quat;
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(h[0], h[1], h[2], h[3]));
        let added_world = q * (field(r) - field(c));
        let want = match sample_time_s(k as u64) {
            t if !(0.1..=0.3).contains(&t) => 0.0,
            _ if k == at(0.2) => 1.0,
            _ if k == at(0.15) || k == at(0.25) => 0.5,
            _ => continue,
        };
        assert!(
            (added_world - want * tool).norm() < 1e-9,
            "sample {k}: {added_world:?} vs {want} × {tool:?}"
        );
    }
}

#[test]
fn quantisation_and_saturation_do_what_an_adc_and_rails_do() {
    let mut cfg = all_off(SimConfig::default());
    cfg.imu.quantisation.enabled = true;
    cfg.imu.quantisation.bits = 8;
    let lsb = 5.0 / 255.0;
    for (r, _) in run(&cfg, 200) {
        for v in r
            .accel_v
            .iter()
            .chain(&r.mag_v)
            .chain(std::iter::once(&r.temp_v))
        {
            let code = v / lsb;
            assert!(
                (code - code.round()).abs() < 1e-9,
                "{v} is not on the 8-bit grid"
            );
        }
    }
    let mut cfg = all_off(SimConfig::default());
    cfg.imu.saturation.enabled = true;
    cfg.imu.saturation.accel_rail_v = [2.4, 2.6];
    let mut clipped = 0;
    for (r, _) in run(&cfg, 200) {
        for v in r.accel_v {
            assert!((2.4..=2.6).contains(&v));
            clipped += usize::from(v == 2.6);
        }
    }
    // The z channels read ≈ +1 g (3.5 V): they sit on the upper rail.
    assert!(clipped >= 2 * 200, "{clipped}");
}

#[test]
fn misalignment_tilts_the_sensing_axes() {
    let mut cfg = all_off(SimConfig::default());
    cfg.imu.misalignment.enabled = true;
    let inst = Instrument::new(&cfg).unwrap();
    for (c, a) in inst.imu().sensing_axes_body().iter().enumerate() {
        let nominal = Vector3::from_fn(|i, _| if i == ACCEL_AXES[c] { 1.0 } else { 0.0 });
        let r = Vector3::from(cfg.imu.misalignment.axis_rotation_rad[c]);
        // Small rotation: the axis moves by r × e (to first order), stays a unit vector.
        assert!(
            ((a - nominal) - r.cross(&nominal)).norm() < 1e-4,
            "channel {c}"
        );
        assert!((a.norm() - 1.0).abs() < 1e-12);
    }
}

type Edit = fn(&mut SimConfig);

/// Each effect: how to switch it on, and parameters that make it unmistakable.
/// Body rate from the truth quaternions, central difference over ±1 sample (O(T²)); entry k
/// is the rate at sample k + 1.
fn truth_rates(out: &[(RawSample, TruthSample)]) -> Vec<Vector3<f64>> {
    let q: Vec<UnitQuaternion<f64>> = out
        .iter()
        .map(|(_, t)| {
            let h = t.handle_quat;
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(h[0], h[1], h[2], h[3]))
        })
        .collect();
    (1..q.len() - 1)
        .map(|k| (q[k - 1].inverse() * q[k + 1]).scaled_axis() / (2.0 * period_s()))
        .collect()
}

#[test]
fn gyro_reads_the_body_rate_with_its_bias_and_noise_and_clips_at_its_range() {
    // Noise- and bias-free through the calibration fixture's fast turns (up to ~2.9 rad/s):
    // the reading is the body rate. The simulator differentiates the pose over ±1 ms, the
    // reference over ±0.5 ms: both O(h²), ≲ 10⁻³ of the rate here.
    let mut cfg = all_off(SimConfig {
        scenario: Scenario::Calibration,
        ..SimConfig::default()
    });
    cfg.imu.gyro = steadytip_sim::imu::GyroConfig {
        enabled: true,
        white_deg_s_per_sqrt_hz: 0.0,
        bias_deg_s: [0.0; 3],
        range_deg_s: 1e4,
    };
    let out = run(&cfg, 30_000);
    let w = truth_rates(&out);
    let (mut worst, mut peak): (f64, f64) = (0.0, 0.0);
    for (k, wt) in w.iter().enumerate() {
        let (raw, _) = &out[k + 1];
        assert_eq!(raw.gyro_valid, 1);
        worst = worst.max((Vector3::from(raw.gyro_rad_s) - wt).norm());
        peak = peak.max(wt.norm());
    }
    assert!(peak > 2.0, "turns too slow to test: {peak} rad/s");
    assert!(worst < 2e-3 * peak, "worst {worst} of {peak} rad/s");

    // Clipped at the range: a reading never leaves ±range, and sits on it during the turns.
    cfg.imu.gyro.range_deg_s = 30.0;
    let r = 30f64.to_radians();
    let out = run(&cfg, 30_000);
    let at_rail = out
        .iter()
        .filter(|(raw, _)| raw.gyro_rad_s.iter().any(|v| v.abs() == r))
        .count();
    assert!(out
        .iter()
        .all(|(raw, _)| raw.gyro_rad_s.iter().all(|v| v.abs() <= r)));
    assert!(at_rail > 100, "{at_rail} samples at the rail");

    // Bias and white noise, on a still hand: mean error = bias within 5σ/√n, error std =
    // σ = density·√(2 kHz) within 3 % (the std of a std estimate is σ/√(2n): 0.5 % here).
    let mut cfg = all_off(SimConfig {
        scenario: Scenario::Clamped,
        ..SimConfig::default()
    });
    cfg.imu.gyro = steadytip_sim::imu::GyroConfig::default();
    let g = cfg.imu.gyro.clone();
    let n = 20_000;
    let out = run(&cfg, n);
    let w = truth_rates(&out);
    let sigma = (g.white_deg_s_per_sqrt_hz / period_s().sqrt()).to_radians();
    assert!(
        (sigma.to_degrees() - 1.41).abs() < 1e-3,
        "default σ {sigma}"
    );
    for axis in 0..3 {
        let e: Vec<f64> = (0..w.len())
            .map(|k| out[k + 1].0.gyro_rad_s[axis] - w[k][axis])
            .collect();
        let m = e.iter().sum::<f64>() / e.len() as f64;
        let sd = (e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / e.len() as f64).sqrt();
        let bias = g.bias_deg_s[axis].to_radians();
        assert!(
            (m - bias).abs() < 5.0 * sigma / (e.len() as f64).sqrt(),
            "{axis}: mean {m} vs {bias}"
        );
        assert!((sd / sigma - 1.0).abs() < 0.03, "{axis}: σ {sd} vs {sigma}");
    }

    // No gyroscope: nothing claimed.
    cfg.imu.gyro.enabled = false;
    assert!(run(&cfg, 10).iter().all(|(raw, _)| raw.gyro_valid == 0));
}

fn effects() -> Vec<(&'static str, Edit, Edit)> {
    vec![
        (
            "bias_scale",
            |c| c.imu.bias_scale.enabled = true,
            |c| c.imu.bias_scale.bias_offset_v = [0.1; 6],
        ),
        (
            "cross_axis",
            |c| c.imu.cross_axis.enabled = true,
            |c| c.imu.cross_axis.normal_v_per_g = [0.1; 6],
        ),
        (
            "nonlinearity",
            |c| c.imu.nonlinearity.enabled = true,
            |c| c.imu.nonlinearity.cubic_per_g2 = [0.05; 6],
        ),
        (
            "noise",
            |c| c.imu.noise.enabled = true,
            |c| c.imu.noise.vrw_mps2_per_sqrt_hz = 1e-2,
        ),
        (
            "temperature",
            |c| c.imu.temperature.enabled = true,
            |c| c.imu.temperature.time_scale = 1e6,
        ),
        (
            "misalignment",
            |c| c.imu.misalignment.enabled = true,
            |c| c.imu.misalignment.axis_rotation_rad = [[0.05; 3]; 6],
        ),
        (
            "quantisation",
            |c| c.imu.quantisation.enabled = true,
            |c| c.imu.quantisation.bits = 4,
        ),
        (
            "saturation",
            |c| c.imu.saturation.enabled = true,
            |c| c.imu.saturation.accel_rail_v = [2.4, 2.6],
        ),
        (
            "mag_iron",
            |c| c.imu.mag_iron.enabled = true,
            |c| c.imu.mag_iron.hard_iron_ut = [10.0; 3],
        ),
        (
            "ferrous_pass",
            |c| c.imu.ferrous_pass.enabled = true,
            |c| (c.imu.ferrous_pass.start_s, c.imu.ferrous_pass.duration_s) = (0.1, 0.2),
        ),
        (
            "gyro",
            |c| c.imu.gyro.enabled = true,
            |c| c.imu.gyro.bias_deg_s = [1.0; 3],
        ),
        (
            "tracker.noise",
            |c| c.tracker.noise.enabled = true,
            |c| c.tracker.noise.pos_m = 1e-4,
        ),
        (
            "tracker.dropout",
            |c| c.tracker.dropout.enabled = true,
            |c| c.tracker.dropout.rate_per_s = 50.0,
        ),
        (
            "jerks",
            |c| c.jerks.enabled = true,
            |c| c.jerks.rate_per_s = 50.0,
        ),
    ]
}

#[test]
fn every_effect_changes_the_output_only_when_enabled() {
    let mut base = all_off(SimConfig::default());
    base.jerks.enabled = false;
    let n = 1000;
    let reference = run(&base, n);
    for (name, enable, perturb) in effects() {
        let mut off = base.clone();
        perturb(&mut off);
        assert!(
            run(&off, n) == reference,
            "{name}: disabled but changed the output"
        );
        let mut on = off.clone();
        enable(&mut on);
        assert!(
            run(&on, n) != reference,
            "{name}: enabled but changed nothing"
        );
    }
    // Tracker latency is a number, not a switch: 0 reports the same sample's pose.
    let mut no_latency = base.clone();
    no_latency.tracker.latency_samples = 0;
    let a = run(&no_latency, n);
    let b = run(&base, n);
    for k in 1..n as usize {
        assert_eq!(b[k].0.tracker_handle_pos_m, a[k - 1].0.tracker_handle_pos_m);
        assert_eq!(b[k].0.tracker_tip_pos_m, a[k - 1].0.tracker_tip_pos_m);
    }
    assert!(a != b);
}

#[test]
fn stateful_noise_survives_fast_forward_and_long_gaps() {
    let cfg = SimConfig::default();
    // Across block boundaries (20 samples) and a 10-minute gap: sampling every seq and
    // fast-forwarding give bit-identical samples.
    for k in [19u64, 20, 21, 39, 40, 1_200_000] {
        let mut a = Instrument::new(&cfg).unwrap();
        for s in 0..k {
            a.fast_forward(s);
        }
        let mut b = Instrument::new(&cfg).unwrap();
        b.fast_forward(k);
        assert!(a.sample(k) == b.sample(k), "k {k}");
    }
    // A gap beyond the stepped range is crossed in one exact transition: finite, and the
    // random walk has the spread K·√t (checked loosely over channels and seeds).
    let mut spread = 0.0;
    let mut count = 0.0;
    for seed in 0..20 {
        let mut c = all_off(SimConfig {
            seed,
            scenario: Scenario::Clamped,
            tilt_deg: 0.0,
            ..SimConfig::default()
        });
        c.imu.noise.enabled = true;
        c.imu.noise.vrw_mps2_per_sqrt_hz = 0.0;
        c.imu.noise.bias_instability_mps2 = 0.0;
        let k = (1u64 << 22) * 20 * 4;
        let (r, _) = Instrument::new(&c).unwrap().sample(k);
        for ch in [0, 2, 4] {
            let a = (r.accel_v[ch] - 2.5) * G_MPS2;
            assert!(a.is_finite());
            spread += a * a;
            count += 1.0;
        }
    }
    let want = c_arw() * sample_time_s((1u64 << 22) * 20 * 4).sqrt();
    let got = (spread / count).sqrt();
    // 60 draws: the RMS of 60 Gaussians is within ±30 % of σ with probability > 0.999.
    assert!((got / want - 1.0).abs() < 0.3, "{got} vs {want}");
}

fn c_arw() -> f64 {
    SimConfig::default().imu.noise.arw_mps2_per_sqrt_s
}
