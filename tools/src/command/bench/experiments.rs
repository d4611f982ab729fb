//! `steadytip bench experiments`: the experiments of [Micron] and [NTU] that publish a figure,
//! each run as a simulator scenario beside that figure.
//!
//! A row states the document's set-up, what is scored, the published figure and its unit,
//! which way is better, ours from this run, and the simulator defaults the figure depends on
//! with where each came from (a datasheet, a document's parameter, a measured recording — never
//! the figure being reproduced). The row's `note` gives the figures measured behind ours: where
//! ours is not `better`, the reason. The closed-loop rows are lockstep in-process runs (as
//! `bench control`), under the shipped run config (the tracker instrument) or `--imu-config`
//! (the IMU-only instrument), each with the model files its config names.

use super::super::{Execute, Outcome};
use super::control::{closed_loop, run_config, sim_config, Row};
use super::{hysteresis, SimSpan};
use crate::CliError;
use indicatif::ProgressBar;
use serde::Serialize;
use std::cell::{OnceCell, RefCell};
use std::collections::HashMap;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};
use steadytip_models::tremor::FilterKind;
use steadytip_models::TremorConfig;
use steadytip_models::{ControllerKind, ModelFiles, PipelineConfig};
use steadytip_sim::SimConfig;

#[derive(clap::Args)]
pub struct ExperimentsArgs {
    #[command(flatten)]
    pub span: SimSpan,
    /// Run only the experiments whose name contains this (`--list` names them).
    #[arg(long)]
    pub only: Option<String>,
    /// List the experiments with their set-up, run nothing.
    #[arg(long)]
    pub list: bool,
    /// Run config of the IMU-only instrument's rows ([NTU]): its stages and model files.
    #[arg(long, default_value = "config/itrem.toml")]
    pub imu_config: PathBuf,
}

/// One experiment: what the document did and what it published.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Experiment {
    pub name: &'static str,
    /// The source document's key in docs/references.md.
    pub document: &'static str,
    /// The document's set-up: signal, amplitude, frequency, duration, sensor.
    pub setup: &'static str,
    /// What is scored, here and in the document.
    pub scored: &'static str,
    pub unit: &'static str,
    pub published: f64,
    pub lower_is_better: bool,
    /// The simulator defaults the figure depends on, and where each came from.
    pub depends_on: &'static [&'static str],
    /// Runs it: ours, and the measured figures behind it (the reason, when not better).
    #[serde(skip)]
    pub measure: fn(&Runner) -> Measured,
}

/// Ours and the measured figures behind it, or why it could not be run.
pub type Measured = Result<(f64, String), String>;

#[derive(Debug, Clone, Serialize)]
pub struct ExperimentRow {
    #[serde(flatten)]
    pub experiment: Experiment,
    pub ours: f64,
    /// Ours at least as good as published, in the experiment's own sense.
    pub better: bool,
    /// The figures measured in this run behind ours; when not better, the reason.
    pub note: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub seed: u64,
    pub duration_s: f64,
    pub rows: Vec<ExperimentRow>,
}

const HAND: &str = "sim tremor_amp_m = 20 µm RMS per axis at ~10 Hz (physiological tremor 8–12 Hz, up to 50 µm RMS; [Micron]: disturbances of 10–20 µm)";
const TRACKER_NOISE: &str =
    "sim.tracker.noise.pos_m = 10 µm per axis per sample ([Micron]: < 10 µm RMS)";
const STACK_MODEL: &str = "the inverse's hysteresis model: the run config's file, identified open loop on the simulated stack (`steadytip bench hysteresis --out`)";
const IMU_NOISE: &str = "sim.imu.noise: 22.1 mm/s² white per sample ([NTU]: ADXL-203 σ_A); sim.imu.accel_pos_body_m of `--imu-config` (config/itrem.toml: levers 82.9 / 20.3 mm, the geometry [NTU]'s angular-resolution table implies)";
const M2S2_DIR: &str = "../shared/data/tremor-m2s2";
const M2S2: &str = "../shared/data/tremor-m2s2: real tool-tip recordings of surgeons' pointing and tracing on NTU's M2S2 (250 Hz), not written here";
const KINEMATICS: &str = "sim.manipulator geometry: three legs 120° apart, the tilt-and-heave mechanism with its closed-form inverse ([NTU]'s 3-DOF parallel manipulator: 12.5 µm stroke, 9.4× amplification, workspace ⌀650 µm)";
const VIDEO: &str = "the filmed target's position per frame rounded to whole pixels (the camcorder's pixel grid; [NTU] states no other measurement noise); its amplitude from [NTU]'s raw-footage 2.61 px RMS, which is the set-up, not the figure reproduced";
const STACK: &str = "sim.manipulator: rate-dependent hysteresis, creep, 120 Hz resonance, delay (a PICMA-class stack, [NTU]'s stroke)";

