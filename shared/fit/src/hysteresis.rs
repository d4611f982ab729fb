//! Identification of the PI family from a drive/displacement record by constrained linear
//! least squares ([`crate::nnls`], faer underneath).
//!
//! - Play thresholds sit on a uniform grid over half the drive span,
//!   `r_i = i · (max − min) / (2 n)`, `i = 0 … n−1` (a threshold of half the span or more
//!   never moves and only duplicates the offset). The play outputs depend on the drive only,
//!   so the classic PI is linear in its weights: one bounded least squares, `w ≥ 0`.
//! - Rate-dependent weights are parametrised by their values at rate 0 and at the fitted
//!   maximum rate, `w_i(ρ) = α_i (1 − ρ/ρ_max) + β_i ρ/ρ_max` with `α, β ≥ 0`: linear in
//!   the unknowns, and non-negative at every rate in range exactly when both ends are.
//! - The dead-zones make the model bilinear. Alternation: (B) for fixed play weights the
//!   output is linear in the segment slopes `σ_j = s_0 + … + s_j` (bounded below by a small
//!   positive slope so the curve stays invertible); (C) for a fixed dead-zone curve, the
//!   curve is linear on each segment, so linearising at the current `y` is exact within
//!   segments and a weighted bounded least squares updates the play weights. A step that
//!   does not lower the cost is halved, so the cost never rises.
//! - The number of operators, of dead-zones and the delay are chosen on a selection segment
//!   held back from the fit data (its last quarter); the model is then refitted on all of the
//!   fit data. The caller's validation data never takes part in any choice.

use crate::nnls::bounded_lsq;
use serde::Serialize;
use steadytip_models::hysteresis::file::{
    default_rate_filter_s, DeadZoneSection, FitSection, PlaySection, FORMAT_VERSION,
};
use steadytip_models::hysteresis::{
    simulate_from, CreepSection, DeadZone, ErrorStats, HysteresisModelFile, ModelKind, PlayBank,
};
use steadytip_models::ModelError;

/// What to fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub kind: ModelKind,
    /// Number of play operators including the linear one; `None` chooses on held-back data.
    pub operators: Option<usize>,
    /// Number of dead-zone segments (mpi, rdpi); `None` chooses on held-back data.
    pub deadzones: Option<usize>,
    /// Pure delays up to this many samples are tried (see [`fit`]).
    pub max_delay_samples: usize,
    /// Samples in the first `warmup_s` only drive the states, they are not fitted: a record
    /// that starts with a voltage step begins with a settling transient no static model has.
    pub warmup_s: f64,
    /// Add a creep term (first-order lags of the drive with time constants
    /// [`CREEP_TIME_CONSTANTS_S`], gains fitted).
    pub creep: bool,
    /// The drive the stack rested at before the record; `None`: the first sample's. A record
    /// that starts with a step from rest has play states on the ascending branch and creep
    /// still running; this is that initial condition.
    pub pre_drive_v: Option<f64>,
}

impl FitOptions {
    pub fn new(kind: ModelKind) -> Self {
        Self {
            kind,
            operators: None,
            deadzones: None,
            max_delay_samples: 3,
            warmup_s: 0.25,
            creep: false,
            pre_drive_v: None,
        }
    }
}

/// One tried structure and its error on the selection segment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Candidate {
    pub operators: usize,
    pub deadzones: usize,
    pub delay_samples: usize,
    pub selection_rmse_um: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct FitOutcome {
    pub model: HysteresisModelFile,
    /// In-sample error on the fitted samples (after the warm-up).
    pub fit: ErrorStats,
    pub candidates: Vec<Candidate>,
}

/// Log-spaced, as log-like creep needs; the longest is of the order of a fit segment.
pub const CREEP_TIME_CONSTANTS_S: [f64; 4] = [0.5, 2.0, 8.0, 32.0];
const OPERATOR_GRID: [usize; 10] = [3, 5, 8, 10, 12, 15, 20, 25, 30, 40];
const DEADZONE_GRID: [usize; 5] = [2, 3, 4, 6, 8];
/// Lowest linear weight (µm/V) and dead-zone slope: strictly positive keeps the inverse
/// defined, small enough never to bind on a real actuator.
const MIN_LINEAR_WEIGHT: f64 = 1e-6;
const MIN_SLOPE: f64 = 1e-3;

