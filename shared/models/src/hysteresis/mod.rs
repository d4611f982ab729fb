//! Piezo hysteresis: Prandtl–Ishlinskii (PI) models, their exact inverses, and their
//! identification from recorded drive voltage / displacement ([NTU], "Piezoelectric
//! Actuator Hysteresis" … "Rate Dependent PI Hysteresis Model").
//!
//! # Models
//! The drive is centred first, `u = drive_v − input_offset_v`, so that the play operators and
//! the rate-dependent weights act on a signal symmetric about the operating point. Then
//!
//! - **play (backlash) operator** with threshold `r ≥ 0`:
//!   `H_r[u](k) = max(u(k) − r, min(u(k) + r, H_r[u](k−1)))`; `r = 0` is the identity.
//! - **classic PI** (`pi`): `y = Σ_i w_i H_{r_i}[u]`, `w_i ≥ 0`, `r_0 = 0`, output
//!   `z = y + output_offset_um`. Its loop shape does not depend on the rate.
//! - **modified PI** (`mpi`): `z = S[y] + output_offset_um` with the superposition of
//!   one-sided dead-zone operators `S[y] = s_0 (y − d_0) + Σ_{j≥1} s_j max(y − d_j, 0)`
//!   (`d_1 < d_2 < …`). Only the cumulative sums `s_0 + … + s_j` (the slope on segment `j`)
//!   must be > 0 — negative `s_j` is how saturation bends the curve; the different slopes
//!   below and above the operating point give the asymmetry a symmetric play superposition
//!   cannot.
//! - **rate-dependent PI** (`rdpi`): the play weights are linear in the actuation rate,
//!   `w_i(ρ) = w_i + c_i ρ`, `ρ = |u̇|` in V/s ([NTU] writes it for the cumulative weights
//!   `W_i = Σ_{j≤i} w_j`, which is the same family), then the rate-independent dead-zones as
//!   in `mpi` ("assume saturation is rate independent"). `ρ` is the rate up to the *previous*
//!   sample, first-order filtered (`rate_filter_s`, see [`PlaySection`] for why), clamped to `[0, max_rate_v_per_s]` (the range the fit saw): with the
//!   rate known before the sample, the inverse is an exact per-sample solve, and the clamp
//!   keeps every weight ≥ 0 outside the fitted range.
//!
//! Units: `u`, `r` in V; `w` in µm/V; `y`, `z`, `d` in µm; `s` dimensionless; `c` in
//! µm/V per V/s.
//!
//! # Inverses
//! - [`PiOperator::inverse`] is the classic closed form: the inverse of a PI operator is a PI
//!   operator with thresholds `r'_i = Σ_{j≤i} w_j (r_i − r_j)`, weights `w'_0 = 1/w_0`,
//!   `w'_i = −w_i / (W_i W_{i−1})` and initial states
//!   `p'_i = Σ_{j≤i} w_j p_i + Σ_{j>i} w_j p_j`.
//! - [`DeadZone::inverse`] is [NTU]'s inverse dead-zone: thresholds `d'_j = S(d_j)`,
//!   weights `s'_0 = 1/s_0`, `s'_j = −s_j / (σ_j σ_{j−1})`.
//! - [`InverseHysteresis`] works for all three models: `y = S⁻¹[z − offset]`, then the drive
//!   `u` with `Σ w_i(ρ) H_{r_i}[u] = y` is found exactly by walking the breakpoints of that
//!   piecewise-linear, strictly increasing function of `u` (the play states are shared with
//!   the forward model, so time-varying rate weights need no state conversion). Composed with
//!   [`Hysteresis`] it is the identity to rounding.
//!
//! A pure delay (`delay_s`) is part of the fitted model but not of `step`: the displacement
//! is `z(t) = Γ[drive](t − delay_s)`, so a feed-forward feeds the inverse the target
//! `delay_s` ahead. The file format is documented in [`file`].

pub mod file;

use crate::ModelError;
use serde::Serialize;

pub use file::{
    CreepSection, DeadZoneSection, FitSection, HysteresisModelFile, ModelKind, PlaySection,
};

/// Runs the model (including its delay) over a drive record from the demagnetised state at
/// the input offset: `out[k] = Γ[drive](k − delay)`, the first output held before that.
pub fn simulate(model: &HysteresisModelFile, drive_v: &[f64]) -> Result<Vec<f64>, ModelError> {
    simulate_from(model, None, drive_v)
}

