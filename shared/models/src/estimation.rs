//! Estimation stage: Kalman-filtered motion of the tip and of the "null tip" from the optical
//! tracker, and the [NTU] inertial chain (differential kinematics, quaternion KF with TRIAD,
//! gravity removal, augmented-state KF, tip displacement) from the accelerometer array and the
//! magnetometer ([`crate::filters::inertial`]).

use crate::error::{below_nyquist, finite, path, positive, ModelError};
use crate::filters::inertial::{
    inertial_flags, InertialConfig, InertialEstimator, InertialInput, InertialOutput,
};
use crate::filters::kalman::CaKalman1;
use crate::filters::posekf::{measurement as pose_measurement, PoseKf, PoseKfConfig};
use crate::filters::Butterworth2;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use steadytip_contract::{
    flags, CalibratedSample, CommandSample, StateSample, NO_SEQ, VALID_GYRO, VALID_MAG,
    VALID_TRACKER,
};

/// Which filter turns the tracker poses into tip, null-tip and handle motion
/// (`estimation.tracker_filter`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackerFilter {
    /// One white-jerk constant-acceleration filter per axis on the tip and on the measured
    /// null tip; the handle pose is passed through and its body rate is the low-passed
    /// quaternion difference.
    Ca,
    /// [Micron], section III-A: the 15-state pose filters ([`crate::filters::posekf`]), one on the tip
    /// and one on the handle; the null tip is the handle estimate carried along
    /// `tip_offset_body_m`. The stage receives no actuator command, so the tip filter runs
    /// with u = 0 here (eq. 13's input is available to callers of [`PoseKf`]).
    Seed15State,
}

/// What the state's null tip, the tremor stage's input, is measured with
/// (`estimation.control_sensor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlSensor {
    /// The optical tracker's handle pose ([Micron]); the inertial chain runs off the path.
    Tracker,
    /// The inertial chain alone ([NTU]): the null tip is its tremor-band tip displacement
    /// (zero-mean: the voluntary motion is not sensed), the handle attitude and rate are its
    /// own, the tip is that plus the commanded displacement (no tip sensing), and the tracker
    /// is not read. The chain runs before the state is published.
    Imu,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Sample rate of the calibrated stream.
    pub rate_hz: f64,
    /// Handle marker → neutral tip, body frame, m: carries the hand's motion to where the tip
    /// would be with the manipulator at rest.
    pub tip_offset_body_m: [f64; 3],
    /// Tracker position noise (1σ), m.
    pub pos_meas_std_m: f64,
    /// White-jerk spectral density of the CA Kalman filters, m²/s⁵. Higher = less lag on the
    /// 8–12 Hz tremor, more noise on velocity (which the feedforward uses).
    pub jerk_psd: f64,
    /// Corner of the low-pass on the quaternion-difference body rate, Hz: the difference of two
    /// noisy poses 0.5 ms apart is mostly noise without it.
    pub rate_lowpass_hz: f64,
    /// The tracker-pose filter: `"ca"` or `"seed15_state"`.
    pub tracker_filter: TrackerFilter,
    /// Noise model of the [Micron] 15-state filters (`[estimation.pose_kf]`), used with
    /// `tracker_filter = "seed15_state"`.
    pub pose_kf: PoseKfConfig,
    /// The inertial chain (`[estimation.inertial]`): rate source, accelerometer geometry and
    /// solver, quaternion KF, augmented-state KF.
    pub inertial: InertialConfig,
    /// The tip marker as a second look at the null tip (`[estimation.tip_fusion]`, CA path).
    pub tip_fusion: TipFusionConfig,
    /// `"tracker"` (default) or `"imu"`: see [`ControlSensor`].
    pub control_sensor: ControlSensor,
}

/// The tracker measures the tip marker and the handle with independent noise, and the tip is
/// the null tip plus the manipulator's displacement, which the controller commanded: so
/// `tip − R·d` is a second measurement of the null tip, as noisy as the handle's. Averaged
/// with it, the null tip's noise variance halves (the tremor stage, whose residual is mostly
/// that noise, sees √2 less). What the actuator did not do of its command (hysteresis the
/// inverse left, gain and lag errors) enters the null tip with `weight`, so the tremor stage
/// sees it as motion and the feed-forward corrects it in the next cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipFusionConfig {
    /// Weight of the tip-derived null tip, 0..1 (0 = off: the handle pose alone). Equal noise
    /// on both markers makes 0.5 the least-variance average.
    pub weight: f64,
    /// Age of the commanded displacement the tracker's tip reading shows, s: the tracker's
    /// own latency (one sample), the period the command is held, and the stacks' lag beyond it
    /// (amplifier, resonance phase, drive delay; `steadytip bench control --breakdown` prints
    /// it as `act_lag`). Fractional periods are interpolated.
    pub command_delay_s: f64,
}

impl Default for TipFusionConfig {
    fn default() -> Self {
        Self {
            weight: 0.5,
            // 0.5 ms tracker latency + 0.5 ms hold + ~0.7 ms stack lag (breakdown, hold, seed 1).
            command_delay_s: 0.0017,
        }
    }
}

impl TipFusionConfig {
    fn validate_in(&self, s: &str, rate_hz: f64) -> Result<(), ModelError> {
        if !(0.0..=1.0).contains(&self.weight) {
            return Err(ModelError::invalid(
                path(s, "weight"),
                format!("must be in 0..=1 (got {})", self.weight),
            ));
        }
        let max_s = (COMMAND_RING - 2) as f64 / rate_hz;
        if !(self.command_delay_s >= 0.0 && self.command_delay_s <= max_s) {
            return Err(ModelError::invalid(
                path(s, "command_delay_s"),
                format!("must be in 0..={max_s} s (got {})", self.command_delay_s),
            ));
        }
        Ok(())
    }
}