/// Fits `opts.kind` to `disp_um` driven by `drive_v`, sampled at `sample_rate_hz`.
pub fn fit(
    drive_v: &[f64],
    disp_um: &[f64],
    sample_rate_hz: f64,
    opts: &FitOptions,
) -> Result<FitOutcome, ModelError> {
    let data = Data::new(drive_v, disp_um, sample_rate_hz, opts)?;
    let kind = opts.kind;
    let mut candidates = vec![];
    let sel = |c: &mut Vec<Candidate>, n: usize, m: usize, d: usize| -> Result<f64, ModelError> {
        let model = data.fit_fixed(kind, n, m, d, data.warm..data.split)?;
        let rmse = data.rmse(&model, data.split..data.len())?;
        c.push(Candidate {
            operators: n,
            deadzones: m,
            delay_samples: d,
            selection_rmse_um: rmse,
        });
        Ok(rmse)
    };
    let has_dz = matches!(kind, ModelKind::Mpi | ModelKind::Rdpi);
    let linear = kind == ModelKind::Linear;
    let n_fixed = if linear { Some(1) } else { opts.operators };
    if let Some(0) = n_fixed {
        return Err(ModelError::InvalidData("--operators must be >= 1".into()));
    }
    let m_fixed = if has_dz { opts.deadzones } else { Some(1) };
    if let Some(0) = m_fixed {
        return Err(ModelError::InvalidData("deadzones must be >= 1".into()));
    }
    let pick = |c: &[Candidate], f: fn(&Candidate) -> usize, from: usize| -> usize {
        c[from..]
            .iter()
            .min_by(|a, b| a.selection_rmse_um.total_cmp(&b.selection_rmse_um))
            .map(f)
            .unwrap_or(1)
    };
    // 1. The delay, judged with a mid-size model of the same kind: every delay up to ten, a
    //    grid of ten beyond (5 kHz records have delays of 50 samples), then every delay
    //    around the grid's best.
    let n_probe = n_fixed.unwrap_or(15).min(data.max_operators());
    let m_probe = m_fixed.unwrap_or(4);
    let from = candidates.len();
    let max_d = opts.max_delay_samples.min(data.len() / 10);
    let step = (max_d / 10).max(1);
    for d in (0..=max_d).step_by(step) {
        sel(&mut candidates, n_probe, m_probe, d)?;
    }
    if step > 1 {
        let coarse = pick(&candidates, |c| c.delay_samples, from);
        for d in coarse.saturating_sub(step - 1)..=(coarse + step - 1).min(max_d) {
            if d % step != 0 {
                sel(&mut candidates, n_probe, m_probe, d)?;
            }
        }
    }
    let delay = pick(&candidates, |c| c.delay_samples, from);
    // 2. The operators, then 3. the dead-zones.
    let n = match n_fixed {
        Some(n) => n,
        None => {
            let from = candidates.len();
            for &n in OPERATOR_GRID.iter().filter(|&&n| n <= data.max_operators()) {
                sel(&mut candidates, n, m_probe, delay)?;
            }
            pick(&candidates, |c| c.operators, from)
        }
    };
    let m = match m_fixed {
        Some(m) => m,
        None => {
            let from = candidates.len();
            for &m in &DEADZONE_GRID {
                sel(&mut candidates, n, m, delay)?;
            }
            pick(&candidates, |c| c.deadzones, from)
        }
    };
    let mut model = data.fit_fixed(kind, n, m, delay, data.warm..data.len())?;
    let pred = simulate_from(&model, opts.pre_drive_v, drive_v)?;
    let fit = ErrorStats::of(&pred[data.warm..], &disp_um[data.warm..data.len()])
        .ok_or_else(|| ModelError::InvalidData("nothing left to fit after the warm-up".into()))?;
    model.fit = Some(FitSection {
        fit_samples: data.len() - data.warm,
        operators: n,
        deadzones: if has_dz { m } else { 0 },
        delay_samples: delay,
        pre_drive_v: opts.pre_drive_v,
        fit_rmse_um: fit.rmse_um,
        ..FitSection::default()
    });
    Ok(FitOutcome {
        model,
        fit,
        candidates,
    })
}

struct Data<'a> {
    x: &'a [f64],
    z: &'a [f64],
    rate_hz: f64,
    warm: usize,
    split: usize,
    x_mid: f64,
    half_span: f64,
    /// |u̇| over the previous interval, as the model sees it at each sample.
    rho: Vec<f64>,
    rho_max: f64,
    pre_v: f64,
    creep: bool,
    /// Creep lag states before each sample, row-major `c[k * q + j]`.
    creep_feat: Vec<f64>,
    pre_given: Option<f64>,
}