/// As [`simulate`], from rest at `pre_drive_v` (`None`: at the first sample's drive).
pub fn simulate_from(
    model: &HysteresisModelFile,
    pre_drive_v: Option<f64>,
    drive_v: &[f64],
) -> Result<Vec<f64>, ModelError> {
    let mut h = Hysteresis::new(model)?;
    let dt = 1.0 / model.sample_rate_hz;
    if let Some(x0) = pre_drive_v.or(drive_v.first().copied()) {
        h.reset(x0);
    }
    let raw: Vec<f64> = drive_v.iter().map(|&x| h.step(x, dt)).collect();
    let d = (model.delay_s * model.sample_rate_hz).round() as usize;
    Ok((0..raw.len()).map(|k| raw[k.saturating_sub(d)]).collect())
}

/// Error of a prediction against a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub rmse_um: f64,
    pub max_um: f64,
    /// Peak-to-peak of the measurement, the reference of the percentages.
    pub pp_um: f64,
    pub samples: usize,
}

impl ErrorStats {
    /// Over paired samples; `None` if empty.
    pub fn of(pred_um: &[f64], meas_um: &[f64]) -> Option<Self> {
        let n = pred_um.len().min(meas_um.len());
        if n == 0 {
            return None;
        }
        let (mut s2, mut mx) = (0.0, 0.0f64);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (p, m) in pred_um.iter().zip(meas_um) {
            let e = p - m;
            s2 += e * e;
            mx = mx.max(e.abs());
            lo = lo.min(*m);
            hi = hi.max(*m);
        }
        Some(Self {
            rmse_um: (s2 / n as f64).sqrt(),
            max_um: mx,
            pp_um: hi - lo,
            samples: n,
        })
    }
    pub fn rmse_pct(&self) -> f64 {
        100.0 * self.rmse_um / self.pp_um
    }
    pub fn max_pct(&self) -> f64 {
        100.0 * self.max_um / self.pp_um
    }
}

/// A bank of play operators sharing one input, with their states.
#[derive(Debug, Clone, PartialEq)]
pub struct PlayBank {
    thresholds_v: Vec<f64>,
    state_v: Vec<f64>,
}

impl PlayBank {
    /// Every operator starts at `u0_v`: the demagnetised state of a stack held at `u0_v`.
    pub fn new(thresholds_v: Vec<f64>, u0_v: f64) -> Self {
        let state_v = vec![u0_v; thresholds_v.len()];
        Self {
            thresholds_v,
            state_v,
        }
    }
    pub fn reset(&mut self, u0_v: f64) {
        self.state_v.iter_mut().for_each(|s| *s = u0_v);
    }
    pub fn thresholds_v(&self) -> &[f64] {
        &self.thresholds_v
    }
    /// Current outputs `H_{r_i}[u]`, i.e. the states.
    pub fn state_v(&self) -> &[f64] {
        &self.state_v
    }
    #[inline]
    pub fn step(&mut self, u_v: f64) {
        for (s, &r) in self.state_v.iter_mut().zip(&self.thresholds_v) {
            *s = (u_v - r).max((u_v + r).min(*s));
        }
    }
    /// The input `u` for which `Σ w_i H_{r_i}` (stepped from the current states) equals
    /// `target`, exactly. `u_prev_v` is the input the states were last stepped with. For
    /// `u ≥ u_prev` operator i reads `max(u − r_i, p_i)`: flat until its breakpoint
    /// `p_i + r_i`, slope 1 after; downward symmetric. So the sum is piecewise linear with
    /// slopes that only grow while walking away from `u_prev`; with `w_0 > 0` on `r_0 = 0` it
    /// is strictly increasing and the walk always ends. `scratch` avoids an allocation.
    pub fn solve(
        &self,
        weights: &[f64],
        u_prev_v: f64,
        target: f64,
        scratch: &mut Vec<(f64, f64)>,
    ) -> f64 {
        let g0: f64 = weights.iter().zip(&self.state_v).map(|(w, s)| w * s).sum();
        let up = target >= g0;
        scratch.clear();
        for ((&s, &r), &w) in self.state_v.iter().zip(&self.thresholds_v).zip(weights) {
            if w != 0.0 {
                // Distance from u_prev at which operator i starts to move (≥ 0).
                let b = if up {
                    (s + r - u_prev_v).max(0.0)
                } else {
                    (u_prev_v - (s - r)).max(0.0)
                };
                scratch.push((b, w));
            }
        }
        scratch.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let need = (target - g0).abs();
        let (mut dist, mut got, mut slope) = (0.0f64, 0.0f64, 0.0f64);
        for &(b, w) in scratch.iter() {
            if b > dist {
                let reach = got + slope * (b - dist);
                if slope > 0.0 && reach >= need {
                    break;
                }
                got = reach;
                dist = b;
            }
            slope += w;
        }
        let step = if slope > 0.0 {
            dist + (need - got) / slope
        } else {
            dist
        };
        if up {
            u_prev_v + step
        } else {
            u_prev_v - step
        }
    }
}