/// Commanded displacements the estimator remembers (by seq).
const COMMAND_RING: usize = 64;

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2000.0,
            tip_offset_body_m: [0.0, 0.0, 0.18],
            pos_meas_std_m: 10e-6,
            jerk_psd: 1.0,
            rate_lowpass_hz: 50.0,
            tracker_filter: TrackerFilter::Ca,
            pose_kf: PoseKfConfig::default(),
            inertial: InertialConfig::default(),
            tip_fusion: TipFusionConfig::default(),
            control_sensor: ControlSensor::Tracker,
        }
    }
}

impl EstimatorConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("estimation")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "rate_hz"), self.rate_hz)?;
        for (i, v) in self.tip_offset_body_m.iter().enumerate() {
            finite(&path(s, &format!("tip_offset_body_m[{i}]")), *v)?;
        }
        positive(&path(s, "pos_meas_std_m"), self.pos_meas_std_m)?;
        positive(&path(s, "jerk_psd"), self.jerk_psd)?;
        below_nyquist(
            &path(s, "rate_lowpass_hz"),
            self.rate_lowpass_hz,
            self.rate_hz,
        )?;
        self.pose_kf.validate_in(&path(s, "pose_kf"))?;
        self.tip_fusion
            .validate_in(&path(s, "tip_fusion"), self.rate_hz)?;
        let inertial = path(s, "inertial");
        self.inertial.validate_in(&inertial)?;
        Ok(())
    }
}

/// Separate filters for tip and null tip (they are only loosely coupled through the piezos,
/// as in the paper) and one per axis (the CA model does not couple axes).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimator {
    dt_s: f64,
    tip_offset_body_m: Vector3<f64>,
    tip: [CaKalman1; 3],
    null_tip: [CaKalman1; 3],
    rate_lp: [Butterworth2; 3],
    prev_quat: Option<UnitQuaternion<f64>>,
    /// Periods since `prev_quat` was measured: after a tracker gap the rate is the rotation
    /// over the whole gap.
    periods_since_quat: u32,
    /// `(tip, handle)` 15-state filters with `TrackerFilter::Seed15State`.
    pose: Option<(PoseKf, PoseKf)>,
    inertial: InertialEstimator,
    /// The inertial chain's last sample coasted, restarted or failed: the next state is
    /// flagged `INVALID_INPUT`.
    imu_invalid: bool,
    last: StateSample,
    tip_weight: f64,
    /// Command delay in periods.
    command_delay: f64,
    control_sensor: ControlSensor,
    /// With [`ControlSensor::Imu`], `(seq, output)` of the chain on the sample `step` ran it on.
    on_path: Option<(u64, InertialOutput)>,
    /// `(seq, body-frame displacement)` of the commands seen, at `seq % COMMAND_RING`.
    commands: Box<[(u64, [f64; 3]); COMMAND_RING]>,
}

impl Estimator {
    pub fn new(cfg: &EstimatorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let dt_s = 1.0 / cfg.rate_hz;
        let kf = CaKalman1::new(dt_s, cfg.jerk_psd, cfg.pos_meas_std_m.powi(2))
            .map_err(|e| ModelError::invalid("estimation.jerk_psd", e.to_string()))?;
        // The fused null tip: two independent readings of equal noise, weighted.
        let w = cfg.tip_fusion.weight;
        let null_var = cfg.pos_meas_std_m.powi(2) * ((1.0 - w).powi(2) + w * w);
        let null_kf = CaKalman1::new(dt_s, cfg.jerk_psd, null_var)
            .map_err(|e| ModelError::invalid("estimation.jerk_psd", e.to_string()))?;
        let lp = Butterworth2::new(cfg.rate_lowpass_hz, cfg.rate_hz)?;
        let last = StateSample {
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            imu_quat: [1.0, 0.0, 0.0, 0.0],
            imu_seq: NO_SEQ,
            ..Default::default()
        };
        let inertial = InertialEstimator::new(
            &cfg.inertial,
            cfg.tip_offset_body_m,
            cfg.rate_hz,
            "estimation.inertial",
        )?;
        let pose = match cfg.tracker_filter {
            TrackerFilter::Ca => None,
            TrackerFilter::Seed15State => {
                let f = PoseKf::new(dt_s, &cfg.pose_kf, "estimation.pose_kf")?;
                Some((f.clone(), f))
            }
        };
        Ok(Self {
            dt_s,
            pose,
            tip_offset_body_m: Vector3::from(cfg.tip_offset_body_m),
            null_tip: [null_kf.clone(), null_kf.clone(), null_kf],
            tip: [kf.clone(), kf.clone(), kf],
            rate_lp: [lp.clone(), lp.clone(), lp],
            prev_quat: None,
            periods_since_quat: 0,
            inertial,
            imu_invalid: false,
            last,
            tip_weight: if cfg.tracker_filter == TrackerFilter::Ca {
                w
            } else {
                0.0
            },
            command_delay: cfg.tip_fusion.command_delay_s * cfg.rate_hz,
            control_sensor: cfg.control_sensor,
            on_path: None,
            commands: Box::new([(u64::MAX, [0.0; 3]); COMMAND_RING]),
        })
    }

