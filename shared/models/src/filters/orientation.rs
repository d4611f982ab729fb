//! Orientation from inertial and magnetic sensing ([NTU], "Sensing Kinematics" and
//! "Orientation Fusion"): quaternion propagation, the direction-cosine matrix, TRIAD from
//! gravity and magnetic north, and a quaternion Kalman filter that fuses the drifting but
//! high-resolution angular rate with the noisy but drift-free TRIAD attitude.
//!
//! Conventions (used everywhere in this module):
//! * a quaternion is `[w, x, y, z]`, Hamilton product, unit norm, and rotates **body → world**
//!   (`v_world = q ⊗ v_body ⊗ q*`), i.e. it is [NTU]'s `^W C_B`;
//! * the world frame of TRIAD is North-West-Up: z opposite to gravity, x towards the horizontal
//!   component of the magnetic field (magnetic north), y = z × x;
//! * the accelerometer reports specific force, which at rest points **up** (+g along world z).
//!
//! The filter is a pure state machine ([`OrientationKf::step`]): no clock, no I/O. Samples carry
//! their own time stamp so recorded files with irregular stamps run as they were recorded.

use crate::error::{non_negative, positive, ModelError};
use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3};
use serde::{Deserialize, Serialize};

/// Unit quaternion `[w, x, y, z]`, body → world.
pub type Quat = [f64; 4];

/// Standard gravity, m/s²: the reference magnitude for the accelerometer's gravity check.
pub const STANDARD_GRAVITY_MPS2: f64 = 9.80665;

/// Identity rotation.
pub const QUAT_IDENTITY: Quat = [1.0, 0.0, 0.0, 0.0];

/// Hamilton product `a ⊗ b`.
pub fn quat_mul(a: &Quat, b: &Quat) -> Quat {
    let [w1, x1, y1, z1] = *a;
    let [w2, x2, y2, z2] = *b;
    [
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ]
}

/// Conjugate (the inverse of a unit quaternion).
pub fn quat_conj(q: &Quat) -> Quat {
    [q[0], -q[1], -q[2], -q[3]]
}

/// Normalises `q`; `None` if its norm is zero or not finite (no direction to keep).
pub fn quat_normalize(q: &Quat) -> Option<Quat> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n.is_finite() && n > 0.0 {
        Some([q[0] / n, q[1] / n, q[2] / n, q[3] / n])
    } else {
        None
    }
}

/// Rotation by the rotation vector `theta_rad` (axis × angle).
pub fn quat_from_rotvec(theta_rad: &[f64; 3]) -> Quat {
    let angle = norm3(theta_rad);
    // Below ~1e-8 rad sin(a/2)/a = 1/2 to double precision; dividing by a tiny angle would lose
    // the axis to rounding.
    let half_sinc = if angle < 1e-8 {
        0.5
    } else {
        (0.5 * angle).sin() / angle
    };
    [
        (0.5 * angle).cos(),
        theta_rad[0] * half_sinc,
        theta_rad[1] * half_sinc,
        theta_rad[2] * half_sinc,
    ]
}

/// Rotation vector of `q` (the inverse of [`quat_from_rotvec`]), angle in [0, π].
pub fn quat_to_rotvec(q: &Quat) -> [f64; 3] {
    // q and -q are the same rotation: take the one with w ≥ 0 for the short way round.
    let s = if q[0] < 0.0 { -1.0 } else { 1.0 };
    let v = [s * q[1], s * q[2], s * q[3]];
    let vn = norm3(&v);
    let angle = 2.0 * vn.atan2(s * q[0]);
    if vn < 1e-12 {
        [2.0 * v[0], 2.0 * v[1], 2.0 * v[2]]
    } else {
        [v[0] * angle / vn, v[1] * angle / vn, v[2] * angle / vn]
    }
}

/// Angle of the rotation taking `a` to `b`, rad, in [0, π].
pub fn quat_angle_between(a: &Quat, b: &Quat) -> f64 {
    norm3(&quat_to_rotvec(&quat_mul(&quat_conj(a), b)))
}

