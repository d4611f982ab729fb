//! [NTU]'s accelerometer calibration result ("Sensing results – translation"), reproduced on a
//! simulated calibration run: a six-position linear calibration leaves ≈ 300 mm/s² RMS error,
//! the fitted phenomenological (cross-axis) model ≈ 31 mm/s², against a rated noise of
//! 22.1 mm/s².

use nalgebra::{DMatrix, DVector};
use steadytip_contract::ACCEL_AXES;
use steadytip_sim::{
    calibration_schedule, sample_time_s, CalMotion, Instrument, Scenario, SimConfig, G_MPS2,
};

/// Channel measuring body axis `axis` on a chip other than `chip`.
fn channel_for(axis: usize, chip: usize) -> usize {
    (0..6)
        .find(|&c| c / 2 != chip && ACCEL_AXES[c] == axis)
        .expect("every axis is sensed by two chips")
}

struct Recording {
    /// Per sample: volts of the six channels, reference specific force along each channel's
    /// nominal axis (m/s²), and whether the sample is quasi-static (hold or slow roll).
    v: Vec<[f64; 6]>,
    reference: Vec<[f64; 6]>,
    quasi_static: Vec<bool>,
    /// Sample ranges of the holds with (axis, sign) up.
    holds: Vec<(usize, usize, usize, f64)>,
}

fn record(cfg: &SimConfig) -> Recording {
    let schedule = calibration_schedule(&cfg.calibration);
    let end = schedule.last().map(|s| s.start_s + s.duration_s).unwrap();
    let n = (end / sample_time_s(1)).round() as u64;
    let mut inst = Instrument::new(cfg).unwrap();
    let mut rec = Recording {
        v: Vec::new(),
        reference: Vec::new(),
        quasi_static: Vec::new(),
        holds: Vec::new(),
    };
    for seg in &schedule {
        if let CalMotion::Hold {
            up_axis, up_sign, ..
        } = seg.motion
        {
            let a = (seg.start_s / sample_time_s(1)).ceil() as usize;
            let b = ((seg.start_s + seg.duration_s) / sample_time_s(1)).floor() as usize;
            rec.holds.push((a, b, up_axis, up_sign));
        }
    }
    for k in 0..n {
        let t = sample_time_s(k);
        let (raw, _) = inst.sample(k);
        let f = inst.specific_force_body_mps2(t);
        rec.v.push(raw.accel_v);
        rec.reference
            .push(std::array::from_fn(|c| f[c / 2][ACCEL_AXES[c]]));
        let seg = schedule
            .iter()
            .rev()
            .find(|s| s.start_s <= t)
            .expect("schedule starts at 0");
        rec.quasi_static
            .push(!matches!(seg.motion, CalMotion::Move { .. }));
    }
    rec
}

/// Six-position linear calibration: `SF = (V₊g − V₋g)/2`, `B = (V₊g + V₋g)/2` per channel.
fn linear_calibration(rec: &Recording) -> [(f64, f64); 6] {
    std::array::from_fn(|c| {
        let mean_over = |sign: f64| {
            let (a, b, _, _) = *rec
                .holds
                .iter()
                .find(|h| h.2 == ACCEL_AXES[c] && h.3 == sign)
                .expect("six positions");
            rec.v[a..b].iter().map(|v| v[c]).sum::<f64>() / (b - a) as f64
        };
        let (vp, vm) = (mean_over(1.0), mean_over(-1.0));
        ((vp + vm) / 2.0, (vp - vm) / 2.0)
    })
}

fn rms(x: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for v in x {
        s += v * v;
        n += 1;
    }
    (s / n as f64).sqrt()
}

/// Regressor row of the phenomenological model for a channel:
/// `V = B + c1·u_o + c2·u_o² + d1·u_n + d2·u_n² + (r0 + r1·u_n + r2·u_n²)·u_a`.
fn row(u_o: f64, u_n: f64, u_a: f64) -> [f64; 8] {
    [
        1.0,
        u_o,
        u_o * u_o,
        u_n,
        u_n * u_n,
        u_a,
        u_n * u_a,
        u_n * u_n * u_a,
    ]
}

struct Figures {
    linear_rmse_mps2: f64,
    phenomenological_rmse_mps2: f64,
}