pub const EXPERIMENTS: &[Experiment] = &[
    Experiment {
        name: "micron-table-i-feedback",
        document: "Micron",
        setup: "hold still at the home position, hand-held; optical tracker; PID on the tip position alone",
        scored: "tip error RMS vs the intended position, after the warm-up (Table I, baseline feedback)",
        unit: "µm",
        published: 7.9,
        lower_is_better: true,
        depends_on: &[HAND, TRACKER_NOISE, STACK_MODEL],
        measure: micron_table_i_feedback,
    },
    Experiment {
        name: "micron-table-i-feedforward",
        document: "Micron",
        setup: "as micron-table-i-feedback, with the Kalman-filter feedforward (eqs. 17–18) added",
        scored: "tip error RMS (Table I, feedback + feedforward)",
        unit: "µm",
        published: 3.4,
        lower_is_better: true,
        depends_on: &[HAND, TRACKER_NOISE, STACK_MODEL],
        measure: micron_table_i_feedforward,
    },
    Experiment {
        name: "micron-table-i-improvement",
        document: "Micron",
        setup: "the runs of micron-table-i-feedback and micron-table-i-feedforward",
        scored: "improvement of feedback + feedforward over feedback alone, % of RMS (Table I)",
        unit: "%",
        published: 56.7,
        lower_is_better: false,
        depends_on: &[HAND, TRACKER_NOISE],
        measure: micron_table_i_improvement,
    },
    Experiment {
        name: "micron-table-i-clamped",
        document: "Micron",
        setup: "instrument clamped in a vise (no tremor); feedback alone",
        scored: "tip error RMS (Table I, clamped: the best attainable)",
        unit: "µm",
        published: 1.4,
        lower_is_better: true,
        depends_on: &[TRACKER_NOISE, STACK_MODEL],
        measure: micron_table_i_clamped,
    },
    Experiment {
        name: "micron-response-10hz",
        document: "Micron",
        setup: "hold still, feedback + feedforward ([Micron]: a chirp 1 Hz–1 kHz; here the hand's own tremor at ~10 Hz)",
        scored: "tip error power over the hand's involuntary motion at 10 Hz (Hann 1 s spectra), dB",
        unit: "dB",
        published: -7.0,
        lower_is_better: true,
        depends_on: &[HAND, TRACKER_NOISE],
        measure: micron_response_10hz,
    },
    Experiment {
        name: "micron-hand-tremor",
        document: "NTU",
        setup: "Micron cancelling hand tremor, hand-held; here the pipeline's default (optical tracker, predictive feedforward)",
        scored: "reduction of the tip's RMS amplitude against the uncompensated tip, %",
        unit: "%",
        published: 47.0,
        lower_is_better: false,
        depends_on: &[HAND, TRACKER_NOISE, STACK_MODEL],
        measure: micron_hand_tremor,
    },
    Experiment {
        name: "micron-hand-tremor-range",
        document: "NTU",
        setup: "as micron-hand-tremor",
        scored: "reduction of the tip error's total range (max − min along each axis, mean over the axes) against the uncompensated tip, %",
        unit: "%",
        published: 52.0,
        lower_is_better: false,
        depends_on: &[HAND, TRACKER_NOISE, STACK_MODEL],
        measure: micron_hand_tremor_range,
    },
    Experiment {
        name: "ntu-apcbp-2hz-video",
        document: "NTU",
        setup: "a motion generator oscillating at 2.0 Hz, filmed at 25 fps; the adaptive phase-compensating band-pass (one elliptic 2nd-order low-pass/high-pass pair, designed every frame at its WFLC's frequency) estimates the motion from the frames up to the current one, and the estimate is subtracted ([NTU]'s post-processing that simulates real-time compensation). The filter's defaults are time-scaled by 10 Hz / 2 Hz (band, corners, time constants), so it sees the 2 Hz motion as it sees a 10 Hz tremor; scored after the span's warm-up",
        scored: "reduction of the target's RMS motion, compensated against raw footage, %",
        unit: "%",
        published: 75.0,
        lower_is_better: false,
        depends_on: &[VIDEO],
        measure: ntu_apcbp_2hz_video,
    },
    Experiment {
        name: "ntu-wflc-hold",
        document: "NTU",
        setup: "1-DOF motion cancelling with the WFLC as the tremor filter; here the IMU-only instrument (`--imu-config`) with `tremor.filter = \"wflc\"` on the simulated hand holding still",
        scored: "reduction of the tip's RMS tremor amplitude against the uncompensated tip, %",
        unit: "%",
        published: 69.0,
        lower_is_better: false,
        depends_on: &[HAND, IMU_NOISE, STACK_MODEL],
        measure: ntu_wflc_hold,
    },
    Experiment {
        name: "ntu-translation-9hz",
        document: "NTU",
        setup: "motion generator, translation only: 9 Hz, 91 µm p-p per axis, no rotation; the IMU alone senses it, the stacks driven open loop (`--imu-config`)",
        scored: "reduction of the tip's motion amplitude (p-p for a sinusoid = RMS), %",
        unit: "%",
        published: 34.3,
        lower_is_better: false,
        depends_on: &[IMU_NOISE, STACK, STACK_MODEL],
        measure: ntu_translation_9hz,
    },
    Experiment {
        name: "ntu-tracking-rate-dependent",
        document: "NTU",
        setup: "one stack tracking multi-frequency non-stationary sinusoids open loop through the rate-dependent PI inverse, identified open loop (`bench hysteresis`)",
        scored: "tracking RMSE, % of p-p (Dynamic Motion Tracking Results)",
        unit: "% p-p",
        published: 1.4,
        lower_is_better: true,
        depends_on: &[STACK],
        measure: ntu_tracking_rate_dependent,
    },
    Experiment {
        name: "ntu-tracking-real-tremor",
        document: "NTU",
        setup: "one stack tracking recordings of real tremor open loop through the rate-dependent PI inverse, identified open loop (`bench hysteresis --tremor`): the x-axis tremor (zero-phase 6–16 Hz) of every M2S2 recording, 10 s each, fitted to 80 % of the trained span",
        scored: "tracking RMSE, % of the max amplitude (Tremor Tracking Results), mean over the recordings",
        unit: "% amp",
        published: hysteresis::SEED_TREMOR_PCT_MAX_AMP.0,
        lower_is_better: true,
        depends_on: &[STACK, M2S2],
        measure: ntu_tracking_real_tremor,
    },
    Experiment {
        name: "ntu-circle-3dof",
        document: "NTU",
        setup: "the manipulator alone (no hand) driving its tip open loop along a planar circle of ⌀200 µm at 1 Hz (radius faded in over 0.5 s): the closed-form inverse kinematics to three stack extensions, each through its stack's rate-dependent PI inverse identified open loop (`bench hysteresis`)",
        scored: "3-D tip tracking RMSE after the 1 s settle, µm (Manipulator 3D Tracking Result)",
        unit: "µm",
        published: 12.1,
        lower_is_better: true,
        depends_on: &[STACK, KINEMATICS],
        measure: ntu_circle_3dof,
    },
];