    /// The command the actuation stage sent for sample `cmd.header.seq` (its `tip_offset_m`,
    /// the body-frame displacement asked of the manipulator), for the tip fusion. A shell
    /// passes every command it receives; one that never arrives counts as the last one before
    /// it. A non-finite or impossible (beyond 1 m) displacement is ignored.
    pub fn observe_command(&mut self, cmd: &CommandSample) {
        // A corrupt command (non-finite, or beyond the metre no tip offset can reach) would
        // move the fused null tip by its size: keep the last good one.
        if cmd.tip_offset_m.iter().all(|v| v.abs() <= 1.0) {
            let seq = cmd.header.seq;
            self.commands[(seq % COMMAND_RING as u64) as usize] = (seq, cmd.tip_offset_m);
        }
    }

    /// The commanded displacement for (fractional) sample `at`: the newest remembered command
    /// at or before each of the two neighbouring seqs, linearly interpolated; neutral before any.
    fn command_at(&self, at: f64) -> Vector3<f64> {
        let find = |seq: i64| -> [f64; 3] {
            if seq < 0 {
                return [0.0; 3];
            }
            let seq = seq as u64;
            (0..COMMAND_RING as u64)
                .take_while(|b| *b <= seq)
                .map(|b| seq - b)
                .find_map(|s| {
                    let (got, d) = self.commands[(s % COMMAND_RING as u64) as usize];
                    (got == s).then_some(d)
                })
                .unwrap_or([0.0; 3])
        };
        let lo = at.floor();
        let frac = at - lo;
        let (a, b) = (find(lo as i64), find(lo as i64 + 1));
        Vector3::from_fn(|i, _| a[i] + frac * (b[i] - a[i]))
    }

    /// The control part of sample `cal`: tip, null tip and handle from the tracker. The
    /// `imu_*` fields are the inertial chain's last result ([`Self::step_inertial`], run after
    /// this sample is published: `imu_seq` says for which sample), and a coasting or restarted
    /// chain flags this state `INVALID_INPUT` as before, one sample later.
    pub fn step(&mut self, cal: &CalibratedSample) -> StateSample {
        let mut out = self.last;
        out.header = cal.header;
        let mut flag_bits = 0;

        if self.control_sensor == ControlSensor::Imu {
            self.step_imu(cal, &mut out, &mut flag_bits);
        } else if self.pose.is_some() {
            self.step_pose(cal, &mut out, &mut flag_bits);
        } else {
            self.step_ca(cal, &mut out, &mut flag_bits);
        }
        if self.imu_invalid {
            flag_bits |= flags::INVALID_INPUT;
        }
        out.header.flags |= flag_bits;

        if !state_is_finite(&out) {
            // Unreachable with finite inputs of sane magnitude; never pass a non-finite value.
            out = self.last;
            out.header = cal.header;
            out.header.flags |= flag_bits | flags::INVALID_INPUT;
        }
        self.last = out;
        out
    }

    /// The [NTU] inertial chain on sample `cal`, after its state is out (it feeds no
    /// controller, so it is kept off the control path: measured here, the command came 2–8 µs
    /// sooner, README "Latency"). Its result goes into the next state's `imu_*` fields and is
    /// returned.
    /// A non-finite result is not kept (the chain's own guards make one unreachable).
    /// With [`ControlSensor::Imu`] `step` has run it on this sample already, and this returns
    /// that result.
    pub fn step_inertial(&mut self, cal: &CalibratedSample) -> InertialOutput {
        match self.on_path.take() {
            Some((seq, o)) if seq == cal.header.seq => o,
            _ => self.run_inertial(cal),
        }
    }

    fn run_inertial(&mut self, cal: &CalibratedSample) -> InertialOutput {
        let input = InertialInput {
            seq: cal.header.seq,
            accel_mps2: (cal.valid_mask & 0x3f == 0x3f).then_some(cal.accel_mps2),
            // With `rate_source = "gyro"` on an instrument without one, the chain coasts and
            // says so (INVALID_INPUT) on every sample.
            gyro_rad_s: (cal.valid_mask & VALID_GYRO != 0).then_some(cal.gyro_rad_s),
            mag: (cal.valid_mask & VALID_MAG != 0).then_some(cal.mag_ut),
        };
        let o = self.inertial.step(&input);
        self.imu_invalid = o.flags & (inertial_flags::COASTED | inertial_flags::RESTARTED) != 0;
        let finite =
            o.q.iter()
                .chain(&o.rate_rad_s)
                .chain(&o.tip_disp_m)
                .all(|v| v.is_finite());
        if finite {
            self.last.imu_quat = o.q;
            self.last.imu_rate_rad_s = o.rate_rad_s;
            self.last.imu_tip_disp_m = o.tip_disp_m;
            self.last.imu_seq = cal.header.seq;
        } else {
            self.imu_invalid = true;
        }
        o
    }

    /// The inertial chain this stage runs.
    pub fn inertial(&self) -> &InertialEstimator {
        &self.inertial
    }

