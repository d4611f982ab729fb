//! `steadytip fit-hysteresis`: identify the piezo hysteresis model from a drive/displacement
//! record, report its error on held-back data, write the model file the actuation stage
//! loads, and optionally track a desired trajectory with the inverse.
//!
//! The split is the bench's rule: fit on the first half of the record, validate on the second
//! half. The model runs over the whole record (its play states at the start of the second
//! half come from the first), and only the second half is scored. Every structural choice
//! (operators, dead-zones, delay) is made inside the first half (see
//! `steadytip_fit::hysteresis`).

use super::{Execute, Outcome};
use crate::CliError;
use serde::Serialize;
use std::path::{Path, PathBuf};
use steadytip_datasets::piezo::{self, Drive, PiezoRecord};
use steadytip_datasets::table;
use steadytip_fit::{fit, FitOptions};
use steadytip_models::hysteresis::{
    simulate_from, ErrorStats, HysteresisModelFile, InverseHysteresis, ModelKind,
};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum KindArg {
    Linear,
    Pi,
    Mpi,
    Rdpi,
}

impl From<KindArg> for ModelKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Linear => ModelKind::Linear,
            KindArg::Pi => ModelKind::Pi,
            KindArg::Mpi => ModelKind::Mpi,
            KindArg::Rdpi => ModelKind::Rdpi,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Drive/displacement record: the PICMA layout (7-column `Model_Vi_Do.dat` or the
    /// 11-column test file, 200 Hz), or any delimited table with `--input` and `--output`.
    pub data: PathBuf,
    /// Drive column (V) of a delimited table of any layout, by header name or 1-based number
    /// (a header row is optional; see `steadytip_datasets::table`).
    #[arg(long, requires = "output")]
    pub input: Option<String>,
    /// Displacement column (µm) of that table.
    #[arg(long, requires = "input")]
    pub output: Option<String>,
    /// Time column (s) of that table: the sample rate is its median step.
    #[arg(long, requires = "input")]
    pub time: Option<String>,
    /// Sample rate, Hz: needed for a table without `--time` (with it, they must agree within
    /// 1 %); for the PICMA layout, instead of its 200 Hz.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Model family to fit and write.
    #[arg(long, value_enum, default_value = "mpi")]
    pub model: KindArg,
    /// Number of play operators: `auto` (chosen on data held back from the fit) or N.
    #[arg(long, default_value = "auto")]
    pub operators: String,
    /// Write the fitted model here (TOML, format in its header comment).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also track the desired trajectory of this test record (`Test_Vi_Do_Di.dat`) with the
    /// inverse, simulated through the fitted forward model.
    #[arg(long)]
    pub track: Option<PathBuf>,
    /// Fit every family (linear, pi with 25 operators and auto, mpi, rdpi) and print them
    /// side by side with the published figures.
    #[arg(long)]
    pub compare: bool,
    /// Write the written model's residuals over the whole record here (CSV: sample, drive_v,
    /// measured_um, predicted_um, residual_um), for finding what the model misses.
    #[arg(long)]
    pub residuals: Option<PathBuf>,
    /// Add the creep term (first-order lags of the drive, time constants 0.5–32 s).
    #[arg(long)]
    pub creep: bool,
    /// The drive (V) the stack rested at before each record starts (both piezo records start
    /// with a step from rest: −123 µm at 1.8 V on the first sample, −100 µm a cycle later).
    /// Default: at rest at the first sample's drive.
    #[arg(long)]
    pub pre_drive_v: Option<f64>,
    /// Longest pure delay tried, s (every sample up to ten, beyond that a grid of ten and then
    /// every sample around its best).
    #[arg(long, default_value_t = 0.015)]
    pub max_delay_s: f64,
}

