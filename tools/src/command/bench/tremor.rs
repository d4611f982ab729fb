//! `steadytip bench tremor`: the tremor scoring set-up, for every filter on every recording.
//!
//! Set-up (fixed, so figures compare with the published anchors): positions in µm; per axis,
//! reference tremor = zero-phase 2nd-order Butterworth band-pass 6–16 Hz of (x − zero-phase
//! 2nd-order Butterworth low-pass 2 Hz of x); the estimate at sample k uses the recording up to
//! and including k; % removed = 100·(1 − RMS(ref − est)/RMS(ref)) over samples from 2 s on; mean
//! over x, y, z per file, then over files. At latency L the filter's prediction made at sample
//! k (over L) is scored against the reference at k + L, interpolated between its samples when
//! L is not a whole number of them (2 ms at 250 Hz is half a sample): the latency asked for,
//! not one rounded to the sample grid. "Last value" scores the unpredicted estimate of k there.
//! Every recording is trimmed at its first step > 1 mm (data README).
//!
//! One configuration per filter for all recordings: the defaults of `TremorConfig`, or the
//! `[tremor]` section of `--config`; nothing is tuned per file. The causal least-squares FIR
//! anchors are fitted here too — on all files, leave-one-out (the honest figure for unseen
//! data) and per file (the oracle) — so steadytip's and the anchors' figures come from one run.

// Per-sample code indexes several parallel series (axes, estimates, references) with one
// index; zipping them would be harder to read.
#![allow(clippy::needless_range_loop)]

use super::super::{Execute, Outcome};
use crate::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;
use steadytip_datasets::m2s2;
use steadytip_models::tremor::common::FreqTracker;
use steadytip_models::tremor::zerophase::{filtfilt, interpolate, removed_pct, Reference};
use steadytip_models::{FilterKind, TremorBank, TremorConfig};
use steadytip_sim::{Instrument, Scenario, SimConfig};

#[derive(clap::Args)]
pub struct TremorArgs {
    /// Recordings: CSV files of the M2S2 layout (index, x, y, z[, force]; mm; 250 Hz) or
    /// folders of them.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Actuation latency the tremor is predicted over, ms.
    #[arg(long, default_value_t = 2.0)]
    pub latency_ms: f64,
    /// TOML file whose `[tremor]` section sets the filters' parameters (else the defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seconds of each simulated scenario (hold, pointing, circle) at 2 kHz; 0 = none.
    #[arg(long, default_value_t = 20.0)]
    pub sim_s: f64,
    /// Sample rate of the recordings, Hz.
    #[arg(long, default_value_t = m2s2::RATE_HZ)]
    pub rate_hz: f64,
}

/// Samples excluded from scoring: the first 2 s (filters converge).
const SCORE_FROM_S: f64 = 2.0;
/// Taps of the least-squares FIR anchors.
const FIR_TAPS: usize = 64;

/// The anchor figures (docs/performance.md, "Tremor filters"): mean % removed on the 8 shared files at 0 ms and at 2 ms.
fn anchor(name: &str) -> (Option<f64>, Option<f64>) {
    match name {
        "wflc" => (Some(21.0), None),
        "flc" => (Some(21.7), None),
        "wflc_flc" => (Some(22.0), None),
        "bmflc" => (Some(7.8), None),
        "bandpass" => (Some(9.8), None),
        "kf" => (Some(34.5), Some(32.8)),
        "lsfir_all" => (Some(37.4), None),
        "lsfir_oracle" => (Some(48.2), Some(46.2)),
        _ => (None, None),
    }
}

/// One row of the JSON `results`: the scoring set-up's fields.
#[derive(Debug, Clone, Serialize)]
pub struct ResultRow {
    pub file: String,
    pub filter: String,
    pub tremor_removed_pct: f64,
    pub tremor_removed_pct_at_latency: f64,
    pub delay_ms: f64,
    pub us_per_sample: f64,
}

