//! Fitting a calibration from a recorded calibration procedure, using only the recorded
//! voltages: static segments and their gravity directions are found in the data.
//!
//! 1. Block means (20 ms). A rough normalisation (each channel's mid-range and half-range over
//!    the recording, which spans ±1 g on every axis) gives a gravity direction per block.
//! 2. Quasi-static blocks: the direction turns slower than `max_rate_rad_s` and that rate is
//!    steady (|d rate/dt| below `max_rate_change_rad_s2` over ±0.25 s): holds and slow constant
//!    rolls, not the accelerated transitions between them. Contiguous runs of at least
//!    `min_segment_s` are the segments (a change between hold and roll splits them), trimmed by
//!    0.1 s at both ends. A hold is a segment whose direction turns slower than 0.03 rad/s.
//! 3. The six positions: holds within 10° of a body axis, ±. Their gravity direction is taken
//!    as exactly ±that axis (it fixes the body frame). Linear model: `SF = (V₊g − V₋g)/2`,
//!    `B = (V₊g + V₋g)/2` from their mean voltages.
//! 4. Phenomenological model: per-channel least squares on the block means of every segment
//!    (holds and rolls), with `u_o`, `u_n` from the linear model as in use, `u_a` the gravity
//!    direction. The direction of non-axis blocks is unknown: it alternates with the fit (start
//!    from the linear model; each round re-estimates it from the fitted model's output,
//!    averaging the two channels of each axis and normalising to 1 g).
//! 5. Scores: per-sample RMSE of each model's specific force against `g·direction` (interpolated
//!    between block centres) on every static sample, the phenomenological one
//!    leave-one-segment-out (every hold is a segment, rolls are cut into ~2 s segments; each is
//!    scored by a model fitted without it). The linear model is fitted on the six holds only,
//!    so on the roll segments it is scored out of sample.

use nalgebra::Vector3;
use serde::Serialize;
use steadytip_contract::ACCEL_AXES;
use steadytip_models::calibration::{
    axis_channels, cross_inputs, fit_mag, fit_phen_channel, linear_from_six, Calibration,
    LinearCal, MagCal, PhenCal, STANDARD_GRAVITY_MPS2,
};
use steadytip_models::ModelError;

/// One recorded sample: accelerometer volts, magnetometer in nominal µT, temperature °C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcedureSample {
    pub accel_v: [f64; 6],
    pub mag_ut: [f64; 3],
    pub temp_c: f64,
}

/// How to find segments and what to fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub rate_hz: f64,
    /// Samples per block mean.
    pub block: usize,
    pub gravity_mps2: f64,
    /// Fit the phenomenological model too.
    pub phenomenological: bool,
    pub max_rate_rad_s: f64,
    pub max_rate_change_rad_s2: f64,
    pub hold_rate_rad_s: f64,
    pub min_segment_s: f64,
    /// Target length of the roll pieces of leave-one-segment-out, s.
    pub fold_s: f64,
    /// Output rails, V: a sample at or beyond one is not used.
    pub rail_v: [f64; 2],
    /// Rounds of the alternating fit (model ↔ directions of the non-axis segments).
    pub iterations: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            rate_hz: steadytip_contract::RATE_HZ,
            block: 40,
            gravity_mps2: STANDARD_GRAVITY_MPS2,
            phenomenological: true,
            max_rate_rad_s: 1.0,
            max_rate_change_rad_s2: 0.3,
            hold_rate_rad_s: 0.03,
            min_segment_s: 1.0,
            fold_s: 2.0,
            rail_v: [0.05, 4.95],
            iterations: 200,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmentKind {
    Hold,
    Roll,
}

/// A static segment found in the data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segment {
    pub kind: SegmentKind,
    /// Sample range `[start, end)`.
    pub start: usize,
    pub end: usize,
    /// For a hold at one of the six positions: `(axis, ±1)` up.
    pub position: Option<(usize, i8)>,
    /// Mean gravity ("up") direction, body frame.
    pub mean_dir: [f64; 3],
}

/// RMSE figures of one model, m/s².
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Score {
    /// Every static sample, each scored by a model that did not see its segment (linear: the
    /// rolls are out of sample, the holds are its fit).
    pub held_out_rmse_mps2: f64,
    /// Every static sample, model fitted on everything.
    pub in_sample_rmse_mps2: f64,
    pub per_channel_held_out_mps2: [f64; 6],
}