/// The record: the table's `--input`/`--output` columns, or the PICMA layout.
fn record(a: &Args) -> Result<PiezoRecord, CliError> {
    let at = |e: String| cfg_err(format!("{}: {e}", a.data.display()));
    let (Some(input), Some(output)) = (&a.input, &a.output) else {
        let mut rec = piezo::read(&a.data).map_err(cfg_err)?;
        if let Some(r) = a.rate {
            if !(r.is_finite() && r > 0.0) {
                return Err(at(format!("--rate {r}: must be a positive number of Hz")));
            }
            rec.sample_rate_hz = r;
        }
        return Ok(rec);
    };
    let t = table::read(&a.data).map_err(cfg_err)?;
    let rate = t.sample_rate_hz(a.time.as_deref(), a.rate).map_err(at)?;
    let col = |c: &str| -> Result<Vec<f64>, CliError> {
        let v = t.column(c).map_err(cfg_err)?;
        match v.iter().position(|x| !x.is_finite()) {
            Some(i) => Err(at(format!("column {c:?}: no number at data row {}", i + 1))),
            None => Ok(v.to_vec()),
        }
    };
    Ok(PiezoRecord {
        path: a.data.clone(),
        sample_rate_hz: rate,
        drive_v: col(input)?,
        disp_um: col(output)?,
        desired_um: None,
    })
}

/// Whether `path` is the named file of the PICMA set, whose published figures are printed
/// beside ours.
fn is_picma(path: &Path, name: &str) -> bool {
    path.file_name().is_some_and(|f| f == name)
}

#[derive(Debug, Serialize)]
struct ModelReport {
    model: &'static str,
    operators: usize,
    deadzones: usize,
    delay_samples: usize,
    fit_rmse_um: f64,
    validation: ErrorStats,
    validation_rmse_pct_pp: f64,
    validation_max_pct_pp: f64,
    anchor_rmse_um: Option<f64>,
}

#[derive(Debug, Serialize)]
struct TrackLine {
    what: String,
    rmse_um: f64,
    max_um: f64,
    rmse_pct_pp: f64,
    max_pct_pp: f64,
    anchor_rmse_um: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    data: String,
    sample_rate_hz: f64,
    fit_samples: usize,
    validation_samples: usize,
    models: Vec<ModelReport>,
    tracking: Vec<TrackLine>,
    /// The longest delay searched, samples: a model whose delay is this may want a longer one.
    max_delay_samples: usize,
}

fn cfg_err(e: impl std::fmt::Display) -> CliError {
    CliError::Usage(e.to_string())
}

impl Execute for Args {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        let operators = match a.operators.as_str() {
            "auto" => None,
            s => Some(s.parse::<usize>().ok().filter(|&n| n >= 1).ok_or_else(|| {
                cfg_err(format!(
                    "--operators: expected `auto` or an integer >= 1 (got {s:?})"
                ))
            })?),
        };
        if !(a.max_delay_s.is_finite() && (0.0..=1.0).contains(&a.max_delay_s)) {
            return Err(cfg_err(format!(
                "--max-delay-s: 0..=1 s (got {})",
                a.max_delay_s
            )));
        }
        let rec = record(&a)?;
        let max_delay = (a.max_delay_s * rec.sample_rate_hz).round() as usize;
        let n_fit = rec.drive_v.len() / 2;
        let anchor = |v: f64| is_picma(&a.data, "Model_Vi_Do.dat").then_some(v);
        let mut runs: Vec<(ModelKind, Option<usize>, bool, Option<f64>)> = vec![];
        if a.compare {
            runs.push((ModelKind::Linear, None, false, anchor(3.34)));
            runs.push((ModelKind::Pi, Some(25), false, anchor(0.41)));
            runs.push((ModelKind::Pi, operators, false, None));
            runs.push((ModelKind::Mpi, operators, false, anchor(0.29)));
            runs.push((ModelKind::Rdpi, operators, false, None));
            runs.push((ModelKind::Mpi, operators, true, None));
            runs.push((ModelKind::Rdpi, operators, true, None));
        } else {
            runs.push((a.model.into(), operators, a.creep, None));
        }
        let mut models = vec![];
        let mut chosen: Option<HysteresisModelFile> = None;
        for (kind, ops, creep, anchor) in runs {
            let spec = FitSpec {
                kind,
                operators: ops,
                creep,
                max_delay,
                pre_drive_v: a.pre_drive_v,
            };
            let (m, r) = fit_one(&rec, n_fit, &spec, anchor)?;
            // The written model is the requested one.
            if kind == ModelKind::from(a.model) && ops == operators && creep == a.creep {
                chosen = Some(m);
            }
            models.push(r);
        }
        let chosen =
            chosen.ok_or_else(|| cfg_err("internal: the requested model was not fitted"))?;
        let tracking = match &a.track {
            Some(p) => track(&chosen, p, a.pre_drive_v)?,
            None => vec![],
        };
        let report = Report {
            data: a.data.display().to_string(),
            sample_rate_hz: rec.sample_rate_hz,
            fit_samples: n_fit,
            validation_samples: rec.drive_v.len() - n_fit,
            models,
            tracking,
            max_delay_samples: max_delay,
        };
        if let Some(p) = &a.residuals {
            let pred = simulate_from(&chosen, a.pre_drive_v, &rec.drive_v).map_err(cfg_err)?;
            let mut text = String::from("sample,drive_v,measured_um,predicted_um,residual_um\n");
            for (k, ((x, z), p)) in rec.drive_v.iter().zip(&rec.disp_um).zip(&pred).enumerate() {
                text.push_str(&format!("{k},{x},{z},{p},{}\n", z - p));
            }
            std::fs::write(p, text)
                .map_err(|e| CliError::Io(format!("write {}: {e}", p.display())))?;
        }
        if let Some(out) = &a.out {
            let text = chosen.to_toml_string().map_err(cfg_err)?;
            std::fs::write(out, text)
                .map_err(|e| CliError::Io(format!("write {}: {e}", out.display())))?;
        }
        let text = print_report(&report, a.out.as_deref());
        Ok(Outcome::report(&report, text))
    }
}

