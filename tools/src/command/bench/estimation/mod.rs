//! `steadytip bench estimation`: the estimation figures in the simulator, against truth.
//!
//! Set-up: the simulated instrument, the sensing stage and the estimation stage in one process
//! (open loop: the manipulator stays at neutral, which does not change the handle's motion),
//! one seed, so every filter sees the same samples. Beside the stage, the same samples feed
//! the inertial chain with each differential solver (analytic Ω² ≈ 0, Gauss–Newton,
//! Levenberg–Marquardt) and with the simulator's rate gyroscope ([NTU]'s conventional 3G-3A
//! IMU: `sim.imu.gyro`, its white noise set by `--gyro-noise-deg-s`, read through the sensing
//! stage like every other channel), and the plain alternatives:
//! TRIAD alone, pure integration of the differential rate from the true initial attitude, the
//! raw tracker quaternion, naive double integration of the gravity-removed acceleration.
//!
//! Truth: `Instrument::hand_pose` (attitude; body rate by a ±0.1 ms central difference of the
//! attitude, error ~1e-8 rad/s), `truth.null_tip_pos_m` (tip). Inertial displacement is
//! scored in the band it estimates: truth and the tracker's null tip go through the same
//! band (`TremorBand`: `estimation.inertial.displacement_band_hz`, then the leak).
//!
//! Without `--calibration` the simulator's deterministic sensor errors that a calibration
//! removes (bias/scale, cross-axis, non-linearity, misalignment, hard/soft iron) are switched
//! off and the sensing stage uses the nominal numbers: the figures are then those of a
//! calibrated instrument with [NTU]'s stochastic errors (white noise, random walk, bias
//! instability), temperature drift and quantisation. With `--calibration FILE` every effect
//! is on and the sensing stage loads the file (`steadytip calibrate`).

use super::super::{Execute, Outcome};
use super::SimSpan;
use crate::CliError;
use serde::Serialize;
use std::collections::VecDeque;
use std::path::PathBuf;
use steadytip_contract::{StateSample, RATE_HZ, VALID_GYRO, VALID_MAG, VALID_TRACKER};
use steadytip_models::estimation::TrackerFilter;
use steadytip_models::filters::inertial::{
    differential_orientation_defaults, gyro_orientation_defaults, ImuNoise, InertialConfig,
    InertialEstimator, InertialInput, RateSource, TremorBand,
};
use steadytip_models::filters::orientation::{
    dcm_to_quat, propagate, quat_angle_between, quat_to_rotvec, triad, Quat,
};
use steadytip_models::filters::posekf::{
    actuator_input_world, input_matrix, measurement, PoseKf, PoseKfConfig,
};
use steadytip_models::kinematics::{slender_geometry, DifferentialKinematics, KinematicsSolver};
use steadytip_models::{Estimator, Manipulator, ModelFiles, Pipeline, PipelineConfig, Sensing};
use steadytip_sim::{Instrument, SimConfig};

mod acc;
mod pose;
mod table;

use acc::*;
use pose::*;
use table::text;

#[derive(clap::Args)]
pub struct EstimationArgs {
    #[command(flatten)]
    pub span: SimSpan,
    /// Scenario (hold, pointing, tracing, clamped, …).
    #[arg(long, default_value = "hold")]
    pub scenario: String,
    /// White noise of the conventional IMU's rate gyros, °/s per 2 kHz sample ([NTU]: Tokin
    /// CG-L43D in the 3G-3A IMU, 1.41 °/s).
    #[arg(long, default_value_t = 1.41)]
    pub gyro_noise_deg_s: f64,
    /// Sensing calibration file (`steadytip calibrate`); with it every simulated sensor error
    /// is on.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// TOML file whose `[estimation]` section sets the stage and the inertial chains (else
    /// the defaults), and whose `[sim]` is the instrument the scenario's preset goes over
    /// (such as the IMU's chip positions).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seconds of the closed-loop tracker-pose comparison (CA vs [Micron] 15-state filters),
    /// warm-up included; 0 skips it.
    #[arg(long, default_value_t = 20.0)]
    pub pose_duration: f64,
    /// Simulate an ideal piezo drive (no amplifier lag, hysteresis, creep, resonance or
    /// delay): the actuator then is what eq. 13's static B says it is.
    #[arg(long)]
    pub ideal_piezo: bool,
    /// Accelerometer levers in mm, for the simulator and the stage alike (chips at the origin
    /// and AXIAL along the instrument axis, RADIAL off it; default 50 10): the geometry of the
    /// resolution table. `82.9 20.3` are the levers [NTU]'s table implies (the output's
    /// "seed lever" column).
    #[arg(long, num_args = 2, value_names = ["AXIAL", "RADIAL"])]
    pub levers_mm: Option<Vec<f64>>,
}