    /// The [`ControlSensor::Imu`] path: the inertial chain on this sample.
    fn step_imu(&mut self, cal: &CalibratedSample, out: &mut StateSample, flag_bits: &mut u32) {
        let o = self.run_inertial(cal);
        self.on_path = Some((cal.header.seq, o));
        let (prev_pos, prev_vel) = (out.null_tip_pos_m, out.null_tip_vel_mps);
        if !self.imu_invalid {
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                self.last.imu_quat[0],
                self.last.imu_quat[1],
                self.last.imu_quat[2],
                self.last.imu_quat[3],
            ));
            let at = cal.header.seq as f64 - self.command_delay;
            let d = q * self.command_at(at);
            for i in 0..3 {
                let p = self.last.imu_tip_disp_m[i];
                let v = (p - prev_pos[i]) / self.dt_s;
                out.null_tip_pos_m[i] = p;
                out.null_tip_vel_mps[i] = v;
                out.null_tip_acc_mps2[i] = (v - prev_vel[i]) / self.dt_s;
                out.tip_pos_m[i] = p + d[i];
                out.tip_vel_mps[i] = v;
                out.tip_acc_mps2[i] = out.null_tip_acc_mps2[i];
            }
            out.handle_quat = self.last.imu_quat;
            out.handle_rate_rad_s = self.last.imu_rate_rad_s;
        }
        // The chain's own flags reach this very state (below, through `imu_invalid`).
        out.imu_quat = self.last.imu_quat;
        out.imu_rate_rad_s = self.last.imu_rate_rad_s;
        out.imu_tip_disp_m = self.last.imu_tip_disp_m;
        out.imu_seq = self.last.imu_seq;
        if o.flags & inertial_flags::UNINITIALISED != 0 {
            *flag_bits |= flags::WARMING_UP;
        }
    }

    /// The `TrackerFilter::Ca` path: per-axis CA filters on tip and measured null tip.
    fn step_ca(&mut self, cal: &CalibratedSample, out: &mut StateSample, flag_bits: &mut u32) {
        match self.measurement(cal) {
            Some((q, null_meas)) => {
                let null_meas = if self.tip_weight > 0.0 {
                    let at = cal.header.seq as f64 - self.command_delay;
                    let via_tip = Vector3::from(cal.tip_pos_m) - q * self.command_at(at);
                    let w = self.tip_weight;
                    std::array::from_fn(|i| (1.0 - w) * null_meas[i] + w * via_tip[i])
                } else {
                    null_meas
                };
                for i in 0..3 {
                    let t = self.tip[i].update(cal.tip_pos_m[i]);
                    let n = self.null_tip[i].update(null_meas[i]);
                    (out.tip_pos_m[i], out.tip_vel_mps[i], out.tip_acc_mps2[i]) =
                        (t[0], t[1], t[2]);
                    (
                        out.null_tip_pos_m[i],
                        out.null_tip_vel_mps[i],
                        out.null_tip_acc_mps2[i],
                    ) = (n[0], n[1], n[2]);
                }
                out.handle_pos_m = cal.handle_pos_m;
                let qc = q.quaternion();
                out.handle_quat = [qc.w, qc.i, qc.j, qc.k];
                out.handle_rate_rad_s = self.body_rate(&q);
                self.prev_quat = Some(q);
                self.periods_since_quat = 1;
            }
            None => {
                *flag_bits |= flags::INVALID_INPUT;
                for i in 0..3 {
                    let t = self.tip[i].predict_only();
                    let n = self.null_tip[i].predict_only();
                    (out.tip_pos_m[i], out.tip_vel_mps[i], out.tip_acc_mps2[i]) =
                        (t[0], t[1], t[2]);
                    (
                        out.null_tip_pos_m[i],
                        out.null_tip_vel_mps[i],
                        out.null_tip_acc_mps2[i],
                    ) = (n[0], n[1], n[2]);
                }
                self.periods_since_quat = self.periods_since_quat.saturating_add(1);
            }
        }
        if !self.tip[0].is_initialized() {
            *flag_bits |= flags::WARMING_UP;
        }
    }

    /// The `TrackerFilter::Seed15State` path: the 15-state filters on tip and handle.
    fn step_pose(&mut self, cal: &CalibratedSample, out: &mut StateSample, flag_bits: &mut u32) {
        let meas = self.measurement(cal);
        let Some((tip, handle)) = &mut self.pose else {
            return;
        };
        tip.predict(&[0.0; 3]);
        handle.predict(&[0.0; 3]);
        match meas {
            Some((q, _)) => {
                let zh = pose_measurement(&cal.handle_pos_m, &q);
                // The tracker has one tip marker, so no tip orientation of its own. The tip
                // turns with the handle (the manipulator tilts it < 1°): the handle's angles
                // keep the tip filter's orientation block measured and bounded.
                let zt = pose_measurement(&cal.tip_pos_m, &q);
                tip.update(&zt, true);
                handle.update(&zh, true);
            }
            None => *flag_bits |= flags::INVALID_INPUT,
        }
        (out.tip_pos_m, out.tip_vel_mps, out.tip_acc_mps2) = (
            tip.position_m(),
            tip.velocity_mps(),
            tip.acceleration_mps2(),
        );
        [
            out.null_tip_pos_m,
            out.null_tip_vel_mps,
            out.null_tip_acc_mps2,
        ] = handle.point_motion(&self.tip_offset_body_m);
        let q = handle.orientation();
        out.handle_pos_m = handle.position_m();
        let qc = q.quaternion();
        out.handle_quat = [qc.w, qc.i, qc.j, qc.k];
        out.handle_rate_rad_s = handle.body_rate_rad_s();
        if !handle.is_initialized() || !tip.is_initialized() {
            *flag_bits |= flags::WARMING_UP;
        }
    }

    /// The handle orientation and the measured null tip, or `None` if this sample's pose is
    /// unusable.
    fn measurement(&self, cal: &CalibratedSample) -> Option<(UnitQuaternion<f64>, [f64; 3])> {
        if cal.valid_mask & VALID_TRACKER == 0 {
            return None;
        }
        let all_finite = cal
            .tip_pos_m
            .iter()
            .chain(&cal.handle_pos_m)
            .chain(&cal.handle_quat)
            .all(|v| v.is_finite());
        let [w, x, y, z] = cal.handle_quat;
        let norm = (w * w + x * x + y * y + z * z).sqrt();
        if !all_finite || !(0.5..=2.0).contains(&norm) {
            return None;
        }
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let null = Vector3::from(cal.handle_pos_m) + q * self.tip_offset_body_m;
        let null = [null.x, null.y, null.z];
        null.iter().all(|v| v.is_finite()).then_some((q, null))
    }

    /// Body rate from the change of orientation since the last measured pose: for small
    /// rotations the vector part of `q_prev⁻¹·q` is half the rotation vector.
    fn body_rate(&mut self, q: &UnitQuaternion<f64>) -> [f64; 3] {
        let Some(prev) = self.prev_quat else {
            for lp in &mut self.rate_lp {
                lp.reset(0.0);
            }
            return [0.0; 3];
        };
        let dq = prev.inverse() * q;
        // q and −q are the same rotation; take the short way round.
        let sign = if dq.quaternion().w < 0.0 { -1.0 } else { 1.0 };
        let v = dq.quaternion().imag() * sign;
        let span_s = self.dt_s * f64::from(self.periods_since_quat.max(1));
        [0, 1, 2].map(|i| self.rate_lp[i].step(2.0 * v[i] / span_s))
    }
}

