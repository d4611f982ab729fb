//! The seed-000 inertial estimation chain, a pure state machine: angular rate from the
//! configured source (differential accelerometers or a gyroscope), quaternion propagation fused
//! with TRIAD of gravity and magnetic north in the quaternion Kalman filter, gravity removal in
//! the world frame, the augmented-state KF per world axis and the tip displacement
//! `Δp_tip = v T + ^W C_B (Ω × P_tip) T` (the seed's tip-displacement equation, its rotation
//! term per step), kept in the tremor band by a first-order leak.

use crate::askf::{AugmentedKf, AugmentedKfConfig};
use crate::error::{path, positive, ModelError};
use crate::kinematics::{DifferentialKinematics, KinematicsConfig};
use crate::orientation::{
    orientation_flags, quat_to_dcm, ImuSample, OrientationKf, OrientationKfConfig, Quat,
    QUAT_IDENTITY, STANDARD_GRAVITY_MPS2,
};
use serde::{Deserialize, Serialize};

/// Where the angular rate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RateSource {
    /// The seed's instrument: integrated angular acceleration of the accelerometer array.
    Differential,
    /// A rate gyroscope (common IMUs).
    Gyro,
}

/// Configuration of [`InertialEstimator`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InertialConfig {
    pub rate_source: RateSource,
    pub kinematics: KinematicsConfig,
    /// The quaternion KF. Its "gyro" terms describe the rate source: for the differential
    /// source the integrated rate walks like a gyro bias (see the defaults).
    pub orientation: OrientationKfConfig,
    pub askf: AugmentedKfConfig,
    /// Time constant of the leak that keeps the inertial displacement in the tremor band
    /// (first-order high-pass, corner 1/(2πτ)), s. Default 0.5 (0.32 Hz: voluntary motion below
    /// ~1 Hz is partly kept, drift removed).
    pub displacement_leak_s: f64,
    /// Longest gap crossed by prediction, samples; a longer one restarts the filters.
    pub max_gap_samples: u32,
}

/// Quaternion-KF defaults for the differential source, from the resolution of the default
/// geometry (`DifferentialKinematics::resolution` with the ADXL-203's 22.1 mm/s²): the worst
/// axis has σ_Ω̇ ≈ 3.1 rad/s² per sample over its 10 mm lever, so the integrated rate walks
/// with K = σ_Ω̇·√T ≈ 0.07 rad/s/√s (the filter's bias random walk); what is left white is the
/// solver's own discretisation error (1e-4 rad/s/√Hz).
pub fn differential_orientation_defaults() -> OrientationKfConfig {
    OrientationKfConfig {
        gyro_arw_rad_s_sqrt_hz: 1e-4,
        gyro_bias_rw_rad_s_sqrt_s: 0.07,
        // The integration starts from rest: the initial rate is known to the hand's stillness.
        gyro_bias_init_rad_s: 0.05,
        // Seed figure: σ_A = 22.1/√2 mm/s² for the origin's specific force (two chips per axis).
        accel_noise_mps2: 0.0156,
        // Hand-held tremor and slow motion: ~0.3 m/s² of specific force that is not gravity.
        accel_motion_mps2: 0.3,
        lever_arm_m: 0.1,
        // The simulator's HMC-2003-class 0.1 µT white noise (units: µT here).
        mag_noise: 0.1,
        mag_disturbance_rad: 0.05,
        mag_disturbance_corr_s: 30.0,
        max_dt_s: 0.05,
        accel_gate_fraction: 0.5,
    }
}

impl Default for InertialConfig {
    fn default() -> Self {
        Self {
            rate_source: RateSource::Differential,
            kinematics: KinematicsConfig::default(),
            orientation: differential_orientation_defaults(),
            askf: AugmentedKfConfig::default(),
            displacement_leak_s: 0.5,
            max_gap_samples: 2000,
        }
    }
}

impl InertialConfig {
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        self.kinematics.validate_in(&path(s, "kinematics"))?;
        self.orientation.validate_in(&path(s, "orientation"))?;
        self.askf.validate_in(&path(s, "askf"))?;
        positive(&path(s, "displacement_leak_s"), self.displacement_leak_s)?;
        if self.max_gap_samples == 0 {
            return Err(ModelError::invalid(
                path(s, "max_gap_samples"),
                "must be ≥ 1 (got 0)",
            ));
        }
        Ok(())
    }
}

/// One sample for the inertial chain; `None` = that sensor unusable for this sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InertialInput {
    /// Sample number: its gaps are the time base (`t = seq / rate`), so the result is the same
    /// whatever the wall clock did.
    pub seq: u64,
    /// The six accelerometer channels (order of `RawSample::accel_v`), m/s².
    pub accel_mps2: Option<[f64; 6]>,
    /// Gyroscope, body frame, rad/s (used with [`RateSource::Gyro`]).
    pub gyro_rad_s: Option<[f64; 3]>,
    /// Magnetic field, body frame, any unit.
    pub mag: Option<[f64; 3]>,
}