/// [NTU]'s quaternion propagation over one step with constant body rate:
/// `q[k+1] = F[k] q[k]`, `F = cos(|θ|/2) I + sin(|θ|/2)/|θ| Θ̃`, `θ = Ω T`, which is the same as
/// `q ⊗ exp(θ/2)` with the body-frame increment on the right.
pub fn propagate(q: &Quat, omega_body_rad_s: &[f64; 3], dt_s: f64) -> Quat {
    let theta = [
        omega_body_rad_s[0] * dt_s,
        omega_body_rad_s[1] * dt_s,
        omega_body_rad_s[2] * dt_s,
    ];
    let p = quat_mul(q, &quat_from_rotvec(&theta));
    quat_normalize(&p).unwrap_or(*q)
}

/// Direction-cosine matrix `^W C_B` of `q` ([NTU]'s matrix), row-major: `v_w = C v_b`.
pub fn quat_to_dcm(q: &Quat) -> [[f64; 3]; 3] {
    let [w, x, y, z] = *q;
    [
        [
            w * w + x * x - y * y - z * z,
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            w * w - x * x + y * y - z * z,
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            w * w - x * x - y * y + z * z,
        ],
    ]
}

/// Unit quaternion of a rotation matrix (Shepperd's method: pick the largest diagonal term so
/// the square root never sees a near-zero argument).
pub fn dcm_to_quat(c: &[[f64; 3]; 3]) -> Quat {
    let tr = c[0][0] + c[1][1] + c[2][2];
    let q = if tr > c[0][0].max(c[1][1]).max(c[2][2]) {
        let s = 2.0 * (1.0 + tr).sqrt();
        [
            0.25 * s,
            (c[2][1] - c[1][2]) / s,
            (c[0][2] - c[2][0]) / s,
            (c[1][0] - c[0][1]) / s,
        ]
    } else if c[0][0] >= c[1][1] && c[0][0] >= c[2][2] {
        let s = 2.0 * (1.0 + c[0][0] - c[1][1] - c[2][2]).sqrt();
        [
            (c[2][1] - c[1][2]) / s,
            0.25 * s,
            (c[0][1] + c[1][0]) / s,
            (c[0][2] + c[2][0]) / s,
        ]
    } else if c[1][1] >= c[2][2] {
        let s = 2.0 * (1.0 + c[1][1] - c[0][0] - c[2][2]).sqrt();
        [
            (c[0][2] - c[2][0]) / s,
            (c[0][1] + c[1][0]) / s,
            0.25 * s,
            (c[1][2] + c[2][1]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 + c[2][2] - c[0][0] - c[1][1]).sqrt();
        [
            (c[1][0] - c[0][1]) / s,
            (c[0][2] + c[2][0]) / s,
            (c[1][2] + c[2][1]) / s,
            0.25 * s,
        ]
    };
    let q = quat_normalize(&q).unwrap_or(QUAT_IDENTITY);
    if q[0] < 0.0 {
        [-q[0], -q[1], -q[2], -q[3]]
    } else {
        q
    }
}

/// [NTU]'s TRIAD: attitude from two non-collinear vectors measured in the body frame, the
/// specific force (gravity reaction, points up at rest) and the magnetic field.
///
/// `z_B = f/|f|` (up), `y_B = z_B × N_B / |z_B × N_B|` (west), `x_B = y_B × z_B` (north); the
/// rows of the returned `^W C_B` are these world axes expressed in the body frame. Gravity is
/// the primary vector, so the magnetometer only sets heading and cannot tilt the result.
pub fn triad(
    specific_force_body: &[f64; 3],
    mag_body: &[f64; 3],
) -> Result<[[f64; 3]; 3], ModelError> {
    let f = Vector3::from(*specific_force_body);
    let m = Vector3::from(*mag_body);
    let fnorm = f.norm();
    if !fnorm.is_finite() || fnorm == 0.0 {
        return Err(ModelError::input(
            "triad",
            format!("specific force must be finite and non-zero (got {f:?})"),
        ));
    }
    let z = f / fnorm;
    let y = z.cross(&m);
    let ynorm = y.norm();
    let mnorm = m.norm();
    // |z × m̂| = sin(angle between gravity and field): below ~0.5° the heading is undefined.
    let sin_angle = ynorm / mnorm;
    if !mnorm.is_finite() || mnorm == 0.0 || !sin_angle.is_finite() || sin_angle <= 1e-2 {
        return Err(ModelError::input(
            "triad",
            "magnetic field is zero, non-finite or parallel to gravity: heading undefined",
        ));
    }
    let y = y / ynorm;
    let x = y.cross(&z);
    Ok([[x[0], x[1], x[2]], [y[0], y[1], y[2]], [z[0], z[1], z[2]]])
}

/// Tuning of [`OrientationKf`], every value a physical noise figure (see the field docs for
/// where each default comes from).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrientationKfConfig {
    /// Gyro angle random walk N, rad/s/√Hz. Default 2.2e-4: `steadytip allan` on the static
    /// MPU6050 log, x axis (the noisiest; y 1.6e-4, z 1.9e-4), a typical consumer MEMS gyro.
    pub gyro_arw_rad_s_sqrt_hz: f64,
    /// Gyro bias random walk (the Allan rate random walk K), rad/s/√s. Default 1e-5: K of the
    /// same log's x axis (9.6e-6; bias instability B = 7.8e-5 rad/s at τ ≈ 80 s).
    pub gyro_bias_rw_rad_s_sqrt_s: f64,
    /// Initial gyro bias uncertainty (1σ), rad/s. Default 0.05: an uncalibrated MEMS gyro (the
    /// MPU6050 log's x axis sits at 0.083 rad/s; its data sheet allows ±20 °/s).
    pub gyro_bias_init_rad_s: f64,
    /// Accelerometer white noise (1σ per sample), m/s². Default 0.05: the same log's Allan N
    /// (3.1e-3 … 4.9e-3 m/s²·√s) at ~100 Hz.
    pub accel_noise_mps2: f64,
    /// Specific force that is not gravity during hand-held motion (1σ), m/s²: the gravity
    /// model's error while the instrument moves (hand motion of a few cm at 1–2 Hz plus
    /// centripetal terms of wrist rotation). Default 1.0; the deviation of |f| from g is added
    /// on top sample by sample.
    pub accel_motion_mps2: f64,
    /// Distance from the IMU to the point the hand rotates about, m: rotation adds
    /// centripetal |ω|²r and tangential |ω̇|r to the specific force, which the tilt
    /// measurement's uncertainty then includes. Default 0.1 (IMU at the back end of a 180 mm
    /// instrument held at its middle, or a sensor board turned about the wrist).
    pub lever_arm_m: f64,
    /// Magnetometer white noise (1σ), in the magnetometer's units. Default 0.005 of a unit
    /// field (normalised data; HMC5883L ≈ 2 mG of ~500 mG).
    pub mag_noise: f64,
    /// Heading error of magnetic north from local disturbances (1σ), rad. Default 0.05
    /// (≈ 3°, indoors near furniture and instruments). A larger disturbance seen as a change
    /// of the field's magnitude from the one at start raises it sample by sample.
    pub mag_disturbance_rad: f64,
    /// Correlation time of that disturbance, s. It changes only as the instrument moves
    /// through the room, so successive samples are not independent: applied every sample it
    /// is weighted as white noise of variance σ²·τ/dt, which gives the same information per
    /// correlation time as one independent measurement. Default 30 s.
    pub mag_disturbance_corr_s: f64,
    /// A field whose size differs from the reference by more than this fraction is disturbed
    /// (a ferrous tool, a motor nearby): the magnetometer is dropped from TRIAD while it
    /// lasts and the heading coasts on the rate. Default 0.07: twice the largest deviation
    /// from the reference on a clean indoor recording ([RepoIMU], 3.5 %; none at all on the
    /// static [MPU6050] log).
    pub mag_gate_fraction: f64,
    /// A field whose dip below the horizon (seen with the filter's own attitude, not one
    /// accelerometer sample) differs from the reference by more than this is disturbed, rad.
    /// Default 0.07 (4°: twice [RepoIMU]'s largest, 2°). A disturbance at right angles to north in the horizontal plane
    /// changes neither size nor dip to first order and is seen by neither gate.
    pub mag_dip_gate_rad: f64,
    /// Time constant with which the size and dip references follow the field, s: long against
    /// a disturbance's passing (a tool carried by, seconds), short against a walk to another
    /// part of the room. Default 60.
    pub mag_reference_s: f64,
    /// Steps longer than this are flagged as a gap (the state coasts on the last rate), s.
    pub max_dt_s: f64,
    /// Accelerometer magnitudes outside `[1 − f, 1 + f]·g` carry no usable tilt (free fall,
    /// impact, saturation): the update is skipped. Default 0.5.
    pub accel_gate_fraction: f64,
}

