//! The tracker-pose figures: the stage's 15-state pose filters against the alternatives, closed
//! loop.

use super::*;

/// One filter's estimate of the tracker-pose quantities at one sample.
#[derive(Clone, Copy)]
pub(super) struct PoseEst {
    pub(super) tip_p: [f64; 3],
    pub(super) tip_v: Option<[f64; 3]>,
    pub(super) h_p: [f64; 3],
    pub(super) h_v: Option<[f64; 3]>,
    pub(super) h_q: Quat,
    pub(super) h_w: Option<[f64; 3]>,
    pub(super) n_p: [f64; 3],
    pub(super) n_v: Option<[f64; 3]>,
}

impl PoseEst {
    pub(super) fn from_state(s: &StateSample) -> Self {
        Self {
            tip_p: s.tip_pos_m,
            tip_v: Some(s.tip_vel_mps),
            h_p: s.handle_pos_m,
            // The state carries no handle velocity.
            h_v: None,
            h_q: s.handle_quat,
            h_w: Some(s.handle_rate_rad_s),
            n_p: s.null_tip_pos_m,
            n_v: Some(s.null_tip_vel_mps),
        }
    }

    pub(super) fn from_kf(
        tip: &PoseKf,
        handle: &PoseKf,
        offset_body_m: &nalgebra::Vector3<f64>,
    ) -> Self {
        let [n_p, n_v, _] = handle.point_motion(offset_body_m);
        Self {
            tip_p: tip.position_m(),
            tip_v: Some(tip.velocity_mps()),
            h_p: handle.position_m(),
            h_v: Some(handle.velocity_mps()),
            h_q: quat_of(&handle.orientation()),
            h_w: Some(handle.body_rate_rad_s()),
            n_p,
            n_v: Some(n_v),
        }
    }
}

/// True pose quantities at one sample.
pub(super) struct PoseTruth {
    pub(super) tip_p: [f64; 3],
    pub(super) tip_v: [f64; 3],
    pub(super) h_p: [f64; 3],
    pub(super) h_v: [f64; 3],
    pub(super) h_q: Quat,
    pub(super) h_w: [f64; 3],
    pub(super) n_p: [f64; 3],
    pub(super) n_v: [f64; 3],
}

#[derive(Default)]
pub(super) struct PoseAcc {
    pub(super) tip_p: TipAcc,
    pub(super) tip_v: TipAcc,
    pub(super) h_p: TipAcc,
    pub(super) h_v: TipAcc,
    pub(super) h_rot_sq: f64,
    pub(super) h_w: TipAcc,
    pub(super) n_p: TipAcc,
    pub(super) n_v: TipAcc,
    pub(super) n: u64,
}

impl PoseAcc {
    pub(super) fn add(&mut self, e: &PoseEst, t: &PoseTruth) {
        // The raw tracker has nothing while it is lost; the filters always answer.
        if !e
            .tip_p
            .iter()
            .chain(&e.h_p)
            .chain(&e.h_q)
            .all(|v| v.is_finite())
        {
            return;
        }
        self.tip_p.add(&e.tip_p, &t.tip_p);
        self.h_p.add(&e.h_p, &t.h_p);
        self.n_p.add(&e.n_p, &t.n_p);
        for (acc, est, truth) in [
            (&mut self.tip_v, e.tip_v, t.tip_v),
            (&mut self.h_v, e.h_v, t.h_v),
            (&mut self.h_w, e.h_w, t.h_w),
            (&mut self.n_v, e.n_v, t.n_v),
        ] {
            if let Some(v) = est {
                acc.add(&v, &truth);
            }
        }
        self.h_rot_sq += quat_angle_between(&e.h_q, &t.h_q).powi(2);
        self.n += 1;
    }

    pub(super) fn row(&self, name: &str) -> PoseRow {
        // TipAcc reports µm for m; velocities are m/s → mm/s is 1e-3 of that; rad/s → °/s.
        let opt = |a: &TipAcc, k: f64| (a.n > 0).then(|| a.row("").rms_um * k);
        PoseRow {
            filter: name.to_string(),
            tip_pos_rms_um: self.tip_p.row("").rms_um,
            tip_vel_rms_mm_s: opt(&self.tip_v, 1e-3),
            handle_pos_rms_um: self.h_p.row("").rms_um,
            handle_vel_rms_mm_s: opt(&self.h_v, 1e-3),
            handle_rot_rms_urad: (self.h_rot_sq / self.n.max(1) as f64).sqrt() * 1e6,
            handle_rate_rms_deg_s: opt(&self.h_w, 1e-6 * 180.0 / std::f64::consts::PI),
            null_tip_pos_rms_um: self.n_p.row("").rms_um,
            null_tip_vel_rms_mm_s: opt(&self.n_v, 1e-3),
        }
    }
}

