//! `steadytip bench control`: the closed-loop comparison of the controllers.
//!
//! Set-up: the simulator and the four pipeline stages in one process, lockstep (sample k →
//! stages → command k applied before sample k+1, as `steadytip run --in-process`), the same
//! seed and therefore the same hand motion and sensor noise for every controller. Tasks are
//! the scenario presets hold, pointing, tracing, replay (a real M2S2 hand recording, see
//! `config/scenarios/replay.toml`) and clamped (the floor: no hand motion).
//!
//! Errors are from truth after the warm-up, 3-D norms: `rms_um`/`max_um` against the intended
//! position `null_tip − tremor` (the intent plus the slow drift, which the surgeon corrects by
//! eye and no tremor canceller should fight — `truth.tremor_m` is the tremor plus the jerks,
//! what the pipeline must cancel) — the run summary's `tip_error_rms_um`; `rms_vs_intent_um`
//! against `truth.intent_pos_m` alone (the drift counted), the summary's
//! `tip_error_vs_intent_rms_um`. The attenuation at 10 Hz is
//! `10·log10(P_err/P_hand)` at the 10 Hz bin of Hann-windowed 1 s spectra (averaged, summed
//! over axes) of the tip error and of the hand's involuntary motion (`truth.tremor_m`).
//!
//! Every controller that drives the piezos uses the inverse hysteresis model: by default the
//! simulator's stack is first identified open loop (scenario actuator-id, 20 s, mpi fit, as
//! one would on the bench with a new instrument); `--hysteresis none` drives linearly,
//! `--hysteresis FILE` loads a `HysteresisModelFile` of this instrument's stacks.

use super::super::{Execute, Outcome};
use super::{IdentifiedModel, SensingChoice, SimSpan};
use crate::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use steadytip_contract::TruthSample;
use steadytip_evaluate::tip::{warmup_s, TipError};
use steadytip_fit::{fit, FitOptions};
use steadytip_launcher::RunConfig;
use steadytip_models::hysteresis::{ErrorStats, HysteresisModelFile, ModelKind};
use steadytip_models::{ControllerKind, ModelFiles, Pipeline, PipelineConfig};
use steadytip_sim::{scenarios, Instrument, SimConfig};

mod breakdown;
mod stack;
mod table;

use breakdown::*;
pub use stack::{fit_stack, identification_record, identify, IDENTIFY_OPERATORS, IDENTIFY_SAMPLES};
use table::text;

