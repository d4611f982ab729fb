//! `steadytip bench hysteresis`: [NTU]'s "Dynamic Motion Tracking Results" on the
//! simulator's own piezo stack.
//!
//! The plant is stack 0 of the simulated manipulator (`steadytip_sim::Manipulator`, the
//! scenario `actuator-id` config): amplifier lag and slew limit, rate-dependent modified PI
//! hysteresis, creep, the 120 Hz resonance and the pure delay, integrated at 20 kHz — nothing
//! of it is known to the models below except through data.
//!
//! 1. **Training**: the record the instrument makes open loop (scenario `actuator-id`: the
//!    hand clamped, a 4-component non-stationary multisine of the drive, 0.5–12 Hz,
//!    50 ± 45 V), identified with the same code and structure as `bench control`'s inverse
//!    (`control::identification_record`, `control::fit_stack`): linear, mpi (rate
//!    independent) and rdpi (rate dependent), fitted on the first 3/4, validated on the last.
//! 2. **Tracking**: a desired extension that is not the training drive nor shaped like it —
//!    four sinusoids whose frequencies wander (1, 4, 7 and 10 Hz; the 10 Hz one across
//!    [NTU]'s 8–12 Hz tremor band) and whose amplitudes swell and fade, centred in the
//!    extension range the training record covered and spanning 80 % of it (6.8 µm p-p on the
//!    default stack; [NTU]'s 11.1 µm — its 1.02 µm rmse is 9.2 % of p-p — would run the
//!    12.5 µm stack into its hard stop), faded in from the rest extension.
//!    Each model's inverse computes the drive from the target (looking ahead by the model's
//!    delay), the drive goes through the plant, and the extension is scored against the
//!    target after a 1 s settle: rmse and max error, µm and % of the target's p-p.
//!
//! With `--tremor FILE…` the targets are real hands' tremor instead (each M2S2 recording's x
//! axis, its zero-phase 6–16 Hz band), fitted to the same span: [NTU]'s real-tremor
//! tracking, 0.64 % RMS and 2.4 % max of the max amplitude with the rate-dependent inverse.
//!
//! "No model" is the fitted linear gain's inverse ([NTU]'s "without model").

use super::super::{Execute, Outcome};
use super::{min_max, IdentifiedModel};
use crate::command::bench::control::{fit_stack, identification_record, sim_config};
use crate::CliError;
use serde::Serialize;
use std::f64::consts::TAU;
use std::path::PathBuf;
use steadytip_models::hysteresis::{ErrorStats, HysteresisModelFile, InverseHysteresis, ModelKind};
use steadytip_sim::replay::{Replay, ReplayConfig};
use steadytip_sim::{period_s, DriveConfig, Manipulator, SimConfig};

#[derive(clap::Args, Clone, Debug)]
pub struct HysteresisArgs {
    /// Seconds of the open-loop identification record (2 kHz; fit on the first 3/4).
    #[arg(long, default_value_t = 20.0)]
    pub train_s: f64,
    /// Seconds of the tracking test (the first second is not scored).
    #[arg(long, default_value_t = 10.0)]
    pub test_s: f64,
    /// Seed of the simulator.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The scenario (name or file) whose `[sim.manipulator]` is the plant and whose
    /// `[sim.drive]` is the training excitation: `actuator-id`, or a copy with effects of the
    /// stack switched off to see what limits each model.
    #[arg(long, default_value = "actuator-id")]
    pub scenario: String,
    /// Play operators of the identified models (dead zones: a third of it, at least 3), as
    /// `bench control` identifies.
    #[arg(long, default_value_t = crate::command::bench::control::IDENTIFY_OPERATORS)]
    pub operators: usize,
    /// Identify a creep term too (first-order lags of the drive).
    #[arg(long)]
    pub creep: bool,
    /// Write the identified model of `--out-model` here, with its provenance in a header
    /// comment: the model the default run config loads (`config/sim-actuator.toml`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Which identified model `--out` writes: mpi (what `bench control` identifies by
    /// default) or rdpi.
    #[arg(long, value_enum, default_value_t = IdentifiedModel::Mpi)]
    pub out_model: IdentifiedModel,
    /// Track real hands' tremor instead of the multi-sine ([NTU]'s real-tremor tracking): the
    /// tremor (zero-phase 6–16 Hz band) of the x axis of each of these M2S2 recordings (250
    /// Hz, the `[sim.replay]` layout, resampled to 2 kHz), scaled to the same span, each
    /// through the same identified inverses.
    #[arg(long, num_args = 1..)]
    pub tremor: Vec<PathBuf>,
}