struct FitSpec {
    kind: ModelKind,
    operators: Option<usize>,
    creep: bool,
    max_delay: usize,
    pre_drive_v: Option<f64>,
}

fn fit_one(
    rec: &PiezoRecord,
    n_fit: usize,
    spec: &FitSpec,
    anchor: Option<f64>,
) -> Result<(HysteresisModelFile, ModelReport), CliError> {
    let mut opts = FitOptions::new(spec.kind);
    opts.operators = spec.operators;
    opts.max_delay_samples = spec.max_delay;
    opts.creep = spec.creep;
    opts.pre_drive_v = spec.pre_drive_v;
    let out = fit(
        &rec.drive_v[..n_fit],
        &rec.disp_um[..n_fit],
        rec.sample_rate_hz,
        &opts,
    )
    .map_err(|e| cfg_err(format!("{}: {e}", rec.path.display())))?;
    let mut model = out.model;
    let pred = simulate_from(&model, spec.pre_drive_v, &rec.drive_v).map_err(cfg_err)?;
    let val = ErrorStats::of(&pred[n_fit..], &rec.disp_um[n_fit..])
        .ok_or_else(|| cfg_err(format!("{}: no validation samples", rec.path.display())))?;
    let f = model.fit.get_or_insert_with(Default::default);
    f.data = rec.path.display().to_string();
    f.validation_samples = rec.drive_v.len() - n_fit;
    f.validation_rmse_um = val.rmse_um;
    f.validation_max_um = val.max_um;
    f.validation_pp_um = val.pp_um;
    let report = ModelReport {
        model: if spec.creep {
            match spec.kind {
                ModelKind::Mpi => "mpi+creep",
                ModelKind::Rdpi => "rdpi+creep",
                ModelKind::Pi => "pi+creep",
                ModelKind::Linear => "linear+creep",
            }
        } else {
            spec.kind.name()
        },
        operators: f.operators,
        deadzones: f.deadzones,
        delay_samples: f.delay_samples,
        fit_rmse_um: f.fit_rmse_um,
        validation: val,
        validation_rmse_pct_pp: val.rmse_pct(),
        validation_max_pct_pp: val.max_pct(),
        anchor_rmse_um: anchor,
    };
    Ok((model, report))
}

const SETTLE_SAMPLES: usize = 200;

