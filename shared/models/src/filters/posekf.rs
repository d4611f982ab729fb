//! [Micron], section III-A: the 15-state pose Kalman filter of the optical tracker, one for the
//! tip and one for the handle (eqs. 10–13).
//!
//! State `x = [P_x, P_y, P_z, Θ_x, Θ_y, Θ_z]` with `P = [p, ṗ, p̈]` per position axis (constant
//! acceleration, eq. 10) and `Θ = [θ, θ̇]` per Euler angle (constant angular velocity, eq. 11),
//! transition block-diagonal (eq. 12), measurement `z = [p_x, p_y, p_z, θ_x, θ_y, θ_z]`, input
//! `x_k = A x_{k−1} + B R u_k` (eq. 13): the actuators sit in the handle frame, so their input
//! is rotated into the world frame by the current handle orientation estimate.
//!
//! **Why six small filters are the 15-state filter, exactly.** A is block-diagonal, H picks one
//! state of each block, and [Micron]'s R and Q are diagonal (`R = diag(r)`, `Q = 10⁻¹·I`). Then
//! a block-diagonal prior covariance stays block-diagonal through prediction (`A P Aᵀ + Q`) and
//! through the update (`S = H P Hᵀ + R` is diagonal, so `K = P Hᵀ S⁻¹` has one non-zero row
//! block per column, and `(I − K H) P` keeps the blocks apart): the 15×15 recursion is six
//! independent 3×3 / 2×2 recursions, bit-for-bit the same algebra with the zeros left out. The
//! test `per_axis_split_equals_full_15_state_form` runs both side by side. A missing
//! measurement component is a removed row of H, which in the split form is one axis coasting.
//!
//! **Euler angles.** As in [Micron], world-frame angles `R = Rz(θ_z)·Ry(θ_y)·Rx(θ_x)`
//! (nalgebra's roll–pitch–yaw). The innovation is wrapped to (−π, π] and the angle state kept
//! there, so a measurement crossing ±π is a small step, not a 2π one. The representation is
//! singular at θ_y = ±90°; [Micron] accepts that because the instrument only tilts 10–20°
//! during an operation.
//!
//! Units: positions m, angles rad; the process variances are per step, so they are tied to
//! the sample period the filter is built with.

use crate::error::{path, ModelError};
use crate::kinematics::manipulator::Manipulator;
use nalgebra::{Matrix2, Matrix3, RowVector2, RowVector3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Noise model of one 15-state filter (`[estimation.pose_kf]`).
///
/// [Micron] sets `Q = 10⁻¹·I₁₅` and `R = diag(10⁻³, 10⁻³, 10⁻², 10⁻³, 10⁻³, 10⁻²)` (OCR of
/// "[103,10% 102,103,103 10?]": the third and sixth exponents are not legible with certainty)
/// in the units of its tracker output, which the paper does not state (ASAP reports mm).
/// Read in mm and rad, the position entries make `Q_pp / R = 100`: the position gain is ≈ 1
/// and the filter passes the tracker noise through untouched. So the defaults keep
/// [Micron]'s *structure* (diagonal Q and R) and take the values from this instrument: R from the
/// tracker's noise, Q from the diagonal of the white-jerk (position) and white-angular-
/// acceleration (orientation) models at 2 kHz. [`PoseKfConfig::seed_literal`] is
/// [Micron]'s numbers in mm/rad, for comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseKfConfig {
    /// Position measurement variance per axis, m² (the tracker's 10 µm RMS).
    pub pos_meas_var_m2: f64,
    /// Euler-angle measurement variance per axis, rad² (the tracker's 10 µrad RMS).
    pub rot_meas_var_rad2: f64,
    /// Diagonal of Q for `[p, ṗ, p̈]` per step: m², (m/s)², (m/s²)². Default: the diagonal
    /// of the white-jerk Q with spectral density 1 m²/s⁵ at 2 kHz (`S·dt⁵/20, S·dt³/3, S·dt`),
    /// the existing tracker filter's tuning.
    pub pos_process_var: [f64; 3],
    /// Diagonal of Q for `[θ, θ̇]` per step: rad², (rad/s)². Default: the diagonal of the
    /// white-angular-acceleration Q (`S·dt³/3, S·dt`) with S = 10⁻² rad²/s³ at 2 kHz (the
    /// best of a decade sweep 10⁻⁴…1 on the simulator's hold scenario, README).
    pub rot_process_var: [f64; 2],
}