/// A pipeline, its model files, and the instrument it is written for (its config's `[sim]`,
/// which every task's preset goes over).
#[derive(Clone)]
struct Base {
    cfg: PipelineConfig,
    models: ModelFiles,
    instrument: SimConfig,
}

impl Base {
    /// The run config at `path` (the flag `what`), else the shipped one.
    fn load(path: Option<&Path>, what: &str) -> Result<Base, String> {
        let run = run_config(path, what)?;
        let cfg = run.pipeline();
        let models = ModelFiles::load(&cfg).map_err(|e| format!("{what}: {e}"))?;
        Ok(Base {
            cfg,
            models,
            instrument: run.sim,
        })
    }

    /// The task's simulator, with this instrument.
    fn sim(&self, task: &str, seed: u64) -> Result<SimConfig, String> {
        sim_config(task, seed, &self.instrument).map_err(|e| e.to_string())
    }
}

/// The NTU instrument of `--imu-config`.
fn imu_base(args: &ExperimentsArgs) -> Result<Base, String> {
    Base::load(Some(&args.imu_config), "--imu-config")
        .map_err(|e| format!("{e} (run from the repository root or name the file)"))
}

/// What an experiment runs with: the arguments, the progress bar, the runs already made.
pub struct Runner<'a> {
    args: &'a ExperimentsArgs,
    pb: ProgressBar,
    /// Tracker runs by (task, controller): several experiments score the same run.
    runs: RefCell<HashMap<(String, &'static str), Row>>,
    /// The shipped pipeline, loaded at the first tracker run (its loader writes the model
    /// files out).
    tracker_base: OnceCell<Base>,
}