/// [`InertialOutput::flags`] bits.
pub mod inertial_flags {
    /// The attitude is not initialised yet (no valid gravity seen).
    pub const UNINITIALISED: u32 = 1 << 0;
    /// The accelerometers (or, with the gyro source, the gyro) were unusable: coasted.
    pub const COASTED: u32 = 1 << 1;
    /// Samples were missing before this one: predicted across the gap.
    pub const GAP: u32 = 1 << 2;
    /// A gap longer than `max_gap_samples`: the filters restarted.
    pub const RESTARTED: u32 = 1 << 3;
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InertialOutput {
    /// World-from-body attitude (North-West-Up, magnetic north).
    pub q: Quat,
    /// Body rate, drift-corrected, rad/s.
    pub rate_rad_s: [f64; 3],
    /// Body rate before the filter's drift correction (pure integration for the differential
    /// source), rad/s.
    pub raw_rate_rad_s: [f64; 3],
    /// Angular acceleration, body frame, rad/s² (differential source; zeros with the gyro).
    pub ang_acc_rad_s2: [f64; 3],
    /// Specific force of the body origin from the array solve, body frame, m/s² (NaN when the
    /// accelerometers were unusable).
    pub specific_force_mps2: [f64; 3],
    /// Gravity-removed acceleration of the body origin, world frame, m/s².
    pub accel_world_mps2: [f64; 3],
    /// Origin velocity from the augmented-state KF, world frame, m/s.
    pub velocity_mps: [f64; 3],
    /// Estimated accelerometer bias per world axis (the ASKF's b_a), m/s².
    pub accel_bias_mps2: [f64; 3],
    /// Tremor-band tip displacement, world frame, m.
    pub tip_disp_m: [f64; 3],
    /// [`inertial_flags`] bits.
    pub flags: u32,
    /// The orientation filter's own flags ([`orientation_flags`]).
    pub orientation_flags: u32,
}

/// The inertial chain; see the module documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct InertialEstimator {
    cfg: InertialConfig,
    /// Tip relative to the body origin, body frame, m.
    tip_body_m: [f64; 3],
    rate_hz: f64,
    kin: DifferentialKinematics,
    qkf: OrientationKf,
    qkf0: OrientationKf,
    askf: [AugmentedKf; 3],
    askf0: AugmentedKf,
    bias_rad_s: [f64; 3],
    last_seq: Option<u64>,
    last_raw_rate: [f64; 3],
    disp_m: [f64; 3],
    leak: f64,
}

impl InertialEstimator {
    /// `tip_body_m`: the tip relative to the body origin, body frame, m (must be finite);
    /// `section` names the config in errors (e.g. `estimation.inertial`).
    pub fn new(
        cfg: &InertialConfig,
        tip_body_m: [f64; 3],
        rate_hz: f64,
        section: &str,
    ) -> Result<Self, ModelError> {
        cfg.validate_in(section)?;
        for (i, v) in tip_body_m.iter().enumerate() {
            crate::error::finite(&format!("tip_body_m[{i}]"), *v)?;
        }
        let kin = DifferentialKinematics::new(&cfg.kinematics, rate_hz, &path(section, "kinematics"))?;
        let qkf = OrientationKf::new(&cfg.orientation)
            .map_err(|e| ModelError::invalid(path(section, "orientation"), e.to_string()))?;
        let askf0 = AugmentedKf::new(&cfg.askf, rate_hz, &path(section, "askf"))?;
        Ok(Self {
            cfg: cfg.clone(),
            tip_body_m,
            rate_hz,
            kin,
            qkf0: qkf.clone(),
            qkf,
            askf: [askf0.clone(), askf0.clone(), askf0.clone()],
            askf0,
            bias_rad_s: [0.0; 3],
            last_seq: None,
            last_raw_rate: [0.0; 3],
            disp_m: [0.0; 3],
            leak: (-1.0 / (cfg.displacement_leak_s * rate_hz)).exp(),
        })
    }

    fn restart(&mut self) {
        self.kin.reset([0.0; 3]);
        self.qkf = self.qkf0.clone();
        self.askf = [self.askf0.clone(), self.askf0.clone(), self.askf0.clone()];
        self.bias_rad_s = [0.0; 3];
        self.disp_m = [0.0; 3];
        self.last_raw_rate = [0.0; 3];
    }