pub(super) struct PoseFigures {
    pub(super) rows: Vec<PoseRow>,
    pub(super) tip_speed_rms_mm_s: f64,
    pub(super) handle_rate_rms_deg_s: f64,
}

/// The closed-loop tracker-pose comparison: the pipeline (its configured stage drives the
/// controller) on the simulator, and beside it, on the same calibrated samples, the CA stage,
/// [Micron]'s 15-state stage (u = 0), the same filters with eq. 13's actuator input, and
/// [Micron]'s literal Q and R.
///
/// Truth is that of the sample the tracker saw (`sim.tracker.latency_samples` back), so the
/// figures are the filters' own errors, not the tracker's age. Velocities: central
/// differences of the hand pose (±0.1 ms, error ~1e-8 of the signal) and, for the tip (the
/// manipulator moves it), of the true tip one sample either side; each estimate is scored a
/// sample late so that the later true tip exists.
///
/// The actuator input: the command k acts on the physics between samples k and k+1, so the
/// tracker sample that first sees it is k + 1 + latency. `u` at that step is the commanded
/// stack-extension increment (`Manipulator::ext_from_volts` of the drive, the controller's
/// own linear model) through B, rotated by the handle estimate. The simulated piezo's
/// hysteresis, creep and resonance are not in B; the CA model absorbs what differs.
pub(super) fn pose_figures(
    args: &EstimationArgs,
    sim: &SimConfig,
    pcfg: &PipelineConfig,
) -> Result<PoseFigures, String> {
    let rate_hz = pcfg.estimation.rate_hz;
    let dt = 1.0 / rate_hz;
    let n = (args.pose_duration * rate_hz).round() as u64;
    let warm = (args.span.warmup * rate_hz).round() as u64;
    let mut inst = Instrument::new(sim).map_err(|e| e.to_string())?;
    let mut pipe = Pipeline::new(pcfg, &ModelFiles::load(pcfg).map_err(|e| e.to_string())?)
        .map_err(|e| e.to_string())?;
    let with = |f: TrackerFilter| {
        let mut c = pcfg.estimation.clone();
        c.tracker_filter = f;
        Estimator::new(&c).map_err(|e| e.to_string())
    };
    let mut ca = with(TrackerFilter::Ca)?;
    let mut seed_stage = with(TrackerFilter::Seed15State)?;
    let kf = |c: &PoseKfConfig| PoseKf::new(dt, c, "bench.pose_kf").map_err(|e| e.to_string());
    let literal = PoseKfConfig::seed_literal();
    // (tip, handle) pairs driven with the actuator input: the stage's tuning, [Micron]'s.
    let mut with_u = [
        (kf(&pcfg.estimation.pose_kf)?, kf(&pcfg.estimation.pose_kf)?),
        (kf(&literal)?, kf(&literal)?),
    ];
    let manip = Manipulator::new(&pcfg.actuation.manipulator).map_err(|e| e.to_string())?;
    let b = input_matrix(&manip);
    let offset = nalgebra::Vector3::from(pcfg.estimation.tip_offset_body_m);
    let latency = u64::from(sim.tracker.latency_samples);
    // Extensions commanded for samples …, k−1 (neutral before the first command).
    let mut ext_hist: VecDeque<[f64; 3]> = VecDeque::from(vec![[0.0; 3]; latency as usize + 3]);
    let mut truth_tip: VecDeque<(u64, [f64; 3])> = VecDeque::new();
    let mut pending: Option<(u64, Vec<PoseEst>)> = None;
    let names = [
        "raw tracker (no filter)",
        "CA per axis: tracker_filter = ca",
        "seed 15-state, u = 0: tracker_filter = seed15_state",
        "seed 15-state, u = B·R·Δe from the command",
        "seed 15-state, u = B·R·Δe, seed's literal Q = 0.1·I, R = 1e-3 (mm, rad)",
    ];
    let mut accs: Vec<PoseAcc> = (0..names.len()).map(|_| PoseAcc::default()).collect();
    let (mut speed_sq, mut rate_sq, mut scored) = (0.0, 0.0, 0u64);
    for k in 0..n {
        let (raw, truth) = inst.sample(k);
        let (cal, _, _, cmd) = pipe.step(&raw);
        inst.apply(&cmd);
        let s_ca = ca.step(&cal);
        // As the pipeline's own stage: it has seen the commands up to this one (tip fusion).
        ca.observe_command(&cmd);
        let s_seed = seed_stage.step(&cal);
        // This step's reading saw sample k − latency, which command k − 1 − latency moved
        // to (`ext_hist[i]` is command k − 1 − i): its increment over the one before.
        let d_ext: [f64; 3] = {
            let (new, old) = (ext_hist[latency as usize], ext_hist[latency as usize + 1]);
            std::array::from_fn(|i| new[i] - old[i])
        };
        let q_meas = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            cal.handle_quat[0],
            cal.handle_quat[1],
            cal.handle_quat[2],
            cal.handle_quat[3],
        ));
        let valid = cal.valid_mask & VALID_TRACKER != 0;
        let mut u_world = [[0.0; 3]; 2];
        for ((tip, handle), uw) in with_u.iter_mut().zip(&mut u_world) {
            let u = actuator_input_world(&b, &handle.orientation(), &d_ext);
            *uw = u;
            tip.predict(&u);
            handle.predict(&[0.0; 3]);
            let zh = measurement(&cal.handle_pos_m, &q_meas);
            let zt = measurement(&cal.tip_pos_m, &q_meas);
            tip.update(&zt, valid);
            handle.update(&zh, valid);
        }
        ext_hist.pop_back();
        ext_hist.push_front(manip.ext_from_volts(&cmd.piezo_v));
        let raw_est = PoseEst {
            tip_p: cal.tip_pos_m,
            tip_v: None,
            h_p: cal.handle_pos_m,
            h_v: None,
            h_q: cal.handle_quat,
            h_w: None,
            n_p: {
                let v = nalgebra::Vector3::from(cal.handle_pos_m) + q_meas * offset;
                [v.x, v.y, v.z]
            },
            n_v: None,
        };
        // With the input, the velocity state is the motion the model does not know (the
        // hand's); the tip's velocity adds the actuators' over this step (eq. 15).
        let with_input = |i: usize| {
            let mut e = PoseEst::from_kf(&with_u[i].0, &with_u[i].1, &offset);
            e.tip_v = e
                .tip_v
                .map(|v| std::array::from_fn(|j| v[j] + u_world[i][j] / dt));
            e
        };
        let ests = vec![
            raw_est,
            PoseEst::from_state(&s_ca),
            PoseEst::from_state(&s_seed),
            with_input(0),
            with_input(1),
        ];
        truth_tip.push_back((k, truth.tip_pos_m));
        if truth_tip.len() > latency as usize + 4 {
            truth_tip.pop_front();
        }
        // Score the previous step's estimates against the sample its tracker reading saw.
        if let Some((kp, prev)) = pending.take() {
            if kp > warm + latency {
                let seen = kp - latency;
                let tip_at = |s: u64| truth_tip.iter().find(|(q, _)| *q == s).map(|(_, p)| *p);
                if let (Some(a), Some(p), Some(c)) =
                    (tip_at(seen - 1), tip_at(seen), tip_at(seen + 1))
                {
                    let t = seen as f64 * dt;
                    let h = 1e-4;
                    let (pa, pc, pm) = (
                        inst.hand_pose(t - h),
                        inst.hand_pose(t + h),
                        inst.hand_pose(t),
                    );
                    let d = |x: nalgebra::Vector3<f64>, y: nalgebra::Vector3<f64>| {
                        let v = (y - x) / (2.0 * h);
                        [v.x, v.y, v.z]
                    };
                    let rv = quat_to_rotvec(&quat_of(&(pa.orientation.inverse() * pc.orientation)));
                    let tr = PoseTruth {
                        tip_p: p,
                        tip_v: std::array::from_fn(|i| (c[i] - a[i]) / (2.0 * dt)),
                        h_p: pm.handle_pos_m.into(),
                        h_v: d(pa.handle_pos_m, pc.handle_pos_m),
                        h_q: quat_of(&pm.orientation),
                        h_w: rv.map(|v| v / (2.0 * h)),
                        n_p: pm.null_tip_pos_m.into(),
                        n_v: d(pa.null_tip_pos_m, pc.null_tip_pos_m),
                    };
                    for (acc, e) in accs.iter_mut().zip(&prev) {
                        acc.add(e, &tr);
                    }
                    speed_sq += tr.tip_v.iter().map(|v| v * v).sum::<f64>();
                    rate_sq += tr.h_w.iter().map(|v| v * v).sum::<f64>();
                    scored += 1;
                }
            }
        }
        pending = Some((k, ests));
    }
    let m = scored.max(1) as f64;
    Ok(PoseFigures {
        rows: names.iter().zip(&accs).map(|(nm, a)| a.row(nm)).collect(),
        tip_speed_rms_mm_s: (speed_sq / m).sqrt() * 1e3,
        handle_rate_rms_deg_s: (rate_sq / m).sqrt().to_degrees(),
    })
}