impl Default for OrientationKfConfig {
    fn default() -> Self {
        Self {
            gyro_arw_rad_s_sqrt_hz: 2.2e-4,
            gyro_bias_rw_rad_s_sqrt_s: 1e-5,
            gyro_bias_init_rad_s: 0.05,
            accel_noise_mps2: 0.05,
            accel_motion_mps2: 1.0,
            lever_arm_m: 0.1,
            mag_noise: 0.005,
            mag_disturbance_rad: 0.05,
            mag_disturbance_corr_s: 30.0,
            mag_gate_fraction: 0.07,
            mag_dip_gate_rad: 0.07,
            mag_reference_s: 60.0,
            max_dt_s: 0.05,
            accel_gate_fraction: 0.5,
        }
    }
}

impl OrientationKfConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("orientation")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        use crate::error::path;
        positive(
            &path(s, "gyro_arw_rad_s_sqrt_hz"),
            self.gyro_arw_rad_s_sqrt_hz,
        )?;
        non_negative(
            &path(s, "gyro_bias_rw_rad_s_sqrt_s"),
            self.gyro_bias_rw_rad_s_sqrt_s,
        )?;
        positive(&path(s, "gyro_bias_init_rad_s"), self.gyro_bias_init_rad_s)?;
        positive(&path(s, "accel_noise_mps2"), self.accel_noise_mps2)?;
        non_negative(&path(s, "accel_motion_mps2"), self.accel_motion_mps2)?;
        non_negative(&path(s, "lever_arm_m"), self.lever_arm_m)?;
        positive(&path(s, "mag_noise"), self.mag_noise)?;
        non_negative(&path(s, "mag_disturbance_rad"), self.mag_disturbance_rad)?;
        non_negative(
            &path(s, "mag_disturbance_corr_s"),
            self.mag_disturbance_corr_s,
        )?;
        positive(&path(s, "mag_gate_fraction"), self.mag_gate_fraction)?;
        positive(&path(s, "mag_dip_gate_rad"), self.mag_dip_gate_rad)?;
        positive(&path(s, "mag_reference_s"), self.mag_reference_s)?;
        positive(&path(s, "max_dt_s"), self.max_dt_s)?;
        let f = self.accel_gate_fraction;
        if !(f.is_finite() && f > 0.0 && f < 1.0) {
            return Err(ModelError::invalid(
                path(s, "accel_gate_fraction"),
                format!("must be in (0, 1) (got {f})"),
            ));
        }
        Ok(())
    }
}