/// Tracker-pose filters against truth, closed loop ([Micron], section III-A). Errors are 3-D
/// RMS; `None` where the filter does not estimate the quantity.
#[derive(Debug, Clone, Serialize)]
pub struct PoseRow {
    pub filter: String,
    pub tip_pos_rms_um: f64,
    pub tip_vel_rms_mm_s: Option<f64>,
    pub handle_pos_rms_um: f64,
    pub handle_vel_rms_mm_s: Option<f64>,
    pub handle_rot_rms_urad: f64,
    pub handle_rate_rms_deg_s: Option<f64>,
    pub null_tip_pos_rms_um: f64,
    pub null_tip_vel_rms_mm_s: Option<f64>,
}

/// Orientation error of one filter against truth, after the warm-up.
#[derive(Debug, Clone, Serialize)]
pub struct OrientationRow {
    pub filter: String,
    pub rms_deg: f64,
    pub max_deg: f64,
    /// RMS over the first and the last minute scored (or the first and last sixth of the run
    /// when shorter than six minutes): drift shows as last ≫ first.
    pub rms_first_deg: f64,
    pub rms_last_deg: f64,
}

/// Body-rate error of one source against truth, per body axis (std, °/s).
#[derive(Debug, Clone, Serialize)]
pub struct RateRow {
    pub source: String,
    pub std_deg_s: [f64; 3],
    pub rms_deg_s: [f64; 3],
}