/// A classic PI operator `y = Σ w_i H_{r_i}[u]` with its closed-form inverse.
#[derive(Debug, Clone, PartialEq)]
pub struct PiOperator {
    plays: PlayBank,
    weights: Vec<f64>,
}

impl PiOperator {
    /// Thresholds must be ascending with `r_0 = 0`, `w_0 > 0` and `w_i ≥ 0`, all finite.
    pub fn new(
        thresholds: Vec<f64>,
        weights: Vec<f64>,
        u0: f64,
    ) -> Result<Self, crate::ModelError> {
        check_play("pi", &thresholds, &weights)?;
        Ok(Self {
            plays: PlayBank::new(thresholds, u0),
            weights,
        })
    }
    pub fn thresholds(&self) -> &[f64] {
        self.plays.thresholds_v()
    }
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        self.plays.step(u);
        self.output()
    }
    /// The output for the current states.
    pub fn output(&self) -> f64 {
        self.weights
            .iter()
            .zip(self.plays.state_v())
            .map(|(w, s)| w * s)
            .sum()
    }
    /// The inverse PI operator, in the state that inverts this one from now on (see the
    /// module doc for the formulas). Its own weights after the first are ≤ 0, which is why
    /// the constructor's sign check is bypassed here.
    pub fn inverse(&self) -> PiOperator {
        let r = self.plays.thresholds_v();
        let w = &self.weights;
        let p = self.plays.state_v();
        let n = r.len();
        let mut cum = vec![0.0; n];
        let mut acc = 0.0;
        for i in 0..n {
            acc += w[i];
            cum[i] = acc;
        }
        let r_inv: Vec<f64> = (0..n)
            .map(|i| (0..=i).map(|j| w[j] * (r[i] - r[j])).sum())
            .collect();
        let w_inv: Vec<f64> = (0..n)
            .map(|i| {
                if i == 0 {
                    1.0 / w[0]
                } else {
                    -w[i] / (cum[i] * cum[i - 1])
                }
            })
            .collect();
        let p_inv: Vec<f64> = (0..n)
            .map(|i| {
                (0..=i).map(|j| w[j]).sum::<f64>() * p[i]
                    + (i + 1..n).map(|j| w[j] * p[j]).sum::<f64>()
            })
            .collect();
        PiOperator {
            plays: PlayBank {
                thresholds_v: r_inv,
                state_v: p_inv,
            },
            weights: w_inv,
        }
    }
}

/// Superposition of one-sided dead-zone operators,
/// `S(y) = s_0 (y − d_0) + Σ_{j≥1} s_j max(y − d_j, 0)`; memoryless.
#[derive(Debug, Clone, PartialEq)]
pub struct DeadZone {
    origin: f64,
    thresholds: Vec<f64>,
    weights: Vec<f64>,
}

