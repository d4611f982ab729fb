//! Closing the loop with measured data: fit a model linear in its parameters, diagnose its
//! residual on a separate validation segment, trace the residual to the effect the model
//! lacks and add it — greedily, one effect per step — reporting the error before and after.
//!
//! # Method (the same defaults for every data set)
//! 1. Split the record: the first [`Options::train_fraction`] (60 %) trains, the rest
//!    validates (contiguous, so slow effects must extrapolate to count).
//! 2. Base model: intercept + the named inputs, least squares (normal equations on column-
//!    scaled regressors, solved with faer's QR).
//! 3. Diagnose the validation residual: RMS, Welch spectrum and its peaks, autocorrelation
//!    with the ±1.96/√N band and Ljung–Box test (25 lags), cross-correlation with every input,
//!    noise floor (from differencing: `min_k std(Δᵏ r)/√C(2k,k)`, k = 1..3, which removes
//!    smooth structure and keeps white noise).
//! 4. Candidates ([`effects`]): for every input a pure delay (replaces the input by its lag;
//!    once terms derive from the input, it replaces them all by their delayed copies, the lag
//!    chosen by the joint fit's train SSE),
//!    input rate, hysteresis (play-operator bank), asymmetric saturation (dead-zone bank),
//!    creep (bank of first-order lags), higher harmonics (x², x³), unmodelled dynamics
//!    (lags 1..10); globally drift (t, t²), a periodic disturbance at the residual's largest
//!    spectral peak (at the Welch peak's frequency and, competing, at the least-squares one
//!    near it), every other column (temperature, other axes: coupling), and for the
//!    tremor family output autoregression. Each is fitted on train together with the current
//!    model and scored by its validation SSE.
//! 5. Significance: a validation-based paired test — the per-sample reduction of the squared
//!    error is averaged over 20 contiguous blocks of the validation segment; a one-sided sign
//!    test (more blocks better than chance) and a one-sided t-test on the 20 block means
//!    (mean reduction > 0), combined by Bonferroni, ask whether it is real (robust to
//!    autocorrelated and heteroscedastic residuals, where an F-test on 10⁵ samples calls
//!    everything significant); the train F-test p-value is reported beside it.
//!    A candidate is eligible if p < 0.01 and it lowers validation RMSE by ≥ 2 %. Among the
//!    eligible, those within 2 % of the best validation RMSE tie; the one with the fewest
//!    parameters wins (a delay is one lag, not ten).
//! 6. Add it, refit, repeat until nothing is eligible, the residual is white *and* at the
//!    noise floor, or [`Options::max_steps`].

pub mod effects;
pub mod plot;
pub mod stats;
mod table;

pub use effects::{Candidate, Col, EffectKind, Param};
pub use table::DataTable;

use crate::AnalysisError;
use serde::Serialize;
use stats::{autocorr, crosscorr, dot, rms, std};
use std::collections::BTreeMap;

/// What to identify.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// Name of the model family, echoed in the report.
    pub model: String,
    pub output: String,
    pub inputs: Vec<String>,
    /// Try lagged outputs (the tremor family: a predictor of the output).
    pub autoregressive: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    pub train_fraction: f64,
    pub max_steps: usize,
    pub alpha: f64,
    pub min_gain: f64,
    /// Candidates whose validation RMSE is within this factor of the best tie; the one with
    /// the fewest parameters wins.
    pub tie_ratio: f64,
    pub acf_lags: usize,
    pub blocks: usize,
    pub min_samples: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            train_fraction: 0.6,
            max_steps: 6,
            alpha: 0.01,
            min_gain: 0.02,
            tie_ratio: 1.02,
            acf_lags: 25,
            blocks: 20,
            min_samples: 200,
        }
    }
}

/// Residual diagnostics on the validation segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnostics {
    pub rmse: f64,
    pub noise_floor: f64,
    pub ljung_box_q: f64,
    pub ljung_box_p: f64,
    /// Fraction of autocorrelation lags 1..L outside ±1.96/√N.
    pub acf_outside_fraction: f64,
    pub white: bool,
    /// Largest spectral peaks (Hz, RMS amplitude).
    pub peaks: Vec<(f64, f64)>,
    /// Largest |cross-correlation| with each input and its lag (samples).
    pub input_xcorr: Vec<(String, i64, f64)>,
    #[serde(skip)]
    pub acf: Vec<f64>,
    #[serde(skip)]
    pub spectrum: Vec<(f64, f64)>,
}