impl Runner<'_> {
    fn tracker(&self, task: &str, controller: ControllerKind) -> Result<Row, String> {
        let key = (task.to_string(), controller.name());
        if let Some(r) = self.runs.borrow().get(&key) {
            return Ok(r.clone());
        }
        let base = self.tracker_with(controller)?;
        let row = self.run(&base.sim(task, self.args.span.seed)?, &base)?;
        self.runs.borrow_mut().insert(key, row.clone());
        Ok(row)
    }

    /// The shipped pipeline with `controller`.
    fn tracker_with(&self, controller: ControllerKind) -> Result<Base, String> {
        let base = match self.tracker_base.get() {
            Some(b) => b,
            None => {
                let b = Base::load(None, "the shipped run config")?;
                self.tracker_base.get_or_init(|| b)
            }
        };
        let mut base = base.clone();
        base.cfg.actuation.controller = controller;
        Ok(base)
    }

    fn run(&self, sim: &SimConfig, base: &Base) -> Result<Row, String> {
        self.pb.set_message(base.cfg.actuation.controller.name());
        closed_loop(
            sim,
            &base.cfg,
            &base.models,
            &self.args.span,
            false,
            &self.pb,
        )
    }
}

/// `100·(1 − rms/base)`: the % of `base`'s RMS error that `row` removes.
fn reduction(row: &Row, base: &Row) -> f64 {
    100.0 * (1.0 - row.rms_um / base.rms_um)
}

/// A Table I controller's absolute error on hold, beside the hand it moved against.
fn table_i_absolute(r: &Runner, controller: ControllerKind) -> Measured {
    let row = r.tracker("hold", controller)?;
    let none = r.tracker("hold", ControllerKind::None)?;
    Ok((row.rms_um, format!(
        "the simulated hand's involuntary motion is {:.1} µm RMS (3-D) and {} removes {:.0} % of it; Table I gives no uncompensated figure for its hand, so the absolute error compares only as far as the hands do (micron-table-i-improvement is the comparable figure)",
        none.rms_um, controller.name(), reduction(&row, &none)
    )))
}

fn micron_table_i_feedback(r: &Runner) -> Measured {
    table_i_absolute(r, ControllerKind::Feedback)
}

fn micron_table_i_feedforward(r: &Runner) -> Measured {
    table_i_absolute(r, ControllerKind::FeedbackFf)
}

fn micron_table_i_improvement(r: &Runner) -> Measured {
    let fb = r.tracker("hold", ControllerKind::Feedback)?;
    let ff = r.tracker("hold", ControllerKind::FeedbackFf)?;
    Ok((reduction(&ff, &fb), format!(
        "feedback {:.2} µm, feedback + feedforward {:.2} µm; the feedforward's aggressiveness (0.75) was chosen as the lowest error on seeds 1–3, not to match this figure, and the ratio moves with the seed and the span scored",
        fb.rms_um, ff.rms_um
    )))
}

fn micron_table_i_clamped(r: &Runner) -> Measured {
    let fb = r.tracker("clamped", ControllerKind::Feedback)?;
    let base = r.tracker_with(ControllerKind::Feedback)?;
    let mut quiet = base.sim("clamped", r.args.span.seed)?;
    quiet.tracker.noise.enabled = false;
    let q = r.run(&quiet, &base)?;
    let pred = r.tracker("clamped", ControllerKind::Predictive)?;
    Ok((fb.rms_um, format!(
        "the floor is the tracker's noise through the PID: {:.2} µm with the simulated tracker's noise off; the pipeline's predictive controller reaches {:.2} µm with it on",
        q.rms_um, pred.rms_um
    )))
}