impl DeadZone {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            origin: 0.0,
            thresholds: vec![],
            weights: vec![1.0],
        }
    }
    /// `thresholds` are `d_1 < d_2 < …` (one fewer than `weights`); every cumulative sum of
    /// `weights` must be > 0 so that `S` is strictly increasing and invertible.
    pub fn new(
        origin: f64,
        thresholds: Vec<f64>,
        weights: Vec<f64>,
    ) -> Result<Self, crate::ModelError> {
        check_deadzone("deadzone", origin, &thresholds, &weights)?;
        Ok(Self {
            origin,
            thresholds,
            weights,
        })
    }
    pub fn origin(&self) -> f64 {
        self.origin
    }
    pub fn thresholds(&self) -> &[f64] {
        &self.thresholds
    }
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    #[inline]
    pub fn apply(&self, y: f64) -> f64 {
        let mut z = self.weights[0] * (y - self.origin);
        for (d, s) in self.thresholds.iter().zip(&self.weights[1..]) {
            if y > *d {
                z += s * (y - d);
            } else {
                // Thresholds ascend: no later one is passed either.
                break;
            }
        }
        z
    }
    /// [NTU]'s inverse dead-zone operator (formulas in the module doc).
    pub fn inverse(&self) -> DeadZone {
        let s = &self.weights;
        let mut sigma_prev = s[0];
        let mut w_inv = vec![1.0 / s[0]];
        for &sj in &s[1..] {
            let sigma = sigma_prev + sj;
            w_inv.push(1.0 / sigma - 1.0 / sigma_prev);
            sigma_prev = sigma;
        }
        DeadZone {
            // S⁻¹(z) = (z − d'_0)/s_0 on the first segment must pass through (0, d_0).
            origin: -self.origin * s[0],
            thresholds: self.thresholds.iter().map(|&d| self.apply(d)).collect(),
            weights: w_inv,
        }
    }
}

pub(crate) fn check_play(
    section: &str,
    thresholds: &[f64],
    weights: &[f64],
) -> Result<(), crate::ModelError> {
    use crate::error::path;
    use crate::ModelError;
    if thresholds.is_empty() || thresholds.len() != weights.len() {
        return Err(ModelError::invalid(
            path(section, "weights_um_per_v"),
            format!(
                "needs one weight per threshold and at least one (got {} thresholds, {} weights)",
                thresholds.len(),
                weights.len()
            ),
        ));
    }
    if thresholds[0] != 0.0 {
        return Err(ModelError::invalid(
            path(section, "thresholds_v"),
            format!(
                "the first threshold must be 0, the linear term (got {})",
                thresholds[0]
            ),
        ));
    }
    for (i, pair) in thresholds.windows(2).enumerate() {
        if !(pair[1].is_finite() && pair[1] > pair[0]) {
            return Err(ModelError::invalid(
                path(section, "thresholds_v"),
                format!("must be finite and strictly ascending (index {})", i + 1),
            ));
        }
    }
    if !(weights[0].is_finite() && weights[0] > 0.0) {
        return Err(ModelError::invalid(
            path(section, "weights_um_per_v"),
            format!(
                "the linear weight must be finite and > 0 for the model to be invertible (got {})",
                weights[0]
            ),
        ));
    }
    if let Some((i, w)) = weights
        .iter()
        .enumerate()
        .find(|(_, w)| !(w.is_finite() && **w >= 0.0))
    {
        return Err(ModelError::invalid(
            path(section, "weights_um_per_v"),
            format!("every weight must be finite and >= 0 (index {i}: {w})"),
        ));
    }
    Ok(())
}

pub(crate) fn check_deadzone(
    section: &str,
    origin: f64,
    thresholds: &[f64],
    weights: &[f64],
) -> Result<(), crate::ModelError> {
    use crate::error::{finite, path};
    use crate::ModelError;
    finite(&path(section, "origin_um"), origin)?;
    if weights.len() != thresholds.len() + 1 {
        return Err(ModelError::invalid(
            path(section, "weights"),
            format!(
                "needs one more weight than thresholds (got {} thresholds, {} weights)",
                thresholds.len(),
                weights.len()
            ),
        ));
    }
    if let Some(d) = thresholds.iter().find(|d| !d.is_finite()) {
        return Err(ModelError::invalid(
            path(section, "thresholds_um"),
            format!("must be finite (got {d})"),
        ));
    }
    if thresholds.windows(2).any(|p| p[1] <= p[0]) {
        return Err(ModelError::invalid(
            path(section, "thresholds_um"),
            "must be strictly ascending",
        ));
    }
    let mut sigma = 0.0;
    for (j, s) in weights.iter().enumerate() {
        sigma += s;
        if !(s.is_finite() && sigma > 0.0) {
            return Err(ModelError::invalid(
                path(section, "weights"),
                format!("every cumulative sum s_0+…+s_j must be > 0, or the curve folds back (fails at j = {j})"),
            ));
        }
    }
    Ok(())
}