/// Further figures per file and filter.
#[derive(Debug, Clone, Serialize)]
pub struct DetailRow {
    pub file: String,
    pub filter: String,
    /// % removed at latency if the current estimate of k − h were used for k (no prediction).
    pub last_value_pct_at_latency: f64,
    /// RMS of the 2 Hz zero-phase low-pass of the estimate: voluntary motion taken as tremor.
    pub voluntary_distortion_um: f64,
    /// Sim only: RMS error of the frequency estimate against that of the true tremor.
    pub freq_error_hz: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SummaryRow {
    pub filter: String,
    pub mean_removed_pct: f64,
    pub mean_removed_pct_at_latency: f64,
    pub mean_last_value_pct_at_latency: f64,
    pub anchor_pct: Option<f64>,
    pub anchor_pct_at_latency: Option<f64>,
    pub mean_delay_ms: f64,
    pub us_per_sample: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub latency_ms: f64,
    /// The latency in samples of the recordings (fractional: the reference is interpolated).
    pub horizon_samples: f64,
    pub results: Vec<ResultRow>,
    pub details: Vec<DetailRow>,
    pub summary: Vec<SummaryRow>,
    pub sim_summary: Vec<SummaryRow>,
}

struct Recording {
    name: String,
    x_um: [Vec<f64>; 3],
    ref_um: [Vec<f64>; 3],
}

fn load(args: &TremorArgs, reference: &Reference) -> Result<Vec<Recording>, String> {
    let mut files = Vec::new();
    for d in &args.data {
        if d.is_dir() {
            let found = m2s2::csv_files(d).map_err(|e| e.to_string())?;
            if found.is_empty() {
                return Err(format!("{}: no .csv files in this folder", d.display()));
            }
            files.extend(found);
        } else if d.is_file() {
            files.push(d.clone());
        } else {
            return Err(format!("{}: no such file or folder", d.display()));
        }
    }
    let min_samples = ((SCORE_FROM_S + 1.0) * args.rate_hz).ceil() as usize;
    files
        .iter()
        .map(|f| {
            let r = m2s2::read(f).map_err(|e| e.to_string())?.trimmed();
            if r.len() < min_samples {
                return Err(format!(
                    "{}: too short: {} samples before the first >{} mm jump, need {} ({} s)",
                    f.display(),
                    r.len(),
                    m2s2::TRIM_STEP_MM,
                    min_samples,
                    SCORE_FROM_S + 1.0
                ));
            }
            let x_um = [r.axis_um(0), r.axis_um(1), r.axis_um(2)];
            let tremor = |x: &[f64]| {
                reference
                    .tremor(x)
                    .ok_or_else(|| format!("{}: too short to filter", f.display()))
            };
            let ref_um = [tremor(&x_um[0])?, tremor(&x_um[1])?, tremor(&x_um[2])?];
            Ok(Recording {
                name: name_of(f),
                x_um,
                ref_um,
            })
        })
        .collect()
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

fn base_config(args: &TremorArgs) -> Result<TremorConfig, String> {
    let Some(p) = &args.config else {
        return Ok(TremorConfig::default());
    };
    let text = std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| format!("{}: {e}", p.display()))?;
    let section = table
        .get("tremor")
        .cloned()
        .unwrap_or(toml::Value::Table(table));
    section
        .try_into()
        .map_err(|e| format!("{}: [tremor]: {e}", p.display()))
}

/// `reference` at each sample + `h` samples (h ≥ 0), interpolated between its samples; as long
/// as the reference reaches.
fn ahead(reference: &[f64], h: f64) -> Vec<f64> {
    let n = reference.len();
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 + h;
        let i = (t + 1e-9).floor() as usize;
        let u = t - i as f64;
        if u < 1e-9 {
            if i >= n {
                break;
            }
            out.push(reference[i]);
        } else {
            if i + 2 >= n {
                break;
            }
            // Before the reference's second sample there is no node before the interval; the
            // scored span starts seconds later.
            out.push(match i {
                0 => 0.0,
                _ => interpolate(
                    [
                        reference[i - 1],
                        reference[i],
                        reference[i + 1],
                        reference[i + 2],
                    ],
                    u,
                ),
            });
        }
    }
    out
}