    pub fn step(&mut self, s: &InertialInput) -> InertialOutput {
        let mut flags = 0;
        let gap = self.last_seq.map_or(0, |l| s.seq.saturating_sub(l).saturating_sub(1));
        if gap > 0 {
            flags |= inertial_flags::GAP;
            if gap > u64::from(self.cfg.max_gap_samples) {
                flags |= inertial_flags::RESTARTED;
                self.restart();
            } else {
                // The missing samples: rate on its last angular acceleration, translation on
                // the model (the attitude is propagated across the gap by the filter itself).
                self.kin.coast(gap as u32);
                for _ in 0..gap {
                    for kf in &mut self.askf {
                        kf.step(None);
                    }
                    self.leak_step(&[0.0; 3]);
                }
            }
        }
        self.last_seq = Some(s.seq);

        let accel = s.accel_mps2.filter(|a| a.iter().all(|v| v.is_finite()));
        // The array's centripetal term must see the true rate: the integrated one minus the
        // filter's drift estimate, or with a gyro the gyro's corrected rate.
        let offset = match self.cfg.rate_source {
            RateSource::Differential => self.bias_rad_s,
            RateSource::Gyro => {
                let k = self.kin.rate_rad_s();
                [0, 1, 2].map(|i| k[i] - (self.last_raw_rate[i] - self.bias_rad_s[i]))
            }
        };
        let kin = match accel {
            Some(a) => self.kin.step(&a, &offset),
            None => {
                self.kin.coast(1);
                None
            }
        };
        let (raw_rate, ang_acc) = match self.cfg.rate_source {
            RateSource::Differential => (
                self.kin.rate_rad_s(),
                kin.map_or([0.0; 3], |k| k.ang_acc_rad_s2),
            ),
            RateSource::Gyro => (
                s.gyro_rad_s
                    .filter(|g| g.iter().all(|v| v.is_finite()))
                    .unwrap_or([f64::NAN; 3]),
                [0.0; 3],
            ),
        };
        let rate_ok = raw_rate.iter().all(|v| v.is_finite());
        if kin.is_none() || !rate_ok {
            flags |= inertial_flags::COASTED;
        }
        if rate_ok {
            self.last_raw_rate = raw_rate;
        }
        // The origin's specific force, from the array solve with either rate source.
        let f = kin.map(|k| k.specific_force_mps2);
        let imu = ImuSample {
            t_s: s.seq as f64 / self.rate_hz,
            gyro_rad_s: raw_rate,
            accel_mps2: f.unwrap_or([f64::NAN; 3]),
            mag: s
                .mag
                .filter(|m| m.iter().all(|v| v.is_finite()))
                .unwrap_or([0.0; 3]),
        };
        let o = self.qkf.step(&imu);
        self.bias_rad_s = o.gyro_bias_rad_s;
        let rate = [0, 1, 2].map(|i| self.last_raw_rate[i] - self.bias_rad_s[i]);
        if !self.qkf.is_initialised() {
            flags |= inertial_flags::UNINITIALISED;
        }

        // Gravity removal: ^W A_E = ^W C_B ^B A − ^W g (specific force +g up at rest).
        let c = quat_to_dcm(&o.q);
        let a_w = f.filter(|_| self.qkf.is_initialised()).map(|f| {
            let mut a = [0.0; 3];
            for i in 0..3 {
                a[i] = c[i][0] * f[0] + c[i][1] * f[1] + c[i][2] * f[2];
            }
            a[2] -= STANDARD_GRAVITY_MPS2;
            a
        });
        let mut vel = [0.0; 3];
        let mut bias = [0.0; 3];
        for i in 0..3 {
            let st = self.askf[i].step(a_w.map(|a| a[i]));
            vel[i] = st[0];
            bias[i] = st[4];
        }
        // Tip velocity = origin velocity + ^W C_B (Ω × P_tip).
        let p = self.tip_body_m;
        let wxp = [
            rate[1] * p[2] - rate[2] * p[1],
            rate[2] * p[0] - rate[0] * p[2],
            rate[0] * p[1] - rate[1] * p[0],
        ];
        let mut tip_vel = vel;
        for i in 0..3 {
            tip_vel[i] += c[i][0] * wxp[0] + c[i][1] * wxp[1] + c[i][2] * wxp[2];
        }
        if self.qkf.is_initialised() {
            self.leak_step(&tip_vel);
        }
        InertialOutput {
            q: if self.qkf.is_initialised() {
                o.q
            } else {
                QUAT_IDENTITY
            },
            rate_rad_s: rate,
            raw_rate_rad_s: self.last_raw_rate,
            ang_acc_rad_s2: ang_acc,
            specific_force_mps2: imu.accel_mps2,
            accel_world_mps2: a_w.unwrap_or([0.0; 3]),
            velocity_mps: vel,
            accel_bias_mps2: bias,
            tip_disp_m: self.disp_m,
            flags,
            orientation_flags: o.flags & !orientation_flags::TIME_GAP,
        }
    }

    /// `d ← λ d + T v`: the integral of velocity, leaking with `displacement_leak_s`.
    fn leak_step(&mut self, vel_mps: &[f64; 3]) {
        let t = 1.0 / self.rate_hz;
        for i in 0..3 {
            self.disp_m[i] = self.leak * self.disp_m[i] + t * vel_mps[i];
        }
    }
}