/// One line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Line {
    /// What was tracked: `multi-sine`, or a recording's path.
    pub signal: String,
    /// The target's peak-to-peak and its largest excursion from its mean ([NTU]'s "max
    /// ampl." of the real-tremor test), µm.
    pub target_pp_um: f64,
    pub target_max_amp_um: f64,
    /// RMS and max error, % of that largest excursion.
    pub rmse_pct_max_amp: f64,
    pub max_pct_max_amp: f64,
    /// none | rate-independent | rate-dependent
    pub what: String,
    /// The identified model whose inverse drives the stack.
    pub model: String,
    /// Its RMSE on the held-back quarter of the training record, µm.
    pub identification_validation_rmse_um: f64,
    pub rmse_um: f64,
    pub rmse_pct_pp: f64,
    pub max_um: f64,
    pub max_pct_pp: f64,
    /// Samples whose drive the amplifier range clipped.
    pub clipped_samples: usize,
    pub seed_rmse_um: f64,
    pub seed_rmse_pct_pp: f64,
    pub seed_max_um: f64,
    pub seed_max_pct_pp: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub train_s: f64,
    pub test_s: f64,
    pub seed: u64,
    pub operators: usize,
    pub creep: bool,
    /// [NTU]'s peak-to-peak (its no-model rmse over its percentage), µm.
    pub seed_pp_um: f64,
    pub lines: Vec<Line>,
}

/// [NTU], "Dynamic Motion Tracking Results": (rmse µm, % p-p, max µm, % p-p).
const SEED: [(&str, f64, f64, f64, f64); 3] = [
    ("none", 1.02, 9.2, 1.91, 17.3),
    ("rate-independent", 0.31, 2.8, 0.89, 8.0),
    ("rate-dependent", 0.15, 1.4, 0.59, 5.3),
];
/// [NTU]'s real-tremor tracking through the rate-dependent inverse: RMS and max error, % of
/// the max amplitude (no µm and no other model given).
pub const SEED_TREMOR_PCT_MAX_AMP: (f64, f64) = (0.64, 2.4);
/// [NTU]'s peak-to-peak, from its no-model line: 1.02 µm is 9.2 % of it (11.1 µm).
pub const SEED_PP_UM: f64 = 1.02 / 0.092;
/// Fraction of the extension range the identification record covered that the test spans:
/// [NTU]'s 11.1 µm would run the 12.5 µm stack into its hard stops and beyond what the
/// training record taught any model; the percentages of p-p are what compares.
const TEST_SPAN_OF_TRAINED: f64 = 0.8;
const RATE_HZ: f64 = 2000.0;
const SETTLE_S: f64 = 1.0;
const FADE_IN_S: f64 = 0.5;

/// The desired extension relative to the stack's rest extension, µm: from rest (0), a
/// raised-cosine fade-in over 0.5 s to four wandering, swelling sinusoids about
/// `centre_um` with peak-to-peak `pp_um` over the span after the settle.
pub fn test_signal(n: usize, centre_um: f64, pp_um: f64) -> Vec<f64> {
    // (centre Hz, relative amplitude, frequency wander, its rate Hz, AM depth, AM rate Hz)
    const C: [(f64, f64, f64, f64, f64, f64); 4] = [
        (1.0, 1.0, 0.3, 0.11, 0.3, 0.07),
        (4.0, 0.5, 0.2, 0.17, 0.5, 0.13),
        (7.0, 0.3, 0.15, 0.29, 0.5, 0.31),
        (10.0, 0.6, 0.2, 0.23, 0.5, 0.19),
    ];
    let dt = 1.0 / RATE_HZ;
    let mut phase = [0.0, 1.3, 2.1, 0.4];
    let osc: Vec<f64> = (0..n)
        .map(|k| {
            let t = k as f64 * dt;
            let mut z = 0.0;
            for (j, &(f, a, wander, wf, am, af)) in C.iter().enumerate() {
                phase[j] += TAU * f * (1.0 + wander * (TAU * wf * t).sin()) * dt;
                z += a * (1.0 + am * (TAU * af * t + j as f64).sin()) * phase[j].sin();
            }
            z
        })
        .collect();
    fit_to_span(&osc, centre_um, pp_um)
}