/// One IMU sample as the filter takes it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuSample {
    /// Sample time, s (any origin, must increase).
    pub t_s: f64,
    /// Body angular rate, rad/s.
    pub gyro_rad_s: [f64; 3],
    /// Specific force, body frame, m/s² (+g up at rest).
    pub accel_mps2: [f64; 3],
    /// Magnetic field, body frame, any unit (only its direction and relative size matter).
    /// All zeros or non-finite = no magnetometer for this sample.
    pub mag: [f64; 3],
}

/// [`OrientationOutput::flags`] bits: why this sample was not used as measured.
pub mod orientation_flags {
    /// No valid gravity yet: the attitude is the identity and meaningless.
    pub const UNINITIALISED: u32 = 1 << 0;
    /// Gyro non-finite: propagated with the last valid rate.
    pub const GYRO_INVALID: u32 = 1 << 1;
    /// Accelerometer non-finite or outside the magnitude gate: no tilt update.
    pub const ACCEL_REJECTED: u32 = 1 << 2;
    /// Magnetometer missing, non-finite or parallel to gravity: no heading update.
    pub const MAG_REJECTED: u32 = 1 << 3;
    /// Step longer than `max_dt_s`: coasted across it on the last valid rate.
    pub const TIME_GAP: u32 = 1 << 4;
    /// Time stamp non-finite or not increasing: not propagated.
    pub const TIME_INVALID: u32 = 1 << 5;
    /// Field size or dip outside the gates about the reference: no heading update.
    pub const MAG_DISTURBED: u32 = 1 << 6;
}