impl Default for PoseKfConfig {
    fn default() -> Self {
        // S_jerk = 1 m²/s⁵ and S_α = 10⁻² rad²/s³ at dt = 0.5 ms: `S·dt⁵/20 = 1.5625e-18`,
        // `S·dt³/3 = 4.1667e-11`, `S·dt = 5e-4`; angles `4.1667e-13`, `5e-6`. Written to
        // three digits (≤ 0.1 % off) so that the config survives a text round trip exactly.
        Self {
            pos_meas_var_m2: 1e-10,
            rot_meas_var_rad2: 1e-10,
            pos_process_var: [1.56e-18, 4.17e-11, 5e-4],
            rot_process_var: [4.17e-13, 5e-6],
        }
    }
}

impl PoseKfConfig {
    /// [Micron]'s Q = 10⁻¹·I and R = 10⁻³ (positions, read in mm², and angles, read in rad²)
    /// converted to m and rad. The legible exponents are used for all axes: 10⁻³.
    pub fn seed_literal() -> Self {
        let mm2 = 1e-6;
        Self {
            pos_meas_var_m2: 1e-3 * mm2,
            rot_meas_var_rad2: 1e-3,
            pos_process_var: [0.1 * mm2; 3],
            rot_process_var: [0.1; 2],
        }
    }

    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        let pos = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ModelError::invalid(
                    path(s, f),
                    format!("must be finite and > 0 (got {v})"),
                ))
            }
        };
        pos("pos_meas_var_m2", self.pos_meas_var_m2)?;
        pos("rot_meas_var_rad2", self.rot_meas_var_rad2)?;
        // Q may have zero entries (a pure white-acceleration-increment model), but must drive
        // the highest derivative, or the filter would stop listening after convergence.
        for (i, v) in self.pos_process_var.iter().enumerate() {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(ModelError::invalid(
                    path(s, &format!("pos_process_var[{i}]")),
                    format!("must be finite and >= 0 (got {v})"),
                ));
            }
        }
        for (i, v) in self.rot_process_var.iter().enumerate() {
            if !(v.is_finite() && *v >= 0.0) {
                return Err(ModelError::invalid(
                    path(s, &format!("rot_process_var[{i}]")),
                    format!("must be finite and >= 0 (got {v})"),
                ));
            }
        }
        pos("pos_process_var[2]", self.pos_process_var[2])?;
        pos("rot_process_var[1]", self.rot_process_var[1])?;
        Ok(())
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    // rem_euclid is exact (fmod), so even an absurd angle lands in range.
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    // That is [−π, π); (−π, π] wants π for −π.
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// One linear Kalman filter on one axis: N = 3 (constant acceleration) or 2 (constant
/// velocity), position/angle measured.
macro_rules! axis_filter {
    ($name:ident, $mat:ty, $vec:ty, $row:ty, $n:expr) => {
        #[derive(Debug, Clone, PartialEq)]
        struct $name {
            a: $mat,
            q: $mat,
            r: f64,
            p0: $mat,
            x: $vec,
            p: $mat,
            initialized: bool,
            /// Angle axis: innovation and state wrapped to (−π, π].
            angle: bool,
        }

        impl $name {
            fn new(a: $mat, q: $mat, r: f64, angle: bool) -> Option<Self> {
                let mut f = Self {
                    a,
                    q,
                    r,
                    p0: <$mat>::zeros(),
                    x: <$vec>::zeros(),
                    p: <$mat>::zeros(),
                    initialized: false,
                    angle,
                };
                f.p0 = f.steady_state()?;
                f.p = f.p0;
                Some(f)
            }

            fn h() -> $row {
                let mut h = <$row>::zeros();
                h[0] = 1.0;
                h
            }

            fn posterior(prior: &$mat, r: f64) -> ($vec, $mat) {
                let k: $vec = prior.column(0) / (prior[(0, 0)] + r);
                let ikh = <$mat>::identity() - k * Self::h();
                // Joseph form: symmetric positive definite whatever the rounding.
                let p = ikh * prior * ikh.transpose() + k * k.transpose() * r;
                (k, 0.5 * (p + p.transpose()))
            }

            /// The Riccati fixed point (posterior covariance): the filter starts converged.
            fn steady_state(&self) -> Option<$mat> {
                let mut p = <$mat>::identity() * self.r;
                for _ in 0..1_000_000 {
                    let prior = self.a * p * self.a.transpose() + self.q;
                    let (_, next) = Self::posterior(&prior, self.r);
                    if !next.iter().all(|v| v.is_finite()) {
                        return None;
                    }
                    let done = (next - p)
                        .iter()
                        .zip(next.iter())
                        .all(|(d, v)| d.abs() <= 1e-13 * v.abs() + f64::MIN_POSITIVE);
                    p = next;
                    if done {
                        return Some(p);
                    }
                }
                Some(p)
            }

            fn predict(&mut self, u: f64) {
                if !self.initialized {
                    return;
                }
                let mut x = self.a * self.x;
                x[0] += if u.is_finite() { u } else { 0.0 };
                if self.angle {
                    x[0] = wrap_pi(x[0]);
                }
                let p = self.a * self.p * self.a.transpose() + self.q;
                // Only absurd magnitudes overflow; keep the last finite state then.
                if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
                    self.x = x;
                    self.p = p;
                }
            }

            fn update(&mut self, z: f64) {
                if !z.is_finite() {
                    return;
                }
                if !self.initialized {
                    self.x = <$vec>::zeros();
                    self.x[0] = if self.angle { wrap_pi(z) } else { z };
                    self.p = self.p0;
                    self.initialized = true;
                    return;
                }
                let mut e = z - self.x[0];
                if self.angle {
                    e = wrap_pi(e);
                }
                let (k, p) = Self::posterior(&self.p, self.r);
                let mut x = self.x + k * e;
                if self.angle {
                    x[0] = wrap_pi(x[0]);
                }
                if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
                    self.x = x;
                    self.p = p;
                } else {
                    // A measurement this far from the state is a restart, not an update.
                    self.x = <$vec>::zeros();
                    self.x[0] = if self.angle { wrap_pi(z) } else { z };
                    self.p = self.p0;
                }
            }
        }
    };
}

