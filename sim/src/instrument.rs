//! The simulated instrument: hand motion → sensors, command → manipulator → tip.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use steadytip_contract::{CommandSample, Header, RawSample, TruthSample, PERIOD_NS};

use crate::config::SimConfig;
use crate::imu::{ImuModel, G_MPS2};
use crate::manipulator::Manipulator;
use crate::motion::{second_difference_of, HandMotion, HandPose};
use crate::replay::Replay;
use crate::tracker::Dropouts;
use crate::validate::SimError;
/// Step of the central difference that gives the accelerometers' true acceleration (see
/// [`crate::motion::second_difference`] for the error budget).
pub const ACCEL_FD_STEP_S: f64 = 1e-3;
/// ChaCha stream of the motion parameters; sample `seq` uses stream `seq` for its noise, so
/// noise of any sample is reachable without drawing the noise of the samples before it.
const PARAM_STREAM: u64 = u64::MAX;
/// ChaCha stream of the IMU's stateful noise (random walk, bias instability), drawn in order.
const DRIFT_STREAM: u64 = u64::MAX - 1;

/// Sample period, s.
pub fn period_s() -> f64 {
    PERIOD_NS as f64 * 1e-9
}

/// Time of sample `seq`, s.
pub fn sample_time_s(seq: u64) -> f64 {
    seq as f64 * period_s()
}