impl<'a> Data<'a> {
    fn new(
        x: &'a [f64],
        z: &'a [f64],
        rate_hz: f64,
        opts: &FitOptions,
    ) -> Result<Self, ModelError> {
        if x.len() != z.len() {
            return Err(ModelError::InvalidData(format!(
                "drive and displacement differ in length ({} vs {})",
                x.len(),
                z.len()
            )));
        }
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(ModelError::InvalidData(format!(
                "sample rate must be finite and > 0 (got {rate_hz})"
            )));
        }
        if let Some(k) = x
            .iter()
            .zip(z)
            .position(|(a, b)| !(a.is_finite() && b.is_finite()))
        {
            return Err(ModelError::InvalidData(format!(
                "sample {k} is not finite (drive {}, displacement {})",
                x[k], z[k]
            )));
        }
        let warm = (opts.warmup_s.max(0.0) * rate_hz).round() as usize;
        const MIN_SAMPLES: usize = 200;
        if x.len() < warm + MIN_SAMPLES {
            return Err(ModelError::InvalidData(format!(
                "too short: {} samples, need at least {} after a {} s warm-up",
                x.len(),
                MIN_SAMPLES,
                opts.warmup_s
            )));
        }
        let lo = x.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        if hi - lo <= 1e-9 * (1.0 + hi.abs().max(lo.abs())) {
            return Err(ModelError::InvalidData(format!(
                "the drive is constant ({lo} V): nothing to identify"
            )));
        }
        let dt = 1.0 / rate_hz;
        let pre_v = opts.pre_drive_v.unwrap_or(x[0]);
        if !pre_v.is_finite() {
            return Err(ModelError::InvalidData(format!(
                "pre-record drive must be finite (got {pre_v})"
            )));
        }
        // Mirrors the model: the rate at sample k is that of the interval before k − 1 → k.
        let tau = default_rate_filter_s();
        let mut rho = vec![0.0; x.len()];
        for k in 1..x.len() {
            let before = if k >= 2 { x[k - 2] } else { pre_v };
            let raw = (x[k - 1] - before).abs() / dt;
            rho[k] = rho[k - 1] + dt / (tau + dt) * (raw - rho[k - 1]);
        }
        // The step from rest is not an actuation rate the model should be fitted for.
        let rho_max = rho.iter().skip(warm.max(2)).cloned().fold(0.0, f64::max);
        rho.iter_mut().for_each(|r| *r = r.min(rho_max));
        let x_mid = 0.5 * (lo + hi);
        let q = if opts.creep {
            CREEP_TIME_CONSTANTS_S.len()
        } else {
            0
        };
        let mut creep_feat = Vec::with_capacity(x.len() * q);
        let mut c = vec![pre_v - x_mid; q];
        let a: Vec<f64> = CREEP_TIME_CONSTANTS_S
            .iter()
            .map(|t| (-dt / t).exp())
            .collect();
        for &xk in x {
            creep_feat.extend_from_slice(&c);
            for (cj, aj) in c.iter_mut().zip(&a) {
                *cj = aj * *cj + (1.0 - aj) * (xk - x_mid);
            }
        }
        let split = warm + 3 * (x.len() - warm) / 4;
        Ok(Self {
            x,
            z,
            rate_hz,
            warm,
            split,
            x_mid,
            half_span: 0.5 * (hi - lo),
            rho,
            rho_max,
            pre_v,
            creep: opts.creep,
            creep_feat,
            pre_given: opts.pre_drive_v,
        })
    }

    fn len(&self) -> usize {
        self.x.len()
    }

    /// Enough samples per unknown for a meaningful fit.
    fn max_operators(&self) -> usize {
        ((self.split - self.warm) / 20).clamp(1, 60)
    }

    fn thresholds(&self, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| self.half_span * i as f64 / n as f64)
            .collect()
    }

    /// Play outputs, row-major: `h[k * n + i]`.
    fn plays(&self, thresholds: &[f64]) -> Vec<f64> {
        let n = thresholds.len();
        let mut bank = PlayBank::new(thresholds.to_vec(), self.pre_v - self.x_mid);
        let mut h = Vec::with_capacity(self.len() * n);
        for &x in self.x {
            bank.step(x - self.x_mid);
            h.extend_from_slice(bank.state_v());
        }
        h
    }

    fn rmse(
        &self,
        model: &HysteresisModelFile,
        range: std::ops::Range<usize>,
    ) -> Result<f64, ModelError> {
        let pred = simulate_from(model, self.pre_given, self.x)?;
        let rows = range.start..range.end.min(self.len());
        ErrorStats::of(&pred[rows.clone()], &self.z[rows])
            .map(|s| s.rmse_um)
            .ok_or_else(|| ModelError::InvalidData("empty selection segment".into()))
    }

    /// Fits one structure; the cost is over model sample k (fed `x[..=k]`) against
    /// `z[k + delay]`, for `k + delay` in `range`.
    fn fit_fixed(
        &self,
        kind: ModelKind,
        n: usize,
        m: usize,
        delay: usize,
        range: std::ops::Range<usize>,
    ) -> Result<HysteresisModelFile, ModelError> {
        let thresholds = self.thresholds(n);
        let h = self.plays(&thresholds);
        let rows: Vec<usize> = (range.start.max(delay)..range.end.min(self.len()))
            .map(|k| k - delay)
            .collect();
        let target: Vec<f64> = rows.iter().map(|&k| self.z[k + delay]).collect();
        let rd = kind == ModelKind::Rdpi;
        if rd && self.rho_max <= 0.0 {
            return Err(ModelError::InvalidData(
                "the drive never changes: no rate to fit".into(),
            ));
        }
        let p = if rd { 2 * n } else { n };
        // Play features of row r, unknown j.
        let feat = |r: usize, j: usize| -> f64 {
            let k = rows[r];
            if rd {
                let f = self.rho[k] / self.rho_max;
                let hv = h[k * n + j % n];
                if j < n {
                    hv * (1.0 - f)
                } else {
                    hv * f
                }
            } else {
                h[k * n + j]
            }
        };
        let q = if self.creep {
            CREEP_TIME_CONSTANTS_S.len()
        } else {
            0
        };
        // Free columns after the play (or dead-zone) unknowns: creep gains, then the offset.
        let extra = |r: usize, j: usize| -> f64 {
            if j < q {
                self.creep_feat[rows[r] * q + j]
            } else {
                1.0
            }
        };
        let lower: Vec<Option<f64>> = (0..p)
            .map(|j| Some(if j % n == 0 { MIN_LINEAR_WEIGHT } else { 0.0 }))
            .chain(std::iter::repeat_n(None, q + 1))
            .collect();
        let nr = rows.len();
        // Step A: the play weights with the identity dead-zone.
        let sol = bounded_lsq(
            nr,
            p + q + 1,
            |r, j| if j < p { feat(r, j) } else { extra(r, j - p) },
            &target,
            &lower,
        )?;
        let mut theta = sol[..p].to_vec();
        let mut ex = sol[p..].to_vec();
        let mut dz = DeadZone::identity();
        let y_of = |theta: &[f64]| -> Vec<f64> {
            (0..nr)
                .map(|r| (0..p).map(|j| feat(r, j) * theta[j]).sum())
                .collect()
        };
        if matches!(kind, ModelKind::Mpi | ModelKind::Rdpi) && m >= 1 {
            let y = y_of(&theta);
            let lo = y.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = y.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let d: Vec<f64> = (1..m)
                .map(|j| lo + (hi - lo) * j as f64 / m as f64)
                .collect();
            let ex_val = |ex: &[f64]| -> Vec<f64> {
                (0..nr)
                    .map(|r| (0..=q).map(|j| ex[j] * extra(r, j)).sum())
                    .collect()
            };
            let cost = |y: &[f64], dz: &DeadZone, ex: &[f64]| -> f64 {
                let e = ex_val(ex);
                y.iter()
                    .zip(&target)
                    .zip(&e)
                    .map(|((y, t), e)| (dz.apply(*y) + e - t).powi(2))
                    .sum::<f64>()
            };
            let (new_dz, c) = fit_deadzone(&y, &target, &d, q, &extra)?;
            dz = new_dz;
            ex = c;
            let mut best = cost(&y, &dz, &ex);
            for _ in 0..12 {
                // Step C: S(y') ≈ S(y) + S'(y)(y' − y), exact within each segment.
                let y = y_of(&theta);
                let slope: Vec<f64> = y.iter().map(|&v| dz_slope(&dz, v)).collect();
                let e = ex_val(&ex);
                let t2: Vec<f64> = (0..nr)
                    .map(|r| target[r] - e[r] - dz.apply(y[r]) + slope[r] * y[r])
                    .collect();
                let sol = bounded_lsq(nr, p, |r, j| slope[r] * feat(r, j), &t2, &lower[..p])?;
                let mut accepted = false;
                let mut step = 1.0;
                for _ in 0..4 {
                    let trial: Vec<f64> = theta
                        .iter()
                        .zip(&sol)
                        .map(|(a, b)| a + step * (b - a))
                        .collect();
                    let yt = y_of(&trial);
                    // Step B for the trial weights.
                    let (dz_t, c_t) = fit_deadzone(&yt, &target, &d, q, &extra)?;
                    let ct = cost(&yt, &dz_t, &c_t);
                    if ct < best * (1.0 - 1e-9) {
                        theta = trial;
                        dz = dz_t;
                        ex = c_t;
                        best = ct;
                        accepted = true;
                        break;
                    }
                    step *= 0.5;
                }
                if !accepted {
                    break;
                }
            }
        }
        let (weights, rate_coeffs) = if rd {
            let w: Vec<f64> = theta[..n].to_vec();
            let c: Vec<f64> = (0..n)
                .map(|i| (theta[n + i] - theta[i]) / self.rho_max)
                .collect();
            (w, c)
        } else {
            (theta, vec![])
        };
        let model = HysteresisModelFile {
            format: FORMAT_VERSION,
            model: kind,
            sample_rate_hz: self.rate_hz,
            input_offset_v: self.x_mid,
            output_offset_um: ex[q],
            delay_s: delay as f64 / self.rate_hz,
            play: PlaySection {
                thresholds_v: thresholds,
                weights_um_per_v: weights,
                rate_coeffs_um_s_per_v2: rate_coeffs,
                max_rate_v_per_s: if rd { self.rho_max } else { 0.0 },
                rate_filter_s: default_rate_filter_s(),
            },
            deadzone: DeadZoneSection {
                origin_um: dz.origin(),
                thresholds_um: dz.thresholds().to_vec(),
                weights: dz.weights().to_vec(),
            },
            creep: CreepSection {
                time_constants_s: CREEP_TIME_CONSTANTS_S[..q].to_vec(),
                gains_um_per_v: ex[..q].to_vec(),
            },
            fit: None,
        };
        // Rounding can leave a rate-dependent weight a hair below 0 at the maximum rate.
        let mut model = model;
        if rd {
            for (w, c) in model
                .play
                .weights_um_per_v
                .iter()
                .zip(model.play.rate_coeffs_um_s_per_v2.iter_mut())
            {
                if *w + *c * self.rho_max < 0.0 {
                    // β ≥ 0 exactly; only rounding of (β − α)/ρ_max can land below 0.
                    *c = -*w / self.rho_max * (1.0 - 4.0 * f64::EPSILON);
                }
            }
        }
        model.validate()?;
        Ok(model)
    }
}