axis_filter!(CaAxis, Matrix3<f64>, Vector3<f64>, RowVector3<f64>, 3);
axis_filter!(CvAxis, Matrix2<f64>, Vector2<f64>, RowVector2<f64>, 2);

/// The 15-state pose filter, stored as its three constant-acceleration position blocks and
/// three constant-angular-velocity Euler-angle blocks (exactly equivalent, see the module
/// doc). Call [`predict`](Self::predict) then [`update`](Self::update) once per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseKf {
    dt_s: f64,
    pos: [CaAxis; 3],
    rot: [CvAxis; 3],
}

impl PoseKf {
    /// `dt_s`: sample period; `section`: config path for error messages.
    pub fn new(dt_s: f64, cfg: &PoseKfConfig, section: &str) -> Result<Self, ModelError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(ModelError::invalid(
                path(section, "dt_s"),
                format!("must be finite and > 0 (got {dt_s})"),
            ));
        }
        cfg.validate_in(section)?;
        let a3 = Matrix3::new(1.0, dt_s, 0.5 * dt_s * dt_s, 0.0, 1.0, dt_s, 0.0, 0.0, 1.0);
        let q3 = Matrix3::from_diagonal(&Vector3::from(cfg.pos_process_var));
        let a2 = Matrix2::new(1.0, dt_s, 0.0, 1.0);
        let q2 = Matrix2::from_diagonal(&Vector2::from(cfg.rot_process_var));
        let no_fix = |f: &str| {
            ModelError::invalid(
                path(section, f),
                "the Kalman filter does not converge with these variances",
            )
        };
        let ca = CaAxis::new(a3, q3, cfg.pos_meas_var_m2, false)
            .ok_or_else(|| no_fix("pos_process_var"))?;
        let cv = CvAxis::new(a2, q2, cfg.rot_meas_var_rad2, true)
            .ok_or_else(|| no_fix("rot_process_var"))?;
        Ok(Self {
            dt_s,
            pos: [ca.clone(), ca.clone(), ca],
            rot: [cv.clone(), cv.clone(), cv],
        })
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Time update with the world-frame position input `u_world_m` (`B·R·u` of eq. 13, already
    /// multiplied out: see [`actuator_input_world`]); zeros for the handle. A non-finite
    /// component is taken as no input. Axes not yet measured stay put.
    pub fn predict(&mut self, u_world_m: &[f64; 3]) {
        for i in 0..3 {
            self.pos[i].predict(u_world_m[i]);
            self.rot[i].predict(0.0);
        }
    }

    /// Measurement update with `z = [p_x, p_y, p_z, θ_x, θ_y, θ_z]` (m, rad). With `valid`
    /// false (tracker lost) nothing is used and the filter coasts on its prediction; a
    /// non-finite component is a missing one (that axis coasts). The first finite value of
    /// each axis initialises it (derivatives zero, covariance at its steady state).
    pub fn update(&mut self, z: &[f64; 6], valid: bool) {
        if !valid {
            return;
        }
        for i in 0..3 {
            self.pos[i].update(z[i]);
            self.rot[i].update(z[3 + i]);
        }
    }

    /// Whether every axis has seen a measurement.
    pub fn is_initialized(&self) -> bool {
        self.pos.iter().all(|f| f.initialized) && self.rot.iter().all(|f| f.initialized)
    }

    pub fn position_m(&self) -> [f64; 3] {
        self.pos.each_ref().map(|f| f.x[0])
    }
    pub fn velocity_mps(&self) -> [f64; 3] {
        self.pos.each_ref().map(|f| f.x[1])
    }
    pub fn acceleration_mps2(&self) -> [f64; 3] {
        self.pos.each_ref().map(|f| f.x[2])
    }
    /// World-frame Euler angles `[θ_x, θ_y, θ_z]` (roll, pitch, yaw), rad.
    pub fn euler_rad(&self) -> [f64; 3] {
        self.rot.each_ref().map(|f| f.x[0])
    }
    /// Euler-angle rates, rad/s.
    pub fn euler_rate_rad_s(&self) -> [f64; 3] {
        self.rot.each_ref().map(|f| f.x[1])
    }
    /// The orientation estimate, world-from-body.
    pub fn orientation(&self) -> UnitQuaternion<f64> {
        let [r, p, y] = self.euler_rad();
        UnitQuaternion::from_euler_angles(r, p, y)
    }
    /// Body angular rate from the Euler rates (ZYX kinematics: ω_b = E(φ, θ)·[φ̇, θ̇, ψ̇]).
    pub fn body_rate_rad_s(&self) -> [f64; 3] {
        let [phi, theta, _] = self.euler_rad();
        let [dphi, dtheta, dpsi] = self.euler_rate_rad_s();
        let (sp, cp) = phi.sin_cos();
        let (st, ct) = theta.sin_cos();
        [
            dphi - dpsi * st,
            dtheta * cp + dpsi * sp * ct,
            -dtheta * sp + dpsi * cp * ct,
        ]
    }
    /// Position, velocity and acceleration of the body point at `offset_body_m` from the
    /// filtered position (world frame): `p + R·r`, `v + ω×(R·r)`, `a + ω×(ω×(R·r))`. The
    /// constant-angular-velocity model has no angular acceleration, hence no `α×r` term.
    pub fn point_motion(&self, offset_body_m: &Vector3<f64>) -> [[f64; 3]; 3] {
        let q = self.orientation();
        let w = q * Vector3::from(self.body_rate_rad_s());
        let r = q * offset_body_m;
        let p = Vector3::from(self.position_m()) + r;
        let v = Vector3::from(self.velocity_mps()) + w.cross(&r);
        let a = Vector3::from(self.acceleration_mps2()) + w.cross(&w.cross(&r));
        [p.into(), v.into(), a.into()]
    }

    /// Steady-state posterior covariance of the position block `[p, ṗ, p̈]` of one axis.
    pub fn steady_pos_covariance(&self) -> Matrix3<f64> {
        self.pos[0].p0
    }
    /// Steady-state posterior covariance of one Euler-angle block `[θ, θ̇]`.
    pub fn steady_rot_covariance(&self) -> Matrix2<f64> {
        self.rot[0].p0
    }
}