#[derive(clap::Args, Clone)]
pub struct ControlArgs {
    #[command(flatten)]
    pub span: SimSpan,
    /// Hysteresis model for the inverse: `identify` (fit the simulated stack first), `none`,
    /// or a model file (TOML, `steadytip fit-hysteresis` format) of this instrument's stacks.
    #[arg(long, default_value = "identify", value_parser = HysteresisSource::parse)]
    pub hysteresis: HysteresisSource,
    /// Model kind identified when `--hysteresis identify`: mpi or rdpi (rate-dependent, the
    /// simulated stack's own structure).
    #[arg(long, value_enum, default_value_t = IdentifiedModel::Mpi)]
    pub identify_model: IdentifiedModel,
    /// Play operators of the identified model (dead zones: a third of it, at least 3).
    #[arg(long, default_value_t = IDENTIFY_OPERATORS)]
    pub identify_operators: usize,
    /// Identify a creep term too.
    #[arg(long)]
    pub identify_creep: bool,
    /// TOML file whose `[sensing]`, `[estimation]`, `[tremor]`, `[actuation]` sections set
    /// the stages (else the defaults); `actuation.controller` is overridden per row.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also run the same scenario through the multi-process pipeline (`steadytip run --clock
    /// lockstep`, controller `predictive`, this bench's hysteresis model) and compare its summary's
    /// `tip_error_rms_um` with the in-process `rms` over the same span (after the summary's 3 s
    /// warm-up); beyond ±10 % apart is a failed check (exit 1). Takes
    /// the first task; the run config is this file with `[sim]` set to the task's preset.
    #[arg(long)]
    pub vs_run: bool,
    /// Run config the `--vs-run` comparison starts from.
    #[arg(long, default_value = "config/default.toml")]
    pub run_config: PathBuf,
    /// Also split each run's tip error into its sources (see [`Breakdown`]) and print them.
    #[arg(long)]
    pub breakdown: bool,
    /// Tasks to run: scenario names or files (default: hold pointing tracing replay clamped;
    /// replay is the M2S2 recording of `config/scenarios/replay.toml`).
    #[arg(long, num_args = 1..)]
    pub tasks: Vec<String>,
    /// What senses the hand, one set of rows each: `tracker` ([Micron]'s optical tracker) and
    /// `imu` ([NTU]'s all-accelerometer IMU alone: no tip sensing, the stacks open loop
    /// through the inverse). The rest of the stages as `--config` sets them
    /// (`config/itrem.toml` holds the NTU instrument's tuning).
    #[arg(long, value_enum, num_args = 1.., default_values_t = [SensingChoice::Tracker, SensingChoice::Imu])]
    pub sensing: Vec<SensingChoice>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub task: String,
    pub sensing: SensingChoice,
    pub controller: String,
    pub rms_um: f64,
    pub max_um: f64,
    /// Range (max − min) of the tip error along each world axis, mean over the axes, µm: the
    /// "total range" a tremor trace is read by.
    pub range_um: f64,
    pub reduction_vs_uncompensated_pct: Option<f64>,
    pub reduction_vs_feedback_pct: Option<f64>,
    pub attenuation_10hz_db: Option<f64>,
    pub rms_vs_intent_um: f64,
    pub saturated_pct: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub breakdown: Option<Breakdown>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub tasks: Vec<Row>,
    /// `--vs-run`: the multi-process run of the first task against the in-process bench.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vs_run: Option<VsRun>,
    /// Clamped task with feedback only: [Micron]'s "clamped (no tremor)" floor (1.4 µm).
    pub floor_rms_um: Option<f64>,
    /// Identification of the simulated stack: RMSE of the fitted model on held-back data, µm.
    pub hysteresis: String,
    pub hysteresis_validation_rmse_um: Option<f64>,
    pub notes: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct VsRun {
    pub task: String,
    /// The command that reproduces the multi-process figure (its config is kept).
    pub run_command: String,
    pub run_tip_error_rms_um: f64,
    /// The in-process bench's `rms_um` (tip vs intended position) for the same task, seed,
    /// duration and warm-up (the summary's).
    pub bench_tip_error_rms_um: f64,
    /// `100·(run − bench)/bench`.
    pub difference_pct: f64,
    /// The summary's `tip_error_vs_intent_rms_um` (the drift counted as error).
    pub run_tip_error_vs_intent_rms_um: f64,
    /// The bench's `rms_vs_intent_um` over the same span.
    pub bench_rms_vs_intent_um: f64,
    /// Both are scored from this time on, s (the run summary's warm-up).
    pub scored_after_s: f64,
}

const TASKS: [&str; 5] = ["hold", "pointing", "tracing", "replay", "clamped"];
const SEG: usize = 2000;

/// The task's preset over the instrument `base` (a run config's `[sim]`: the hardware it
/// describes, such as the IMU's levers, stays), with `seed`.
pub(crate) fn sim_config(task: &str, seed: u64, base: &SimConfig) -> Result<SimConfig, CliError> {
    let bad = |e: &dyn std::fmt::Display| CliError::Usage(format!("scenario {task}: {e}"));
    let preset = scenarios::load(task).map_err(|e| CliError::Usage(e.to_string()))?;
    let mut t = toml::Table::try_from(base).map_err(|e| bad(&e))?;
    overlay(&mut t, preset);
    t.insert("seed".into(), toml::Value::Integer(seed as i64));
    toml::Value::Table(t).try_into().map_err(|e| bad(&e))
}

/// `top`'s keys over `base`'s, table by table.
fn overlay(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => overlay(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// The run config at `path` (named `what` in errors: the flag that gave it), else the
/// shipped `config/default.toml` (with its calibration of the simulated IMU), read by the
/// run's own loader (model files relative to the config's folder): its stages, and its
/// `[sim]` as the instrument the tasks' presets go over.
pub(crate) fn run_config(path: Option<&Path>, what: &str) -> Result<RunConfig, String> {
    let path = match path {
        Some(p) => Some(
            p.to_str()
                .ok_or_else(|| format!("{what} {}: not UTF-8", p.display()))?,
        ),
        None => None,
    };
    RunConfig::load(path).map_err(|e| format!("{what}: {e}"))
}

struct Acc {
    tip: TipError,
    /// (min, max) of the tip error per axis, m.
    span_m: [(f64, f64); 3],
    sat: usize,
    err_seg: [Vec<f64>; 3],
    hand_seg: [Vec<f64>; 3],
    p_err: f64,
    p_hand: f64,
    segs: usize,
}

impl Acc {
    fn new() -> Self {
        Self {
            tip: TipError::default(),
            span_m: [(f64::INFINITY, f64::NEG_INFINITY); 3],
            sat: 0,
            err_seg: Default::default(),
            hand_seg: Default::default(),
            p_err: 0.0,
            p_hand: 0.0,
            segs: 0,
        }
    }

    fn add(&mut self, t: &TruthSample, saturated: bool) {
        self.tip.add(t);
        for (a, intended) in t.intended_pos_m().into_iter().enumerate() {
            let e = t.tip_pos_m[a] - intended;
            let (lo, hi) = &mut self.span_m[a];
            (*lo, *hi) = (lo.min(e), hi.max(e));
            self.err_seg[a].push(e);
            self.hand_seg[a].push(t.tremor_m[a]);
        }
        self.sat += usize::from(saturated);
        if self.err_seg[0].len() == SEG {
            for a in 0..3 {
                self.p_err += bin_power(&self.err_seg[a], 10.0);
                self.p_hand += bin_power(&self.hand_seg[a], 10.0);
                self.err_seg[a].clear();
                self.hand_seg[a].clear();
            }
            self.segs += 1;
        }
    }
}

/// |X(f)|² of the Hann-windowed segment at 2 kHz.
fn bin_power(x: &[f64], f: f64) -> f64 {
    let n = x.len() as f64;
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let w = 0.5 - 0.5 * (2.0 * PI * k as f64 / n).cos();
        let ph = 2.0 * PI * f * k as f64 / 2000.0;
        re += w * v * ph.cos();
        im -= w * v * ph.sin();
    }
    re * re + im * im
}

fn run_one(
    task: &str,
    sensing: SensingChoice,
    kind: ControllerKind,
    args: &ControlArgs,
    base: &RunConfig,
    model: Option<&HysteresisModelFile>,
    pb: &ProgressBar,
) -> Result<Row, CliError> {
    let sim = sim_config(task, args.span.seed, &base.sim)?;
    let mut cfg = base.pipeline();
    cfg.estimation.control_sensor = sensing.into();
    cfg.actuation.controller = kind;
    cfg.actuation.hysteresis_file = None;
    let models = ModelFiles {
        calibration: steadytip_models::files::calibration(&cfg.sensing)
            .map_err(|e| CliError::Usage(e.to_string()))?,
        hysteresis: model.cloned(),
    };
    let mut row = closed_loop(&sim, &cfg, &models, &args.span, args.breakdown, pb)
        .map_err(|e| CliError::Usage(format!("{task}: {e}")))?;
    row.task = task.to_string();
    Ok(row)
}

/// One lockstep in-process run of the instrument `sim` under the stages `cfg` with `models`
/// over `span`: the row's figures (its `task` is left empty).
pub(crate) fn closed_loop(
    sim: &SimConfig,
    cfg: &PipelineConfig,
    models: &ModelFiles,
    span: &SimSpan,
    breakdown: bool,
    pb: &ProgressBar,
) -> Result<Row, String> {
    let mut inst = Instrument::new(sim).map_err(|e| e.to_string())?;
    let mut pipe = Pipeline::new(cfg, models).map_err(|e| e.to_string())?;
    let n = (span.duration * 2000.0).round() as u64;
    let warm = (span.warmup * 2000.0).round() as u64;
    let mut acc = Acc::new();
    let mut bd = breakdown.then(BreakdownAcc::default);
    let mut saturated = false;
    for k in 0..n {
        let (raw, truth) = inst.sample(k);
        if k >= warm {
            acc.add(&truth, saturated);
        }
        let (_, state, intent, cmd) = pipe.step(&raw);
        if let Some(b) = &mut bd {
            let integral = pipe.controller.integral_m();
            b.add(&truth, &state, &intent, &cmd, integral, k >= warm);
        }
        saturated = cmd.header.flags & steadytip_contract::flags::SATURATED != 0;
        inst.apply(&cmd);
        if k % 2000 == 0 {
            pb.inc(2000);
        }
    }
    let m = acc.tip.samples.max(1) as f64;
    let atten =
        (acc.segs > 0 && acc.p_hand > 1e-30).then(|| 10.0 * (acc.p_err / acc.p_hand).log10());
    Ok(Row {
        task: String::new(),
        sensing: cfg.estimation.control_sensor.into(),
        controller: cfg.actuation.controller.name().to_string(),
        rms_um: acc.tip.tip_rms_um().unwrap_or(0.0),
        max_um: acc.tip.max_m * 1e6,
        range_um: acc
            .span_m
            .iter()
            .map(|(lo, hi)| (hi - lo).max(0.0))
            .sum::<f64>()
            / 3.0
            * 1e6,
        reduction_vs_uncompensated_pct: None,
        reduction_vs_feedback_pct: None,
        attenuation_10hz_db: atten,
        rms_vs_intent_um: acc.tip.tip_vs_intent_rms_um().unwrap_or(0.0),
        saturated_pct: 100.0 * acc.sat as f64 / m,
        breakdown: bd.map(|b| b.finish()),
    })
}

/// Where `bench control` takes the hysteresis model of its inverse from.
#[derive(Debug, Clone, PartialEq)]
pub enum HysteresisSource {
    /// Identify the simulated stack open loop first.
    Identify,
    /// No inverse: the linear drive.
    None,
    /// A model file (`steadytip fit-hysteresis` format) of this instrument's stacks.
    File(PathBuf),
}

impl HysteresisSource {
    fn parse(s: &str) -> Result<Self, std::convert::Infallible> {
        Ok(match s {
            "identify" => Self::Identify,
            "none" => Self::None,
            path => Self::File(PathBuf::from(path)),
        })
    }
}

impl std::fmt::Display for HysteresisSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Identify => f.write_str("identify"),
            Self::None => f.write_str("none"),
            Self::File(p) => write!(f, "{}", p.display()),
        }
    }
}