/// One added effect.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    pub effect: String,
    pub description: String,
    pub params: BTreeMap<String, Param>,
    pub rmse_before: f64,
    pub rmse_after: f64,
    pub p_value: f64,
    pub f_test_p_value: f64,
    /// The runners-up of this step (effect: validation RMSE), best first.
    pub ranking: Vec<(String, f64)>,
    #[serde(skip)]
    pub kind: EffectKind,
    /// (the step's fitted contribution, residual before) on validation, for the plot.
    #[serde(skip)]
    pub scatter: Vec<(f64, f64)>,
}

/// A regressor of the final model with its coefficient.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Term {
    pub name: String,
    pub coefficient: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identification {
    pub model: String,
    pub output: String,
    pub inputs: Vec<String>,
    pub rate_hz: f64,
    pub n_train: usize,
    pub n_validation: usize,
    pub rmse_initial: f64,
    pub rmse_final: f64,
    pub noise_floor: f64,
    pub residual_white: bool,
    pub steps: Vec<Step>,
    pub terms: Vec<Term>,
    pub initial: Diagnostics,
    pub final_diagnostics: Diagnostics,
    /// Columns not tried as regressors (non-finite values or constant), with why.
    pub skipped_columns: Vec<(String, String)>,
    #[serde(skip)]
    pub residual_initial: Vec<f64>,
    #[serde(skip)]
    pub residual_final: Vec<f64>,
}

/// The current model: columns, train Gram matrix, fit.
struct Fit {
    cols: Vec<Col>,
    gram: Vec<Vec<f64>>,
    xty: Vec<f64>,
    coef: Vec<f64>,
    resid: Vec<f64>,
    /// `yᵀy` and the residual's sum of squares on train.
    yty_train: f64,
    sse_train: f64,
}

fn build_fit(cols: Vec<Col>, y: &[f64], nt: usize) -> Fit {
    let p = cols.len();
    let train: Vec<&[f64]> = cols.iter().map(|c| &c.data[..nt]).collect();
    let mut against = train.clone();
    against.push(&y[..nt]);
    let mut gram = stats::cross_gram(&train, &against);
    let xty: Vec<f64> = gram
        .iter_mut()
        .map(|row| row.pop().unwrap_or(0.0))
        .collect();
    // Exactly symmetric (the blocked sums of (i, j) and (j, i) are the same products).
    #[allow(clippy::needless_range_loop)] // symmetric copy
    for i in 0..p {
        for j in 0..i {
            gram[i][j] = gram[j][i];
        }
    }
    let coef = stats::solve_gram(&gram, &xty);
    let resid = residual(&cols, &coef, y, 0);
    Fit {
        yty_train: dot(&y[..nt], &y[..nt]),
        sse_train: dot(&resid[..nt], &resid[..nt]),
        cols,
        gram,
        xty,
        coef,
        resid,
    }
}

/// `y − X b` from sample `from` on (entries before `from` are left 0).
fn residual(cols: &[Col], coef: &[f64], y: &[f64], from: usize) -> Vec<f64> {
    let mut r = y.to_vec();
    r[..from].iter_mut().for_each(|v| *v = 0.0);
    for (c, b) in cols.iter().zip(coef) {
        for (ri, xi) in r[from..].iter_mut().zip(&c.data[from..]) {
            *ri -= b * xi;
        }
    }
    r
}

struct Score {
    sse_val: f64,
    sse_train: f64,
    p_value: f64,
    f_p: f64,
}

fn noise_floor(r: &[f64]) -> f64 {
    let mut d = r.to_vec();
    let mut best = f64::INFINITY;
    for (k, c) in [(1, 2.0f64), (2, 6.0), (3, 20.0)] {
        let _ = k;
        d = d.windows(2).map(|w| w[1] - w[0]).collect();
        if d.len() < 2 {
            break;
        }
        best = best.min(std(&d) / c.sqrt());
    }
    if best.is_finite() {
        best
    } else {
        0.0
    }
}