/// `raw` moved and scaled so that its range after the settle is `pp_um` about `centre_um`,
/// faded in from 0 over the first 0.5 s, µm.
fn fit_to_span(raw: &[f64], centre_um: f64, pp_um: f64) -> Vec<f64> {
    let from = ((SETTLE_S * RATE_HZ) as usize).min(raw.len());
    let (lo, hi) = min_max(raw[from..].iter().copied());
    let mid = 0.5 * (lo + hi);
    let scale = if hi > lo { pp_um / (hi - lo) } else { 0.0 };
    raw.iter()
        .enumerate()
        .map(|(k, v)| fade_in(k) * (centre_um + (v - mid) * scale))
        .collect()
}

/// A raised-cosine fade from 0 to 1 over the first 0.5 s, at sample `k`: a target starts from
/// rest.
fn fade_in(k: usize) -> f64 {
    let t = k as f64 / RATE_HZ;
    if t < FADE_IN_S {
        0.5 - 0.5 * (std::f64::consts::PI * t / FADE_IN_S).cos()
    } else {
        1.0
    }
}

/// The recording of `file` for `--tremor`.
fn load_tremor(file: &std::path::Path) -> Result<Replay, CliError> {
    Replay::load(&ReplayConfig {
        enabled: true,
        file: file.to_path_buf(),
        ..ReplayConfig::default()
    })
    .map_err(|e| CliError::Usage(format!("--tremor: {e}")))
}

/// The x axis of `replay`'s tremor (its decomposition), `n` samples at 2 kHz, fitted to the
/// span as the multi-sine is.
fn tremor_signal(replay: &Replay, n: usize, centre_um: f64, pp_um: f64) -> Vec<f64> {
    let raw: Vec<f64> = (0..n).map(|k| replay.at(k as f64 / RATE_HZ).1[0]).collect();
    fit_to_span(&raw, centre_um, pp_um)
}

/// Tracks `desired_um` (each stack's extension about the rest extension) through a fresh
/// plant with `model`'s inverse on every stack: the extensions per sample (µm about rest) and
/// how many drives were clipped.
fn track(
    plant: &Manipulator,
    model: &HysteresisModelFile,
    desired_um: &[[f64; 3]],
    range_v: (f64, f64, f64),
) -> Result<(Vec<[f64; 3]>, usize), CliError> {
    let (min_v, max_v, neutral_v) = range_v;
    let mut plant = plant.clone();
    let rest_um = plant.rest_extension_m() * 1e6;
    let dt = 1.0 / RATE_HZ;
    let mut inv = Vec::with_capacity(3);
    for _ in 0..3 {
        let mut i = InverseHysteresis::new(model).map_err(|e| CliError::Failed(e.to_string()))?;
        i.reset(neutral_v);
        inv.push(i);
    }
    // A model delay of d samples is met by asking for the target d samples ahead.
    let d = (model.delay_s * RATE_HZ).round() as usize;
    let n = desired_um.len();
    let (mut ext, mut clipped) = (Vec::with_capacity(n), 0);
    for k in 0..n {
        let mut v = [0.0; 3];
        for (s, inv) in inv.iter_mut().enumerate() {
            let target = rest_um + desired_um[(k + d).min(n - 1)][s];
            let free = inv.clone().step(target, dt);
            v[s] = inv.step_clamped(target, dt, min_v, max_v);
            clipped += usize::from(free != v[s]);
            if !v[s].is_finite() {
                return Err(CliError::Failed(format!(
                    "{} inverse: non-finite drive at sample {k}",
                    model.model.name()
                )));
            }
        }
        // The drive of sample k is written at its sample time, as in the training record.
        plant.command_at(&v, k as f64 * period_s());
        plant.advance_to(k as u64 + 1);
        ext.push(plant.extension_m().map(|e| e * 1e6 - rest_um));
    }
    Ok((ext, clipped))
}