/// Tracking error of `pos` against `desired` over the segments labelled `label`: each
/// segment's mean is removed from both (the sensor offset is arbitrary, as upstream does).
fn seg_error(
    pos: &[f64],
    desired: &[f64],
    segs: &[(std::ops::Range<usize>, Drive)],
    pick: impl Fn(Drive) -> bool,
) -> Option<ErrorStats> {
    let (mut e_all, mut d_all) = (vec![], vec![]);
    for (r, _) in segs.iter().filter(|(_, l)| pick(*l)) {
        // The first cycle of a run is the stack settling after the switch (the first one of
        // the record starts with a step from rest): scored from the second cycle on.
        let r = (r.start + SETTLE_SAMPLES).min(r.end)..r.end.min(pos.len()).min(desired.len());
        if r.is_empty() {
            continue;
        }
        let mp = pos[r.clone()].iter().sum::<f64>() / r.len() as f64;
        let md = desired[r.clone()].iter().sum::<f64>() / r.len() as f64;
        for k in r {
            e_all.push(pos[k] - mp);
            d_all.push(desired[k] - md);
        }
    }
    ErrorStats::of(&e_all, &d_all)
}

fn line(what: &str, s: Option<ErrorStats>, anchor: Option<f64>) -> Option<TrackLine> {
    s.map(|s| TrackLine {
        what: what.to_string(),
        rmse_um: s.rmse_um,
        max_um: s.max_um,
        rmse_pct_pp: s.rmse_pct(),
        max_pct_pp: s.max_pct(),
        anchor_rmse_um: anchor,
    })
}

fn track(
    model: &HysteresisModelFile,
    path: &Path,
    pre_drive_v: Option<f64>,
) -> Result<Vec<TrackLine>, CliError> {
    let rec = piezo::read(path).map_err(cfg_err)?;
    let bad = |why: &str| cfg_err(format!("{}: {why}", path.display()));
    let anchor = |v: f64| is_picma(path, "Test_Vi_Do_Di.dat").then_some(v);
    let desired = rec
        .desired_um
        .clone()
        .ok_or_else(|| bad("no desired-displacement column (need the 11-column test file)"))?;
    let (a, b) = rec
        .linear_map()
        .ok_or_else(|| bad("cannot find the uncompensated linear drive map"))?;
    let segs = rec.segments(SETTLE_SAMPLES);
    let tracking = |l: Drive| l != Drive::Idle;
    let n = desired.len();
    // The rig itself: the sensor reads sample k's drive at k + 1 (upstream PhaseLag = 1).
    let meas_aligned: Vec<f64> = (0..n).map(|k| rec.disp_um[(k + 1).min(n - 1)]).collect();
    let mut out = vec![];
    out.extend(line(
        "recorded, uncompensated runs (rig)",
        seg_error(&meas_aligned, &desired, &segs, |l| l == Drive::Linear),
        anchor(1.68),
    ));
    out.extend(line(
        "recorded, with Aye & Ang's inverse (rig)",
        seg_error(&meas_aligned, &desired, &segs, |l| l == Drive::Compensated),
        anchor(0.58),
    ));
    // Our forward model predicting the rig's measurement (a check on the plant model used
    // below); the model's own delay is inside `simulate`.
    let pred = simulate_from(model, pre_drive_v, &rec.drive_v).map_err(cfg_err)?;
    let pred_err = seg_error(&pred, &meas_aligned, &segs, tracking);
    out.extend(line(
        "fitted model predicting the rig's measurement",
        pred_err,
        None,
    ));
    // Simulated tracking through the fitted forward model.
    let dt = 1.0 / rec.sample_rate_hz;
    let linear_drive: Vec<f64> = desired.iter().map(|d| a + b * d).collect();
    let sim_lin = simulate_from(model, pre_drive_v, &linear_drive).map_err(cfg_err)?;
    out.extend(line(
        "sim: uncompensated (the rig's linear drive)",
        seg_error(&sim_lin, &desired, &segs, tracking),
        anchor(1.68),
    ));
    // The inverse works around the operating point the linear drive reaches.
    let z_ref = sim_lin.iter().sum::<f64>() / n as f64;
    let delay = (model.delay_s * model.sample_rate_hz).round() as usize;
    let mut inv = InverseHysteresis::new(model).map_err(cfg_err)?;
    inv.reset(pre_drive_v.unwrap_or(a));
    // A delay of d samples is met by asking the inverse for the target d samples ahead.
    let inv_drive: Vec<f64> = (0..n)
        .map(|k| inv.step(z_ref + desired[(k + delay).min(n - 1)], dt))
        .collect();
    let sim_inv = simulate_from(model, pre_drive_v, &inv_drive).map_err(cfg_err)?;
    out.extend(line(
        &format!(
            "sim: our {} inverse, plant = the same model",
            model.model.name()
        ),
        seg_error(&sim_inv, &desired, &segs, tracking),
        anchor(0.58),
    ));
    // Through its own forward model the inverse is exact by construction, so the line above
    // only checks the inversion. The informative plant is one fitted on the test record
    // itself (another day, other conditions than the model's record): the same structure
    // refitted there, our inverse's drive unchanged.
    let fit_info = model.fit.clone().unwrap_or_default();
    let mut opts = FitOptions::new(model.model);
    opts.operators = Some(fit_info.operators.max(1));
    opts.deadzones = (fit_info.deadzones > 0).then_some(fit_info.deadzones);
    opts.creep = !model.creep.time_constants_s.is_empty();
    opts.pre_drive_v = pre_drive_v;
    let plant = fit(&rec.drive_v, &rec.disp_um, rec.sample_rate_hz, &opts)
        .map_err(|e| bad(&e.to_string()))?
        .model;
    let plant_lin = simulate_from(&plant, pre_drive_v, &linear_drive).map_err(cfg_err)?;
    out.extend(line(
        "sim: uncompensated, plant fitted on the test record",
        seg_error(&plant_lin, &desired, &segs, tracking),
        anchor(1.68),
    ));
    let plant_inv = simulate_from(&plant, pre_drive_v, &inv_drive).map_err(cfg_err)?;
    out.extend(line(
        &format!(
            "sim: our {} inverse, plant fitted on the test record",
            model.model.name()
        ),
        seg_error(&plant_inv, &desired, &segs, tracking),
        anchor(0.58),
    ));
    if inv_drive.iter().any(|v| !v.is_finite()) {
        return Err(bad("the inverse produced a non-finite drive"));
    }
    Ok(out)
}