fn diagnose(r: &[f64], rate_hz: f64, inputs: &[(&str, &[f64])], opts: &Options) -> Diagnostics {
    let n = r.len();
    let lags = opts.acf_lags.min(n / 5).max(1);
    let acf = autocorr(r, lags);
    let (q, p) = stats::ljung_box(&acf, n);
    let band = 1.96 / (n as f64).sqrt();
    let outside = acf.iter().skip(1).filter(|a| a.abs() > band).count();
    let seg = (n / 8).next_power_of_two().clamp(64, 1 << 14);
    let seg = if seg > n { seg / 2 } else { seg };
    let spectrum = stats::spectrum(r, rate_hz, seg);
    let df = spectrum.get(1).map_or(0.0, |s| s.0);
    let peaks = stats::peaks(&spectrum, 2.0 * df, 5);
    let input_xcorr = inputs
        .iter()
        .map(|(name, u)| {
            let xc = crosscorr(r, u, lags);
            let (k, v) = xc
                .into_iter()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap_or((0, 0.0));
            (name.to_string(), k, v)
        })
        .collect();
    Diagnostics {
        rmse: rms(r),
        noise_floor: noise_floor(r),
        ljung_box_q: q,
        ljung_box_p: p,
        acf_outside_fraction: outside as f64 / (acf.len() - 1).max(1) as f64,
        white: p > opts.alpha,
        peaks,
        input_xcorr,
        acf,
        spectrum,
    }
}

fn describe(c: &Candidate, coefs: &[(String, f64)], rate_hz: f64) -> String {
    let num = |k: &str| match c.params.get(k) {
        Some(Param::Num(v)) => *v,
        _ => f64::NAN,
    };
    let list = |k: &str| match c.params.get(k) {
        Some(Param::List(v)) => v
            .iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(", "),
        _ => String::new(),
    };
    let gains = coefs
        .iter()
        .map(|(_, b)| format!("{b:.4e}"))
        .collect::<Vec<_>>()
        .join(", ");
    let s = &c.source;
    match c.kind {
        EffectKind::Delay => format!(
            "pure time delay: the output follows `{s}` {} samples ({:.4} s) late{}",
            num("lag_samples"),
            num("lag_samples") / rate_hz,
            match c.params.get("applied_to") {
                Some(Param::Text(t)) => format!(" (applied to its {t} terms too)"),
                _ => String::new(),
            }
        ),
        EffectKind::Rate => format!(
            "rate-dependent response to `{s}`: terms in d{s}/dt, |d{s}/dt| and |d{s}/dt|·{s} (coefficients {gains})"
        ),
        EffectKind::Hysteresis => format!(
            "hysteresis of the response to `{s}`: play operators with thresholds [{}] weighted [{gains}]",
            list("thresholds")
        ),
        EffectKind::Saturation => format!(
            "asymmetric saturation of `{s}`: slope changes at knees [{}] by [{gains}]",
            list("knees")
        ),
        EffectKind::Creep => format!(
            "slow creep after `{s}` changes: first-order lags with time constants [{}] s, gains [{gains}]",
            list("time_constants_s")
        ),
        EffectKind::Drift => format!("slow drift in time: t and t² terms [{gains}] (per s, per s²)"),
        EffectKind::Temperature => format!(
            "temperature dependence on `{s}`: offset and curvature, and gain change per input (coefficients [{gains}])"
        ),
        EffectKind::Coupling => format!(
            "cross-channel coupling from `{s}`: offset and curvature, and gain change per input (coefficients [{gains}])"
        ),
        EffectKind::Periodic => {
            let a = if coefs.len() == 2 {
                (coefs[0].1.powi(2) + coefs[1].1.powi(2)).sqrt()
            } else {
                f64::NAN
            };
            format!(
                "periodic disturbance at {:.4} Hz, amplitude {a:.4e}",
                num("freq_hz")
            )
        }
        EffectKind::Harmonic => format!(
            "higher harmonics of `{s}` (static curvature): quadratic and cubic terms [{gains}] of the input scaled to ±1"
        ),
        EffectKind::Dynamics => format!(
            "unmodelled dynamics of the response to `{s}`: FIR on lags 1..{} (taps [{gains}])",
            num("lags")
        ),
        EffectKind::Autoregressive => format!(
            "autoregressive dynamics of the output (resonance / oscillator): lags 1..{} (coefficients [{gains}])",
            num("lags")
        ),
    }
}