/// What one filter produced on one axis.
struct AxisRun {
    est: Vec<f64>,
    pred: Vec<f64>,
    freq: Vec<f64>,
}

/// Runs one filter on the three axes of a recording; returns the runs and the cost per sample
/// per axis, µs.
fn run_axes(cfg: &TremorConfig, x_um: &[Vec<f64>; 3]) -> Result<(Vec<AxisRun>, f64), String> {
    let mut f = TremorBank::new(cfg).map_err(|e| format!("tremor.{e}"))?;
    let n = x_um[0].len();
    let mut runs: Vec<AxisRun> = (0..3)
        .map(|_| AxisRun {
            est: Vec::with_capacity(n),
            pred: Vec::with_capacity(n),
            freq: Vec::with_capacity(n),
        })
        .collect();
    let t0 = Instant::now();
    for k in 0..n {
        // The filters take metres, like the stage.
        let e = f.step([x_um[0][k] * 1e-6, x_um[1][k] * 1e-6, x_um[2][k] * 1e-6]);
        for (r, e) in runs.iter_mut().zip(e) {
            r.est.push(e.tremor * 1e6);
            r.pred.push(e.pred * 1e6);
            r.freq.push(e.freq_hz);
        }
    }
    let us = t0.elapsed().as_secs_f64() * 1e6 / (3 * n.max(1)) as f64;
    Ok((runs, us))
}