/// What [`OrientationKf::step`] returns for each sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientationOutput {
    pub t_s: f64,
    /// Attitude body → world (North-West-Up, magnetic north).
    pub q: Quat,
    /// Estimated gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// 1σ attitude uncertainty about the body axes, rad.
    pub attitude_sigma_rad: [f64; 3],
    /// [`orientation_flags`] bits; 0 = every input used.
    pub flags: u32,
}

/// [NTU]'s quaternion Kalman filter: gyro rate drives the quaternion (source 1, high
/// resolution, drifting), the TRIAD attitude from gravity and magnetic north corrects it
/// (source 2, noisy, non-drifting).
///
/// Formulated as a multiplicative (error-state) filter so the quaternion stays unit and the
/// covariance stays 6 × 6: state = small attitude error about the body axes (3) + gyro bias (3).
/// The TRIAD residual, the rotation vector of `q̂* ⊗ q_triad`, is the measurement; its
/// covariance is built in the world frame, where its structure is known (tilt from the
/// accelerometer, heading from the magnetometer), and rotated into the body frame.
#[derive(Debug, Clone, PartialEq)]
pub struct OrientationKf {
    cfg: OrientationKfConfig,
    q: Quat,
    bias_rad_s: Vector3<f64>,
    p: Matrix6<f64>,
    last_t_s: Option<f64>,
    last_gyro_rad_s: [f64; 3],
    /// The valid gyro sample before `last_gyro_rad_s` (None until there are two, and after a
    /// bad one), for the angular acceleration.
    prev_gyro_rad_s: Option<[f64; 3]>,
    /// The undisturbed field's size and dip (0 = no field seen yet): a field of another size
    /// or dip is disturbed.
    mag_ref: f64,
    dip_ref_rad: f64,
    /// The first field's size: the soft weighting of a smaller disturbance measures from it,
    /// the field the heading started on (on [RepoIMU], measured from the following reference
    /// instead: 1.23° RMS instead of 1.13°).
    mag_start: f64,
    /// Field samples in the references so far: their mean until that spans the time constant.
    mag_ref_samples: f64,
    /// Length of the last valid step, s: the magnetometer's correlated-disturbance weighting
    /// depends on how many samples share one correlation time.
    dt_s: f64,
    initialised: bool,
}

impl OrientationKf {
    pub fn new(cfg: &OrientationKfConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        Ok(Self {
            cfg: cfg.clone(),
            q: QUAT_IDENTITY,
            bias_rad_s: Vector3::zeros(),
            p: Matrix6::identity(),
            last_t_s: None,
            last_gyro_rad_s: [0.0; 3],
            prev_gyro_rad_s: None,
            mag_ref: 0.0,
            dip_ref_rad: 0.0,
            mag_start: 0.0,
            mag_ref_samples: 0.0,
            dt_s: 0.01,
            initialised: false,
        })
    }