/// The models `bench hysteresis` identifies (what, model, validation RMSE µm), and the
/// plant they drive: the same simulated stacks with the drive off, and its amplifier's
/// (min, max, neutral) volts.
type Identified = (
    Vec<(&'static str, HysteresisModelFile, f64)>,
    Manipulator,
    (f64, f64, f64),
);

/// The models `bench hysteresis` compares: what each is called, its family.
const MODELS: [(&str, ModelKind); 3] = [
    ("none", ModelKind::Linear),
    ("rate-independent", ModelKind::Mpi),
    ("rate-dependent", ModelKind::Rdpi),
];

/// Identifies the models of [`MODELS`] named in `which`, and the record's extensions.
fn identify(a: &HysteresisArgs, which: &[&str]) -> Result<(Identified, Vec<f64>), CliError> {
    let (drive, ext) =
        identification_record(&a.scenario, a.seed, (a.train_s * RATE_HZ).round() as u64)?;
    let mut models = vec![];
    for (what, kind) in MODELS.into_iter().filter(|(w, _)| which.contains(w)) {
        let (mut m, val) = fit_stack(&drive, &ext, kind, a.operators, a.creep)?;
        if let Some(f) = m.fit.as_mut() {
            f.data = format!(
                "steadytip-sim scenario {}, seed {}, stack 0, {} s at 2 kHz (steadytip bench hysteresis)",
                a.scenario, a.seed, a.train_s
            );
        }
        models.push((what, m, val));
    }
    let cfg = sim_config(&a.scenario, a.seed, &SimConfig::default())?;
    let off = DriveConfig {
        enabled: false,
        ..cfg.drive.clone()
    };
    let plant = Manipulator::new(&cfg.manipulator, &off, period_s())
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let amp = &cfg.manipulator.amplifier;
    Ok(((models, plant, (amp.min_v, amp.max_v, amp.neutral_v)), ext))
}

/// [NTU]'s "Manipulator 3D Tracking Result" on the simulated manipulator.
#[derive(Debug, Clone, Serialize)]
pub struct CircleTracking {
    pub diameter_um: f64,
    pub freq_hz: f64,
    /// 3-D tip error RMS and max after the settle, µm, through the rate-dependent inverse.
    pub rmse_um: f64,
    pub max_um: f64,
    /// The same through the fitted linear gain's inverse ("without model").
    pub no_model_rmse_um: f64,
    pub clipped_samples: usize,
}

/// The tip driven open loop along a planar circle of `diameter_um` at `freq_hz` (body x-y,
/// about the neutral tip, its radius faded in from 0): each sample's tip target through the
/// kinematics' closed-form inverse to three stack extensions, each through its stack's
/// identified inverse; the tip is the forward kinematics of the extensions the plant reached.
pub fn circle(
    a: &HysteresisArgs,
    diameter_um: f64,
    freq_hz: f64,
) -> Result<CircleTracking, CliError> {
    check(a)?;
    let ((models, plant, range), _) = identify(a, &["none", "rate-dependent"])?;
    let kin = plant.geometry().clone();
    let n = (a.test_s * RATE_HZ).round() as usize;
    let tip_m: Vec<[f64; 3]> = (0..n)
        .map(|k| {
            let (s, c) = (TAU * freq_hz * k as f64 / RATE_HZ).sin_cos();
            let r = 0.5 * diameter_um * 1e-6 * fade_in(k);
            [r * c, r * s, 0.0]
        })
        .collect();
    let desired_um: Vec<[f64; 3]> = tip_m
        .iter()
        .map(|d| kin.inverse(d).map(|e| e * 1e6))
        .collect();
    let from = (SETTLE_S * RATE_HZ) as usize;
    let mut out = CircleTracking {
        diameter_um,
        freq_hz,
        rmse_um: f64::NAN,
        max_um: f64::NAN,
        no_model_rmse_um: f64::NAN,
        clipped_samples: 0,
    };
    for (what, m, _) in &models {
        let (ext, clipped) = track(&plant, m, &desired_um, range)?;
        let err_um: Vec<f64> = ext[from..]
            .iter()
            .zip(&tip_m[from..])
            .map(|(e, d)| {
                let tip = kin.forward(&e.map(|v| v * 1e-6));
                (0..3).map(|i| (tip[i] - d[i]).powi(2)).sum::<f64>().sqrt() * 1e6
            })
            .collect();
        let rms = (err_um.iter().map(|e| e * e).sum::<f64>() / err_um.len().max(1) as f64).sqrt();
        if *what == "none" {
            out.no_model_rmse_um = rms;
        } else {
            out.rmse_um = rms;
            out.max_um = err_um.iter().fold(0.0, |m: f64, e| m.max(*e));
            out.clipped_samples = clipped;
        }
    }
    Ok(out)
}

/// Refuses spans and operator counts outside what the bench can identify and score.
fn check(a: &HysteresisArgs) -> Result<(), CliError> {
    let bad = |what: &str| CliError::Usage(what.to_string());
    if !(a.train_s.is_finite() && (4.0..=600.0).contains(&a.train_s)) {
        return Err(bad(&format!("--train-s: 4..600 s (got {})", a.train_s)));
    }
    if !(a.test_s.is_finite() && (SETTLE_S + 1.0..=600.0).contains(&a.test_s)) {
        return Err(bad(&format!(
            "--test-s: {}..600 s (the first {SETTLE_S} s settles; got {})",
            SETTLE_S + 1.0,
            a.test_s
        )));
    }
    if !(3..=40).contains(&a.operators) {
        return Err(bad(&format!("--operators: 3..40 (got {})", a.operators)));
    }
    Ok(())
}

pub fn report(a: &HysteresisArgs) -> Result<Report, CliError> {
    check(a)?;
    // Read before the identification, so that a bad file is refused at once.
    let recordings: Vec<(String, Replay)> = a
        .tremor
        .iter()
        .map(|f| Ok((f.display().to_string(), load_tremor(f)?)))
        .collect::<Result<_, CliError>>()?;
    let out_kind = ModelKind::from(a.out_model);
    let ((models, plant, range), ext) = identify(a, &MODELS.map(|(w, _)| w))?;
    let n = (a.test_s * RATE_HZ).round() as usize;
    // Centred in the range the identification record covered, 80 % of its span.
    let (lo, hi) = min_max(ext[ext.len() / 20..].iter().copied());
    let rest_um = plant.rest_extension_m() * 1e6;
    let (centre_um, pp_um) = (0.5 * (lo + hi) - rest_um, TEST_SPAN_OF_TRAINED * (hi - lo));
    let signals: Vec<(String, Vec<f64>)> = if recordings.is_empty() {
        vec![("multi-sine".into(), test_signal(n, centre_um, pp_um))]
    } else {
        recordings
            .iter()
            .map(|(name, r)| (name.clone(), tremor_signal(r, n, centre_um, pp_um)))
            .collect()
    };
    let from = (SETTLE_S * RATE_HZ) as usize;
    let mut lines = vec![];
    for (signal, desired) in &signals {
        let scored = &desired[from..];
        let mean = scored.iter().sum::<f64>() / scored.len().max(1) as f64;
        let max_amp_um = scored.iter().fold(0.0f64, |m, v| m.max((v - mean).abs()));
        for (what, m, val) in &models {
            let three: Vec<[f64; 3]> = desired.iter().map(|d| [*d; 3]).collect();
            let (z, clipped) = track(&plant, m, &three, range)?;
            let z: Vec<f64> = z.iter().map(|e| e[0]).collect();
            let s = ErrorStats::of(&z[from..], scored)
                .ok_or_else(|| CliError::Failed("nothing scored".into()))?;
            let seed = match a.tremor.is_empty() {
                true => SEED
                    .iter()
                    .find(|r| r.0 == *what)
                    .copied()
                    .unwrap_or_default(),
                // The real-tremor figures are of the rate-dependent inverse only, and in % of
                // the max amplitude: in the max-amplitude columns.
                false => ("", f64::NAN, f64::NAN, f64::NAN, f64::NAN),
            };
            lines.push(Line {
                signal: signal.clone(),
                target_pp_um: s.pp_um,
                target_max_amp_um: max_amp_um,
                rmse_pct_max_amp: 100.0 * s.rmse_um / max_amp_um,
                max_pct_max_amp: 100.0 * s.max_um / max_amp_um,
                what: what.to_string(),
                model: m.model.name().to_string(),
                identification_validation_rmse_um: *val,
                rmse_um: s.rmse_um,
                rmse_pct_pp: s.rmse_pct(),
                max_um: s.max_um,
                max_pct_pp: s.max_pct(),
                clipped_samples: clipped,
                seed_rmse_um: seed.1,
                seed_rmse_pct_pp: seed.2,
                seed_max_um: seed.3,
                seed_max_pct_pp: seed.4,
            });
        }
    }
    if let Some(p) = &a.out {
        let m = &models
            .iter()
            .find(|(_, m, _)| m.model == out_kind)
            .ok_or_else(|| CliError::Failed("the --out model was not identified".into()))?
            .1;
        let body = m
            .to_toml_string()
            .map_err(|e| CliError::Failed(e.to_string()))?;
        let line = lines.iter().find(|l| l.model == m.model.name());
        let header = format!(
            "# Hysteresis model of the simulated piezo stack (steadytip-sim defaults, stack 0),\n\
             # identified open loop from the simulator, as on a bench with a new instrument:\n\
             #   steadytip bench hysteresis --scenario {} --seed {} --train-s {} --operators {}{} --out-model {} --out {}\n\
             # (actuator-id: hand clamped, non-stationary multisine drive 50 ± 45 V, every effect on),\n\
             # fitted on the first 3/4 of the record, validated on the last: {:.4} µm RMSE.\n\
             # Tracking the bench's multi-sine test with its inverse: {}.\n\
             # The same fit as `steadytip bench control`'s default `--hysteresis identify`.\n",
            a.scenario,
            a.seed,
            a.train_s,
            a.operators,
            if a.creep { " --creep" } else { "" },
            a.out_model,
            p.display(),
            m.fit.as_ref().map_or(f64::NAN, |f| f.validation_rmse_um),
            line.map_or("-".into(), |l| format!(
                "{:.3} µm RMS ({:.2} % of p-p), max {:.3} µm",
                l.rmse_um, l.rmse_pct_pp, l.max_um
            )),
        );
        std::fs::write(p, header + &body)
            .map_err(|e| CliError::Io(format!("write {}: {e}", p.display())))?;
    }
    Ok(Report {
        train_s: a.train_s,
        test_s: a.test_s,
        seed: a.seed,
        operators: a.operators,
        creep: a.creep,
        seed_pp_um: SEED_PP_UM,
        lines,
    })
}

impl Execute for HysteresisArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = report(&self)?;
        Ok(Outcome::report(&r, text(&self, &r)))
    }
}