#[derive(Debug, Clone, Serialize)]
pub struct TipRow {
    pub estimate: String,
    pub rms_um: f64,
    pub max_um: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct TipBound {
    pub translational_um: f64,
    pub angular_um: f64,
    pub total_um: f64,
    /// The stage's inertial error over `total_um`.
    pub stage_error_ratio: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ResolutionRow {
    pub axis: String,
    /// The simulated gyro's per-sample error std, °/s.
    pub gyro_3g3a_deg_s: f64,
    /// Measured one-sample resolution of the all-accelerometer IMU: std of the error of each
    /// sample-to-sample change of its integrated rate, °/s.
    pub accel_6a_deg_s: f64,
    /// The same predicted from the geometry and the white noise: σ_Ω̇·T, °/s.
    pub accel_6a_predicted_deg_s: f64,
    /// The lever this axis effectively has: √2·σ_A/σ_Ω̇, m.
    pub lever_m: f64,
    pub reduction_pct: f64,
    pub improvement: f64,
    pub seed_3g3a_deg_s: f64,
    pub seed_6a_deg_s: f64,
    pub seed_improvement: f64,
    /// The lever that gives [NTU]'s 6A figure with this noise and rate (√2·σ_A·T/σ), m.
    pub seed_lever_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct NoiseFigures {
    pub accel_white_mps2_per_sample: f64,
    pub accel_random_walk_mps2_sqrt_s: f64,
    pub accel_bias_instability_mps2: f64,
    pub gyro_white_deg_s_per_sample: f64,
    pub mag_white_ut: f64,
    pub tracker_pos_m: f64,
    pub tracker_rot_rad: f64,
    pub accel_pos_body_m: [[f64; 3]; 3],
    /// Predicted 1σ of Ω̇ per sample from the geometry (σ²·diag(H⁻¹H⁻ᵀ)), rad/s².
    pub predicted_ang_acc_sigma_rad_s2: [f64; 3],
    pub calibrated_errors_off: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub seed: u64,
    pub duration_s: f64,
    pub warmup_s: f64,
    pub noise: NoiseFigures,
    pub orientation: Vec<OrientationRow>,
    pub rate: Vec<RateRow>,
    pub resolution: Vec<ResolutionRow>,
    pub tip: Vec<TipRow>,
    pub tip_band_signal_rms_um: f64,
    /// The band all tip rows are scored in: `TremorBand` of the stage's configuration.
    pub tip_band_hz: [f64; 2],
    pub tip_band_passes: u32,
    pub tip_band_leak_s: f64,
    /// The stage's tremor-band tip error that the simulated IMU's noise alone leaves
    /// (`InertialEstimator::noise_bound` from the Allan terms in `noise`).
    pub tip_noise_bound: TipBound,
    /// Closed-loop run of `pose_duration_s` (same scenario and seed, first `warmup_s` not
    /// scored): tip and handle from the tracker, each filter on the same samples.
    pub pose_duration_s: f64,
    pub tracker_pose: Vec<PoseRow>,
    /// RMS of the true tip speed and of the handle's true rotation rate over the scored run:
    /// the scale the velocity errors are to be read against.
    pub pose_tip_speed_rms_mm_s: f64,
    pub pose_handle_rate_rms_deg_s: f64,
}

/// The scenario's preset over the instrument `base` (`--config`'s `[sim]`, as `bench control`
/// takes it), with the chip positions of `--levers-mm` if given.
fn sim_config(args: &EstimationArgs, base: &SimConfig) -> Result<SimConfig, String> {
    let mut cfg = super::control::sim_config(&args.scenario, args.span.seed, base)
        .map_err(|e| e.to_string())?;
    if let Some(p) = levers_m(args)? {
        cfg.imu.accel_pos_body_m = p;
    }
    if args.ideal_piezo {
        let m = &mut cfg.manipulator;
        m.amplifier.enabled = false;
        m.hysteresis.enabled = false;
        m.creep.enabled = false;
        m.dynamics.enabled = false;
        m.delay.enabled = false;
    }
    cfg.imu.gyro.enabled = true;
    cfg.imu.gyro.white_deg_s_per_sqrt_hz = args.gyro_noise_deg_s / RATE_HZ.sqrt();
    if args.calibration.is_none() {
        let imu = &mut cfg.imu;
        imu.bias_scale.enabled = false;
        imu.cross_axis.enabled = false;
        imu.nonlinearity.enabled = false;
        imu.misalignment.enabled = false;
        imu.mag_iron.enabled = false;
    }
    Ok(cfg)
}

/// The chip positions `--levers-mm` asks for (`None`: the defaults).
fn levers_m(args: &EstimationArgs) -> Result<Option<[[f64; 3]; 3]>, String> {
    let Some(l) = &args.levers_mm else {
        return Ok(None);
    };
    match l[..] {
        [axial, radial]
            if [axial, radial]
                .iter()
                .all(|v| v.is_finite() && *v > 0.0 && *v <= 500.0) =>
        {
            Ok(Some(slender_geometry(axial * 1e-3, radial * 1e-3)))
        }
        _ => Err(format!(
            "--levers-mm must be two levers in (0, 500] mm, AXIAL RADIAL (got {l:?})"
        )),
    }
}

fn quat_of(q: &nalgebra::UnitQuaternion<f64>) -> Quat {
    [q.w, q.i, q.j, q.k]
}

pub fn report(args: &EstimationArgs) -> Result<Report, String> {
    if !(args.span.duration.is_finite()
        && args.span.warmup >= 0.0
        && args.span.duration > args.span.warmup + 1.0)
    {
        return Err(format!(
            "--duration must exceed --warmup + 1 s (got {} and {})",
            args.span.duration, args.span.warmup
        ));
    }
    if !(args.gyro_noise_deg_s.is_finite() && args.gyro_noise_deg_s > 0.0) {
        return Err(format!(
            "--gyro-noise-deg-s must be > 0 (got {})",
            args.gyro_noise_deg_s
        ));
    }
    if !(args.pose_duration == 0.0
        || (args.pose_duration.is_finite() && args.pose_duration > args.span.warmup + 1.0))
    {
        return Err(format!(
            "--pose-duration must be 0 or exceed --warmup + 1 s (got {} and {})",
            args.pose_duration, args.span.warmup
        ));
    }
    // The run's own loader; its `[estimation]` and its `[sim]` instrument are taken.
    let run_cfg = match &args.config {
        Some(p) => Some(super::control::run_config(Some(p), "--config")?),
        None => None,
    };
    let sim = sim_config(
        args,
        &run_cfg.as_ref().map(|c| c.sim.clone()).unwrap_or_default(),
    )?;
    let mut inst = Instrument::new(&sim).map_err(|e| e.to_string())?;
    let mut pcfg = PipelineConfig::default();
    if let Some(c) = run_cfg {
        pcfg.estimation = c.estimation;
    }
    if let Some(p) = levers_m(args)? {
        pcfg.estimation.inertial.kinematics.accel_pos_body_m = p;
    }
    pcfg.sensing.calibration_file = args
        .calibration
        .as_ref()
        .map(|p| p.to_string_lossy().into_owned());
    let pose = if args.pose_duration > 0.0 {
        pose_figures(args, &sim, &pcfg)?
    } else {
        PoseFigures {
            rows: Vec::new(),
            tip_speed_rms_mm_s: 0.0,
            handle_rate_rms_deg_s: 0.0,
        }
    };
    let cal = steadytip_models::files::calibration(&pcfg.sensing).map_err(|e| e.to_string())?;
    let mut sensing = Sensing::with_calibration(&pcfg.sensing, cal).map_err(|e| e.to_string())?;
    let mut stage = Estimator::new(&pcfg.estimation).map_err(|e| e.to_string())?;
    let rate_hz = pcfg.estimation.rate_hz;
    let tip_body = pcfg.estimation.tip_offset_body_m;
    let stage_cfg = pcfg.estimation.inertial.clone();
    // The comparison chains: differential with each solver (the stage's configuration when
    // the stage is differential, else the differential defaults), and the gyro with
    // `gyro_orientation_defaults` for `--gyro-noise-deg-s` (a gyro stage is scored against it).
    let base = match stage_cfg.rate_source {
        RateSource::Differential => stage_cfg.clone(),
        RateSource::Gyro => InertialConfig {
            rate_source: RateSource::Differential,
            orientation: differential_orientation_defaults(),
            ..stage_cfg.clone()
        },
    };
    let with_solver = |s: KinematicsSolver| {
        let mut c = base.clone();
        c.kinematics.solver = s;
        c
    };
    let solvers = [
        ("analytic (Ω²≈0)", KinematicsSolver::Analytic),
        ("gauss-newton", KinematicsSolver::GaussNewton),
        ("levenberg-marquardt", KinematicsSolver::LevenbergMarquardt),
    ];
    let mut inertial: Vec<InertialEstimator> = solvers
        .iter()
        .map(|(_, s)| InertialEstimator::new(&with_solver(*s), tip_body, rate_hz, "bench"))
        .collect::<Result<_, _>>()
        .map_err(|e| e.to_string())?;
    let gyro_cfg = InertialConfig {
        rate_source: RateSource::Gyro,
        orientation: gyro_orientation_defaults(args.gyro_noise_deg_s.to_radians(), rate_hz),
        ..base.clone()
    };
    let stage_source = match stage_cfg.rate_source {
        RateSource::Differential => "differential",
        RateSource::Gyro => "gyro",
    };
    let mut gyro_est =
        InertialEstimator::new(&gyro_cfg, tip_body, rate_hz, "bench").map_err(|e| e.to_string())?;

    let n = (args.span.duration * rate_hz).round() as u64;
    let warm = (args.span.warmup * rate_hz).round() as u64;
    let scored = n - warm;
    // "First" / "last" windows: one minute, or a sixth of the scored run if shorter.
    let window = ((60.0 * rate_hz) as u64).min(scored / 6).max(1);

    let stage_q = format!("quaternion KF ({stage_source} + TRIAD): the stage");
    let names_q = [
        stage_q.as_str(),
        "quaternion KF, analytic solver",
        "quaternion KF, levenberg-marquardt",
        "quaternion KF (3-gyro IMU + TRIAD)",
        "TRIAD only",
        "pure integration of the differential rate",
        "tracker quaternion (raw)",
    ];
    let mut q_acc: Vec<AngleAcc> = (0..names_q.len()).map(|_| AngleAcc::default()).collect();
    let mut r_acc: Vec<RateAcc> = (0..5).map(|_| RateAcc::default()).collect();
    let mut step_6a = StepAcc::default();
    let mut tip_acc: Vec<TipAcc> = (0..3).map(|_| TipAcc::default()).collect();
    let mut signal = TipAcc::default();

    let dt = 1.0 / rate_hz;
    let mut q_int: Option<Quat> = None;
    let mut prev_truth_null: Option<[f64; 3]> = None;
    let mut prev_tracker_null: Option<[f64; 3]> = None;
    // Truth, the tracker's null tip and the naive double integral go through the stage's
    // own band (the same filter), so each is compared with the truth in one band.
    let band = || TremorBand::of(&base, rate_hz).map_err(|e| e.to_string());
    let (mut b_truth, mut b_tracker, mut b_naive) = (band()?, band()?, band()?);
    let mut v_naive = [0.0; 3];
    let (mut d_truth, mut d_tracker) = ([0.0; 3], [0.0; 3]);

    for k in 0..n {
        let (raw, truth) = inst.sample(k);
        let cal = sensing.step(&raw);
        let state = stage.step(&cal);
        // The stage's inertial chain on this very sample (the pipeline carries it in the next
        // state, `imu_seq`), scored against this sample's truth.
        let imu = stage.step_inertial(&cal);
        let t = k as f64 * dt;
        let pose = inst.hand_pose(t);
        let q_true = quat_of(&pose.orientation);
        let h = 1e-4;
        let (qa, qb) = (
            inst.hand_pose(t - h).orientation,
            inst.hand_pose(t + h).orientation,
        );
        let rv = quat_to_rotvec(&quat_of(&(qa.inverse() * qb)));
        let w_true = rv.map(|v| v / (2.0 * h));

        let accel_ok = cal.valid_mask & 0x3f == 0x3f;
        let input = InertialInput {
            seq: k,
            accel_mps2: accel_ok.then_some(cal.accel_mps2),
            gyro_rad_s: None,
            mag: (cal.valid_mask & VALID_MAG != 0).then_some(cal.mag_ut),
        };
        let outs: Vec<_> = inertial.iter_mut().map(|e| e.step(&input)).collect();
        let gyro = (cal.valid_mask & VALID_GYRO != 0).then_some(cal.gyro_rad_s);
        let go = gyro_est.step(&InertialInput {
            gyro_rad_s: gyro,
            ..input
        });
        let gn = &outs[1];
        let qi = q_int.get_or_insert(q_true);
        *qi = propagate(qi, &gn.raw_rate_rad_s, dt);
        let triad_q = triad(&gn.specific_force_mps2, &cal.mag_ut)
            .ok()
            .map(|c| dcm_to_quat(&c));

        // Inertial tremor-band truth and the tracker's null tip in the same band.
        let tn = truth.null_tip_pos_m;
        if let Some(p) = prev_truth_null {
            d_truth = b_truth.step(&std::array::from_fn(|i| (tn[i] - p[i]) / dt));
        }
        prev_truth_null = Some(tn);
        if cal.valid_mask & VALID_TRACKER != 0 {
            let sn = state.null_tip_pos_m;
            if let Some(p) = prev_tracker_null {
                d_tracker = b_tracker.step(&std::array::from_fn(|i| (sn[i] - p[i]) / dt));
            }
            prev_tracker_null = Some(sn);
        }
        // Naive: integrate the gravity-removed acceleration once, then the same band.
        for (v, a) in v_naive.iter_mut().zip(gn.accel_world_mps2) {
            *v += dt * a;
        }
        let d_naive = b_naive.step(&v_naive);

        if k < warm {
            continue;
        }
        let first = k < warm + window;
        let est_q = [
            imu.q,
            outs[0].q,
            outs[2].q,
            go.q,
            triad_q.unwrap_or([f64::NAN; 4]),
            *qi,
            cal.handle_quat,
        ];
        for (a, q) in q_acc.iter_mut().zip(&est_q) {
            if q.iter().all(|v| v.is_finite()) {
                a.add(quat_angle_between(q, &q_true), first);
            }
        }
        r_acc[0].add(&imu.rate_rad_s, &w_true);
        r_acc[1].add(&outs[0].rate_rad_s, &w_true);
        r_acc[2].add(&outs[2].rate_rad_s, &w_true);
        r_acc[3].add(&go.rate_rad_s, &w_true);
        if let Some(g) = &gyro {
            r_acc[4].add(g, &w_true);
        }
        step_6a.add(&gn.raw_rate_rad_s, &w_true);
        tip_acc[0].add(&imu.tip_disp_m, &d_truth);
        tip_acc[1].add(&d_tracker, &d_truth);
        tip_acc[2].add(&d_naive, &d_truth);
        signal.add(&d_truth, &[0.0; 3]);
    }

    let last_n = window as usize;
    let orientation = names_q
        .iter()
        .zip(&q_acc)
        .map(|(name, a)| a.row(name, last_n))
        .collect();
    let stage_rate = format!("{stage_source} + QKF: the stage");
    let rate: Vec<RateRow> = [
        stage_rate.as_str(),
        "differential + QKF (analytic)",
        "differential + QKF (levenberg-marquardt)",
        "3-gyro + QKF",
        "3-gyro raw",
    ]
    .iter()
    .zip(&r_acc)
    .map(|(name, a)| a.row(name))
    .collect();

    let kin =
        DifferentialKinematics::new(&base.kinematics, rate_hz, "estimation.inertial.kinematics")
            .map_err(|e| e.to_string())?;
    let noise_cfg = &sim.imu.noise;
    let white = if noise_cfg.enabled {
        noise_cfg.vrw_mps2_per_sqrt_hz * rate_hz.sqrt()
    } else {
        0.0
    };
    let (_, ang_sigma, _) = kin.resolution(white, 1.0);
    let on = |v: f64| if noise_cfg.enabled { v } else { 0.0 };
    let bound = stage.inertial().noise_bound(&ImuNoise {
        accel_white_mps2_sqrt_hz: on(noise_cfg.vrw_mps2_per_sqrt_hz),
        accel_random_walk_mps2_sqrt_s: on(noise_cfg.arw_mps2_per_sqrt_s),
        gyro_white_rad_s_sqrt_hz: args.gyro_noise_deg_s.to_radians() / rate_hz.sqrt(),
    });
    let stage_tip = tip_acc[0].row("inertial (augmented-state KF): the stage");

    // [NTU]'s table compares the two IMUs' angular sensing resolution: what one sample
    // resolves. A gyro reads the rate itself, to its white noise; the all-accelerometer IMU
    // reads Ω̇, whose integration resolves a rate change over one sample to σ_Ω̇·T (it then
    // walks: the fused rate error is the body-rate table above). Measured: the std of each
    // sample-to-sample rate change's error, of the raw integrated differential rate
    // (Gauss–Newton), against truth.
    let seed = [(1.41, 1.08e-2), (1.41, 1.08e-2), (1.41, 4.42e-2)];
    let step = step_6a.rate.row("");
    let resolution = ["x", "y", "z"]
        .iter()
        .enumerate()
        .map(|(i, axis)| {
            let g = rate[4].std_deg_s[i];
            let a = step.std_deg_s[i];
            ResolutionRow {
                axis: axis.to_string(),
                gyro_3g3a_deg_s: g,
                accel_6a_deg_s: a,
                accel_6a_predicted_deg_s: (ang_sigma[i] / rate_hz).to_degrees(),
                lever_m: std::f64::consts::SQRT_2 * white / ang_sigma[i],
                reduction_pct: 100.0 * (1.0 - a / g),
                improvement: g / a,
                seed_3g3a_deg_s: seed[i].0,
                seed_6a_deg_s: seed[i].1,
                seed_improvement: seed[i].0 / seed[i].1,
                seed_lever_m: std::f64::consts::SQRT_2 * white / (seed[i].1.to_radians() * rate_hz),
            }
        })
        .collect();

    Ok(Report {
        scenario: args.scenario.clone(),
        seed: args.span.seed,
        duration_s: args.span.duration,
        warmup_s: args.span.warmup,
        noise: NoiseFigures {
            accel_white_mps2_per_sample: white,
            accel_random_walk_mps2_sqrt_s: noise_cfg.arw_mps2_per_sqrt_s,
            accel_bias_instability_mps2: noise_cfg.bias_instability_mps2,
            gyro_white_deg_s_per_sample: args.gyro_noise_deg_s,
            mag_white_ut: noise_cfg.mag_white_ut,
            tracker_pos_m: sim.tracker.noise.pos_m,
            tracker_rot_rad: sim.tracker.noise.rot_rad,
            accel_pos_body_m: sim.imu.accel_pos_body_m,
            predicted_ang_acc_sigma_rad_s2: ang_sigma,
            calibrated_errors_off: args.calibration.is_none(),
        },
        orientation,
        rate,
        resolution,
        tip_band_hz: base.displacement_band_hz,
        tip_band_passes: base.displacement_band_passes,
        tip_band_leak_s: base.displacement_leak_s,
        tip_noise_bound: TipBound {
            translational_um: bound.translational_m * 1e6,
            angular_um: bound.angular_m * 1e6,
            total_um: bound.total_m * 1e6,
            stage_error_ratio: stage_tip.rms_um / (bound.total_m * 1e6),
        },
        tip: vec![
            stage_tip,
            tip_acc[1].row("tracker null tip (CA KF), same band"),
            tip_acc[2].row("naive double integration, same band"),
        ],
        tip_band_signal_rms_um: signal.row("").rms_um,
        pose_duration_s: args.pose_duration,
        tracker_pose: pose.rows,
        pose_tip_speed_rms_mm_s: pose.tip_speed_rms_mm_s,
        pose_handle_rate_rms_deg_s: pose.handle_rate_rms_deg_s,
    })
}

impl Execute for EstimationArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let r = report(&self).map_err(CliError::Input)?;
        Ok(Outcome::report(&r, text(&r)))
    }
}