/// The measurement vector of a tracker pose: position and the world-frame Euler angles of
/// `q` (world-from-body). A non-finite pose gives non-finite entries (missing).
pub fn measurement(pos_m: &[f64; 3], q: &UnitQuaternion<f64>) -> [f64; 6] {
    let (r, p, y) = q.euler_angles();
    [pos_m[0], pos_m[1], pos_m[2], r, p, y]
}

/// B of eq. 13: the manipulator's tip-displacement Jacobian at neutral, body frame
/// (∂ tip / ∂ stack extension), by central differences of the forward kinematics. The step
/// (1 nm of a 12.5 µm stroke) keeps the truncation error (∝ step², the mechanism's curvature
/// being ~1/r) far below rounding.
pub fn input_matrix(m: &Manipulator) -> Matrix3<f64> {
    let h = 1e-9;
    let mut b = Matrix3::zeros();
    for j in 0..3 {
        let mut e = [0.0; 3];
        e[j] = h;
        let plus = m.forward(&e);
        e[j] = -h;
        let minus = m.forward(&e);
        for i in 0..3 {
            b[(i, j)] = (plus[i] - minus[i]) / (2.0 * h);
        }
    }
    b
}

/// `B·R·u` of eq. 13: the stack-extension increment `d_ext_m` (body frame, m) through B into
/// a body-frame tip displacement, rotated into the world by the handle orientation estimate.
pub fn actuator_input_world(
    b: &Matrix3<f64>,
    handle: &UnitQuaternion<f64>,
    d_ext_m: &[f64; 3],
) -> [f64; 3] {
    let v = handle * (b * Vector3::from(*d_ext_m));
    [v.x, v.y, v.z]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Noise;
    use nalgebra::{SMatrix, SVector};

    const DT: f64 = 1.0 / 2000.0;

    fn kf() -> PoseKf {
        PoseKf::new(DT, &PoseKfConfig::default(), "t").unwrap()
    }

    /// Steady-state error covariance when the truth has no process noise (a trajectory inside
    /// the model): `Σ = F Σ Fᵀ + K R Kᵀ`, `F = (I − K H) A` — the error is driven by the
    /// measurement noise alone. Derived from R and Q through the steady gain K.
    fn measurement_driven_cov<const N: usize>(
        a: SMatrix<f64, N, N>,
        q: SMatrix<f64, N, N>,
        r: f64,
    ) -> SMatrix<f64, N, N> {
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[0] = 1.0;
        let mut p = SMatrix::<f64, N, N>::identity() * r;
        for _ in 0..200_000 {
            let prior = a * p * a.transpose() + q;
            let k = prior.column(0) / (prior[(0, 0)] + r);
            p = (SMatrix::<f64, N, N>::identity() - k * h) * prior;
        }
        let prior = a * p * a.transpose() + q;
        let k: SVector<f64, N> = prior.column(0) / (prior[(0, 0)] + r);
        let f = (SMatrix::<f64, N, N>::identity() - k * h) * a;
        let mut s = SMatrix::<f64, N, N>::zeros();
        for _ in 0..200_000 {
            s = f * s * f.transpose() + k * k.transpose() * r;
        }
        s
    }

    #[test]
    fn converges_on_constant_acceleration_within_steady_state_error() {
        let cfg = PoseKfConfig::default();
        let mut f = kf();
        let mut n = Noise::new(5);
        let (sp, sr) = (cfg.pos_meas_var_m2.sqrt(), cfg.rot_meas_var_rad2.sqrt());
        // Inside both models: constant acceleration per axis, constant Euler rates.
        let (p0, v0, a0) = ([0.1, -0.2, 0.3], [2e-3, -1e-3, 5e-4], [0.05, -0.02, 0.01]);
        let (th0, w0) = ([0.2, -0.15, 3.0], [0.05, -0.03, 0.5]);
        let (warm, count) = (4000, 40_000);
        let (mut e2, mut ev, mut ea, mut eth, mut ew) =
            ([0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3], [0.0; 3]);
        for k in 0..warm + count {
            let t = k as f64 * DT;
            let p: [f64; 3] = std::array::from_fn(|i| p0[i] + v0[i] * t + 0.5 * a0[i] * t * t);
            let th: [f64; 3] = std::array::from_fn(|i| th0[i] + w0[i] * t);
            let z = [
                p[0] + sp * n.gauss(),
                p[1] + sp * n.gauss(),
                p[2] + sp * n.gauss(),
                wrap_pi(th[0] + sr * n.gauss()),
                wrap_pi(th[1] + sr * n.gauss()),
                wrap_pi(th[2] + sr * n.gauss()),
            ];
            f.predict(&[0.0; 3]);
            f.update(&z, true);
            if k >= warm {
                let (x, v, a) = (f.position_m(), f.velocity_mps(), f.acceleration_mps2());
                let (e, w) = (f.euler_rad(), f.euler_rate_rad_s());
                for i in 0..3 {
                    e2[i] += (x[i] - p[i]).powi(2);
                    ev[i] += (v[i] - (v0[i] + a0[i] * t)).powi(2);
                    ea[i] += (a[i] - a0[i]).powi(2);
                    // Yaw passes through ±π (3.0 + 0.5 rad/s · 22 s): wrapped error.
                    eth[i] += wrap_pi(e[i] - th[i]).powi(2);
                    ew[i] += (w[i] - w0[i]).powi(2);
                }
            }
        }
        let a3 = Matrix3::new(1.0, DT, 0.5 * DT * DT, 0.0, 1.0, DT, 0.0, 0.0, 1.0);
        let sp_cov = measurement_driven_cov(
            a3,
            Matrix3::from_diagonal(&Vector3::from(cfg.pos_process_var)),
            cfg.pos_meas_var_m2,
        );
        let sr_cov = measurement_driven_cov(
            Matrix2::new(1.0, DT, 0.0, 1.0),
            Matrix2::from_diagonal(&Vector2::from(cfg.rot_process_var)),
            cfg.rot_meas_var_rad2,
        );
        // The error is correlated over the filter's memory (≲ 100 samples), so 40 000 samples
        // are ≳ 400 independent ones: the RMS is within ~5 % of its expectation at 1σ.
        // ±25 % fails for any wrong gain (a wrong Q or R changes K and Σ by ≫ 25 %).
        let within = |name: &str, sum: f64, var: f64| {
            let ratio = (sum / count as f64).sqrt() / var.sqrt();
            assert!(
                (0.75..1.25).contains(&ratio),
                "{name}: rms/predicted = {ratio}"
            );
        };
        for i in 0..3 {
            within("p", e2[i], sp_cov[(0, 0)]);
            within("v", ev[i], sp_cov[(1, 1)]);
            within("a", ea[i], sp_cov[(2, 2)]);
            within("θ", eth[i], sr_cov[(0, 0)]);
            within("θ̇", ew[i], sr_cov[(1, 1)]);
        }
        // And the filter does filter: position error well below the tracker noise.
        assert!(sp_cov[(0, 0)].sqrt() < 0.5 * sp);
    }

    /// The full 15-state form of eqs. 10–13, written out with SMatrix.
    struct Full {
        a: SMatrix<f64, 15, 15>,
        q: SMatrix<f64, 15, 15>,
        h: SMatrix<f64, 6, 15>,
        r: SMatrix<f64, 6, 6>,
        x: SVector<f64, 15>,
        p: SMatrix<f64, 15, 15>,
    }

    impl Full {
        fn new(cfg: &PoseKfConfig, split: &PoseKf) -> Self {
            let mut a = SMatrix::<f64, 15, 15>::zeros();
            let mut q = SMatrix::<f64, 15, 15>::zeros();
            let mut h = SMatrix::<f64, 6, 15>::zeros();
            let mut p = SMatrix::<f64, 15, 15>::zeros();
            let (ps, rs) = (split.steady_pos_covariance(), split.steady_rot_covariance());
            for i in 0..3 {
                let o = 3 * i;
                a.fixed_view_mut::<3, 3>(o, o).copy_from(&Matrix3::new(
                    1.0,
                    DT,
                    0.5 * DT * DT,
                    0.0,
                    1.0,
                    DT,
                    0.0,
                    0.0,
                    1.0,
                ));
                for j in 0..3 {
                    q[(o + j, o + j)] = cfg.pos_process_var[j];
                }
                p.fixed_view_mut::<3, 3>(o, o).copy_from(&ps);
                h[(i, o)] = 1.0;
                let o = 9 + 2 * i;
                a.fixed_view_mut::<2, 2>(o, o)
                    .copy_from(&Matrix2::new(1.0, DT, 0.0, 1.0));
                for j in 0..2 {
                    q[(o + j, o + j)] = cfg.rot_process_var[j];
                }
                p.fixed_view_mut::<2, 2>(o, o).copy_from(&rs);
                h[(3 + i, o)] = 1.0;
            }
            let r = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::<f64, 6>::from([
                cfg.pos_meas_var_m2,
                cfg.pos_meas_var_m2,
                cfg.pos_meas_var_m2,
                cfg.rot_meas_var_rad2,
                cfg.rot_meas_var_rad2,
                cfg.rot_meas_var_rad2,
            ]));
            Self {
                a,
                q,
                h,
                r,
                x: SVector::zeros(),
                p,
            }
        }
        fn step(&mut self, u: &[f64; 3], z: &[f64; 6]) {
            let mut bu = SVector::<f64, 15>::zeros();
            for i in 0..3 {
                bu[3 * i] = u[i];
            }
            self.x = self.a * self.x + bu;
            self.p = self.a * self.p * self.a.transpose() + self.q;
            let s = self.h * self.p * self.h.transpose() + self.r;
            let k = self.p * self.h.transpose() * s.try_inverse().unwrap();
            self.x += k * (SVector::<f64, 6>::from(*z) - self.h * self.x);
            let ikh = SMatrix::<f64, 15, 15>::identity() - k * self.h;
            self.p = ikh * self.p * ikh.transpose() + k * self.r * k.transpose();
        }
    }

    #[test]
    fn per_axis_split_equals_full_15_state_form() {
        let cfg = PoseKfConfig::default();
        let mut split = kf();
        let mut full = Full::new(&cfg, &split);
        let mut n = Noise::new(9);
        // Initialise both at the same state (the split form initialises on the first sample).
        let z0 = [0.01, 0.02, 0.03, 0.1, -0.1, 0.2];
        split.update(&z0, true);
        for i in 0..3 {
            full.x[3 * i] = z0[i];
            full.x[9 + 2 * i] = z0[3 + i];
        }
        let mut worst: f64 = 0.0;
        for k in 1..3000 {
            let t = k as f64 * DT;
            let w = 2.0 * PI * 9.0 * t;
            // Tremor-like motion, small angles (no wrap: the full form has none), and an input.
            let z = [
                0.01 + 50e-6 * w.sin() + 10e-6 * n.gauss(),
                0.02 + 30e-6 * w.cos() + 10e-6 * n.gauss(),
                0.03 + 1e-3 * t + 10e-6 * n.gauss(),
                0.1 + 1e-3 * w.sin() + 1e-5 * n.gauss(),
                -0.1 + 1e-5 * n.gauss(),
                0.2 + 0.01 * t + 1e-5 * n.gauss(),
            ];
            let u = [1e-7 * w.cos(), -1e-7, 0.0];
            split.predict(&u);
            split.update(&z, true);
            full.step(&u, &z);
            let s = [
                split.position_m(),
                split.velocity_mps(),
                split.acceleration_mps2(),
            ];
            for i in 0..3 {
                for j in 0..3 {
                    let scale = [1e-6, 1e-4, 1e-2][j];
                    worst = worst.max((s[j][i] - full.x[3 * i + j]).abs() / scale);
                }
                worst = worst.max((split.euler_rad()[i] - full.x[9 + 2 * i]).abs() / 1e-6);
                worst = worst.max((split.euler_rate_rad_s()[i] - full.x[10 + 2 * i]).abs() / 1e-4);
            }
        }
        // Same algebra, different summation order (the full form adds the zero blocks in):
        // rounding-level agreement, relative to each state's noise scale.
        assert!(worst < 1e-6, "worst relative difference {worst}");
        // The full covariance stayed block-diagonal (the premise of the split).
        let mut off: f64 = 0.0;
        for i in 0..15 {
            for j in 0..15 {
                let block = |k: usize| if k < 9 { k / 3 } else { 3 + (k - 9) / 2 };
                if block(i) != block(j) {
                    off = off.max(full.p[(i, j)].abs());
                }
            }
        }
        assert_eq!(off, 0.0);
    }

    #[test]
    fn coasts_through_nan_invalid_and_a_50ms_gap_then_recovers() {
        let cfg = PoseKfConfig::default();
        let mut f = kf();
        let mut n = Noise::new(21);
        let sp = cfg.pos_meas_var_m2.sqrt();
        let v = [1e-3, -2e-3, 0.5e-3];
        let w = [0.01, 0.02, -0.01];
        let truth = |k: usize| {
            let t = k as f64 * DT;
            (
                [0.1 + v[0] * t, 0.2 + v[1] * t, 0.3 + v[2] * t],
                [0.1 + w[0] * t, -0.2 + w[1] * t, 0.5 + w[2] * t],
            )
        };
        let meas = |k: usize, n: &mut Noise| {
            let (p, th) = truth(k);
            [
                p[0] + sp * n.gauss(),
                p[1] + sp * n.gauss(),
                p[2] + sp * n.gauss(),
                th[0] + 1e-5 * n.gauss(),
                th[1] + 1e-5 * n.gauss(),
                th[2] + 1e-5 * n.gauss(),
            ]
        };
        let mut k = 0;
        for _ in 0..4000 {
            f.predict(&[0.0; 3]);
            f.update(&meas(k, &mut n), true);
            k += 1;
        }
        // A NaN sample flagged valid, an infinite one, and a valid-flag-off one with garbage.
        for z in [[f64::NAN; 6], [f64::INFINITY; 6], [1e3; 6]] {
            let valid = z[0] != 1e3;
            f.predict(&[0.0; 3]);
            f.update(&z, valid);
            k += 1;
        }
        // 50 ms gap (100 samples): pure prediction.
        for _ in 0..100 {
            f.predict(&[0.0; 3]);
            f.update(&[f64::NAN; 6], false);
            k += 1;
        }
        // Coasting on a constant-velocity truth: the extrapolation error after 51.5 ms grows
        // with the velocity error at the gap's start (σ_v·T) and the acceleration error
        // (σ_a·T²/2), both from the steady covariance; 6σ of their sum bounds it.
        let ps = f.steady_pos_covariance();
        let t_gap = 103.0 * DT;
        let bound = 6.0
            * (ps[(0, 0)].sqrt()
                + ps[(1, 1)].sqrt() * t_gap
                + ps[(2, 2)].sqrt() * t_gap * t_gap / 2.0);
        let (p, th) = truth(k - 1);
        for i in 0..3 {
            assert!(
                (f.position_m()[i] - p[i]).abs() < bound,
                "coasted {} vs {} (bound {bound})",
                f.position_m()[i],
                p[i]
            );
            assert!((f.euler_rad()[i] - th[i]).abs() < 1e-3);
        }
        // Recovery: back within the converged error after the filter's memory (~0.5 s).
        for _ in 0..1000 {
            f.predict(&[0.0; 3]);
            f.update(&meas(k, &mut n), true);
            k += 1;
        }
        let (p, th) = truth(k - 1);
        for i in 0..3 {
            assert!((f.position_m()[i] - p[i]).abs() < 6.0 * ps[(0, 0)].sqrt());
            assert!((f.velocity_mps()[i] - v[i]).abs() < 6.0 * ps[(1, 1)].sqrt());
            let rs = f.steady_rot_covariance();
            assert!((f.euler_rad()[i] - th[i]).abs() < 6.0 * rs[(0, 0)].sqrt());
            assert!((f.euler_rate_rad_s()[i] - w[i]).abs() < 6.0 * rs[(1, 1)].sqrt());
        }
    }

    #[test]
    fn input_moves_the_prediction_and_the_estimate_follows_without_lag() {
        // A tip stepped by the actuators: with B·R·u the prediction carries the step and the
        // innovation stays at the noise; without it the CA model rings.
        let mut with_u = kf();
        let mut without = kf();
        let z = |x: f64| [x, 0.0, 0.0, 0.0, 0.0, 0.0];
        for _ in 0..2000 {
            for f in [&mut with_u, &mut without] {
                f.predict(&[0.0; 3]);
                f.update(&z(0.0), true);
            }
        }
        let step = 20e-6;
        with_u.predict(&[step, 0.0, 0.0]);
        with_u.update(&z(step), true);
        without.predict(&[0.0; 3]);
        without.update(&z(step), true);
        assert!((with_u.position_m()[0] - step).abs() < 1e-12);
        assert!(with_u.velocity_mps()[0].abs() < 1e-12);
        assert!((without.position_m()[0] - step).abs() > 0.5 * step);
    }

    #[test]
    fn angle_residual_wraps_at_pi() {
        let mut f = kf();
        let start = PI - 1e-3;
        let w = 0.5;
        for k in 0..2000 {
            let th = wrap_pi(start + w * k as f64 * DT);
            f.predict(&[0.0; 3]);
            f.update(&[0.0, 0.0, 0.0, th, 0.0, th], true);
        }
        // Crossed +π after 2 ms; the rate is still the true one, not a 2π jump.
        assert!(
            (f.euler_rate_rad_s()[0] - w).abs() < 1e-6,
            "{:?}",
            f.euler_rate_rad_s()
        );
        let want = wrap_pi(start + w * 1999.0 * DT);
        assert!(wrap_pi(f.euler_rad()[2] - want).abs() < 1e-9);
        assert!(f.euler_rad()[2] > -PI && f.euler_rad()[2] <= PI);
        assert_eq!(wrap_pi(-PI), PI);
        assert!((wrap_pi(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
    }

    #[test]
    fn input_matrix_matches_the_manipulator_model() {
        let m = Manipulator::new(&crate::ManipulatorConfig::default()).unwrap();
        let b = input_matrix(&m);
        // Axial: each leg lifts the platform centre by a third of its travel.
        let amp = m.config().amplification;
        for j in 0..3 {
            assert!((b[(2, j)] - amp / 3.0).abs() < 1e-6 * amp);
        }
        // Small extensions: B·e is the forward model to first order.
        let e = [1e-7, -0.5e-7, 0.3e-7];
        let lin = b * Vector3::from(e);
        let fwd = m.forward(&e);
        for i in 0..3 {
            assert!(
                (lin[i] - fwd[i]).abs() < 1e-3 * lin.norm(),
                "{lin:?} vs {fwd:?}"
            );
        }
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 2.0);
        let w = actuator_input_world(&Matrix3::identity(), &q, &[0.0, 1.0, 0.0]);
        assert!((w[2] - 1.0).abs() < 1e-12 && w[1].abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_config() {
        let bad = PoseKfConfig {
            pos_process_var: [0.0, 0.0, 0.0],
            ..Default::default()
        };
        let e = PoseKf::new(DT, &bad, "estimation.pose_kf")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("estimation.pose_kf.pos_process_var[2]:"),
            "{e}"
        );
        let bad = PoseKfConfig {
            rot_meas_var_rad2: f64::NAN,
            ..Default::default()
        };
        assert!(PoseKf::new(DT, &bad, "s").is_err());
        assert!(PoseKf::new(0.0, &PoseKfConfig::default(), "s").is_err());
        assert!(PoseKf::new(DT, &PoseKfConfig::seed_literal(), "s").is_ok());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn never_non_finite(
            zs in proptest::collection::vec(
                (proptest::array::uniform6(proptest::num::f64::ANY), proptest::bool::ANY,
                 proptest::array::uniform3(proptest::num::f64::ANY)),
                1..60,
            )
        ) {
            let mut f = kf();
            for (z, valid, u) in &zs {
                f.predict(u);
                f.update(z, *valid);
                let q = f.orientation();
                let all = f.position_m().into_iter()
                    .chain(f.velocity_mps())
                    .chain(f.acceleration_mps2())
                    .chain(f.euler_rad())
                    .chain(f.euler_rate_rad_s())
                    .chain(f.body_rate_rad_s())
                    .chain(q.coords.iter().copied());
                for v in all {
                    proptest::prop_assert!(v.is_finite());
                }
            }
        }
    }
}