/// What a fit found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitResult {
    pub segments: Vec<Segment>,
    pub static_samples: usize,
    pub linear: LinearCal,
    pub linear_score: Score,
    #[serde(skip)]
    pub phenomenological: Option<PhenCal>,
    pub phenomenological_score: Option<Score>,
    #[serde(skip)]
    pub mag: Option<MagCal>,
    /// Why no magnetometer correction was fitted, if none.
    pub mag_note: Option<String>,
    pub temperature_span_c: f64,
    /// Gravity ("up") direction of every static block: `(first sample, direction)`.
    #[serde(skip)]
    pub reference: Vec<(usize, [f64; 3])>,
}

fn bad(msg: impl Into<String>) -> ModelError {
    ModelError::InvalidData(msg.into())
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// Mean over valid values per axis → unit vector; `None` if an axis has no valid value.
fn direction(vals: &[Option<f64>; 6]) -> Option<Vector3<f64>> {
    let mut u = Vector3::zeros();
    for axis in 0..3 {
        let [a, b] = axis_channels(axis);
        u[axis] = match (vals[a], vals[b]) {
            (Some(x), Some(y)) => 0.5 * (x + y),
            (Some(x), None) | (None, Some(x)) => x,
            _ => return None,
        };
    }
    let n = u.norm();
    (n > 0.0 && n.is_finite()).then(|| u / n)
}

struct Blocks {
    /// Mean volts, `None` for a block with any unusable sample.
    v: Vec<Option<[f64; 6]>>,
    mag: Vec<Option<[f64; 3]>>,
}

fn block_means(s: &[ProcedureSample], opt: &FitOptions) -> Blocks {
    let b = opt.block;
    let nb = s.len() / b;
    let [lo, hi] = opt.rail_v;
    let mut v = Vec::with_capacity(nb);
    let mut mag = Vec::with_capacity(nb);
    for k in 0..nb {
        let chunk = &s[k * b..(k + 1) * b];
        let usable = chunk.iter().all(|x| {
            x.accel_v
                .iter()
                .all(|v| v.is_finite() && *v > lo && *v < hi)
        });
        v.push(usable.then(|| {
            std::array::from_fn(|c| chunk.iter().map(|x| x.accel_v[c]).sum::<f64>() / b as f64)
        }));
        let mag_ok = chunk.iter().all(|x| x.mag_ut.iter().all(|m| m.is_finite()));
        mag.push(mag_ok.then(|| {
            std::array::from_fn(|j| chunk.iter().map(|x| x.mag_ut[j]).sum::<f64>() / b as f64)
        }));
    }
    Blocks { v, mag }
}

fn moving_average(x: &[Option<f64>], half: usize) -> Vec<Option<f64>> {
    (0..x.len())
        .map(|k| {
            let a = k.saturating_sub(half);
            let b = (k + half + 1).min(x.len());
            let w = &x[a..b];
            if w.iter().any(|v| v.is_none()) {
                None
            } else {
                Some(w.iter().map(|v| v.unwrap()).sum::<f64>() / w.len() as f64)
            }
        })
        .collect()
}

/// Segments of quasi-static blocks: `(kind, first block, end block)`.
fn find_segments(
    dirs: &[Option<Vector3<f64>>],
    opt: &FitOptions,
) -> Vec<(SegmentKind, usize, usize)> {
    let nb = dirs.len();
    let dt = opt.block as f64 / opt.rate_hz;
    let rate: Vec<Option<f64>> = (0..nb)
        .map(|k| {
            if k == 0 || k + 1 >= nb {
                return None;
            }
            match (dirs[k - 1], dirs[k + 1]) {
                (Some(a), Some(b)) => Some(angle(&a, &b) / (2.0 * dt)),
                _ => None,
            }
        })
        .collect();
    let rate = moving_average(&rate, 5);
    let w = (0.12 / dt).round().max(1.0) as usize;
    let change: Vec<Option<f64>> = (0..nb)
        .map(|k| {
            if k < w || k + w >= nb {
                return None;
            }
            Some((rate[k + w]? - rate[k - w]?).abs() / (2.0 * w as f64 * dt))
        })
        .collect();
    let w2 = (0.25 / dt).round() as usize;
    let class: Vec<Option<SegmentKind>> = (0..nb)
        .map(|k| {
            let r = rate[k]?;
            let a = k.saturating_sub(w2);
            let b = (k + w2 + 1).min(nb);
            let steady = change[a..b]
                .iter()
                .all(|c| c.is_some_and(|c| c <= opt.max_rate_change_rad_s2));
            if !steady || r > opt.max_rate_rad_s {
                None
            } else if r <= opt.hold_rate_rad_s {
                Some(SegmentKind::Hold)
            } else {
                Some(SegmentKind::Roll)
            }
        })
        .collect();
    let min_blocks = (opt.min_segment_s / dt).ceil() as usize;
    let trim = (0.1 / dt).round() as usize;
    let mut out = Vec::new();
    let mut k = 0;
    while k < nb {
        let Some(kind) = class[k] else {
            k += 1;
            continue;
        };
        let start = k;
        while k < nb && class[k] == Some(kind) {
            k += 1;
        }
        if k - start >= min_blocks + 2 * trim {
            out.push((kind, start + trim, k - trim));
        }
    }
    out
}

/// Direction per sample in `[a, b)`: linear interpolation between block centres, normalised.
fn sample_dirs(
    block_dirs: &[Vector3<f64>],
    first_block: usize,
    block: usize,
    a: usize,
    b: usize,
) -> Vec<Vector3<f64>> {
    let n = block_dirs.len();
    (a..b)
        .map(|s| {
            let x = (s as f64 + 0.5) / block as f64 - 0.5 - first_block as f64;
            let i = (x.floor().max(0.0) as usize).min(n - 1);
            let j = (i + 1).min(n - 1);
            let f = (x - i as f64).clamp(0.0, 1.0);
            let d = block_dirs[i] * (1.0 - f) + block_dirs[j] * f;
            d / d.norm()
        })
        .collect()
}

struct SegData {
    kind: SegmentKind,
    position: Option<(usize, i8)>,
    /// Block range.
    b0: usize,
    b1: usize,
    /// Current gravity direction of each block.
    dirs: Vec<Vector3<f64>>,
}

fn phen_points(
    segs: &[SegData],
    blocks: &Blocks,
    lin: &Calibration,
    c: usize,
    skip: Option<(usize, usize, usize)>,
) -> Vec<(f64, f64, f64, f64)> {
    let mut pts = Vec::new();
    for (si, s) in segs.iter().enumerate() {
        for (j, k) in (s.b0..s.b1).enumerate() {
            if let Some((ss, a, b)) = skip {
                if ss == si && (a..b).contains(&k) {
                    continue;
                }
            }
            let v = blocks.v[k].expect("segments hold usable blocks");
            let l = lin.linear_g(&v, &[true; 6], None);
            let (uo, un) = cross_inputs(&l, c).expect("all valid");
            pts.push((uo, un, s.dirs[j][ACCEL_AXES[c]], v[c]));
        }
    }
    pts
}

fn fit_phen(
    segs: &[SegData],
    blocks: &Blocks,
    lin: &Calibration,
    skip: Option<(usize, usize, usize)>,
) -> Result<PhenCal, ModelError> {
    let mut p = PhenCal::default();
    for c in 0..6 {
        let pts = phen_points(segs, blocks, lin, c, skip);
        let k =
            fit_phen_channel(&pts).map_err(|e| bad(format!("accelerometer channel {c}: {e}")))?;
        p.set_coeffs(c, &k);
    }
    Ok(p)
}

/// Constrains the directions of a roll segment to a rigid roll: a fixed cone (axis `n`,
/// `d·n = cos α`) traversed by an angle that is a smooth (quintic) function of time. Errors of a
/// model that vary with the roll angle cannot hide in the reference this way, as they would
/// in free per-block directions.
fn constrain_roll(dirs: &mut [Vector3<f64>]) {
    let n = dirs.len();
    if n < 12 {
        return;
    }
    let mean = dirs.iter().sum::<Vector3<f64>>() / n as f64;
    let cov = dirs
        .iter()
        .map(|d| (d - mean) * (d - mean).transpose())
        .sum::<nalgebra::Matrix3<f64>>();
    let e = nalgebra::SymmetricEigen::new(cov);
    let i = e.eigenvalues.imin();
    let mut axis: Vector3<f64> = e.eigenvectors.column(i).into();
    if axis.dot(&mean) < 0.0 {
        axis = -axis;
    }
    let cos_a = (dirs.iter().map(|d| d.dot(&axis)).sum::<f64>() / n as f64).clamp(-1.0, 1.0);
    let sin_a = (1.0 - cos_a * cos_a).sqrt();
    let e1 = {
        let t = if axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        (t - axis * t.dot(&axis)).normalize()
    };
    let e2 = axis.cross(&e1);
    let mut phi: Vec<f64> = dirs.iter().map(|d| d.dot(&e2).atan2(d.dot(&e1))).collect();
    for k in 1..n {
        let mut d = phi[k] - phi[k - 1];
        while d > std::f64::consts::PI {
            d -= 2.0 * std::f64::consts::PI;
        }
        while d < -std::f64::consts::PI {
            d += 2.0 * std::f64::consts::PI;
        }
        phi[k] = phi[k - 1] + d;
    }
    const DEG: usize = 5;
    let t = |k: usize| 2.0 * k as f64 / (n - 1) as f64 - 1.0;
    let x = nalgebra::DMatrix::from_fn(n, DEG + 1, |k, j| t(k).powi(j as i32));
    let Ok(c) = x
        .clone()
        .svd(true, true)
        .solve(&nalgebra::DVector::from_vec(phi), 1e-12)
    else {
        return;
    };
    let fitted = x * c;
    for (k, d) in dirs.iter_mut().enumerate() {
        let p = fitted[k];
        *d = axis * cos_a + (e1 * p.cos() + e2 * p.sin()) * sin_a;
    }
}

/// Directions of a segment that is not one of the six positions, from per-block estimates.
fn constrain(kind: SegmentKind, dirs: &mut [Vector3<f64>]) {
    match kind {
        SegmentKind::Roll => constrain_roll(dirs),
        SegmentKind::Hold => {
            let m = dirs.iter().sum::<Vector3<f64>>();
            let m = m / m.norm();
            dirs.iter_mut().for_each(|d| *d = m);
        }
    }
}

/// Fits the calibration of a recorded calibration procedure (see the module docs).
pub fn fit_procedure(s: &[ProcedureSample], opt: &FitOptions) -> Result<FitResult, ModelError> {
    let blocks = block_means(s, opt);
    let good: Vec<[f64; 6]> = blocks.v.iter().flatten().copied().collect();
    if good.len() < 50 {
        return Err(bad(format!(
            "{} usable samples: too short for a calibration procedure",
            s.len()
        )));
    }
    // Rough normalisation from the range of each channel.
    let mut mid = [0.0; 6];
    let mut half = [0.0; 6];
    for c in 0..6 {
        let (mn, mx) = good
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v[c]), b.max(v[c]))
            });
        mid[c] = 0.5 * (mx + mn);
        half[c] = 0.5 * (mx - mn);
        if half[c].is_nan() || half[c] <= 1e-6 {
            return Err(bad(format!(
                "accelerometer channel {c} does not change over the recording: not a \
                 calibration procedure (the instrument must be turned through ±1 g on every axis)"
            )));
        }
    }
    let rough: Vec<Option<Vector3<f64>>> = blocks
        .v
        .iter()
        .map(|v| {
            let v = (*v)?;
            direction(&std::array::from_fn(|c| Some((v[c] - mid[c]) / half[c])))
        })
        .collect();
    let found = find_segments(&rough, opt);

    // Six positions.
    let mut segs: Vec<SegData> = Vec::new();
    for &(kind, b0, b1) in &found {
        let mean = (b0..b1).filter_map(|k| rough[k]).sum::<Vector3<f64>>();
        let mean = mean / mean.norm();
        let mut position = None;
        if kind == SegmentKind::Hold {
            for axis in 0..3 {
                for sign in [1i8, -1] {
                    let mut e = Vector3::zeros();
                    e[axis] = sign as f64;
                    if angle(&mean, &e) < 10f64.to_radians() {
                        position = Some((axis, sign));
                    }
                }
            }
        }
        segs.push(SegData {
            kind,
            position,
            b0,
            b1,
            dirs: (b0..b1).map(|k| rough[k].unwrap_or(mean)).collect(),
        });
    }
    let mut up = [None; 6];
    let mut down = [None; 6];
    let mut missing = Vec::new();
    for axis in 0..3 {
        for sign in [1i8, -1] {
            let held: Vec<&SegData> = segs
                .iter()
                .filter(|s| s.position == Some((axis, sign)))
                .collect();
            if held.is_empty() {
                missing.push(format!(
                    "{}{}",
                    if sign > 0 { '+' } else { '-' },
                    ['x', 'y', 'z'][axis]
                ));
                continue;
            }
            let n: usize = held.iter().map(|s| s.b1 - s.b0).sum();
            let mean: [f64; 6] = std::array::from_fn(|c| {
                held.iter()
                    .flat_map(|s| (s.b0..s.b1).map(|k| blocks.v[k].unwrap()[c]))
                    .sum::<f64>()
                    / n as f64
            });
            for c in 0..6 {
                if ACCEL_AXES[c] == axis {
                    if sign > 0 {
                        up[c] = Some(mean[c]);
                    } else {
                        down[c] = Some(mean[c]);
                    }
                }
            }
        }
    }
    if !missing.is_empty() {
        return Err(bad(format!(
            "too few static segments: {} found ({} holds at a ±g position); no hold with \
             {} up (a six-position calibration needs ±g on every body axis)",
            segs.len(),
            segs.iter().filter(|s| s.position.is_some()).count(),
            missing.join(", ")
        )));
    }
    let linear = linear_from_six(&up.map(|v| v.unwrap()), &down.map(|v| v.unwrap()));
    let lin_cal = Calibration::linear(linear.bias_v, linear.scale_v_per_g);
    let g = opt.gravity_mps2;
    for s in segs.iter_mut() {
        if let Some((axis, sign)) = s.position {
            let mut e = Vector3::zeros();
            e[axis] = sign as f64;
            s.dirs.iter_mut().for_each(|d| *d = e);
        } else {
            for (j, k) in (s.b0..s.b1).enumerate() {
                let v = blocks.v[k].unwrap();
                if let Some(d) = direction(&lin_cal.linear_g(&v, &[true; 6], None)) {
                    s.dirs[j] = d;
                }
            }
            constrain(s.kind, &mut s.dirs);
        }
    }

    // Alternate the phenomenological fit with the directions of the non-axis blocks.
    let has_free = segs.iter().any(|s| s.position.is_none());
    let mut phen = None;
    if opt.phenomenological {
        if !has_free {
            return Err(bad(
                "the phenomenological model needs tilted static data (the rolls of the \
                 calibration procedure); only the six ±g holds were found (use --model linear)",
            ));
        }
        let mut cal = lin_cal.clone();
        cal.model = steadytip_models::calibration::AccelModel::Phenomenological;
        for _ in 0..opt.iterations {
            let p = fit_phen(&segs, &blocks, &lin_cal, None)?;
            cal.phenomenological = Some(p);
            for s in segs.iter_mut().filter(|s| s.position.is_none()) {
                for (j, k) in (s.b0..s.b1).enumerate() {
                    let v = blocks.v[k].unwrap();
                    if let Some(d) = direction(&cal.accel_mps2(&v, &[true; 6], None)) {
                        s.dirs[j] = d;
                    }
                }
                constrain(s.kind, &mut s.dirs);
            }
        }
        phen = Some(fit_phen(&segs, &blocks, &lin_cal, None)?);
    }

    // Folds: each hold, rolls in ~fold_s pieces. (segment index, block range)
    let fold_blocks = ((opt.fold_s * opt.rate_hz / opt.block as f64).round() as usize).max(1);
    let mut folds = Vec::new();
    for (si, sd) in segs.iter().enumerate() {
        if sd.kind == SegmentKind::Hold {
            folds.push((si, sd.b0, sd.b1));
        } else {
            let n = sd.b1 - sd.b0;
            let pieces = (n / fold_blocks).max(1);
            for p in 0..pieces {
                folds.push((si, sd.b0 + p * n / pieces, sd.b0 + (p + 1) * n / pieces));
            }
        }
    }

    // Per-sample scoring.
    let b = opt.block;
    let [lo, hi] = opt.rail_v;
    let mut lin_sq = [(0.0, 0usize); 6];
    let mut phen_in = [(0.0, 0usize); 6];
    let mut phen_out = [(0.0, 0usize); 6];
    let mut static_samples = 0;
    let mut phen_cal_in = lin_cal.clone();
    phen_cal_in.model = steadytip_models::calibration::AccelModel::Phenomenological;
    phen_cal_in.phenomenological = phen.clone();
    for &(si, fb0, fb1) in &folds {
        let sd = &segs[si];
        let fold_cal = if phen.is_some() {
            let mut c = phen_cal_in.clone();
            c.phenomenological = Some(fit_phen(&segs, &blocks, &lin_cal, Some((si, fb0, fb1)))?);
            Some(c)
        } else {
            None
        };
        let (a, e) = (fb0 * b, fb1 * b);
        let dirs = sample_dirs(&sd.dirs, sd.b0, b, a, e);
        for (x, d) in s[a..e].iter().zip(&dirs) {
            let ok = x.accel_v.map(|v| v.is_finite() && v > lo && v < hi);
            static_samples += 1;
            let add = |acc: &mut [(f64, usize); 6], vals: [Option<f64>; 6]| {
                for c in 0..6 {
                    if let Some(v) = vals[c] {
                        let r = v - g * d[ACCEL_AXES[c]];
                        acc[c].0 += r * r;
                        acc[c].1 += 1;
                    }
                }
            };
            add(&mut lin_sq, lin_cal.accel_mps2(&x.accel_v, &ok, None));
            if let Some(fc) = &fold_cal {
                add(&mut phen_in, phen_cal_in.accel_mps2(&x.accel_v, &ok, None));
                add(&mut phen_out, fc.accel_mps2(&x.accel_v, &ok, None));
            }
        }
    }
    let total = |acc: &[(f64, usize); 6]| {
        let (s, n) = acc.iter().fold((0.0, 0), |(s, n), (a, b)| (s + a, n + b));
        (s / n.max(1) as f64).sqrt()
    };
    let per = |acc: &[(f64, usize); 6]| acc.map(|(s, n)| (s / n.max(1) as f64).sqrt());
    let linear_score = Score {
        held_out_rmse_mps2: total(&lin_sq),
        in_sample_rmse_mps2: total(&lin_sq),
        per_channel_held_out_mps2: per(&lin_sq),
    };
    let phenomenological_score = phen.as_ref().map(|_| Score {
        held_out_rmse_mps2: total(&phen_out),
        in_sample_rmse_mps2: total(&phen_in),
        per_channel_held_out_mps2: per(&phen_out),
    });

    // Magnetometer: ellipsoid through the block means of every orientation the procedure went
    // through (transitions included: the field does not care about acceleration).
    let mag_pts: Vec<[f64; 3]> = blocks.mag.iter().flatten().step_by(5).copied().collect();
    let (mag, mag_note) = match fit_mag(&mag_pts) {
        Ok(m) => (Some(m), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let temps: Vec<f64> = s
        .iter()
        .map(|x| x.temp_c)
        .filter(|t| t.is_finite())
        .collect();
    let temperature_span_c = temps.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - temps.iter().cloned().fold(f64::INFINITY, f64::min);

    let segments = segs
        .iter()
        .map(|sd| {
            let m = sd.dirs.iter().sum::<Vector3<f64>>();
            let m = m / m.norm();
            Segment {
                kind: sd.kind,
                start: sd.b0 * b,
                end: sd.b1 * b,
                position: sd.position,
                mean_dir: m.into(),
            }
        })
        .collect();
    let reference = segs
        .iter()
        .flat_map(|sd| {
            (sd.b0..sd.b1)
                .zip(&sd.dirs)
                .map(|(k, d)| (k * b, (*d).into()))
        })
        .collect();
    Ok(FitResult {
        reference,
        segments,
        static_samples,
        linear,
        linear_score,
        phenomenological: phen,
        phenomenological_score,
        mag,
        mag_note,
        temperature_span_c,
    })
}
