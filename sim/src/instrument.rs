//! The simulated instrument: hand motion → sensors, command → manipulator → tip.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use steadytip_contract::{CommandSample, Header, RawSample, TruthSample, ACCEL_AXES, PERIOD_NS};

use crate::config::{SimConfig, SimError};
use crate::manipulator::Manipulator;
use crate::motion::{second_difference_of, HandMotion, HandPose};

/// Standard gravity, m/s². One "g" of the accelerometer scale.
pub const G_MPS2: f64 = 9.80665;
/// Step of the central difference that gives the accelerometers' true acceleration (see
/// [`crate::motion::second_difference`] for the error budget).
pub const ACCEL_FD_STEP_S: f64 = 1e-3;
/// ChaCha stream of the motion parameters; sample `seq` uses stream `seq` for its noise, so
/// noise of any sample is reachable without drawing the noise of the samples before it.
const PARAM_STREAM: u64 = u64::MAX;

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
/// `A_CG + Ω×Ω×P_i + Ω̇×P_i`). The magnetometer measures the Earth field in the body frame. The
/// piezo stacks follow their drive through the amplifier, hysteresis, creep, resonance and delay
/// ([`crate::piezo`]); their extensions displace the tip in the body frame.
#[derive(Debug, Clone)]
pub struct Instrument {
    cfg: SimConfig,
    motion: HandMotion,
    manipulator: Manipulator,
    /// The latest sample produced: a lockstep command answers it.
    last_seq: u64,
    /// Seed of the per-sample noise streams.
    noise_seed: [u8; 32],
    /// Earth field, world frame, µT.
    mag_world_ut: Vector3<f64>,
    accel_pos_body_m: [Vector3<f64>; 3],
}

impl Instrument {
    /// Validate `cfg` and draw the hand-motion parameters from its seed.
    pub fn new(cfg: &SimConfig) -> Result<Self, SimError> {
        cfg.validate()?;
        let mut params = ChaCha8Rng::seed_from_u64(cfg.seed);
        let noise_seed = params.get_seed();
        params.set_stream(PARAM_STREAM);
        let motion = HandMotion::new(cfg, &mut params);
        let inc = cfg.mag_inclination_deg.to_radians();
        // North (+x) and down (−z): positive inclination dips the field below the horizon.
        let mag_world_ut = cfg.mag_field_ut * Vector3::new(inc.cos(), 0.0, -inc.sin());
        Ok(Self {
            cfg: cfg.clone(),
            motion,
            manipulator: Manipulator::new(&cfg.manipulator, &cfg.drive, period_s())?,
            last_seq: 0,
            noise_seed,
            mag_world_ut,
            accel_pos_body_m: cfg.accel_pos_body_m.map(Vector3::from),
        })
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

        // True accelerations of the three sensors: the second derivative of their world
        // positions, which are pure functions of time.
        let h = ACCEL_FD_STEP_S;
        let (before, after) = (self.motion.pose(t_s - h), self.motion.pose(t_s + h));
        let pos =
            |p: &HandPose, i: usize| p.handle_pos_m + p.orientation * self.accel_pos_body_m[i];
        let gravity_w = Vector3::new(0.0, 0.0, -G_MPS2);
        let specific_force_body: [Vector3<f64>; 3] = std::array::from_fn(|i| {
            let acc_w = second_difference_of(pos(&before, i), pos(&pose, i), pos(&after, i), h);
            r_inv * (acc_w - gravity_w)
        });
        let c = &self.cfg;
        let [rail_lo, rail_hi] = c.accel_rail_v;
        let accel_noise_v = c.accel_noise_mps2 / G_MPS2 * c.accel_scale_v_per_g;
        let accel_v: [f64; 6] = std::array::from_fn(|j| {
            let f = specific_force_body[j / 2][ACCEL_AXES[j]];
            let v = c.accel_bias_v + c.accel_scale_v_per_g * f / G_MPS2 + accel_noise_v * gauss();
            v.clamp(rail_lo, rail_hi)
        });

        let mag_body_ut = r_inv * self.mag_world_ut;
        let mag_v: [f64; 3] = std::array::from_fn(|j| {
            c.mag_bias_v + c.mag_scale_v_per_ut * (mag_body_ut[j] + c.mag_noise_ut * gauss())
        });
        let temp_v = c.temp_offset_v + c.temp_scale_v_per_c * c.temp_c;

        let tip_pos_m = pose.null_tip_pos_m + r * self.manipulator.displacement_body_m();
        let tracker_tip = tip_pos_m + Vector3::from_fn(|_, _| c.tracker_noise_m * gauss());
        let tracker_handle =
            pose.handle_pos_m + Vector3::from_fn(|_, _| c.tracker_noise_m * gauss());
        let dtheta = Vector3::from_fn(|_, _| c.tracker_quat_noise_rad * gauss());
        let tracker_quat = r * UnitQuaternion::from_scaled_axis(dtheta);

        let header = Header {
            seq,
            ..Header::default()
        };
        let raw = RawSample {
            header,
            accel_v,
            mag_v,
            temp_v,
            tracker_tip_pos_m: arr(tracker_tip),
            tracker_handle_pos_m: arr(tracker_handle),
            tracker_handle_quat: quat_arr(&tracker_quat),
            tracker_valid: 1,
            reserved: 0,
        };
        let truth = TruthSample {
            header,
            tip_pos_m: arr(tip_pos_m),
            null_tip_pos_m: arr(pose.null_tip_pos_m),
            intent_pos_m: arr(pose.intent_pos_m),
            tremor_m: arr(pose.tremor_m),
            handle_pos_m: arr(pose.handle_pos_m),
            handle_quat: quat_arr(&r),
            piezo_ext_m: self.manipulator.extension_m(),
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

    /// The manipulator (stack states, kinematics) for tests and evaluation tools.
    pub fn manipulator(&self) -> &Manipulator {
        &self.manipulator
    }

    /// Advance the physics to `seq` without producing output (used to resume after a restart);
    /// equivalent to calling [`sample`](Self::sample) for every skipped seq with no new command.
    ///
    /// Only the manipulator has memory (the hand motion and the noise are functions of `seq`):
    /// its sub-steps run for every skipped sample and stop early once its state has reached a
    /// floating-point fixed point with nothing pending — which keeps the result bit-identical and
    /// bounds the cost of an absurdly large `seq` (see [`Manipulator::advance_to`] for the
    /// open-loop drive). An earlier `seq` is ignored: physics does not run backwards.
    pub fn fast_forward(&mut self, seq: u64) {
        self.manipulator.advance_to(seq);
    }
}