/// Lag (ms) at which the estimate best matches the reference: positive = the estimate is late.
/// Cross-correlation peak over ±40 ms, refined by a parabola through the three best lags.
fn delay_ms(est: &[f64], reference: &[f64], from: usize, rate_hz: f64) -> f64 {
    let max_lag = (0.04 * rate_hz).ceil() as isize;
    let n = est.len().min(reference.len()) as isize;
    let corr = |lag: isize| -> f64 {
        let mut s = 0.0;
        for k in (from as isize + max_lag)..(n - max_lag) {
            s += est[k as usize] * reference[(k - lag) as usize];
        }
        s
    };
    let c: Vec<f64> = (-max_lag..=max_lag).map(corr).collect();
    let (i, _) =
        c.iter().enumerate().fold(
            (0, f64::NEG_INFINITY),
            |b, (i, v)| if *v > b.1 { (i, *v) } else { b },
        );
    let mut lag = i as f64 - max_lag as f64;
    if i > 0 && i + 1 < c.len() {
        let (a, b, d) = (c[i - 1], c[i], c[i + 1]);
        let den = a - 2.0 * b + d;
        if den < 0.0 {
            lag += 0.5 * (a - d) / den;
        }
    }
    lag * 1e3 / rate_hz
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

/// Per-file figures of one estimate set (3 axes).
struct FileScore {
    pct: f64,
    pct_lat: f64,
    last_lat: f64,
    delay_ms: f64,
    distortion_um: f64,
}

/// `refs`: the reference per axis, and the reference at the latency ahead ([`ahead`]).
fn score_file(
    runs: &[AxisRun],
    refs: &[Vec<f64>; 3],
    aheads: &[Vec<f64>; 3],
    from: usize,
    rate_hz: f64,
    lowpass: &steadytip_models::tremor::zerophase::Tf,
) -> Result<FileScore, String> {
    let mut s = FileScore {
        pct: 0.0,
        pct_lat: 0.0,
        last_lat: 0.0,
        delay_ms: 0.0,
        distortion_um: 0.0,
    };
    for ((r, rf), ra) in runs.iter().zip(refs).zip(aheads) {
        let bad = || "nothing to score after 2 s".to_string();
        s.pct += removed_pct(rf, &r.est, from).ok_or_else(bad)? / 3.0;
        s.pct_lat += removed_pct(ra, &r.pred, from).ok_or_else(bad)? / 3.0;
        s.last_lat += removed_pct(ra, &r.est, from).ok_or_else(bad)? / 3.0;
        s.delay_ms += delay_ms(&r.est, rf, from, rate_hz) / 3.0;
        let lp = filtfilt(lowpass, &r.est).ok_or_else(bad)?;
        s.distortion_um += rms(&lp[from..]) / 3.0;
    }
    Ok(s)
}

type NormalEq = (DMatrix<f64>, DVector<f64>);

/// Normal equations of the causal FIR anchors on one axis of one file: regressors
/// x[k−j] − x[k] (j = 1..taps−1: offset-free, no DC gain like the reference), target
/// `target[k]` (the reference, or the reference ahead), rows from 2 s.
fn fir_normal_eq(x: &[f64], target: &[f64], from: usize) -> NormalEq {
    let m = FIR_TAPS - 1;
    let mut a = DMatrix::<f64>::zeros(m, m);
    let mut b = DVector::<f64>::zeros(m);
    let mut phi = DVector::<f64>::zeros(m);
    for k in from.max(FIR_TAPS)..x.len().min(target.len()) {
        for j in 0..m {
            phi[j] = x[k - j - 1] - x[k];
        }
        a.syger(1.0, &phi, &phi, 1.0);
        b.axpy(target[k], &phi, 1.0);
    }
    (a, b)
}

fn fir_solve(a: &DMatrix<f64>, b: &DVector<f64>) -> Result<DVector<f64>, String> {
    // A whisker of ridge (1e-9 of the mean diagonal) only guards against an exactly singular
    // system (a frozen recording); it changes nothing measurable otherwise.
    let ridge = 1e-9 * a.trace() / a.nrows() as f64;
    let mut a = a.clone();
    for i in 0..a.nrows() {
        a[(i, i)] += ridge;
    }
    a.cholesky()
        .map(|c| c.solve(b))
        .ok_or_else(|| "least-squares FIR: singular normal equations".to_string())
}

fn fir_apply(w: &DVector<f64>, x: &[f64]) -> Vec<f64> {
    let m = w.len();
    (0..x.len())
        .map(|k| {
            if k < m + 1 {
                return 0.0;
            }
            (0..m).map(|j| w[j] * (x[k - j - 1] - x[k])).sum()
        })
        .collect()
}

fn run_bench(args: &TremorArgs) -> Result<Outcome, String> {
    if !(args.latency_ms.is_finite() && (0.0..=50.0).contains(&args.latency_ms)) {
        return Err(format!(
            "--latency-ms must be in 0..=50 (got {})",
            args.latency_ms
        ));
    }
    if !(args.sim_s.is_finite() && args.sim_s >= 0.0 && args.sim_s <= 600.0) {
        return Err(format!("--sim-s must be in 0..=600 (got {})", args.sim_s));
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 40.0) {
        return Err(format!(
            "--rate-hz must be > 40 (the band reaches 16 Hz; got {})",
            args.rate_hz
        ));
    }
    let rate = args.rate_hz;
    let reference = Reference::new(rate).map_err(|e| e.to_string())?;
    let base = base_config(args)?;
    let recs = load(args, &reference)?;
    let h = args.latency_ms * 1e-3 * rate;
    let aheads: Vec<[Vec<f64>; 3]> = recs
        .iter()
        .map(|r| std::array::from_fn(|a| ahead(&r.ref_um[a], h)))
        .collect();
    let from = (SCORE_FROM_S * rate).round() as usize;

    let kinds = FilterKind::ALL;
    let sims: Vec<Scenario> = if args.sim_s > 0.0 {
        vec![Scenario::Hold, Scenario::Pointing, Scenario::Circle]
    } else {
        vec![]
    };
    let steps = (recs.len() * (kinds.len() + 3) + sims.len() * kinds.len()) as u64;
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("{prefix} {bar:30} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix("bench tremor");

    let mut results = Vec::new();
    let mut details = Vec::new();
    let mut per_filter: Vec<(String, Vec<FileScore>, f64)> = Vec::new();

    for kind in kinds {
        let mut cfg = base.clone();
        cfg.rate_hz = rate;
        cfg.filter = kind;
        cfg.latency_ms = args.latency_ms;
        cfg.validate()
            .map_err(|e| format!("filter {}: {e}", kind.name()))?;
        let mut scores = Vec::new();
        let mut us_sum = 0.0;
        for (rec, ah) in recs.iter().zip(&aheads) {
            bar.set_message(format!("{} {}", kind.name(), rec.name));
            let (runs, us) = run_axes(&cfg, &rec.x_um)?;
            let s = score_file(&runs, &rec.ref_um, ah, from, rate, &reference.lowpass)
                .map_err(|e| format!("{}: {e}", rec.name))?;
            push_rows(
                &mut results,
                &mut details,
                &rec.name,
                kind.name(),
                &s,
                us,
                None,
            );
            us_sum += us;
            scores.push(s);
            bar.inc(1);
        }
        per_filter.push((kind.name().into(), scores, us_sum / recs.len() as f64));
    }

    // Least-squares FIR anchors: per axis of every file the normal equations at 0 and at h.
    // "all" pools every axis of every file, "loo" every file but the scored one, "oracle"
    // fits each axis of each file on itself (the bound for a causal linear filter).
    let eqs: Vec<[[NormalEq; 2]; 3]> = recs
        .iter()
        .zip(&aheads)
        .map(|(r, ah)| {
            std::array::from_fn(|ax| {
                let x = &r.x_um[ax];
                [
                    fir_normal_eq(x, &r.ref_um[ax], from),
                    fir_normal_eq(x, &ah[ax], from),
                ]
            })
        })
        .collect();
    let pooled = |skip: Option<usize>, lat: usize| -> NormalEq {
        let m = FIR_TAPS - 1;
        let mut a = DMatrix::<f64>::zeros(m, m);
        let mut b = DVector::<f64>::zeros(m);
        for (i, e) in eqs.iter().enumerate() {
            if Some(i) != skip {
                for axis in e {
                    a += &axis[lat].0;
                    b += &axis[lat].1;
                }
            }
        }
        (a, b)
    };
    let solve = |e: &NormalEq| fir_solve(&e.0, &e.1);
    let all = [solve(&pooled(None, 0))?, solve(&pooled(None, 1))?];
    for name in ["lsfir_all", "lsfir_loo", "lsfir_oracle"] {
        let mut scores = Vec::new();
        for (i, rec) in recs.iter().enumerate() {
            bar.set_message(format!("{name} {}", rec.name));
            let loo = if name == "lsfir_loo" && recs.len() > 1 {
                Some([solve(&pooled(Some(i), 0))?, solve(&pooled(Some(i), 1))?])
            } else {
                None
            };
            let mut runs = Vec::new();
            for (ax, x) in rec.x_um.iter().enumerate() {
                let own;
                let w = match (name, &loo) {
                    ("lsfir_oracle", _) => {
                        own = [solve(&eqs[i][ax][0])?, solve(&eqs[i][ax][1])?];
                        &own
                    }
                    (_, Some(l)) => l,
                    _ => &all,
                };
                runs.push(AxisRun {
                    est: fir_apply(&w[0], x),
                    pred: fir_apply(&w[1], x),
                    freq: vec![],
                });
            }
            let s = score_file(
                &runs,
                &rec.ref_um,
                &aheads[i],
                from,
                rate,
                &reference.lowpass,
            )
            .map_err(|e| format!("{}: {e}", rec.name))?;
            // A fitted FIR is 63 multiply-adds per sample; its cost is not a filter's cost.
            push_rows(&mut results, &mut details, &rec.name, name, &s, 0.0, None);
            scores.push(s);
            bar.inc(1);
        }
        per_filter.push((name.into(), scores, 0.0));
    }
    let summary: Vec<SummaryRow> = per_filter
        .iter()
        .map(|(name, scores, us)| summarise(name, scores, *us))
        .collect();

    // Simulated scenarios at the pipeline's 2 kHz, scored against the true tremor.
    let mut sim_per_filter: Vec<(String, Vec<FileScore>, f64)> = kinds
        .iter()
        .map(|k| (k.name().to_string(), vec![], 0.0))
        .collect();
    for sc in &sims {
        let sim_rate = steadytip_contract::RATE_HZ;
        let sim_cfg = SimConfig {
            scenario: *sc,
            ..SimConfig::default()
        };
        let mut inst = Instrument::new(&sim_cfg).map_err(|e| e.to_string())?;
        let n = (args.sim_s * sim_rate).round() as usize;
        let mut x_um: [Vec<f64>; 3] = Default::default();
        let mut truth_um: [Vec<f64>; 3] = Default::default();
        for k in 0..n {
            let (raw, truth) = inst.sample(k as u64);
            for i in 0..3 {
                x_um[i].push(raw.tracker_tip_pos_m[i] * 1e6);
                truth_um[i].push(truth.tremor_m[i] * 1e6);
            }
        }
        let name = format!("sim:{}", format!("{sc:?}").to_lowercase());
        let truth_ahead: [Vec<f64>; 3] =
            std::array::from_fn(|a| ahead(&truth_um[a], args.latency_ms * 1e-3 * sim_rate));
        let sim_from = (SCORE_FROM_S * sim_rate).round() as usize;
        let lp = Reference::new(sim_rate).map_err(|e| e.to_string())?.lowpass;
        for (ki, kind) in kinds.iter().enumerate() {
            bar.set_message(format!("{} {name}", kind.name()));
            let mut cfg = base.clone();
            cfg.rate_hz = sim_rate;
            cfg.filter = *kind;
            cfg.latency_ms = args.latency_ms;
            let (runs, us) = run_axes(&cfg, &x_um)?;
            let mut ferr = 0.0;
            for ((x, t), r) in x_um.iter().zip(&truth_um).zip(&runs) {
                let mut ft = FreqTracker::new(cfg.amp_window_s, sim_rate, [4.0, 20.0]);
                let tf: Vec<f64> = t.iter().map(|v| ft.step(*v)).collect();
                let d: Vec<f64> = (sim_from..x.len()).map(|k| r.freq[k] - tf[k]).collect();
                ferr += rms(&d) / 3.0;
            }
            let s = score_file(&runs, &truth_um, &truth_ahead, sim_from, sim_rate, &lp)
                .map_err(|e| format!("{name}: {e}"))?;
            push_rows(
                &mut results,
                &mut details,
                &name,
                kind.name(),
                &s,
                us,
                Some(ferr),
            );
            sim_per_filter[ki].1.push(s);
            sim_per_filter[ki].2 += us / sims.len() as f64;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    let sim_summary: Vec<SummaryRow> = if sims.is_empty() {
        vec![]
    } else {
        sim_per_filter
            .iter()
            .map(|(name, scores, us)| {
                let mut r = summarise(name, scores, *us);
                (r.anchor_pct, r.anchor_pct_at_latency) = (None, None);
                r
            })
            .collect()
    };
    let report = Report {
        latency_ms: args.latency_ms,
        horizon_samples: h,
        results,
        details,
        summary,
        sim_summary,
    };
    let text = table(&report, &recs, rate, args);
    Ok(Outcome::report(&report, text))
}

impl Execute for TremorArgs {
    fn run(self) -> Result<Outcome, CliError> {
        run_bench(&self).map_err(CliError::Input)
    }
}

fn push_rows(
    results: &mut Vec<ResultRow>,
    details: &mut Vec<DetailRow>,
    file: &str,
    filter: &str,
    s: &FileScore,
    us: f64,
    freq_error_hz: Option<f64>,
) {
    results.push(ResultRow {
        file: file.into(),
        filter: filter.into(),
        tremor_removed_pct: s.pct,
        tremor_removed_pct_at_latency: s.pct_lat,
        delay_ms: s.delay_ms,
        us_per_sample: us,
    });
    details.push(DetailRow {
        file: file.into(),
        filter: filter.into(),
        last_value_pct_at_latency: s.last_lat,
        voluntary_distortion_um: s.distortion_um,
        freq_error_hz,
    });
}

fn summarise(name: &str, scores: &[FileScore], us: f64) -> SummaryRow {
    let n = scores.len().max(1) as f64;
    let mean = |f: &dyn Fn(&FileScore) -> f64| scores.iter().map(f).sum::<f64>() / n;
    let (a0, al) = anchor(name);
    SummaryRow {
        filter: name.into(),
        mean_removed_pct: mean(&|s| s.pct),
        mean_removed_pct_at_latency: mean(&|s| s.pct_lat),
        mean_last_value_pct_at_latency: mean(&|s| s.last_lat),
        anchor_pct: a0,
        anchor_pct_at_latency: al,
        mean_delay_ms: mean(&|s| s.delay_ms),
        us_per_sample: us,
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.1}"))
}

fn table(r: &Report, recs: &[Recording], rate: f64, args: &TremorArgs) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "tremor bench: {} recording(s) at {rate} Hz, trimmed at the first >1 mm step, scored from {SCORE_FROM_S} s; \
         latency {} ms = {:.2} sample(s){}; kf does not predict (its prediction is its estimate)",
        recs.len(),
        args.latency_ms,
        r.horizon_samples,
        if r.horizon_samples.fract() == 0.0 {
            ""
        } else {
            ": scored against the reference interpolated between samples"
        }
    );
    let _ = writeln!(
        o,
        "{:<13} {:>9} {:>9} {:>10} {:>9} {:>11} {:>9} {:>8}",
        "filter",
        "removed%",
        "anchor%",
        "@latency%",
        "anchor@l%",
        "lastvalue%",
        "delay_ms",
        "us/samp"
    );
    for s in &r.summary {
        let _ = writeln!(
            o,
            "{:<13} {:>9.1} {:>9} {:>10.1} {:>9} {:>11.1} {:>9.1} {:>8.2}",
            s.filter,
            s.mean_removed_pct,
            opt(s.anchor_pct),
            s.mean_removed_pct_at_latency,
            opt(s.anchor_pct_at_latency),
            s.mean_last_value_pct_at_latency,
            s.mean_delay_ms,
            s.us_per_sample
        );
    }
    let _ = writeln!(o, "\nper file, % removed at 0 ms / at latency:");
    let names: Vec<&str> = r.summary.iter().map(|s| s.filter.as_str()).collect();
    let _ = write!(o, "{:<40}", "file");
    for n in &names {
        let _ = write!(o, " {n:>12}");
    }
    let _ = writeln!(o);
    for rec in recs {
        let _ = write!(o, "{:<40}", rec.name);
        for n in &names {
            let row = r
                .results
                .iter()
                .find(|x| x.file == rec.name && x.filter == *n);
            let _ = write!(
                o,
                " {:>12}",
                row.map_or("-".into(), |x| format!(
                    "{:.1}/{:.1}",
                    x.tremor_removed_pct, x.tremor_removed_pct_at_latency
                ))
            );
        }
        let _ = writeln!(o);
    }
    if !r.sim_summary.is_empty() {
        let _ = writeln!(
            o,
            "\nsimulator (2 kHz, tracker tip with noise, scored against the true tremor), per scenario % removed at 0 ms / latency, freq error Hz:"
        );
        for s in &r.sim_summary {
            let _ = write!(o, "{:<13}", s.filter);
            for (res, det) in r.results.iter().zip(&r.details) {
                if res.filter == s.filter && res.file.starts_with("sim:") {
                    let _ = write!(
                        o,
                        "  {} {:.1}/{:.1} f±{}",
                        res.file.trim_start_matches("sim:"),
                        res.tremor_removed_pct,
                        res.tremor_removed_pct_at_latency,
                        det.freq_error_hz.map_or("-".into(), |f| format!("{f:.2}"))
                    );
                }
            }
            let _ = writeln!(o, "  {:.2} us/samp", s.us_per_sample);
        }
    }
    o
}