    pub fn quat(&self) -> Quat {
        self.q
    }

    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Processes one sample: propagate to `s.t_s` with the gyro, then correct with TRIAD.
    pub fn step(&mut self, s: &ImuSample) -> OrientationOutput {
        let mut flags = 0;
        let gyro_ok = s.gyro_rad_s.iter().all(|v| v.is_finite());
        if gyro_ok {
            self.prev_gyro_rad_s = self.initialised.then_some(self.last_gyro_rad_s);
            self.last_gyro_rad_s = s.gyro_rad_s;
        } else {
            self.prev_gyro_rad_s = None;
            flags |= orientation_flags::GYRO_INVALID;
        }
        let g = STANDARD_GRAVITY_MPS2;
        let fnorm = norm3(&s.accel_mps2);
        let accel_ok = fnorm.is_finite() && (fnorm - g).abs() <= self.cfg.accel_gate_fraction * g;
        if !accel_ok {
            flags |= orientation_flags::ACCEL_REJECTED;
        }
        let mut mag_triad = if accel_ok {
            triad(&s.accel_mps2, &s.mag).ok()
        } else {
            None
        };
        if mag_triad.is_none() {
            flags |= orientation_flags::MAG_REJECTED;
        } else if self.initialised && self.mag_disturbed(&s.mag) {
            mag_triad = None;
            flags |= orientation_flags::MAG_DISTURBED;
        }

        if !self.initialised {
            if let Some(c) = mag_triad {
                self.initialise(s, &c, true);
            } else if accel_ok {
                // No field: tilt from gravity now, heading arbitrary (body x, or y if x is
                // near vertical) and marked unknown until the field arrives.
                let f = s.accel_mps2;
                let x_dot = (f[0] / fnorm).abs();
                let helper = if x_dot < 0.9 {
                    [1.0, 0.0, 0.0]
                } else {
                    [0.0, 1.0, 0.0]
                };
                if let Ok(c) = triad(&f, &helper) {
                    self.initialise(s, &c, false);
                }
            }
        } else {
            flags |= self.predict(s.t_s);
            if accel_ok {
                self.correct(s, mag_triad.as_ref());
            }
        }
        if !self.initialised {
            flags |= orientation_flags::UNINITIALISED;
        }
        if s.t_s.is_finite() && self.last_t_s.is_none_or(|t| s.t_s > t) {
            self.last_t_s = Some(s.t_s);
        }
        OrientationOutput {
            t_s: s.t_s,
            q: self.q,
            gyro_bias_rad_s: [self.bias_rad_s[0], self.bias_rad_s[1], self.bias_rad_s[2]],
            attitude_sigma_rad: [
                self.p[(0, 0)].max(0.0).sqrt(),
                self.p[(1, 1)].max(0.0).sqrt(),
                self.p[(2, 2)].max(0.0).sqrt(),
            ],
            flags,
        }
    }