fn state_is_finite(s: &StateSample) -> bool {
    s.tip_pos_m
        .iter()
        .chain(&s.tip_vel_mps)
        .chain(&s.tip_acc_mps2)
        .chain(&s.null_tip_pos_m)
        .chain(&s.null_tip_vel_mps)
        .chain(&s.null_tip_acc_mps2)
        .chain(&s.handle_pos_m)
        .chain(&s.handle_quat)
        .chain(&s.handle_rate_rad_s)
        .chain(&s.imu_quat)
        .chain(&s.imu_rate_rad_s)
        .chain(&s.imu_tip_disp_m)
        .all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Noise;
    use std::f64::consts::PI;
    use steadytip_contract::{Header, VALID_ALL};

    const FS: f64 = 2000.0;

    fn sample(k: u64, handle: [f64; 3], q: UnitQuaternion<f64>, tip: [f64; 3]) -> CalibratedSample {
        let c = q.quaternion();
        CalibratedSample {
            header: Header {
                seq: k,
                t_sample_ns: k * 500_000,
                ..Default::default()
            },
            tip_pos_m: tip,
            handle_pos_m: handle,
            handle_quat: [c.w, c.i, c.j, c.k],
            valid_mask: VALID_ALL,
            ..Default::default()
        }
    }

    /// Handle pose alone for the null tip (tests whose tip reading is not null tip + command).
    fn handle_only() -> EstimatorConfig {
        EstimatorConfig {
            tip_fusion: TipFusionConfig {
                weight: 0.0,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn command(k: u64, d: [f64; 3]) -> CommandSample {
        CommandSample {
            header: Header {
                seq: k,
                ..Default::default()
            },
            tip_offset_m: d,
            ..Default::default()
        }
    }

    #[test]
    fn tip_fusion_removes_the_commanded_displacement() {
        // Noise-free tracker; the tip reading shows the displacement commanded D = 3.4
        // periods earlier (a ramp, so linear interpolation between commands is exact), rotated
        // by the handle. With the configured delay equal to D the fused null tip is the true
        // one; a delay one period short subtracts one period more of the ramp: −w·R·slope.
        let q = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.4);
        let slope = Vector3::new(2e-9, -1e-9, 3e-9); // m per period
        let d_at = |s: f64| slope * s.max(0.0);
        let null = Vector3::new(0.01, 0.02, 0.3);
        let offset = Vector3::new(0.0, 0.0, 0.18);
        let handle = null - q * offset;
        let run = |delay_periods: f64| {
            let mut cfg = EstimatorConfig::default();
            cfg.tip_fusion.command_delay_s = delay_periods / FS;
            let mut est = Estimator::new(&cfg).unwrap();
            let mut s = StateSample::default();
            for k in 0..4000u64 {
                let tip = null + q * d_at(k as f64 - 3.4);
                s = est.step(&sample(k, handle.into(), q, tip.into()));
                let d = d_at(k as f64);
                est.observe_command(&command(k, d.into()));
            }
            Vector3::from(s.null_tip_pos_m) - null
        };
        let exact = run(3.4);
        assert!(exact.norm() < 1e-12, "{exact:?}");
        let w = TipFusionConfig::default().weight;
        let off = run(2.4);
        let want = -(q * slope * w);
        assert!(
            (off - want).norm() < 1e-3 * want.norm(),
            "{off:?} vs {want:?}"
        );
        // A command that never arrived counts as the last one before it: drop every other.
        let mut est = Estimator::new(&EstimatorConfig::default()).unwrap();
        for k in 0..8u64 {
            if k % 2 == 0 {
                est.observe_command(&command(k, [k as f64 * 1e-3; 3]));
            }
        }
        assert_eq!(est.command_at(5.0), Vector3::from([4.0 * 1e-3; 3]));
        assert_eq!(est.command_at(4.5), Vector3::from([4.0 * 1e-3; 3]));
        assert_eq!(est.command_at(-1.0), Vector3::zeros());
        // A corrupt command is as good as one that never came.
        est.observe_command(&command(8, [f64::NAN, 0.0, 0.0]));
        est.observe_command(&command(9, [0.0, 1e300, 0.0]));
        assert_eq!(est.command_at(9.0), Vector3::from([6.0 * 1e-3; 3]));
    }

    #[test]
    fn tip_fusion_lowers_the_null_tip_noise_as_a_halved_measurement_variance() {
        // Independent white noise of the same σ on the handle and tip markers: the fused
        // reading has half the variance. The CA filter's steady-state position error variance
        // goes as r^(5/6) (triple integrator driven by white jerk, r the measurement variance,
        // bandwidth ≪ the sample rate), so the null tip's error variance falls to 2^(−5/6) =
        // 0.561 of the handle-only one (±10 %: ~3000 independent samples each).
        let sigma = 10e-6;
        let var = |cfg: &EstimatorConfig| {
            let mut est = Estimator::new(cfg).unwrap();
            let mut n = Noise::new(7);
            let (mut e2, mut count) = (0.0, 0);
            for k in 0..42_000u64 {
                let h = [sigma * n.gauss(), sigma * n.gauss(), sigma * n.gauss()];
                let t = [
                    sigma * n.gauss(),
                    sigma * n.gauss(),
                    0.18 + sigma * n.gauss(),
                ];
                let s = est.step(&sample(k, h, UnitQuaternion::identity(), t));
                if k >= 2000 {
                    e2 += s.null_tip_pos_m[0].powi(2) + s.null_tip_pos_m[1].powi(2);
                    count += 2;
                }
            }
            e2 / count as f64
        };
        let ratio = var(&EstimatorConfig::default()) / var(&handle_only());
        let want = 2f64.powf(-5.0 / 6.0);
        assert!((ratio - want).abs() < 0.1 * want, "{ratio} vs {want}");
    }

    #[test]
    fn tip_fusion_config_is_checked() {
        let mut cfg = EstimatorConfig::default();
        cfg.tip_fusion.weight = 1.5;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.starts_with("estimation.tip_fusion.weight:"), "{e}");
        let mut cfg = EstimatorConfig::default();
        cfg.tip_fusion.command_delay_s = 1.0;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("estimation.tip_fusion.command_delay_s:"),
            "{e}"
        );
        assert!(toml::from_str::<EstimatorConfig>("[tip_fusion]\nweigth = 0.5\n").is_err());
    }

    #[test]
    fn null_tip_follows_handle_pose() {
        let mut est = Estimator::new(&handle_only()).unwrap();
        // Handle tilted 30° about x: the 0.18 m offset along body z lands at
        // (0, −0.18 sin30°, 0.18 cos30°) from the marker.
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 6.0);
        let h = [0.1, 0.2, 0.3];
        let mut s = StateSample::default();
        for k in 0..2000 {
            s = est.step(&sample(k, h, q, [0.1, 0.11, 0.46]));
        }
        let want = [0.1, 0.2 - 0.09, 0.3 + 0.18 * (PI / 6.0).cos()];
        for i in 0..3 {
            assert!(
                (s.null_tip_pos_m[i] - want[i]).abs() < 1e-12,
                "{:?}",
                s.null_tip_pos_m
            );
            assert!(s.null_tip_vel_mps[i].abs() < 1e-9);
        }
        assert_eq!(s.handle_pos_m, h);
        assert_eq!(s.tip_pos_m[1], 0.11);
        assert_eq!(s.header.flags, 0);
    }

    #[test]
    fn body_rate_from_quaternions() {
        let mut est = Estimator::new(&EstimatorConfig::default()).unwrap();
        // 1 rad/s about body y, starting from a tilted pose (body rate ≠ world rate frame).
        let q0 = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
        let w = 1.0;
        let mut s = StateSample::default();
        for k in 0..2000 {
            let q = q0 * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), w * k as f64 / FS);
            s = est.step(&sample(k, [0.0; 3], q, [0.0; 3]));
        }
        // Small-angle formula: 2 sin(wΔt/2)/Δt ≈ w (1 − (wΔt)²/24), error ~1e-8.
        assert!(
            (s.handle_rate_rad_s[1] - w).abs() < 1e-6,
            "{:?}",
            s.handle_rate_rad_s
        );
        assert!(s.handle_rate_rad_s[0].abs() < 1e-9 && s.handle_rate_rad_s[2].abs() < 1e-9);
    }

    #[test]
    fn tremor_passes_with_small_lag() {
        // Tuning check for jerk_psd: 10 Hz, 50 µm hand tremor with 10 µm tracker noise.
        let cfg = EstimatorConfig::default();
        let mut est = Estimator::new(&cfg).unwrap();
        let mut n = Noise::new(3);
        let (f, amp, sigma) = (10.0, 50e-6, cfg.pos_meas_std_m);
        let (mut e2, mut ev2, mut v2) = (0.0, 0.0, 0.0);
        let count = 20_000;
        for k in 0..count + 2000 {
            let t = k as f64 / FS;
            let x = amp * (2.0 * PI * f * t).sin();
            let v = amp * 2.0 * PI * f * (2.0 * PI * f * t).cos();
            let h = [x + sigma * n.gauss(), sigma * n.gauss(), sigma * n.gauss()];
            let s = est.step(&sample(k as u64, h, UnitQuaternion::identity(), h));
            if k >= 2000 {
                e2 += (s.null_tip_pos_m[0] - x).powi(2);
                ev2 += (s.null_tip_vel_mps[0] - v).powi(2);
                v2 += v * v;
            }
        }
        let rms = |s: f64| (s / count as f64).sqrt();
        assert!(rms(e2) < 0.5 * sigma, "pos err {}", rms(e2));
        // Feedforward needs velocity: its error should be well below the signal itself.
        assert!(
            rms(ev2) < 0.5 * rms(v2),
            "vel err {} of {}",
            rms(ev2),
            rms(v2)
        );
    }

    #[test]
    fn gyro_rate_source_reads_the_gyro_and_coasts_flagged_without_one() {
        let mut cfg = EstimatorConfig::default();
        cfg.inertial.rate_source = crate::filters::inertial::RateSource::Gyro;
        let mut est = Estimator::new(&cfg).unwrap();
        // A still, level instrument: the z channels read +1 g, the field dips north.
        let g = crate::filters::orientation::STANDARD_GRAVITY_MPS2;
        let still = |k: u64, gyro: Option<[f64; 3]>| {
            let mut c = sample(k, [0.0; 3], UnitQuaternion::identity(), [0.0, 0.0, 0.18]);
            c.accel_mps2 = [0.0, g, 0.0, g, 0.0, 0.0];
            c.mag_ut = [25.0, 0.0, -43.3];
            if let Some(w) = gyro {
                c.gyro_rad_s = w;
                c.valid_mask |= VALID_GYRO;
            }
            c
        };
        // As the estimation process runs it: the state, then the inertial chain on the same
        // sample, whose result the next state carries.
        let mut step = |k: u64, gyro: Option<[f64; 3]>| {
            let c = still(k, gyro);
            let s = est.step(&c);
            (s, est.step_inertial(&c))
        };
        let mut s = step(0, Some([0.0; 3])).0;
        assert_eq!(
            s.imu_seq, NO_SEQ,
            "no inertial result before the first sample"
        );
        for k in 1..4000 {
            s = step(k, Some([0.0; 3])).0;
        }
        assert_eq!(
            s.imu_seq, 3998,
            "the state of sample k carries the chain's k − 1"
        );
        assert_eq!(
            s.header.flags & flags::INVALID_INPUT,
            0,
            "{:#x}",
            s.header.flags
        );
        assert!(s.imu_rate_rad_s.iter().all(|w| w.abs() < 1e-3), "{s:?}");
        // The gyro's reading is the rate the chain reports (less its estimated bias), and the
        // next state carries it.
        let w = [0.2, -0.1, 0.05];
        let (_, o) = step(4000, Some(w));
        for i in 0..3 {
            assert!((o.rate_rad_s[i] - w[i]).abs() < 0.02, "{o:?}");
        }
        // No gyroscope reading: the chain coasts and says so (from the next state on), with
        // finite output.
        let (s, _) = step(4001, None);
        assert_eq!((s.imu_seq, s.imu_rate_rad_s), (4000, o.rate_rad_s));
        for k in 4002..4100 {
            let (s, _) = step(k, None);
            assert_ne!(s.header.flags & flags::INVALID_INPUT, 0);
            assert!(state_is_finite(&s));
        }
    }

    #[test]
    fn imu_control_sensor_runs_the_chain_on_the_path_and_ignores_the_tracker() {
        let cfg = EstimatorConfig {
            control_sensor: ControlSensor::Imu,
            ..Default::default()
        };
        let mut est = Estimator::new(&cfg).unwrap();
        let g = crate::filters::orientation::STANDARD_GRAVITY_MPS2;
        let mut noise = Noise::new(4);
        let mut last = None;
        for k in 0..6000u64 {
            // A still instrument whose tracker is lost the whole time (no tracker bits).
            let mut c = sample(k, [0.0; 3], UnitQuaternion::identity(), [0.0; 3]);
            c.valid_mask &= !VALID_TRACKER;
            c.accel_mps2 = [0.0, g, 0.0, g, 0.0, 0.0].map(|v| v + 0.02 * noise.gauss());
            c.mag_ut = [25.0, 0.0, -43.3];
            let s = est.step(&c);
            let o = est.step_inertial(&c);
            // The state carries this very sample's result, and asking again does not step
            // the chain a second time (its output is the one the state holds).
            assert_eq!(s.imu_seq, k, "{s:?}");
            assert_eq!(s.null_tip_pos_m, o.tip_disp_m);
            assert_eq!(s.handle_quat, o.q);
            last = Some(s);
        }
        let s = last.unwrap();
        assert_eq!(
            s.header.flags & flags::INVALID_INPUT,
            0,
            "{:#x}",
            s.header.flags
        );
        // Noise only: the band's displacement is micrometres, not the tracker's lost pose.
        assert!(s.null_tip_pos_m.iter().all(|v| v.abs() < 1e-4), "{s:?}");
        // A coasting chain flags the same sample, not the next.
        let mut c = sample(6000, [0.0; 3], UnitQuaternion::identity(), [0.0; 3]);
        c.valid_mask &= !0x3f;
        let s = est.step(&c);
        assert_ne!(s.header.flags & flags::INVALID_INPUT, 0);
    }

    #[test]
    fn tracker_loss_predicts_and_flags() {
        let mut est = Estimator::new(&EstimatorConfig::default()).unwrap();
        let first = est.step(&CalibratedSample::default());
        assert_ne!(first.header.flags & flags::WARMING_UP, 0);
        assert_ne!(first.header.flags & flags::INVALID_INPUT, 0);
        assert_eq!(first.handle_quat, [1.0, 0.0, 0.0, 0.0]);
        let v = 1e-3;
        for k in 0..2000 {
            let p = [v * k as f64 / FS, 0.0, 0.0];
            est.step(&sample(k, p, UnitQuaternion::identity(), p));
        }
        let mut lost = sample(2000, [f64::NAN; 3], UnitQuaternion::identity(), [0.0; 3]);
        let s = est.step(&lost);
        assert_ne!(s.header.flags & flags::INVALID_INPUT, 0);
        assert!(
            (s.tip_pos_m[0] - v).abs() < 1e-9,
            "extrapolated {}",
            s.tip_pos_m[0]
        );
        lost.handle_pos_m = [0.0; 3];
        lost.valid_mask = VALID_ALL & !VALID_TRACKER;
        let s = est.step(&lost);
        assert_ne!(s.header.flags & flags::INVALID_INPUT, 0);
        assert!(state_is_finite(&s));
        assert_eq!(s.header.seq, 2000);
    }

    fn seed15() -> EstimatorConfig {
        EstimatorConfig {
            tracker_filter: TrackerFilter::Seed15State,
            ..Default::default()
        }
    }

    #[test]
    fn seed15_null_tip_follows_handle_pose_and_rate() {
        let mut est = Estimator::new(&seed15()).unwrap();
        // 0.2 rad/s about body y from a 30° tilt about x, handle moving at 1 mm/s along x.
        let q0 = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 6.0);
        let (w, v) = (0.2, 1e-3);
        let mut s = StateSample::default();
        let (mut q, mut h) = (q0, [0.0; 3]);
        for k in 0..4000 {
            let t = k as f64 / FS;
            q = q0 * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), w * t);
            h = [0.1 + v * t, 0.2, 0.3];
            s = est.step(&sample(k, h, q, [0.1, 0.11, 0.46]));
        }
        assert_eq!(
            s.header.flags & (flags::WARMING_UP | flags::INVALID_INPUT),
            0
        );
        // Noise-free input. The position is inside the CA model (constant velocity); the
        // Euler rates of a constant body rate are not constant: they change at ~w² = 0.04
        // rad/s², which the constant-angular-velocity filter follows with a lag of a few
        // samples (its memory at these gains, ≲ 2.5 ms): rate error ≲ 0.04 · 2.5e-3 = 1e-4
        // rad/s, and 0.18 m times that at the null tip. Angles lag by ~w²·τ²: ≲ 1e-7 rad.
        let r = q * Vector3::new(0.0, 0.0, 0.18);
        let want = Vector3::from(h) + r;
        let wv = Vector3::new(v, 0.0, 0.0) + (q * Vector3::new(0.0, w, 0.0)).cross(&r);
        for i in 0..3 {
            assert!(
                (s.null_tip_pos_m[i] - want[i]).abs() < 0.18 * 1e-7,
                "{:?}",
                s.null_tip_pos_m
            );
            assert!(
                (s.null_tip_vel_mps[i] - wv[i]).abs() < 0.18 * 1e-4,
                "{:?} vs {wv:?}",
                s.null_tip_vel_mps
            );
            assert!((s.handle_pos_m[i] - h[i]).abs() < 1e-9);
        }
        assert!(
            (s.handle_rate_rad_s[1] - w).abs() < 1e-4,
            "{:?}",
            s.handle_rate_rad_s
        );
        assert!(s.handle_rate_rad_s[0].abs() < 1e-4 && s.handle_rate_rad_s[2].abs() < 1e-4);
        let sq = UnitQuaternion::from_quaternion(Quaternion::new(
            s.handle_quat[0],
            s.handle_quat[1],
            s.handle_quat[2],
            s.handle_quat[3],
        ));
        assert!(sq.angle_to(&q) < 1e-7);
        assert!((s.tip_pos_m[1] - 0.11).abs() < 1e-12);
    }

    #[test]
    fn seed15_coasts_on_tracker_loss_and_is_selected_by_name() {
        let cfg: EstimatorConfig = toml::from_str("tracker_filter = \"seed15_state\"").unwrap();
        assert_eq!(cfg.tracker_filter, TrackerFilter::Seed15State);
        assert!(toml::from_str::<EstimatorConfig>("tracker_filter = \"kalman\"").is_err());
        let mut est = Estimator::new(&cfg).unwrap();
        let first = est.step(&CalibratedSample::default());
        assert_ne!(first.header.flags & flags::WARMING_UP, 0);
        let v = 1e-3;
        for k in 0..2000 {
            let p = [v * k as f64 / FS, 0.0, 0.0];
            est.step(&sample(k, p, UnitQuaternion::identity(), p));
        }
        let mut lost = sample(2000, [f64::NAN; 3], UnitQuaternion::identity(), [0.0; 3]);
        for k in 2000..2100 {
            lost.header.seq = k;
            let s = est.step(&lost);
            assert_ne!(s.header.flags & flags::INVALID_INPUT, 0);
            assert!(state_is_finite(&s));
            // Constant velocity, no noise: the extrapolation is exact to rounding.
            let want = v * k as f64 / FS;
            assert!(
                (s.tip_pos_m[0] - want).abs() < 1e-9,
                "{} vs {want}",
                s.tip_pos_m[0]
            );
            assert!((s.handle_pos_m[0] - want).abs() < 1e-9);
        }
        let bad = EstimatorConfig {
            pose_kf: PoseKfConfig {
                pos_meas_var_m2: -1.0,
                ..Default::default()
            },
            ..seed15()
        };
        let e = Estimator::new(&bad).unwrap_err().to_string();
        assert!(e.starts_with("estimation.pose_kf.pos_meas_var_m2:"), "{e}");
    }

    #[test]
    fn rejects_bad_config() {
        let cfg = EstimatorConfig {
            rate_lowpass_hz: 1500.0,
            ..Default::default()
        };
        let e = Estimator::new(&cfg).unwrap_err().to_string();
        assert!(e.starts_with("estimation.rate_lowpass_hz:"), "{e}");
        let cfg = EstimatorConfig {
            tip_offset_body_m: [0.0, f64::NAN, 0.0],
            ..Default::default()
        };
        assert!(cfg.validate().is_err());
    }
}