/// Progress callback: (step, candidate done, candidates, label).
pub type Progress<'a> = &'a mut dyn FnMut(usize, usize, usize, &str);

/// Runs the identification. `progress` is told about each candidate scored.
pub fn identify(
    table: &DataTable,
    spec: &Spec,
    opts: &Options,
    progress: Progress<'_>,
) -> Result<Identification, AnalysisError> {
    let n = table.rows();
    if n < opts.min_samples {
        return Err(AnalysisError::input(
            "data",
            format!("too few samples: {n} (need at least {})", opts.min_samples),
        ));
    }
    let check = |name: &str| -> Result<&[f64], AnalysisError> {
        let c = table.column(name)?;
        if let Some(i) = c.iter().position(|v| !v.is_finite()) {
            return Err(AnalysisError::input(
                format!("column {name:?}"),
                format!("non-finite value (NaN/inf) at data row {}", i + 1),
            ));
        }
        if std(c) <= 1e-12 * c.iter().fold(0.0f64, |a, v| a.max(v.abs())) || std(c) == 0.0 {
            return Err(AnalysisError::input(
                format!("column {name:?}"),
                "is constant: nothing to identify from it",
            ));
        }
        Ok(c)
    };
    let y = check(&spec.output)?.to_vec();
    let mut inputs: Vec<(String, Vec<f64>)> = vec![];
    for i in &spec.inputs {
        if *i == spec.output {
            return Err(AnalysisError::input(
                format!("input {i:?}"),
                "is the output itself",
            ));
        }
        inputs.push((i.clone(), check(i)?.to_vec()));
    }
    let nt = ((n as f64) * opts.train_fraction).round() as usize;
    let nv = n - nt;
    let rate = table.rate_hz;
    let t_s: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
    let ctx = effects::Context {
        rate_hz: rate,
        n_train: nt,
        t_s: &t_s,
    };
    // Every other usable column is a candidate regressor.
    let mut extra: Vec<(String, &[f64])> = vec![];
    let mut skipped = vec![];
    for (name, c) in table.names.iter().zip(&table.columns) {
        if name == "t" || *name == spec.output || spec.inputs.contains(name) {
            continue;
        }
        if c.iter().any(|v| !v.is_finite()) {
            skipped.push((name.clone(), "non-finite values".into()));
        } else if std(c) <= 1e-12 * c.iter().fold(0.0f64, |a, v| a.max(v.abs())) || std(c) == 0.0 {
            skipped.push((name.clone(), "constant".into()));
        } else {
            extra.push((name.clone(), c));
        }
    }
    let mut cols = vec![Col {
        name: "1".into(),
        data: vec![1.0; n],
    }];
    for (name, x) in &inputs {
        cols.push(Col {
            name: name.clone(),
            data: x.clone(),
        });
    }
    let mut fit = build_fit(cols, &y, nt);
    let mut sorted_inputs: Vec<Vec<f64>> = inputs
        .iter()
        .map(|(_, x)| effects::sorted_train(&ctx, x))
        .collect();
    let input_refs: Vec<(&str, &[f64])> = inputs
        .iter()
        .map(|(n, x)| (n.as_str(), x.as_slice()))
        .collect();
    let initial = diagnose(&fit.resid[nt..], rate, &input_refs, opts);
    let residual_initial = fit.resid[nt..].to_vec();
    let mut floor = initial.noise_floor;
    let mut steps: Vec<Step> = vec![];
    let mut used: Vec<String> = vec![];
    let scale = std(&y).max(f64::MIN_POSITIVE);
    let mut diag = initial.clone();
    // Per input: the input as the model's terms see it (delayed once a delay is found), and the
    // accepted terms derived from it (kind, their columns).
    let mut cur_x: Vec<Vec<f64>> = inputs.iter().map(|(_, x)| x.clone()).collect();
    let mut derived: Vec<Vec<(EffectKind, std::ops::Range<usize>)>> = vec![vec![]; inputs.len()];
    for step_no in 0..opts.max_steps {
        let rmse_before = rms(&fit.resid[nt..]);
        if rmse_before <= 1e-12 * scale || (diag.white && rmse_before <= 1.1 * floor) {
            break;
        }
        // The candidates, generated lazily: one candidate's columns exist at a time (ten
        // minutes at 2 kHz is 9.6 MB per column and a step has ~30 columns per input), and
        // the chosen one is generated again. Every generator is deterministic.
        type Gen<'g> = Box<dyn Fn() -> Option<Candidate> + 'g>;
        let cur_refs: Vec<(&str, &[f64])> = inputs
            .iter()
            .zip(&cur_x)
            .map(|((n, _), x)| (n.as_str(), x.as_slice()))
            .collect();
        let mut gens: Vec<Gen<'_>> = vec![];
        let fit_ref = &fit;
        let ctx_ref = &ctx;
        for (k, (name, x)) in inputs.iter().enumerate() {
            let name = name.as_str();
            let terms = derived[k].as_slice();
            if let Some(idx) = fit_ref.cols.iter().position(|c| c.name == name) {
                let (y, x) = (y.as_slice(), x.as_slice());
                gens.push(Box::new(move || {
                    if !terms.is_empty() {
                        return joint_delay(fit_ref, y, nt, opts, ctx_ref, name, idx, x, terms);
                    }
                    let b = fit_ref.coef[idx];
                    let partial: Vec<f64> = fit_ref
                        .resid
                        .iter()
                        .zip(x)
                        .map(|(r, v)| r + b * v)
                        .collect();
                    effects::delay(ctx_ref, name, idx, x, &partial)
                }));
            }
            let (sorted, x) = (sorted_inputs[k].as_slice(), cur_x[k].as_slice());
            gens.push(Box::new(move || Some(effects::rate(ctx_ref, name, x))));
            gens.push(Box::new(move || {
                Some(effects::hysteresis(ctx_ref, name, x))
            }));
            gens.push(Box::new(move || Some(effects::saturation(name, x, sorted))));
            gens.push(Box::new(move || effects::creep(ctx_ref, name, x)));
            gens.push(Box::new(move || Some(effects::harmonic(ctx_ref, name, x))));
            gens.push(Box::new(move || Some(effects::dynamics(name, x))));
        }
        gens.push(Box::new(move || Some(effects::drift(ctx_ref))));
        // The Welch peak's frequency and the refined one compete on validation: on a real
        // record the drive's own periodicity can favour the coarser one.
        for refine in [false, true] {
            gens.push(Box::new(move || {
                effects::periodic(ctx_ref, &fit_ref.resid[..nt], refine)
            }));
        }
        for (name, x) in &extra {
            let (name, x) = (name.as_str(), *x);
            let ins = cur_refs.as_slice();
            gens.push(Box::new(move || {
                Some(effects::coupling(ctx_ref, name, x, ins))
            }));
        }
        if spec.autoregressive {
            let (name, y) = (spec.output.as_str(), y.as_slice());
            gens.push(Box::new(move || Some(effects::autoregressive(name, y))));
        }
        let total = gens.len();
        // (generator, key, kind, parameters, score)
        let mut scored: Vec<(usize, String, usize, Score)> = vec![];
        for (gi, g) in gens.iter().enumerate() {
            let Some(c) = g() else { continue };
            if used.contains(&c.key) {
                continue;
            }
            progress(step_no + 1, gi, total, &c.key);
            if let Some(s) = score(fit_ref, &c, &y, nt, opts) {
                scored.push((gi, c.key.clone(), c.n_params(), s));
            }
        }
        progress(step_no + 1, total, total, "");
        if std::env::var_os("STEADYTIP_IDENTIFY_DEBUG").is_some() {
            for (_, key, _, s) in &scored {
                eprintln!(
                    "step {} {:<40} rmse {:.5e} p {:.2e} F-p {:.2e} (before {rmse_before:.5e})",
                    step_no + 1,
                    key,
                    (s.sse_val / nv as f64).sqrt(),
                    s.p_value,
                    s.f_p
                );
            }
        }
        let eligible: Vec<&(usize, String, usize, Score)> = scored
            .iter()
            .filter(|(_, _, _, s)| {
                s.p_value < opts.alpha
                    && (s.sse_val / nv as f64).sqrt() <= (1.0 - opts.min_gain) * rmse_before
            })
            .collect();
        let Some(best_sse) = eligible
            .iter()
            .map(|(_, _, _, s)| s.sse_val)
            .min_by(f64::total_cmp)
        else {
            break;
        };
        let (gi, s) = eligible
            .iter()
            .filter(|(_, _, _, s)| s.sse_val.sqrt() <= opts.tie_ratio * best_sse.sqrt())
            .min_by(|a, b| a.2.cmp(&b.2).then(a.3.sse_val.total_cmp(&b.3.sse_val)))
            .map(|(gi, _, _, s)| (*gi, s))
            .expect("the best is in the tie set");
        let mut ranking: Vec<(String, f64)> = scored
            .iter()
            .map(|(_, k, _, s)| (k.clone(), (s.sse_val / nv as f64).sqrt()))
            .collect();
        ranking.sort_by(|a, b| a.1.total_cmp(&b.1));
        ranking.truncate(7);
        let cand = gens[gi]().expect("a generator that gave a candidate gives it again");
        drop(gens);
        ranking.retain(|r| r.0 != cand.key);
        ranking.insert(0, (cand.key.clone(), (s.sse_val / nv as f64).sqrt()));
        // Apply and refit.
        let mut cols = fit.cols.clone();
        for (idx, col) in &cand.replace {
            cols[*idx] = col.clone();
        }
        let first_new = cols.len();
        cols.extend(cand.add.iter().cloned());
        let resid_before = fit.resid[nt..].to_vec();
        let s_p = s.p_value;
        let s_f = s.f_p;
        fit = build_fit(cols, &y, nt);
        let rmse_after = rms(&fit.resid[nt..]);
        // The step's columns and their coefficients.
        let mut idxs: Vec<usize> = cand.replace.iter().map(|(i, _)| *i).collect();
        idxs.extend(first_new..fit.cols.len());
        // What a delay found later must be applied to, and the input later terms see.
        if let Some(k) = inputs.iter().position(|(n, _)| *n == cand.source) {
            if cand.kind == EffectKind::Delay {
                if let Some(Param::Num(d)) = cand.params.get("lag_samples") {
                    cur_x[k] = effects::lag(&inputs[k].1, *d as usize);
                    sorted_inputs[k] = effects::sorted_train(&ctx, &cur_x[k]);
                }
            } else if effects::DERIVED.contains(&cand.kind) {
                derived[k].push((cand.kind, first_new..fit.cols.len()));
            }
        }
        if matches!(cand.kind, EffectKind::Coupling | EffectKind::Temperature) {
            // Its columns: the other channel, its square, then its product with each input.
            for (k, terms) in derived.iter_mut().enumerate() {
                let i = first_new + 2 + k;
                terms.push((cand.kind, i..i + 1));
            }
        }
        let coefs: Vec<(String, f64)> = idxs
            .iter()
            .map(|&i| (fit.cols[i].name.clone(), fit.coef[i]))
            .collect();
        let contrib: Vec<f64> = (nt..n)
            .map(|k| {
                idxs.iter()
                    .map(|&i| fit.coef[i] * fit.cols[i].data[k])
                    .sum()
            })
            .collect();
        let stride = (nv / 3000).max(1);
        let scatter = (0..nv)
            .step_by(stride)
            .map(|k| (contrib[k], resid_before[k]))
            .collect();
        let mut params = cand.params.clone();
        params.insert(
            "coefficients".into(),
            Param::List(coefs.iter().map(|c| c.1).collect()),
        );
        let description = describe(&cand, &coefs, rate);
        used.push(cand.key.clone());
        steps.push(Step {
            effect: cand.kind.name().into(),
            description,
            params,
            rmse_before,
            rmse_after,
            p_value: s_p,
            f_test_p_value: s_f,
            ranking,
            kind: cand.kind,
            scatter,
        });
        diag = diagnose(&fit.resid[nt..], rate, &input_refs, opts);
        floor = floor.min(diag.noise_floor);
    }
    let final_d = diagnose(&fit.resid[nt..], rate, &input_refs, opts);
    floor = floor.min(final_d.noise_floor);
    let rmse_final = final_d.rmse;
    let terms = fit
        .cols
        .iter()
        .zip(&fit.coef)
        .map(|(c, b)| Term {
            name: c.name.clone(),
            coefficient: *b,
        })
        .collect();
    Ok(Identification {
        model: spec.model.clone(),
        output: spec.output.clone(),
        inputs: spec.inputs.clone(),
        rate_hz: rate,
        n_train: nt,
        n_validation: nv,
        rmse_initial: initial.rmse,
        rmse_final,
        noise_floor: floor,
        residual_white: final_d.white,
        steps,
        terms,
        initial,
        residual_initial,
        residual_final: fit.resid[nt..].to_vec(),
        final_diagnostics: final_d,
        skipped_columns: skipped,
    })
}