    fn initialise(&mut self, s: &ImuSample, c: &[[f64; 3]; 3], heading_known: bool) {
        self.q = dcm_to_quat(c);
        self.mag_ref = 0.0;
        self.mag_ref_samples = 0.0;
        if heading_known {
            self.mag_disturbed(&s.mag);
        }
        // One TRIAD is good to a few degrees (accelerometer noise, field disturbance): start
        // at 0.1 rad (6°) about every axis, and let the first samples average it down. An
        // unknown heading gets π about world z, so the first field measurement sets it.
        let heading_var = if heading_known {
            0.1f64.powi(2)
        } else {
            std::f64::consts::PI.powi(2)
        };
        let r_w = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, heading_var));
        let mut p = Matrix6::zeros();
        p.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.body_from_world_cov(&r_w));
        let b0 = self.cfg.gyro_bias_init_rad_s.powi(2);
        for i in 3..6 {
            p[(i, i)] = b0;
        }
        self.p = p;
        self.initialised = true;
    }

    /// Propagation from the last time stamp to `t_s`; returns the flags it raised.
    fn predict(&mut self, t_s: f64) -> u32 {
        let Some(t0) = self.last_t_s else {
            return 0;
        };
        let dt = t_s - t0;
        if !(dt.is_finite() && dt > 0.0) {
            return orientation_flags::TIME_INVALID;
        }
        let mut flags = 0;
        if dt > self.cfg.max_dt_s {
            flags |= orientation_flags::TIME_GAP;
        } else {
            self.dt_s = dt;
        }
        // The sample's rate describes the interval that ends at its stamp (what an IMU with an
        // internal low-pass reports); on a gap or a bad gyro this is the last valid rate.
        let w = Vector3::from(self.last_gyro_rad_s) - self.bias_rad_s;
        self.q = propagate(&self.q, &[w[0], w[1], w[2]], dt);
        // Error-state transition: δθ' = exp(-[ω]dt) δθ − dt·δb.
        let rot = rotation_matrix(&[-w[0] * dt, -w[1] * dt, -w[2] * dt]);
        let mut f = Matrix6::identity();
        f.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        f.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-Matrix3::identity() * dt));
        let qa = self.cfg.gyro_arw_rad_s_sqrt_hz.powi(2) * dt;
        let qb = self.cfg.gyro_bias_rw_rad_s_sqrt_s.powi(2) * dt;
        let mut qd = Matrix6::zeros();
        for i in 0..3 {
            qd[(i, i)] = qa;
            qd[(i + 3, i + 3)] = qb;
        }
        self.p = f * self.p * f.transpose() + qd;
        flags
    }

    /// Whether the field `mag` (finite, not parallel to gravity) is outside the size and dip
    /// gates about the reference, which it then updates. The first field seen starts the
    /// references; they are the mean of the fields seen until that spans `mag_reference_s`,
    /// then follow with that time constant. They follow every field, disturbed or not: a pass
    /// of a few seconds moves them little, and a wrong start or a new room cannot lock the
    /// magnetometer out for good.
    fn mag_disturbed(&mut self, mag: &[f64; 3]) -> bool {
        let m = Vector3::from(*mag);
        let n = m.norm();
        // World up in the body frame: the last row of ^W C_B.
        let up = Vector3::from(quat_to_dcm(&self.q)[2]);
        let dip = (m.dot(&up) / n).clamp(-1.0, 1.0).asin();
        let disturbed = self.mag_ref > 0.0
            && ((n / self.mag_ref - 1.0).abs() > self.cfg.mag_gate_fraction
                || (dip - self.dip_ref_rad).abs() > self.cfg.mag_dip_gate_rad);
        self.mag_ref_samples += 1.0;
        let span = (self.cfg.mag_reference_s / self.dt_s.max(1e-6)).max(1.0);
        let w = 1.0 / self.mag_ref_samples.min(span);
        if self.mag_ref == 0.0 {
            (self.mag_ref, self.dip_ref_rad, self.mag_start) = (n, dip, n);
        } else {
            self.mag_ref += w * (n - self.mag_ref);
            self.dip_ref_rad += w * (dip - self.dip_ref_rad);
        }
        disturbed
    }

    /// Measurement covariance of the TRIAD attitude about the world axes (x, y tilt; z heading).
    fn world_meas_cov(&self, s: &ImuSample, dt_s: f64) -> Matrix3<f64> {
        let g = STANDARD_GRAVITY_MPS2;
        let fnorm = norm3(&s.accel_mps2);
        // The gravity model is wrong by the motion's own specific force; |f| − g is its part
        // along gravity, seen sample by sample.
        // Rotation about a point a lever arm r away adds centripetal |ω|²r and tangential |ω̇|r
        // ([NTU]: "rotation-induced accelerations"); ω̇ from the last two gyro samples.
        let w = Vector3::from(self.last_gyro_rad_s) - self.bias_rad_s;
        let w_dot = self.prev_gyro_rad_s.map_or(0.0, |p| {
            (Vector3::from(self.last_gyro_rad_s) - Vector3::from(p)).norm() / dt_s.max(1e-6)
        });
        let rotation_induced = self.cfg.lever_arm_m * (w.norm_squared() + w_dot);
        let tilt = (self.cfg.accel_noise_mps2
            + self.cfg.accel_motion_mps2
            + (fnorm - g).abs()
            + rotation_induced)
            / g;
        let m = Vector3::from(s.mag);
        let up = Vector3::from(s.accel_mps2) / fnorm;
        let m_h = (m - up * m.dot(&up)).norm();
        let heading = if m_h.is_finite() && m_h > 0.0 {
            let white = self.cfg.mag_noise / m_h;
            // A disturbing field changes the magnitude as well as the direction: a change of
            // |Δ| from the reference can turn the horizontal component by up to |Δ|/|m_h| rad,
            // so that bounds the disturbance from below. It is as correlated as the nominal one.
            let seen = (m.norm() - self.mag_start).abs() / m_h;
            let dist = self.cfg.mag_disturbance_rad.max(seen);
            let corr = dist * dist * self.cfg.mag_disturbance_corr_s / dt_s.max(1e-6);
            white * white + corr
        } else {
            1e6
        };
        // TRIAD's heading also rotates with its own tilt error.
        Matrix3::from_diagonal(&Vector3::new(
            tilt * tilt,
            tilt * tilt,
            heading + tilt * tilt,
        ))
    }

    /// A world-frame attitude covariance seen about the body axes: δθ_b = Cᵀ δθ_w, so
    /// Σ_b = Cᵀ Σ_w C with C = ^W C_B.
    fn body_from_world_cov(&self, r_world: &Matrix3<f64>) -> Matrix3<f64> {
        let c = dcm_matrix(&self.q);
        c.transpose() * r_world * c
    }

    fn correct(&mut self, s: &ImuSample, mag_triad: Option<&[[f64; 3]; 3]>) {
        // Without a usable field the second TRIAD vector is the predicted north, so the
        // measurement carries tilt only and its heading part is given no weight.
        let (c, heading_known) = match mag_triad {
            Some(c) => (*c, true),
            None => {
                let dcm = quat_to_dcm(&self.q);
                // Predicted north in the body frame = first row of ^W C_B.
                let north_b = dcm[0];
                match triad(&s.accel_mps2, &north_b) {
                    Ok(c) => (c, false),
                    Err(_) => return,
                }
            }
        };
        let mut r_w = self.world_meas_cov(s, self.dt_s);
        if !heading_known {
            r_w[(2, 2)] = 1e6;
        }
        let q_meas = dcm_to_quat(&c);
        let dq = quat_mul(&quat_conj(&self.q), &q_meas);
        let r = Vector3::from(quat_to_rotvec(&dq));
        let rb = self.body_from_world_cov(&r_w);
        let p_aa = self.p.fixed_view::<3, 3>(0, 0).into_owned();
        let s_mat = p_aa + rb;
        let Some(s_inv) = s_mat.try_inverse() else {
            return;
        };
        let p_xa: SMatrix<f64, 6, 3> = self.p.fixed_view::<6, 3>(0, 0).into_owned();
        let k = p_xa * s_inv;
        let x = k * r;
        if !x.iter().all(|v| v.is_finite()) {
            return;
        }
        self.q = quat_normalize(&quat_mul(&self.q, &quat_from_rotvec(&[x[0], x[1], x[2]])))
            .unwrap_or(self.q);
        self.bias_rad_s += Vector3::new(x[3], x[4], x[5]);
        // Joseph form: stays symmetric positive semi-definite under rounding.
        let mut h = SMatrix::<f64, 3, 6>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        let ikh = Matrix6::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * rb * k.transpose();
        self.p = (p + p.transpose()) * 0.5;
    }
}

fn norm3(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// `^W C_B` of `q` as a nalgebra matrix.
fn dcm_matrix(q: &Quat) -> Matrix3<f64> {
    let c = quat_to_dcm(q);
    Matrix3::new(
        c[0][0], c[0][1], c[0][2], c[1][0], c[1][1], c[1][2], c[2][0], c[2][1], c[2][2],
    )
}

/// Rotation matrix of the rotation vector `theta_rad` (nalgebra, `v' = R v`).
fn rotation_matrix(theta_rad: &[f64; 3]) -> Matrix3<f64> {
    dcm_matrix(&quat_from_rotvec(theta_rad))
}