/// Shared state of the forward model and its inverse: the play states, the previous
/// centred input and the rate over the last interval.
#[derive(Debug, Clone, PartialEq)]
struct Core {
    input_offset_v: f64,
    output_offset_um: f64,
    plays: PlayBank,
    weights: Vec<f64>,
    rate_coeffs: Vec<f64>,
    max_rate_v_per_s: f64,
    rate_filter_s: f64,
    deadzone: DeadZone,
    deadzone_inv: DeadZone,
    u_prev_v: f64,
    rate_v_per_s: f64,
    creep_tau_s: Vec<f64>,
    creep_gain: Vec<f64>,
    creep_state_v: Vec<f64>,
    /// `exp(−dt/τ_j)` for `creep_dt_s` (recomputed only when dt changes).
    creep_a: Vec<f64>,
    creep_dt_s: f64,
    /// Weights at the current rate (reused buffer: no allocation per sample).
    w_now: Vec<f64>,
}

impl Core {
    fn new(m: &HysteresisModelFile) -> Result<Self, crate::ModelError> {
        m.validate()?;
        let deadzone = match m.model {
            ModelKind::Mpi | ModelKind::Rdpi => DeadZone::new(
                m.deadzone.origin_um,
                m.deadzone.thresholds_um.clone(),
                m.deadzone.weights.clone(),
            )?,
            ModelKind::Linear | ModelKind::Pi => DeadZone::identity(),
        };
        let n = m.play.thresholds_v.len();
        let rate_coeffs = match m.model {
            ModelKind::Rdpi => m.play.rate_coeffs_um_s_per_v2.clone(),
            _ => vec![0.0; n],
        };
        Ok(Self {
            input_offset_v: m.input_offset_v,
            output_offset_um: m.output_offset_um,
            plays: PlayBank::new(m.play.thresholds_v.clone(), 0.0),
            weights: m.play.weights_um_per_v.clone(),
            rate_coeffs,
            max_rate_v_per_s: m.play.max_rate_v_per_s,
            rate_filter_s: m.play.rate_filter_s,
            deadzone_inv: deadzone.inverse(),
            deadzone,
            u_prev_v: 0.0,
            rate_v_per_s: 0.0,
            creep_tau_s: m.creep.time_constants_s.clone(),
            creep_gain: m.creep.gains_um_per_v.clone(),
            creep_state_v: vec![0.0; m.creep.time_constants_s.len()],
            creep_a: vec![0.0; m.creep.time_constants_s.len()],
            creep_dt_s: f64::NAN,
            w_now: m.play.weights_um_per_v.clone(),
        })
    }

    fn reset(&mut self, drive_v: f64) {
        let u = drive_v - self.input_offset_v;
        self.plays.reset(u);
        self.u_prev_v = u;
        self.rate_v_per_s = 0.0;
        self.creep_state_v.iter_mut().for_each(|c| *c = u);
    }

    /// The creep term of this sample (from the states before it).
    #[inline]
    fn creep_um(&self) -> f64 {
        self.creep_gain
            .iter()
            .zip(&self.creep_state_v)
            .map(|(g, c)| g * c)
            .sum()
    }

    #[inline]
    fn update_weights(&mut self) {
        let rho = self.rate_v_per_s.clamp(0.0, self.max_rate_v_per_s);
        for ((wn, w), c) in self
            .w_now
            .iter_mut()
            .zip(&self.weights)
            .zip(&self.rate_coeffs)
        {
            *wn = w + c * rho;
        }
    }

    #[inline]
    fn advance(&mut self, u: f64, dt_s: f64) {
        self.plays.step(u);
        if dt_s.is_finite() && dt_s > 0.0 {
            let raw = (u - self.u_prev_v).abs() / dt_s;
            self.rate_v_per_s += dt_s / (self.rate_filter_s + dt_s) * (raw - self.rate_v_per_s);
            if !self.creep_tau_s.is_empty() {
                if dt_s != self.creep_dt_s {
                    for (a, t) in self.creep_a.iter_mut().zip(&self.creep_tau_s) {
                        *a = (-dt_s / t).exp();
                    }
                    self.creep_dt_s = dt_s;
                }
                for (c, a) in self.creep_state_v.iter_mut().zip(&self.creep_a) {
                    *c = a * *c + (1.0 - a) * u;
                }
            }
        }
        self.u_prev_v = u;
    }