fn calibrate(cfg: &SimConfig) -> Figures {
    let rec = record(cfg);
    let lin = linear_calibration(&rec);
    let a_lin: Vec<[f64; 6]> = rec
        .v
        .iter()
        .map(|v| std::array::from_fn(|c| (v[c] - lin[c].0) / lin[c].1 * G_MPS2))
        .collect();
    let statics: Vec<usize> = (0..rec.v.len()).filter(|&k| rec.quasi_static[k]).collect();
    let linear_rmse_mps2 = rms(statics
        .iter()
        .flat_map(|&k| (0..6).map(move |c| (k, c)))
        .map(|(k, c)| a_lin[k][c] - rec.reference[k][c]));

    // Fit each channel on 20 ms block means of the quasi-static samples; the other axes come
    // from the linearly calibrated channels (as in use), the own axis from the fixture.
    let block = 40;
    let mut errs = Vec::new();
    for c in 0..6 {
        let chip = c / 2;
        let sib = c ^ 1;
        let normal_axis = 3 - ACCEL_AXES[chip * 2] - ACCEL_AXES[chip * 2 + 1];
        let nc = channel_for(normal_axis, chip);
        let mut rows = Vec::new();
        let mut ys = Vec::new();
        for chunk in statics.chunks(block) {
            if chunk.len() < block || chunk[block - 1] - chunk[0] != block - 1 {
                continue;
            }
            let m =
                |f: &dyn Fn(usize) -> f64| chunk.iter().map(|&k| f(k)).sum::<f64>() / block as f64;
            let u_o = m(&|k| a_lin[k][sib] / G_MPS2);
            let u_n = m(&|k| a_lin[k][nc] / G_MPS2);
            let u_a = m(&|k| rec.reference[k][c] / G_MPS2);
            rows.extend_from_slice(&row(u_o, u_n, u_a));
            ys.push(m(&|k| rec.v[k][c]));
        }
        let x = DMatrix::from_row_slice(ys.len(), 8, &rows);
        let p = x
            .svd(true, true)
            .solve(&DVector::from_vec(ys), 1e-12)
            .expect("least squares");
        for &k in &statics {
            let u_o = a_lin[k][sib] / G_MPS2;
            let u_n = a_lin[k][nc] / G_MPS2;
            let bias = p[0] + p[1] * u_o + p[2] * u_o * u_o + p[3] * u_n + p[4] * u_n * u_n;
            let sf = p[5] + p[6] * u_n + p[7] * u_n * u_n;
            errs.push((rec.v[k][c] - bias) / sf * G_MPS2 - rec.reference[k][c]);
        }
    }
    Figures {
        linear_rmse_mps2,
        phenomenological_rmse_mps2: rms(errs.into_iter()),
    }
}

fn calibration_cfg() -> SimConfig {
    SimConfig {
        scenario: Scenario::Calibration,
        ..SimConfig::default()
    }
}

#[test]
fn default_effects_reproduce_the_seed_calibration_figures() {
    for seed in [1, 7] {
        check_seed_figures(seed);
    }
}

fn check_seed_figures(seed: u64) {
    let f = calibrate(&SimConfig {
        seed,
        ..calibration_cfg()
    });
    println!(
        "seed {seed}: six-position linear calibration: {:.1} mm/s² RMSE; phenomenological model: {:.1} mm/s² \
         (seed: 300 and 31 mm/s², rated noise 22.1 mm/s²)",
        f.linear_rmse_mps2 * 1e3,
        f.phenomenological_rmse_mps2 * 1e3
    );
    // ±15 %: the defaults were chosen for [NTU]'s figures; a different seed of the noise
    // moves them by a few percent only (the error is dominated by deterministic effects).
    assert!(
        (f.linear_rmse_mps2 / 0.300 - 1.0).abs() < 0.15,
        "linear {}",
        f.linear_rmse_mps2
    );
    assert!(
        (f.phenomenological_rmse_mps2 / 0.031 - 1.0).abs() < 0.15,
        "phenomenological {}",
        f.phenomenological_rmse_mps2
    );
}

#[test]
fn without_cross_axis_effects_the_linear_calibration_is_near_the_noise() {
    // Cross-axis, misalignment and non-linearity are what a linear model cannot describe; with
    // them off only noise (22.1 mm/s²) and a tiny temperature drift remain.
    let mut cfg = calibration_cfg();
    cfg.imu.cross_axis.enabled = false;
    cfg.imu.misalignment.enabled = false;
    cfg.imu.nonlinearity.enabled = false;
    let f = calibrate(&cfg);
    assert!(f.linear_rmse_mps2 < 0.030, "linear {}", f.linear_rmse_mps2);
    // With the noise also off the linear calibration is exact up to the ADC LSB (76 µV =
    // 0.75 mm/s², uniform error 0.22 mm/s² RMS) and the temperature drift over 100 s.
    cfg.imu.noise.enabled = false;
    cfg.imu.temperature.enabled = false;
    let f = calibrate(&cfg);
    assert!(f.linear_rmse_mps2 < 0.001, "linear {}", f.linear_rmse_mps2);
}