/// A delay of input `x` (base column `idx`) applied to that column and to every term derived
/// from it (`terms`: kind, columns): the lag with the least train SSE of the whole model refitted
/// jointly — a coarse grid over 1..=max, then every lag around its best — or `None` when no lag
/// fits train better than none. A delay the other terms absorbed (a fast creep lag, a dynamics
/// FIR) is found this way once they are in the model, on the evidence of the joint fit. Every
/// derived term is a time-invariant operator of the input (play, dead-zone, lags, FIR,
/// derivative, powers), so its response to the delayed input is its column delayed; a
/// temperature or coupling gain's product with the input is delayed whole, the other factor
/// being slow.
#[allow(clippy::too_many_arguments)]
fn joint_delay(
    fit: &Fit,
    y: &[f64],
    nt: usize,
    opts: &Options,
    ctx: &effects::Context,
    name: &str,
    idx: usize,
    x: &[f64],
    terms: &[(EffectKind, std::ops::Range<usize>)],
) -> Option<Candidate> {
    let replace_at = |d: usize| -> Vec<(usize, Col)> {
        let mut rep: Vec<(usize, Col)> = terms
            .iter()
            .flat_map(|(_, cols)| cols.clone())
            .map(|i| {
                let c = &fit.cols[i];
                let data = effects::lag(&c.data, d);
                (
                    i,
                    Col {
                        name: format!("{}(t-{d})", c.name),
                        data,
                    },
                )
            })
            .collect();
        rep.push((idx, effects::lagged_input(name, x, d)));
        rep
    };
    let sse = |d: usize| {
        let c = effects::delayed(ctx, name, d, replace_at(d));
        score(fit, &c, y, nt, opts).map(|s| s.sse_train)
    };
    let max = effects::max_lag(ctx);
    let step = (max / 10).max(1);
    let least = |lags: &mut dyn Iterator<Item = usize>| {
        lags.filter_map(|d| sse(d).map(|v| (d, v)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    };
    let (coarse, _) = least(&mut (1..=max).step_by(step))?;
    let (d, v) =
        least(&mut (coarse.saturating_sub(step - 1).max(1)..=(coarse + step - 1).min(max)))?;
    if v >= fit.sse_train {
        return None;
    }
    let mut c = effects::delayed(ctx, name, d, replace_at(d));
    let kinds: Vec<&str> = terms.iter().map(|(k, _)| k.name()).collect();
    c.params
        .insert("applied_to".into(), Param::Text(kinds.join(", ")));
    Some(c)
}

/// Fits the current model plus a candidate on train and scores it on validation.
fn score(fit: &Fit, c: &Candidate, y: &[f64], nt: usize, opts: &Options) -> Option<Score> {
    let n = y.len();
    let p0 = fit.cols.len();
    // Column list: indices < p0 are the model's (some maybe replaced), then the added ones.
    let replaced = |i: usize| c.replace.iter().find(|(j, _)| *j == i).map(|(_, col)| col);
    let col = |i: usize| -> &[f64] {
        if i < p0 {
            replaced(i).map_or(&fit.cols[i].data, |col| &col.data)
        } else {
            &c.add[i - p0].data
        }
    };
    let p = p0 + c.add.len();
    let fresh_idx: Vec<usize> = (0..p)
        .filter(|&i| i >= p0 || replaced(i).is_some())
        .collect();
    let mut g = vec![vec![0.0; p]; p];
    let mut r = vec![0.0; p];
    #[allow(clippy::needless_range_loop)] // symmetric fill
    for i in 0..p0 {
        for j in 0..p0 {
            g[i][j] = fit.gram[i][j];
        }
        r[i] = fit.xty[i];
    }
    // The fresh rows of the Gram matrix (against every column and y) in one cache-blocked
    // pass over the training rows: the memory traffic of one read of each column instead of
    // one per pair.
    let mut against: Vec<&[f64]> = (0..p).map(|i| &col(i)[..nt]).collect();
    against.push(&y[..nt]);
    let fresh_cols: Vec<&[f64]> = fresh_idx.iter().map(|&i| &col(i)[..nt]).collect();
    let cross = stats::cross_gram(&fresh_cols, &against);
    for (row, &i) in cross.iter().zip(&fresh_idx) {
        for j in 0..p {
            g[i][j] = row[j];
            g[j][i] = row[j];
        }
        r[i] = row[p];
    }
    let coef = stats::solve_gram(&g, &r);
    if coef.iter().any(|v| !v.is_finite()) {
        return None;
    }
    // Validation residual (chunked so that it stays in cache while every column is
    // subtracted), and the train SSE from the Gram matrix.
    let mut e = y[nt..].to_vec();
    const CHUNK: usize = 4096;
    for (k, ec) in e.chunks_mut(CHUNK).enumerate() {
        let (lo, len) = (nt + k * CHUNK, ec.len());
        for (i, b) in coef.iter().enumerate() {
            for (ei, xi) in ec.iter_mut().zip(&col(i)[lo..lo + len]) {
                *ei -= b * xi;
            }
        }
    }
    let mut sse_train = fit.yty_train;
    for i in 0..p {
        sse_train -= 2.0 * coef[i] * r[i];
        for j in 0..p {
            sse_train += coef[i] * g[i][j] * coef[j];
        }
    }
    let sse_train = sse_train.max(0.0);
    let sse0_train = fit.sse_train;
    let q = (c.add.len()).max(1) as f64;
    let dof = (nt as f64 - p as f64).max(1.0);
    let fstat = ((sse0_train - sse_train) / q) / (sse_train / dof).max(f64::MIN_POSITIVE);
    let f_p = stats::f_sf(fstat, q, dof);
    let e0 = &fit.resid[nt..];
    let sse_val = dot(&e, &e);
    // Paired block test on validation.
    let nv = n - nt;
    let b = opts.blocks.min(nv / 10).max(2);
    let d: Vec<f64> = (0..b)
        .map(|k| {
            let (lo, hi) = (k * nv / b, (k + 1) * nv / b);
            (dot(&e0[lo..hi], &e0[lo..hi]) - dot(&e[lo..hi], &e[lo..hi])) / (hi - lo) as f64
        })
        .collect();
    // Two one-sided tests on the block means, combined by Bonferroni (p = 2·min): a sign test
    // (how many blocks got better, against Binomial(b, ½)), which holds when the improvement
    // is everywhere but uneven in size, and a t-test (Diebold–Mariano with block averaging:
    // block means of a few hundred samples are close to normal and nearly independent even
    // when the residual is coloured), which holds when the improvement is large in most
    // blocks but a few get worse (one effect masking another: a non-linearity under a
    // warm-up drift). Either alone misses one of the two.
    let k = d.iter().filter(|v| **v > 0.0).count();
    let p_sign = stats::binomial_upper_tail(k, b);
    let p_t = stats::mean_greater_than_zero_p(&d);
    let p_value = (2.0 * p_sign.min(p_t)).min(1.0);
    Some(Score {
        sse_val,
        sse_train,
        p_value,
        f_p,
    })
}