fn micron_response_10hz(r: &Runner) -> Measured {
    let ff = r.tracker("hold", ControllerKind::FeedbackFf)?;
    let db = ff
        .attenuation_10hz_db
        .ok_or("no 10 Hz figure (run too short)")?;
    Ok((
        db,
        format!(
            "feedback + feedforward {:.2} µm RMS on the hand's tremor, {db:.1} dB at 10 Hz",
            ff.rms_um
        ),
    ))
}

fn micron_hand_tremor(r: &Runner) -> Measured {
    let p = r.tracker("hold", ControllerKind::Predictive)?;
    let none = r.tracker("hold", ControllerKind::None)?;
    Ok((
        reduction(&p, &none),
        format!(
            "uncompensated {:.2} µm, predictive {:.2} µm RMS",
            none.rms_um, p.rms_um
        ),
    ))
}

fn micron_hand_tremor_range(r: &Runner) -> Measured {
    let p = r.tracker("hold", ControllerKind::Predictive)?;
    let none = r.tracker("hold", ControllerKind::None)?;
    Ok((
        100.0 * (1.0 - p.range_um / none.range_um),
        format!(
            "range uncompensated {:.1} µm, predictive {:.1} µm (mean over the axes)",
            none.range_um, p.range_um
        ),
    ))
}

/// [NTU]'s video set-up: the generator's frequency, the camcorder's frame rate, the raw
/// footage's RMS motion.
const VIDEO_MOTION_HZ: f64 = 2.0;
const VIDEO_FPS: f64 = 25.0;
const VIDEO_RAW_RMS_PX: f64 = 2.61;

fn ntu_apcbp_2hz_video(r: &Runner) -> Measured {
    let d = TremorConfig::default();
    // Time-scale the defaults: everything in Hz by 1/k, in s by k, in Hz/s by 1/k².
    let k = d.apcbp.wflc.init_freq_hz / VIDEO_MOTION_HZ;
    let mut cfg = TremorConfig {
        rate_hz: VIDEO_FPS,
        filter: FilterKind::Apcbp,
        latency_ms: 0.0,
        cutoff_hz: d.cutoff_hz / k,
        prefilter_band_hz: d.prefilter_band_hz.iter().map(|f| f / k).collect(),
        amp_window_s: d.amp_window_s * k,
        warmup_s: 0.0,
        // Pixels, not metres: the filters are linear; only these guards have a scale.
        max_tremor_m: f64::MAX,
        max_step_m: f64::MAX,
        ..d
    };
    let w = &mut cfg.apcbp.wflc;
    w.band_hz = w.band_hz.map(|f| f / k);
    w.init_freq_hz /= k;
    w.adapt_s *= k;
    w.freq_gain_hz_per_s /= k * k;
    w.max_slew_hz_per_s /= k * k;
    w.min_amp = 0.0;
    let mut bank = steadytip_models::TremorBank::new(&cfg).map_err(|e| e.to_string())?;
    let amp_px = VIDEO_RAW_RMS_PX * 2f64.sqrt();
    // Where the pixel grid falls on the target and the generator's phase: from the seed.
    let seed = r.args.span.seed as f64;
    let (grid_px, phase) = ((seed * 0.618_034).fract(), (seed * 0.414_214).fract() * TAU);
    let n = (r.args.span.duration * VIDEO_FPS).round() as usize;
    let from = (r.args.span.warmup * VIDEO_FPS).round() as usize;
    let (mut raw, mut comp) = (vec![], vec![]);
    for i in 0..n {
        let t = i as f64 / VIDEO_FPS;
        let x = (amp_px * (TAU * VIDEO_MOTION_HZ * t + phase).sin() + grid_px).round();
        let est = bank.step([x, 0.0, 0.0])[0].tremor;
        if i >= from {
            raw.push(x);
            comp.push(x - est);
        }
    }
    let rms = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len().max(1) as f64).sqrt()
    };
    let (raw_px, comp_px) = (rms(&raw), rms(&comp));
    if raw.is_empty() || raw_px == 0.0 {
        return Err("no frames after the warm-up".into());
    }
    Ok((
        100.0 * (1.0 - comp_px / raw_px),
        format!(
            "raw {raw_px:.2} px, compensated {comp_px:.2} px RMS ([NTU]: 2.61 → 0.66 px) over {} frames",
            raw.len()
        ),
    ))
}