/// The `--vs-run` comparison (see [`ControlArgs::vs_run`]).
fn vs_run(
    task: &str,
    args: &ControlArgs,
    base: &RunConfig,
    model: Option<&HysteresisModelFile>,
) -> Result<VsRun, CliError> {
    let rc = &args.run_config;
    let usage =
        |e: &dyn std::fmt::Display| CliError::Usage(format!("--run-config {}: {e}", rc.display()));
    let rc_str = rc.to_str().ok_or_else(|| usage(&"not UTF-8"))?;
    // The launcher's loader: validated, and every file it names made absolute, so the copy
    // written to a temporary folder below still finds them.
    let mut cfg = RunConfig::load(Some(rc_str)).map_err(|e| usage(&e))?;
    cfg.sim = sim_config(task, args.span.seed, &cfg.sim)?;
    let dir = std::env::temp_dir().join(format!("steadytip-bench-{}", std::process::id()));
    let io = |p: &std::path::Path, e: std::io::Error| CliError::Io(format!("{}: {e}", p.display()));
    std::fs::create_dir_all(&dir).map_err(|e| io(&dir, e))?;
    let act = &mut cfg.actuation;
    act.controller = ControllerKind::Predictive;
    // The run must drive the stacks as the bench does: with the bench's model, or linearly
    // (not with a model the run config names).
    act.hysteresis_file = None;
    if let Some(m) = model {
        let p = dir.join("stack.toml");
        let t = m
            .to_toml_string()
            .map_err(|e| CliError::Input(e.to_string()))?;
        std::fs::write(&p, t).map_err(|e| io(&p, e))?;
        act.hysteresis_file = Some(p.display().to_string());
        act.hysteresis_input_range_v = None;
    }
    let cfg_path = dir.join("run.toml");
    let cfg_text = toml::to_string(&cfg).map_err(|e| CliError::Usage(e.to_string()))?;
    std::fs::write(&cfg_path, cfg_text).map_err(|e| io(&cfg_path, e))?;
    let summary = dir.join("summary.json");
    let exe = std::env::current_exe().map_err(|e| CliError::Io(format!("own executable: {e}")))?;
    let instance = format!("bench{}", std::process::id());
    let run_args = [
        "run".to_string(),
        "--config".into(),
        cfg_path.display().to_string(),
        "--clock".into(),
        "lockstep".into(),
        "--duration".into(),
        format!("{}", args.span.duration),
        "--instance".into(),
        instance,
        "--quiet".into(),
        "--summary-json".into(),
        summary.display().to_string(),
    ];
    let out = std::process::Command::new(&exe)
        .args(&run_args)
        .output()
        .map_err(|e| CliError::Io(format!("{}: {e}", exe.display())))?;
    if !out.status.success() {
        return Err(CliError::Failed(format!(
            "--vs-run: steadytip run failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let js: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).map_err(|e| io(&summary, e))?)
            .map_err(|e| CliError::Failed(format!("{}: {e}", summary.display())))?;
    let field = |name: &str| {
        js[name].as_f64().ok_or_else(|| {
            CliError::Failed(format!(
                "{}: no {name} (is the run shorter than the summary's {} s warm-up?)",
                summary.display(),
                warmup_s()
            ))
        })
    };
    let run_rms = field("tip_error_rms_um")?;
    let run_vs_intent = field("tip_error_vs_intent_rms_um")?;
    // The summary scores after its warm-up; score the bench the same way.
    let mut a = args.clone();
    a.span.warmup = warmup_s();
    let row = run_one(
        task,
        SensingChoice::Tracker,
        ControllerKind::Predictive,
        &a,
        base,
        model,
        &ProgressBar::hidden(),
    )?;
    let bench = row.rms_um;
    Ok(VsRun {
        task: task.to_string(),
        run_command: format!("steadytip {}", run_args.join(" ")),
        run_tip_error_rms_um: run_rms,
        bench_tip_error_rms_um: bench,
        difference_pct: 100.0 * (run_rms - bench) / bench,
        run_tip_error_vs_intent_rms_um: run_vs_intent,
        bench_rms_vs_intent_um: row.rms_vs_intent_um,
        scored_after_s: a.span.warmup,
    })
}

/// The largest multi-process vs in-process disagreement the bench accepts, %.
pub const VS_RUN_TOLERANCE_PCT: f64 = 10.0;

pub fn report(args: &ControlArgs) -> Result<Report, CliError> {
    if !(args.span.duration > args.span.warmup + 1.0 && args.span.duration.is_finite()) {
        return Err(CliError::Usage(format!(
            "--duration must exceed --warmup ({} s) by at least 1 s (got {})",
            args.span.warmup, args.span.duration
        )));
    }
    if args.vs_run && args.span.duration <= warmup_s() + 1.0 {
        return Err(CliError::Usage(format!(
            "--vs-run: --duration must exceed the run summary's warm-up ({} s) by at least 1 s (got {})",
            warmup_s(),
            args.span.duration
        )));
    }
    let base = run_config(args.config.as_deref(), "--config").map_err(CliError::Usage)?;
    let tasks: Vec<String> = if args.tasks.is_empty() {
        TASKS.iter().map(|s| s.to_string()).collect()
    } else {
        args.tasks.clone()
    };
    let mut notes = vec![];
    let (model, val) = match &args.hysteresis {
        HysteresisSource::None => (None, None),
        HysteresisSource::Identify => {
            let kind = ModelKind::from(args.identify_model);
            let (m, r) = identify(
                args.span.seed,
                kind,
                args.identify_operators,
                args.identify_creep,
            )?;
            notes.push(format!(
                "hysteresis: simulated stack identified open loop ({}, {} operators, creep {}, delay {} s), validation RMSE {:.4} µm",
                args.identify_model, args.identify_operators, args.identify_creep, m.delay_s, r
            ));
            (Some(m), Some(r))
        }
        HysteresisSource::File(path) => {
            let path = path.display();
            let text = std::fs::read_to_string(path.to_string())
                .map_err(|e| CliError::Usage(format!("--hysteresis {path}: {e}")))?;
            let m = HysteresisModelFile::from_toml_str(&text)
                .map_err(|e| CliError::Usage(format!("--hysteresis {path}: {e}")))?;
            (Some(m), None)
        }
    };
    if args.sensing.is_empty() {
        return Err(CliError::Usage(
            "--sensing: name tracker, imu or both".into(),
        ));
    }
    let total = (tasks.len() * args.sensing.len() * ControllerKind::ALL.len()) as u64
        * (args.span.duration * 2000.0) as u64;
    let pb = if total < 400_000 {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    pb.set_style(
        ProgressStyle::with_template("{bar:40} {percent:>3}% {msg} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut rows = vec![];
    for task in &tasks {
        for &sensing in &args.sensing {
            let mut task_rows = vec![];
            for kind in ControllerKind::ALL {
                pb.set_message(format!("{task} / {sensing} / {}", kind.name()));
                task_rows.push(run_one(
                    task,
                    sensing,
                    kind,
                    args,
                    &base,
                    model.as_ref(),
                    &pb,
                )?);
            }
            let none = task_rows[0].rms_um;
            let fb = task_rows[1].rms_um;
            for r in &mut task_rows {
                let red = |b: f64| (b > 0.0).then(|| 100.0 * (1.0 - r.rms_um / b));
                r.reduction_vs_uncompensated_pct = red(none);
                r.reduction_vs_feedback_pct = red(fb);
            }
            rows.extend(task_rows);
        }
    }
    pb.finish_and_clear();
    let floor = rows
        .iter()
        .find(|r| {
            r.task == "clamped" && r.sensing == SensingChoice::Tracker && r.controller == "feedback"
        })
        .map(|r| r.rms_um);
    let vs = if args.vs_run {
        Some(vs_run(&tasks[0], args, &base, model.as_ref())?)
    } else {
        None
    };
    Ok(Report {
        tasks: rows,
        vs_run: vs,
        floor_rms_um: floor,
        hysteresis: args.hysteresis.to_string(),
        hysteresis_validation_rmse_um: val,
        notes,
    })
}

/// The report; a `--vs-run` disagreement beyond [`VS_RUN_TOLERANCE_PCT`] is a failed check
/// (exit 1), reported after the figures.
impl Execute for ControlArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = report(&self)?;
        let out = Outcome::report(&r, text(&self, &r));
        Ok(match &r.vs_run {
            // A NaN difference (a zero bench figure) is a disagreement too.
            Some(v)
                if v.difference_pct.abs() > VS_RUN_TOLERANCE_PCT || v.difference_pct.is_nan() =>
            {
                out.failed(format!(
                    "--vs-run: the multi-process run ({:.2} µm) and the in-process bench ({:.2} µm) disagree by {:+.1} % (bound ±{VS_RUN_TOLERANCE_PCT} %)",
                    v.run_tip_error_rms_um, v.bench_tip_error_rms_um, v.difference_pct
                ))
            }
            _ => out,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A task's preset goes over the run config's instrument: the hardware the config describes
    /// (the IMU's levers) stays, what the preset sets (the hand, its effects) wins, and the
    /// seed is the bench's.
    #[test]
    fn a_tasks_preset_keeps_the_configs_instrument() {
        let mut base = SimConfig::default();
        base.imu.accel_pos_body_m[1][1] = 0.0203;
        base.tremor_amp_m = 30e-6;
        let sim = sim_config("ferrous-tool", 7, &base).unwrap();
        assert_eq!(sim.imu.accel_pos_body_m, base.imu.accel_pos_body_m);
        assert_eq!(sim.tremor_amp_m, 20e-6, "the preset's hand");
        assert!(sim.imu.ferrous_pass.enabled, "the preset's effect is on");
        assert_eq!(sim.seed, 7);
        let clamped = sim_config("clamped", 1, &base).unwrap();
        assert_ne!(clamped.scenario, base.scenario);
    }
}