fn text(a: &HysteresisArgs, r: &Report) -> String {
    let mut o = String::new();
    if !a.tremor.is_empty() {
        outln!(o, "real-tremor tracking on the simulated stack (seed {}): identified on {} s open loop ({} operators{}), \
             tracking {} s of each recording's x-axis tremor, scored after {SETTLE_S} s; error in % of the target's max amplitude \
             (largest excursion from its mean; [NTU] rate-dependent: {} % RMS, {} % max)",
            r.seed, r.train_s, r.operators, if r.creep { ", creep" } else { "" }, r.test_s,
            SEED_TREMOR_PCT_MAX_AMP.0, SEED_TREMOR_PCT_MAX_AMP.1);
        outln!(
            o,
            "{:<17} {:<6} {:>8} {:>8} {:>7} {:>8} {:>7}  recording",
            "",
            "model",
            "amp_um",
            "rmse_um",
            "%amp",
            "max_um",
            "%amp"
        );
        for l in &r.lines {
            outln!(
                o,
                "{:<17} {:<6} {:>8.3} {:>8.3} {:>7.2} {:>8.3} {:>7.2}  {}",
                l.what,
                l.model,
                l.target_max_amp_um,
                l.rmse_um,
                l.rmse_pct_max_amp,
                l.max_um,
                l.max_pct_max_amp,
                l.signal
            );
        }
        return o;
    }
    outln!(o, "hysteresis tracking on the simulated stack (seed {}): identified on {} s open loop ({} operators{}), \
         tracking {} s of multi-frequency non-stationary sinusoids, p-p {:.2} µm (seed: {:.1} µm), scored after {SETTLE_S} s",
        r.seed,
        r.train_s,
        r.operators,
        if r.creep { ", creep" } else { "" },
        r.test_s,
        r.lines.first().map_or(f64::NAN, |l| l.target_pp_um),
        r.seed_pp_um
    );
    outln!(
        o,
        "{:<17} {:<6} {:>8} {:>8} {:>7} {:>8} {:>7} {:>8} | {:>7} {:>5} {:>7} {:>5}",
        "",
        "model",
        "ident_um",
        "rmse_um",
        "%pp",
        "max_um",
        "%pp",
        "clipped",
        "seed_um",
        "%pp",
        "max_um",
        "%pp"
    );
    for l in &r.lines {
        outln!(o, "{:<17} {:<6} {:>8.4} {:>8.3} {:>7.2} {:>8.3} {:>7.2} {:>8} | {:>7.2} {:>5.1} {:>7.2} {:>5.1}",
            l.what,
            l.model,
            l.identification_validation_rmse_um,
            l.rmse_um,
            l.rmse_pct_pp,
            l.max_um,
            l.max_pct_pp,
            l.clipped_samples,
            l.seed_rmse_um,
            l.seed_rmse_pct_pp,
            l.seed_max_um,
            l.seed_max_pct_pp
        );
    }
    if let Some(p) = &a.out {
        outln!(o, "wrote {}", p.display());
    }
    o
}