fn ntu_circle_3dof(r: &Runner) -> Measured {
    let c = hysteresis::circle(&hysteresis_args(r.args.span.seed)?, 200.0, 1.0)
        .map_err(|e| e.to_string())?;
    Ok((
        c.rmse_um,
        format!(
            "rate-dependent inverse {:.2} µm RMS, max {:.2} µm; the fitted linear gain's inverse {:.2} µm RMS; {} drives clipped",
            c.rmse_um, c.max_um, c.no_model_rmse_um, c.clipped_samples
        ),
    ))
}

fn ntu_translation_9hz(r: &Runner) -> Measured {
    let base = imu_base(r.args)?;
    let mut sim = base.sim("hold", r.args.span.seed)?;
    sim.tremor_freq_hz = 9.0;
    sim.tremor_freq_spread_hz = 0.0;
    sim.tremor_amp_modulation = 0.0;
    // 91 µm p-p of a sinusoid is 91/(2√2) µm RMS.
    sim.tremor_amp_m = 91e-6 / (2.0 * 2f64.sqrt());
    sim.angular_tremor_rad = 0.0;
    sim.orientation_wander_rad = 0.0;
    sim.drift_m = 0.0;
    sim.jerks.enabled = false;
    let ours = r.run(&sim, &base)?;
    let mut off = base;
    off.cfg.actuation.controller = ControllerKind::None;
    let none = r.run(&sim, &off)?;
    Ok((
        reduction(&ours, &none),
        format!(
            "uncompensated {:.2} µm, compensated {:.2} µm RMS (3-D)",
            none.rms_um, ours.rms_um
        ),
    ))
}

fn ntu_wflc_hold(r: &Runner) -> Measured {
    let mut base = imu_base(r.args)?;
    let sim = base.sim("hold", r.args.span.seed)?;
    let mut quiet = sim.clone();
    quiet.imu.noise.enabled = false;
    let mut awf = base.clone();
    awf.cfg.tremor.filter = FilterKind::default();
    let default = r.run(&sim, &awf)?;
    base.cfg.tremor.filter = FilterKind::Wflc;
    let ours = r.run(&sim, &base)?;
    let noiseless = r.run(&quiet, &base)?;
    base.cfg.actuation.controller = ControllerKind::None;
    let none = r.run(&sim, &base)?;
    Ok((reduction(&ours, &none), format!(
        "the limit is the WFLC on this hand, not the IMU: with the IMU's noise off it removes {:.0} % of the hand's {:.1} µm (a frequency that wanders ±1 Hz, a 30 % amplitude modulation, three axes, jerks), and the same instrument with the default filter ({}) removes {:.0} %. [NTU]'s 1-DOF motion is not specified further",
        reduction(&noiseless, &none), none.rms_um, FilterKind::default().name(), reduction(&default, &none)
    )))
}

/// `bench hysteresis`'s own defaults, with `seed`.
fn hysteresis_args(seed: u64) -> Result<hysteresis::HysteresisArgs, String> {
    #[derive(clap::Parser)]
    struct Defaults {
        #[command(flatten)]
        a: hysteresis::HysteresisArgs,
    }
    <Defaults as clap::Parser>::try_parse_from(["hysteresis", "--seed", &seed.to_string()])
        .map(|d| d.a)
        .map_err(|e| e.to_string())
}

fn ntu_tracking_real_tremor(r: &Runner) -> Measured {
    let dir = steadytip_sim::replay::resolve_file(std::path::Path::new(M2S2_DIR));
    let mut files: Vec<std::path::PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!("{}: no recordings (*.csv)", dir.display()));
    }
    let mut a = hysteresis_args(r.args.span.seed)?;
    a.tremor = files;
    let rep = hysteresis::report(&a).map_err(|e| e.to_string())?;
    let rd: Vec<&hysteresis::Line> = rep
        .lines
        .iter()
        .filter(|l| l.what == "rate-dependent")
        .collect();
    let n = rd.len() as f64;
    let mean = rd.iter().map(|l| l.rmse_pct_max_amp).sum::<f64>() / n;
    let span = |f: fn(&hysteresis::Line) -> f64| super::min_max(rd.iter().map(|l| f(l)));
    let (rmse_lo, rmse_hi) = span(|l| l.rmse_pct_max_amp);
    let (max_lo, max_hi) = span(|l| l.max_pct_max_amp);
    Ok((
        mean,
        format!(
            "mean of {} recordings (RMS {rmse_lo:.2}–{rmse_hi:.2} %); max error {max_lo:.2}–{max_hi:.2} % of the max amplitude ([NTU]: {} %), read as the largest excursion from the mean (as % of p-p, half)",
            rd.len(),
            hysteresis::SEED_TREMOR_PCT_MAX_AMP.1
        ),
    ))
}