fn print_report(r: &Report, out: Option<&Path>) -> String {
    let mut o = String::new();
    outln!(
        o,
        "{}: fit on samples 0..{}, validate on {}..{} ({} Hz)",
        r.data,
        r.fit_samples,
        r.fit_samples,
        r.fit_samples + r.validation_samples,
        r.sample_rate_hz
    );
    outln!(
        o,
        "{:<10} {:>4} {:>3} {:>5} {:>9} {:>9} {:>7} {:>9} {:>7} {:>9}",
        "model",
        "ops",
        "dz",
        "delay",
        "fit_um",
        "val_um",
        "%pp",
        "max_um",
        "%pp",
        "anchor_um"
    );
    for m in &r.models {
        outln!(
            o,
            "{:<10} {:>4} {:>3} {:>5} {:>9.3} {:>9.3} {:>7.2} {:>9.3} {:>7.2} {:>9}",
            m.model,
            m.operators,
            m.deadzones,
            m.delay_samples,
            m.fit_rmse_um,
            m.validation.rmse_um,
            m.validation_rmse_pct_pp,
            m.validation.max_um,
            m.validation_max_pct_pp,
            m.anchor_rmse_um
                .map(|v| format!("{v:.2}"))
                .unwrap_or("-".into())
        );
    }
    if r.max_delay_samples > 0
        && r.models
            .iter()
            .any(|m| m.delay_samples == r.max_delay_samples)
    {
        outln!(
            o,
            "note: a delay of {} samples is the longest searched (--max-delay-s): a longer one may fit better",
            r.max_delay_samples
        );
    }
    if !r.tracking.is_empty() {
        outln!(
            o,
            "\ntracking of the desired trajectory (segment means removed):"
        );
        outln!(
            o,
            "{:<56} {:>8} {:>7} {:>8} {:>7} {:>9}",
            "",
            "rmse_um",
            "%pp",
            "max_um",
            "%pp",
            "anchor_um"
        );
        for t in &r.tracking {
            outln!(
                o,
                "{:<56} {:>8.3} {:>7.2} {:>8.3} {:>7.2} {:>9}",
                t.what,
                t.rmse_um,
                t.rmse_pct_pp,
                t.max_um,
                t.max_pct_pp,
                t.anchor_rmse_um
                    .map(|v| format!("{v:.2}"))
                    .unwrap_or("-".into())
            );
        }
    }
    if let Some(p) = out {
        outln!(o, "\nwrote {}", p.display());
    }
    o
}