fn arr(v: Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn quat_arr(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// A simulated Micron-class instrument, deterministic for a seed.
///
/// Physics in brief (details on the fields and in [`crate::motion`]):
/// the hand moves the null tip (`p0 + intent + tremor + drift`) and orients the handle; the handle
/// marker is `null_tip − R·tip_offset`. Each accelerometer at body position `P_i` measures the
/// specific force `Rᵀ(p̈_i − g)` of its world position `handle + R·P_i` (which contains
/// `A_CG + Ω×Ω×P_i + Ω̇×P_i`); [`ImuModel`] turns that into volts with the configured error
/// effects. The magnetometer measures the Earth field in the body frame. The piezo stacks follow
/// their drive through the amplifier, hysteresis, creep, resonance and delay ([`crate::piezo`]); their extensions displace the tip in the body frame. The tracker reports the
/// pose of `latency_samples` ago, so the manipulator displacement of the last few samples is
/// kept.
#[derive(Debug, Clone)]
pub struct Instrument {
    cfg: SimConfig,
    motion: HandMotion,
    manipulator: Manipulator,
    /// The latest sample produced: a lockstep command answers it.
    last_seq: u64,
    /// The sample up to which the manipulator has been integrated.
    piezo_seq: u64,
    /// Seed of the per-sample noise streams.
    noise_seed: [u8; 32],
    accel_pos_body_m: [Vector3<f64>; 3],
    imu: ImuModel,
    dropouts: Dropouts,
    /// Manipulator displacement (body frame) of the last `latency + 1` samples, indexed by
    /// `seq % len`, with the seq it belongs to.
    disp_history: Vec<(u64, Vector3<f64>)>,
}

impl Instrument {
    /// Validate `cfg`, draw the hand-motion parameters from its seed and, with
    /// `sim.replay.enabled`, load the recording (once; [`SimError::Replay`] names the file).
    pub fn new(cfg: &SimConfig) -> Result<Self, SimError> {
        cfg.validate()?;
        let mut params = ChaCha8Rng::seed_from_u64(cfg.seed);
        let noise_seed = params.get_seed();
        params.set_stream(PARAM_STREAM);
        let mut motion = HandMotion::new(cfg, &mut params);
        if cfg.replay.enabled {
            let replay = Replay::load(&cfg.replay)?;
            motion = motion.with_replay(Arc::new(replay), cfg.replay.orientation);
        }
        let dropout_key = params.random::<u64>();
        let imu = ImuModel::new(&cfg.imu, period_s(), noise_seed, DRIFT_STREAM);
        let manipulator = Manipulator::new(&cfg.manipulator, &cfg.drive, period_s())?;
        let len = cfg.tracker.latency_samples as usize + 1;
        let disp_history = vec![(0, manipulator.displacement_body_m()); len];
        Ok(Self {
            cfg: cfg.clone(),
            motion,
            manipulator,
            piezo_seq: 0,
            last_seq: 0,
            noise_seed,
            accel_pos_body_m: cfg.imu.accel_pos_body_m.map(Vector3::from),
            imu,
            dropouts: Dropouts::new(&cfg.tracker.dropout, dropout_key),
            disp_history,
        })
    }

    /// The IMU sensor model (its actual sensing axes, temperature law, …).
    pub fn imu(&self) -> &ImuModel {
        &self.imu
    }

    /// True specific force `Rᵀ(p̈_i − g)` of each accelerometer at `t_s`, body frame, m/s²:
    /// what an ideal sensor along each body axis would read (`A_CG + g + Ω×Ω×P_i + Ω̇×P_i` in
    /// [NTU]'s notation, its g being the reaction to gravity).
    pub fn specific_force_body_mps2(&self, t_s: f64) -> [Vector3<f64>; 3] {
        let pose = self.motion.pose(t_s);
        self.specific_force_at(t_s, &pose)
    }

    fn specific_force_at(&self, t_s: f64, pose: &HandPose) -> [Vector3<f64>; 3] {
        let h = ACCEL_FD_STEP_S;
        let (before, after) = (self.motion.pose(t_s - h), self.motion.pose(t_s + h));
        self.specific_force_between(pose, &before, &after)
    }

    /// Specific force at `pose` from the poses `ACCEL_FD_STEP_S` before and after: the second
    /// derivative of the sensors' world positions, which are pure functions of time.
    fn specific_force_between(
        &self,
        pose: &HandPose,
        before: &HandPose,
        after: &HandPose,
    ) -> [Vector3<f64>; 3] {
        let h = ACCEL_FD_STEP_S;
        let pos =
            |p: &HandPose, i: usize| p.handle_pos_m + p.orientation * self.accel_pos_body_m[i];
        let gravity_w = Vector3::new(0.0, 0.0, -G_MPS2);
        let r_inv = pose.orientation.inverse();
        std::array::from_fn(|i| {
            let acc_w = second_difference_of(pos(before, i), pos(pose, i), pos(after, i), h);
            r_inv * (acc_w - gravity_w)
        })
    }

    /// Remember the manipulator displacement for seqs `from..=to` (all equal to the current
    /// one: either a single step, or a stretch over which the lag sat at its fixed point).
    fn record_displacement(&mut self, from: u64, to: u64) {
        let len = self.disp_history.len() as u64;
        let d = self.manipulator.displacement_body_m();
        for s in from.max(to.saturating_sub(len - 1))..=to {
            self.disp_history[(s % len) as usize] = (s, d);
        }
    }

    /// Manipulator displacement at `seq` if still remembered, else the current one.
    fn displacement_at(&self, seq: u64) -> Vector3<f64> {
        let len = self.disp_history.len() as u64;
        match self.disp_history[(seq % len) as usize] {
            (s, d) if s == seq => d,
            _ => self.manipulator.displacement_body_m(),
        }
    }

    /// The configuration this instrument was built from.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The noise-free hand pose at `t_s` (for tests and evaluation tools).
    pub fn hand_pose(&self, t_s: f64) -> HandPose {
        self.motion.pose(t_s)
    }

    /// Produce sample `seq` (time t = seq · PERIOD_NS) — the manipulator physics is first
    /// integrated up to t, each command passed to [`apply`](Self::apply) or
    /// [`apply_at`](Self::apply_at) acting from its arrival (plus latency and delay) — and return
    /// what the hardware measures and what really happened.
    ///
    /// Must be called with seq = 0, 1, 2, … in order. A skipped seq is advanced over as by
    /// [`fast_forward`](Self::fast_forward); a repeated or earlier seq cannot rewind the
    /// manipulator, so it is reported with the current actuator state (the hand motion and the
    /// noise are still those of `seq`).
    pub fn sample(&mut self, seq: u64) -> (RawSample, TruthSample) {
        self.fast_forward(seq);
        self.last_seq = seq;
        let t_s = sample_time_s(seq);
        let pose = self.motion.pose(t_s);
        let r = pose.orientation;
        let r_inv = r.inverse();
        let mut noise = ChaCha8Rng::from_seed(self.noise_seed);
        noise.set_stream(seq);
        let mut gauss = || noise.sample::<f64, _>(StandardNormal);

        // Fixed draw order: 6 accelerometer, 3 magnetometer, 1 temperature, 3 tip, 3 handle,
        // 3 rotation, 3 gyro — always drawn, so the stream position never depends on the
        // config (the gyro came last, so the draws before it are those of gyro-less runs).
        let h = ACCEL_FD_STEP_S;
        let (before, after) = (self.motion.pose(t_s - h), self.motion.pose(t_s + h));
        let specific_force_body = self.specific_force_between(&pose, &before, &after);
        // Body rate: q(t+h) = q(t−h)·exp(ω_body·2h).
        let rate_body =
            (before.orientation.inverse() * after.orientation).scaled_axis() / (2.0 * h);
        let accel_v = self.imu.accel_v(seq, t_s, &specific_force_body, &mut gauss);
        let mag_v = self.imu.mag_v(t_s, &r_inv, &mut gauss);
        let temp_v = self.imu.temp_v(t_s, &mut gauss);

        let tip_pos_m = pose.null_tip_pos_m + r * self.manipulator.displacement_body_m();
        let tc = &self.cfg.tracker;
        let (pos_sd, rot_sd) = if tc.noise.enabled {
            (tc.noise.pos_m, tc.noise.rot_rad)
        } else {
            (0.0, 0.0)
        };
        let tip_noise = Vector3::from_fn(|_, _| pos_sd * gauss());
        let handle_noise = Vector3::from_fn(|_, _| pos_sd * gauss());
        let dtheta = Vector3::from_fn(|_, _| rot_sd * gauss());
        let seen_seq = seq.saturating_sub(u64::from(tc.latency_samples));
        let seen = if seen_seq == seq {
            pose
        } else {
            self.motion.pose(sample_time_s(seen_seq))
        };
        let seen_tip = seen.null_tip_pos_m + seen.orientation * self.displacement_at(seen_seq);
        let tracker_valid = !self.dropouts.lost(sample_time_s(seen_seq));
        let (tracker_tip, tracker_handle, tracker_quat) = if tracker_valid {
            (
                arr(seen_tip + tip_noise),
                arr(seen.handle_pos_m + handle_noise),
                quat_arr(&(seen.orientation * UnitQuaternion::from_scaled_axis(dtheta))),
            )
        } else {
            // Occluded: there is no measurement to report.
            ([f64::NAN; 3], [f64::NAN; 3], [f64::NAN; 4])
        };
        let gyro = self.imu.gyro_rad_s(&rate_body, &mut gauss);

        let header = Header {
            seq,
            ..Header::default()
        };
        let raw = RawSample {
            header,
            accel_v,
            mag_v,
            temp_v,
            tracker_tip_pos_m: tracker_tip,
            tracker_handle_pos_m: tracker_handle,
            tracker_handle_quat: tracker_quat,
            tracker_valid: u32::from(tracker_valid),
            gyro_valid: u32::from(gyro.is_some()),
            gyro_rad_s: gyro.unwrap_or([0.0; 3]),
        };
        let truth = TruthSample {
            header,
            tip_pos_m: arr(tip_pos_m),
            null_tip_pos_m: arr(pose.null_tip_pos_m),
            intent_pos_m: arr(pose.intent_pos_m),
            // Involuntary motion the pipeline should cancel: tremor and jerks (not drift).
            tremor_m: arr(pose.tremor_m + pose.jerk_m),
            handle_pos_m: arr(pose.handle_pos_m),
            handle_quat: quat_arr(&r),
            piezo_ext_m: self.manipulator.extension_m(),
            // The process shell fills these in: they are about the instrument's inputs.
            command_pid: 0,
            motion_limited: 0,
        };
        (raw, truth)
    }

    /// A command that arrived in lockstep (or in-process) right after the latest sample: it acts
    /// `sim.manipulator.lockstep_latency_s` after that sample's time, so a multi-process lockstep
    /// run and an in-process run see the same physics. Each non-finite voltage is taken as the
    /// neutral drive; voltages are clamped to the amplifier range. `tip_offset_m` is
    /// informational and ignored: the hardware only sees voltages. Ignored while the open-loop
    /// drive (`sim.drive`) runs.
    pub fn apply(&mut self, cmd: &CommandSample) {
        self.manipulator
            .command_after_sample(&cmd.piezo_v, self.last_seq);
    }

    /// A command that arrived at sim time `t_s` (seconds since sample 0 on the instrument's
    /// clock; realtime). It acts from that instant (to the physics sub-step) plus the pure
    /// delay; an arrival before the physics' current time acts at once.
    pub fn apply_at(&mut self, cmd: &CommandSample, t_s: f64) {
        self.manipulator.command_at(&cmd.piezo_v, t_s);
    }

    /// The drive the open-loop generator writes at sample `seq`, as the command the pipeline
    /// would otherwise have sent (`header.seq = seq`, `tip_offset_m` zero); `None` unless
    /// `sim.drive.enabled`. Record it on the `command` channel so identification tools see the
    /// voltages next to `truth.piezo_ext_m`.
    pub fn open_loop_command(&self, seq: u64) -> Option<CommandSample> {
        self.manipulator
            .drive_voltages(seq)
            .map(|piezo_v| CommandSample {
                header: Header {
                    seq,
                    t_sample_ns: seq.saturating_mul(PERIOD_NS),
                    ..Header::default()
                },
                piezo_v,
                tip_offset_m: [0.0; 3],
            })
    }

    /// The time the manipulator physics has reached, s since sample 0: a command arriving
    /// earlier than this acts now (physics cannot rewind), so this is when it takes effect.
    pub fn physics_time_s(&self) -> f64 {
        sample_time_s(self.manipulator.seq())
    }

    /// The manipulator (stack states, kinematics) for tests and evaluation tools.
    pub fn manipulator(&self) -> &Manipulator {
        &self.manipulator
    }

    /// Advance the physics to `seq` without producing output (used to resume after a restart);
    /// equivalent to calling [`sample`](Self::sample) for every skipped seq with no new command.
    ///
    /// The hand motion, the white noise and the dropouts are functions of `seq`; what has memory
    /// is the manipulator, the tracker's latency history and the IMU's random walk and bias
    /// instability. The manipulator is advanced sample by sample over the last
    /// `latency + 1` samples (the tracker needs their displacements) and in one
    /// [`Manipulator::advance_to`] before that (it stops early at a floating-point fixed point,
    /// bit-identically), the IMU noise once per 10 ms block. Gaps of more than
    /// [`crate::imu::MAX_STEPPED_BLOCKS`] blocks (~11.6 h) are crossed by one exact Gaussian
    /// transition of the IMU noise instead (same distribution, not the same bits), so an absurd
    /// `seq` cannot hang. An earlier `seq` is ignored: physics does not run backwards.
    pub fn fast_forward(&mut self, seq: u64) {
        let len = self.disp_history.len() as u64;
        if seq > self.piezo_seq + len {
            self.manipulator.advance_to(seq - len);
            self.piezo_seq = seq - len;
        }
        while self.piezo_seq < seq {
            self.piezo_seq += 1;
            self.manipulator.advance_to(self.piezo_seq);
            self.record_displacement(self.piezo_seq, self.piezo_seq);
        }
        self.imu.advance_to(seq);
    }
}