    fn output_um(&self, creep_um: f64) -> f64 {
        let y: f64 = self
            .w_now
            .iter()
            .zip(self.plays.state_v())
            .map(|(w, s)| w * s)
            .sum();
        self.deadzone.apply(y) + self.output_offset_um + creep_um
    }
}

/// The forward model: drive voltage in, displacement out.
#[derive(Debug, Clone, PartialEq)]
pub struct Hysteresis {
    core: Core,
}

impl Hysteresis {
    /// Built from a validated model file; starts demagnetised at the input offset.
    pub fn new(m: &HysteresisModelFile) -> Result<Self, crate::ModelError> {
        let mut core = Core::new(m)?;
        core.reset(m.input_offset_v);
        Ok(Self { core })
    }
    /// Restart with every play operator at `drive_v` and no rate.
    pub fn reset(&mut self, drive_v: f64) {
        self.core.reset(drive_v);
    }
    /// One sample: the displacement for drive `drive_v` applied `dt_s` after the previous
    /// one. A non-finite drive leaves the state untouched and returns NaN.
    #[inline]
    pub fn step(&mut self, drive_v: f64, dt_s: f64) -> f64 {
        if !drive_v.is_finite() {
            return f64::NAN;
        }
        self.core.update_weights();
        let creep = self.core.creep_um();
        self.core.advance(drive_v - self.core.input_offset_v, dt_s);
        self.core.output_um(creep)
    }
}

/// The exact inverse: desired displacement in, drive voltage out.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseHysteresis {
    core: Core,
    scratch: Vec<(f64, f64)>,
}

impl InverseHysteresis {
    pub fn new(m: &HysteresisModelFile) -> Result<Self, crate::ModelError> {
        let mut core = Core::new(m)?;
        core.reset(m.input_offset_v);
        let scratch = Vec::with_capacity(m.play.thresholds_v.len());
        Ok(Self { core, scratch })
    }
    /// Restart in the state [`Hysteresis::reset`] gives the plant model for `drive_v`.
    pub fn reset(&mut self, drive_v: f64) {
        self.core.reset(drive_v);
    }
    /// The drive that makes the model reach `disp_um`. A non-finite target holds the
    /// previous drive (the safe choice for a feed-forward).
    #[inline]
    pub fn step(&mut self, disp_um: f64, dt_s: f64) -> f64 {
        self.step_clamped(disp_um, dt_s, f64::NEG_INFINITY, f64::INFINITY)
    }
    /// As [`step`](Self::step), with the drive limited to `[min_v, max_v]`; the state then
    /// follows the drive actually applied, so it stays that of the real actuator.
    #[inline]
    pub fn step_clamped(&mut self, disp_um: f64, dt_s: f64, min_v: f64, max_v: f64) -> f64 {
        let c = &mut self.core;
        let u = if disp_um.is_finite() {
            c.update_weights();
            let y = c
                .deadzone_inv
                .apply(disp_um - c.output_offset_um - c.creep_um());
            let u = c.plays.solve(&c.w_now, c.u_prev_v, y, &mut self.scratch);
            (u + c.input_offset_v).clamp(min_v, max_v) - c.input_offset_v
        } else {
            c.u_prev_v
        };
        c.advance(u, dt_s);
        u + c.input_offset_v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn play_operator_is_backlash() {
        let mut p = PlayBank::new(vec![0.0, 1.0], 0.0);
        p.step(2.0);
        assert_eq!(p.state_v(), &[2.0, 1.0]);
        p.step(1.5); // inside the backlash: the r = 1 operator holds
        assert_eq!(p.state_v(), &[1.5, 1.0]);
        p.step(-1.0);
        assert_eq!(p.state_v(), &[-1.0, 0.0]);
    }

    #[test]
    fn deadzone_inverse_is_exact() {
        let s = DeadZone::new(0.3, vec![-1.0, 0.5, 2.0], vec![1.2, -0.4, 0.3, -0.9]).unwrap();
        let inv = s.inverse();
        for k in 0..200 {
            let y = -5.0 + 0.05 * k as f64;
            assert!((inv.apply(s.apply(y)) - y).abs() < 1e-12, "y {y}");
        }
        assert!(DeadZone::new(0.0, vec![0.0], vec![1.0, -1.0]).is_err());
    }
}