fn ntu_tracking_rate_dependent(r: &Runner) -> Measured {
    let r = hysteresis::report(&hysteresis_args(r.args.span.seed)?).map_err(|e| e.to_string())?;
    let l = r
        .lines
        .iter()
        .find(|l| l.what == "rate-dependent")
        .ok_or("no rate-dependent line")?;
    Ok((
        l.rmse_pct_pp,
        format!(
            "RMSE {:.3} µm of {:.2} µm p-p, max {:.2} % of p-p ([NTU]: {} %)",
            l.rmse_um, l.target_pp_um, l.max_pct_pp, l.seed_max_pct_pp
        ),
    ))
}

pub fn report(args: &ExperimentsArgs) -> Result<Report, CliError> {
    let chosen: Vec<&Experiment> = EXPERIMENTS
        .iter()
        .filter(|e| {
            args.only
                .as_ref()
                .is_none_or(|o| e.name.contains(o.as_str()))
        })
        .collect();
    if chosen.is_empty() {
        return Err(CliError::Usage(format!(
            "--only {}: no such experiment ({})",
            args.only.as_deref().unwrap_or(""),
            EXPERIMENTS
                .iter()
                .map(|e| e.name)
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let pb = if args.list || chosen.len() < 2 {
        ProgressBar::hidden()
    } else {
        ProgressBar::new_spinner()
    };
    let runner = Runner {
        args,
        pb,
        runs: RefCell::new(HashMap::new()),
        tracker_base: OnceCell::new(),
    };
    let mut rows = vec![];
    for e in chosen {
        if args.list {
            rows.push(ExperimentRow {
                experiment: *e,
                ours: f64::NAN,
                better: false,
                note: String::new(),
            });
            continue;
        }
        runner.pb.set_prefix(e.name);
        let (ours, why) =
            (e.measure)(&runner).map_err(|m| CliError::Failed(format!("{}: {m}", e.name)))?;
        let better = if e.lower_is_better {
            ours <= e.published
        } else {
            ours >= e.published
        };
        rows.push(ExperimentRow {
            experiment: *e,
            ours,
            better,
            note: why,
        });
    }
    runner.pb.finish_and_clear();
    Ok(Report {
        seed: args.span.seed,
        duration_s: args.span.duration,
        rows,
    })
}

fn text(args: &ExperimentsArgs, r: &Report) -> String {
    let mut o = String::new();
    if args.list {
        for x in &r.rows {
            let e = &x.experiment;
            outln!(
                o,
                "{} [{}]: {}\n  scored: {}; published {} {}\n  depends on: {}",
                e.name,
                e.document,
                e.setup,
                e.scored,
                e.published,
                e.unit,
                e.depends_on.join("; ")
            );
        }
        return o;
    }
    outln!(o, "the experiments of [Micron] and [NTU] in the simulator, seed {}, {} s per closed-loop run (first {} s not scored)", r.seed, args.span.duration, args.span.warmup);
    outln!(
        o,
        "{:<30} {:>10} {:>10} {:<6} {:<7}",
        "experiment",
        "published",
        "ours",
        "unit",
        "better"
    );
    for x in &r.rows {
        let e = &x.experiment;
        outln!(
            o,
            "{:<30} {:>10.2} {:>10.2} {:<6} {:<7}",
            e.name,
            e.published,
            x.ours,
            e.unit,
            if x.better { "yes" } else { "no" }
        );
        if !x.better {
            outln!(o, "  why: {}", x.note);
        }
    }
    o
}

impl Execute for ExperimentsArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = report(&self)?;
        Ok(Outcome::report(&r, text(&self, &r)))
    }
}