/// The dead-zone slope at `y` (the derivative of [`DeadZone::apply`]).
fn dz_slope(dz: &DeadZone, y: f64) -> f64 {
    let mut s = dz.weights()[0];
    for (d, w) in dz.thresholds().iter().zip(&dz.weights()[1..]) {
        if y > *d {
            s += w;
        } else {
            break;
        }
    }
    s
}

/// Step B: the dead-zone curve (origin 0, thresholds `d`) and output offset that best map
/// `y` to `target`, with every segment slope ≥ [`MIN_SLOPE`].
/// `extra(r, j)`, `j ≤ q`, are free columns fitted alongside (creep, then the offset);
/// their coefficients are returned.
fn fit_deadzone(
    y: &[f64],
    target: &[f64],
    d: &[f64],
    q: usize,
    extra: &dyn Fn(usize, usize) -> f64,
) -> Result<(DeadZone, Vec<f64>), ModelError> {
    let m = d.len() + 1;
    // ψ_j(y): the part of y lying in segment j; S(y) = Σ σ_j ψ_j(y) with origin 0.
    let psi = |v: f64, j: usize| -> f64 {
        let lo = if j == 0 { f64::NEG_INFINITY } else { d[j - 1] };
        let hi = if j + 1 == m { f64::INFINITY } else { d[j] };
        if j == 0 {
            v.min(hi)
        } else {
            (v.min(hi) - lo).max(0.0)
        }
    };
    let lower: Vec<Option<f64>> = (0..m)
        .map(|_| Some(MIN_SLOPE))
        .chain(std::iter::repeat_n(None, q + 1))
        .collect();
    let sol = bounded_lsq(
        y.len(),
        m + q + 1,
        |r, j| if j < m { psi(y[r], j) } else { extra(r, j - m) },
        target,
        &lower,
    )?;
    let mut w = vec![sol[0]];
    for j in 1..m {
        w.push(sol[j] - sol[j - 1]);
    }
    Ok((DeadZone::new(0.0, d.to_vec(), w)?, sol[m..].to_vec()))
}
