//! Differential sensing kinematics of the all-accelerometer IMU ([NTU], "Differential
//! Sensing Kinematics"): angular acceleration, angular rate and the specific force at the body
//! origin from three dual-axis accelerometers at known body positions.
//!
//! Channel `c` (order of `RawSample::accel_v`, chip `c / 2` at `P`, sensing axis `e_c`, see
//! [`steadytip_contract::ACCEL_AXES`]) measures
//!
//! ```text
//! f_c = e_c · (A + Ω̇ × P + Ω × Ω × P)        (A = A_CG + g at the body origin)
//!     = e_cᵀ A + (P × e_c)ᵀ Ω̇ + e_c · (Ω (Ω·P) − P |Ω|²)
//! ```
//!
//! Six channels, six linear unknowns `[A, Ω̇]` and a quadratic term in `Ω`. Two solutions:
//!
//! * **analytic** ([NTU]'s "assume Ω² ≈ 0, solve for Ω̇ analytically"): `[A, Ω̇] = H⁻¹ f`
//!   with the constant 6 × 6 matrix `H` inverted once; `Ω` is the trapezoidal integral of `Ω̇`.
//!   Cheap and linear, but the neglected centripetal term is a rate-squared error in `Ω̇` that
//!   integrates into `Ω`.
//! * **full** ([NTU]'s Gauss–Newton / Levenberg–Marquardt solve of the nonlinear equations):
//!   unknowns `[A, Ω_k]` with `Ω̇ = (Ω_k − Ω_{k−1})/T`, the six equations solved by
//!   Gauss–Newton (square system: Newton steps) or Levenberg–Marquardt (damped, adaptive λ),
//!   starting from the previous rate. The `1/T` term makes the Jacobian well conditioned at any
//!   rate, so both converge in one or two steps; the literal three-equation form in `Ω` alone
//!   (centripetal only) is singular at `Ω = 0` — [NTU]'s "numerical instability".
//!
//! Either way `Ω` is an integral of measured `Ω̇` and drifts as a random walk: "high
//! resolution, drifting" (source 1 of [NTU]'s quaternion filter), which the orientation
//! filter's bias state absorbs.
//!
//! The manipulator's kinematics (three piezo stacks → tip) are [`manipulator`].

pub mod manipulator;

use crate::error::{finite, path, ModelError};
use nalgebra::{Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use steadytip_contract::ACCEL_AXES;

/// How the nonlinear differential equations are solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KinematicsSolver {
    /// Ω² ≈ 0: one constant 6 × 6 solve, Ω integrated.
    Analytic,
    /// Full equations, Gauss–Newton (Newton on the square system).
    GaussNewton,
    /// Full equations, Levenberg–Marquardt.
    LevenbergMarquardt,
}

/// Geometry and solver of the accelerometer array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicsConfig {
    /// Position of each dual-axis accelerometer chip relative to the body origin (the handle
    /// marker), body frame, m. Must match the instrument (the simulator's
    /// `sim.imu.accel_pos_body_m`).
    pub accel_pos_body_m: [[f64; 3]; 3],
    pub solver: KinematicsSolver,
    /// Iteration cap of the full solvers.
    pub max_iterations: u32,
    /// The full solvers stop when the step in Ω is below this, rad/s.
    pub tolerance_rad_s: f64,
    /// Time constant of the running mean of Ω̇ that is removed before integration, s (0 =
    /// off). A hand's angular acceleration averages to zero over a second or two, while an
    /// accelerometer bias difference of 10 mm/s² over a 10 mm lever is a constant 1 rad/s²
    /// that would ramp the rate by 1 rad/s every second; with the mean removed it becomes a
    /// constant rate offset (≈ bias·τ), which the orientation filter's bias state absorbs.
    pub ang_acc_mean_tau_s: f64,
    /// Largest rate the full solvers' centripetal term is given, rad/s: beyond it the rate
    /// is scaled down to this. The free-running full solve is unstable (rate errors feed
    /// back through the centripetal term at 2|Ω||P|/lever per second); a bound on |Ω| turns
    /// a runaway into a bounded error while the orientation filter re-anchors the rate.
    /// Default 5 (a wrist turns at ≲ 1–2 rad/s in microsurgery).
    pub centripetal_max_rate_rad_s: f64,
}

/// Default chip positions: chip 0 (x, z) at the origin, chip 1 (y, z) and chip 2 (x, y) 50 mm
/// along the instrument axis and 10 mm off it — [NTU]'s slender-instrument constraint
/// ("maximized P_ij"): the differential matrix is `diag(r, L, r)`, so the rate about body y has
/// the 50 mm lever and those about x and z the 10 mm one.
pub const DEFAULT_ACCEL_POS_BODY_M: [[f64; 3]; 3] = slender_geometry(0.05, 0.01);

/// The default layout with other levers: chip 0 at the origin, chips 1 and 2 `axial_m` along
/// the instrument axis and `radial_m` off it (on y and on x). The differential matrix is
/// `diag(r, L, r)`: the rate about body y gets the axial lever, those about x and z the radial
/// one. With [NTU]'s channel layout (chips sensing x,z / y,z / x,y) no placement gives
/// both transverse axes the axial lever: eliminating the specific force leaves
/// `Δx = a·Ω̇y − b·Ω̇z`, `Δy = −c·Ω̇x + d·Ω̇z`, `Δz = e·Ω̇x − f·Ω̇y` (a, c axial; b, d, e, f
/// radial), whose inverse has `a·d/det` in the Ω̇x row and `b·c/det` in the Ω̇y row with
/// `det = a·d·e − b·c·f`, so one of the two always divides by a radial lever.
pub const fn slender_geometry(axial_m: f64, radial_m: f64) -> [[f64; 3]; 3] {
    [
        [0.0, 0.0, 0.0],
        [0.0, radial_m, axial_m],
        [radial_m, 0.0, axial_m],
    ]
}

impl Default for KinematicsConfig {
    fn default() -> Self {
        Self {
            accel_pos_body_m: DEFAULT_ACCEL_POS_BODY_M,
            solver: KinematicsSolver::GaussNewton,
            max_iterations: 5,
            tolerance_rad_s: 1e-10,
            ang_acc_mean_tau_s: 2.0,
            centripetal_max_rate_rad_s: 5.0,
        }
    }
}

impl KinematicsConfig {
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        for (i, p) in self.accel_pos_body_m.iter().enumerate() {
            for (j, v) in p.iter().enumerate() {
                finite(&path(s, &format!("accel_pos_body_m[{i}][{j}]")), *v)?;
            }
        }
        if self.max_iterations == 0 || self.max_iterations > 100 {
            return Err(ModelError::invalid(
                path(s, "max_iterations"),
                format!("must be in 1..=100 (got {})", self.max_iterations),
            ));
        }
        crate::error::positive(&path(s, "tolerance_rad_s"), self.tolerance_rad_s)?;
        crate::error::non_negative(&path(s, "ang_acc_mean_tau_s"), self.ang_acc_mean_tau_s)?;
        crate::error::positive(
            &path(s, "centripetal_max_rate_rad_s"),
            self.centripetal_max_rate_rad_s,
        )?;
        differential_matrix(&self.accel_pos_body_m, s).map(|_| ())
    }
}

/// The rows `[e_cᵀ, (P×e_c)ᵀ]` of the six channels and their inverse. Refused where the
/// chips' lever arms span fewer than three rotation axes (e.g. all chips on the instrument
/// axis): Ω̇ is then unobservable. Conditioning is judged relative to the lever arms.
fn differential_matrix(
    accel_pos_body_m: &[[f64; 3]; 3],
    section: &str,
) -> Result<(Matrix6<f64>, Matrix6<f64>), ModelError> {
    let mut h = Matrix6::zeros();
    for c in 0..6 {
        let axis = unit(ACCEL_AXES[c]);
        let lever = Vector3::from(accel_pos_body_m[c / 2]).cross(&axis);
        for j in 0..3 {
            h[(c, j)] = axis[j];
            h[(c, 3 + j)] = lever[j];
        }
    }
    let sv = h.singular_values();
    let (smax, smin) = (sv.max(), sv.min());
    match h.try_inverse().filter(|_| smin > 1e-9 * smax.max(1.0)) {
        Some(h_inv) if h_inv.iter().all(|v| v.is_finite()) => Ok((h, h_inv)),
        _ => Err(ModelError::invalid(
            path(section, "accel_pos_body_m"),
            "the chips' lever arms do not span all three rotation axes: the angular \
             acceleration is unobservable (singular differential matrix)",
        )),
    }
}

/// One solution of the differential equations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KinematicsOutput {
    /// Specific force at the body origin (A_CG + g: +g up at rest), body frame, m/s².
    pub specific_force_mps2: [f64; 3],
    /// Angular acceleration, body frame, rad/s².
    pub ang_acc_rad_s2: [f64; 3],
    /// Angular rate (integrated: drifts), body frame, rad/s.
    pub rate_rad_s: [f64; 3],
    /// Iterations the full solver took (0 for the analytic one).
    pub iterations: u32,
    /// RMS residual of the six equations after the solve, m/s².
    pub residual_rms_mps2: f64,
}

/// The differential-kinematics solver, a pure state machine (the state is the integrated rate).
#[derive(Debug, Clone, PartialEq)]
pub struct DifferentialKinematics {
    cfg: KinematicsConfig,
    dt_s: f64,
    /// Rows `[e_cᵀ, (P×e_c)ᵀ]`.
    h: Matrix6<f64>,
    h_inv: Matrix6<f64>,
    axis: [Vector3<f64>; 6],
    pos: [Vector3<f64>; 6],
    rate: Vector3<f64>,
    ang_acc: Vector3<f64>,
    /// Running mean of the measured Ω̇ (removed before integration), and its EMA weight.
    ang_acc_mean: Vector3<f64>,
    mean_weight: f64,
    initialised: bool,
}

fn unit(i: usize) -> Vector3<f64> {
    Vector3::from_fn(|r, _| if r == i { 1.0 } else { 0.0 })
}

impl DifferentialKinematics {
    /// `section` names the config in errors (e.g. `estimation.kinematics`).
    pub fn new(cfg: &KinematicsConfig, rate_hz: f64, section: &str) -> Result<Self, ModelError> {
        cfg.validate_in(section)?;
        crate::error::positive(&path(section, "rate_hz"), rate_hz)?;
        let axis: [Vector3<f64>; 6] = std::array::from_fn(|c| unit(ACCEL_AXES[c]));
        let pos: [Vector3<f64>; 6] =
            std::array::from_fn(|c| Vector3::from(cfg.accel_pos_body_m[c / 2]));
        let (h, h_inv) = differential_matrix(&cfg.accel_pos_body_m, section)?;
        Ok(Self {
            cfg: cfg.clone(),
            dt_s: 1.0 / rate_hz,
            h,
            h_inv,
            axis,
            pos,
            rate: Vector3::zeros(),
            ang_acc: Vector3::zeros(),
            ang_acc_mean: Vector3::zeros(),
            mean_weight: if cfg.ang_acc_mean_tau_s > 0.0 {
                1.0 - (-1.0 / (cfg.ang_acc_mean_tau_s * rate_hz)).exp()
            } else {
                0.0
            },
            initialised: false,
        })
    }

    /// [NTU]'s resolution analysis: the 1σ error of `[A, Ω̇]` per sample for white channel
    /// noise `sigma_mps2` (covariance `σ² H⁻¹ H⁻ᵀ`), and of the rate `Ω` after `t_s` of
    /// integration (random walk: `σ_Ω̇ · √(t·T)`).
    pub fn resolution(&self, sigma_mps2: f64, t_s: f64) -> ([f64; 3], [f64; 3], [f64; 3]) {
        let cov = self.h_inv * self.h_inv.transpose() * sigma_mps2 * sigma_mps2;
        let sd = |i: usize| cov[(i, i)].max(0.0).sqrt();
        let acc = [sd(0), sd(1), sd(2)];
        let ang = [sd(3), sd(4), sd(5)];
        let rw = (t_s * self.dt_s).sqrt();
        (acc, ang, ang.map(|s| s * rw))
    }

    /// The 3-D 1σ error of the acceleration of the body point `p_body_m`, `A + Ω̇ × p`, per
    /// unit white channel noise: both come from the same six channels, so their errors are
    /// correlated and this is not the root sum of the two (`σ² tr(M Mᵀ)`, `M = H⁻¹_A − [p×] H⁻¹_Ω̇`).
    pub fn point_accel_gain(&self, p_body_m: [f64; 3]) -> f64 {
        let p = Vector3::from(p_body_m);
        let a = self.h_inv.fixed_rows::<3>(0).into_owned();
        let w = self.h_inv.fixed_rows::<3>(3).into_owned();
        let m = a - p.cross_matrix() * w;
        (m * m.transpose()).trace().max(0.0).sqrt()
    }

    /// Restart the integration at rate `rate_rad_s` (e.g. zero at rest).
    pub fn reset(&mut self, rate_rad_s: [f64; 3]) {
        self.rate = Vector3::from(rate_rad_s);
        self.ang_acc = Vector3::zeros();
        self.ang_acc_mean = Vector3::zeros();
        self.initialised = false;
    }

    pub fn rate_rad_s(&self) -> [f64; 3] {
        [self.rate.x, self.rate.y, self.rate.z]
    }

    /// The running mean of Ω̇ currently removed before integration, rad/s².
    pub fn ang_acc_mean_rad_s2(&self) -> [f64; 3] {
        [
            self.ang_acc_mean.x,
            self.ang_acc_mean.y,
            self.ang_acc_mean.z,
        ]
    }

    /// Model of the six channels for `[A, Ω̇]` and rate `w`.
    fn model(&self, a: &Vector3<f64>, w_dot: &Vector3<f64>, w: &Vector3<f64>) -> Vector6<f64> {
        Vector6::from_fn(|c, _| {
            let (e, p) = (&self.axis[c], &self.pos[c]);
            e.dot(a) + p.cross(e).dot(w_dot) + e.dot(&(w * w.dot(p) - p * w.norm_squared()))
        })
    }

    /// Solve sample `f_mps2` (six channels, m/s²). `rate_offset_rad_s` is subtracted from the
    /// integrated rate where the centripetal term uses it: the orientation filter's estimate of
    /// the integration drift, so the nonlinear term sees the true rate, not the drifted one.
    /// A non-finite channel makes the sample unusable: the rate coasts on the last angular
    /// acceleration and `None` is returned.
    pub fn step(
        &mut self,
        f_mps2: &[f64; 6],
        rate_offset_rad_s: &[f64; 3],
    ) -> Option<KinematicsOutput> {
        if !f_mps2
            .iter()
            .chain(rate_offset_rad_s)
            .all(|v| v.is_finite())
        {
            self.coast(1);
            return None;
        }
        let f = Vector6::from_column_slice(f_mps2);
        let offset = Vector3::from(*rate_offset_rad_s);
        let t = self.dt_s;
        let (a, w_dot, rate, iterations) = match self.cfg.solver {
            KinematicsSolver::Analytic => {
                let x = self.h_inv * f;
                let w_dot = Vector3::new(x[3], x[4], x[5]);
                let prev = if self.initialised {
                    self.ang_acc
                } else {
                    w_dot
                };
                let rate = self.rate + 0.5 * t * (w_dot + prev) - t * self.ang_acc_mean;
                (Vector3::new(x[0], x[1], x[2]), w_dot, rate, 0)
            }
            solver => {
                let lm = solver == KinematicsSolver::LevenbergMarquardt;
                self.solve_full(&f, &offset, lm)?
            }
        };
        let resid = f - self.model(&a, &w_dot, &(rate - offset));
        let mean = self.ang_acc_mean + (w_dot - self.ang_acc_mean) * self.mean_weight;
        let out = KinematicsOutput {
            specific_force_mps2: [a.x, a.y, a.z],
            ang_acc_rad_s2: [w_dot.x, w_dot.y, w_dot.z],
            rate_rad_s: [rate.x, rate.y, rate.z],
            iterations,
            residual_rms_mps2: (resid.norm_squared() / 6.0).sqrt(),
        };
        if !out
            .specific_force_mps2
            .iter()
            .chain(&out.rate_rad_s)
            .chain(&out.ang_acc_rad_s2)
            .all(|v| v.is_finite())
        {
            self.coast(1);
            return None;
        }
        self.rate = rate;
        self.ang_acc = w_dot;
        self.ang_acc_mean = mean;
        self.initialised = true;
        Some(out)
    }

    /// Advance `periods` samples without a measurement: the rate continues with the last
    /// angular acceleration (constant-Ω̇ extrapolation over a short gap).
    pub fn coast(&mut self, periods: u32) {
        self.rate += (self.ang_acc - self.ang_acc_mean) * (self.dt_s * f64::from(periods));
    }

    /// The full nonlinear solve for `[A, Ω_k]`. Residual `r = f − h(y)`, Jacobian
    /// `J = [e_cᵀ, (P×e_c)ᵀ/T + ∂cent/∂Ω]`, with
    /// `∂/∂Ω e·(Ω(Ω·P) − P|Ω|²) = (e·Ω)Pᵀ + (Ω·P)eᵀ − 2(e·P)Ωᵀ`.
    #[allow(clippy::type_complexity)]
    fn solve_full(
        &self,
        f: &Vector6<f64>,
        offset: &Vector3<f64>,
        lm: bool,
    ) -> Option<(Vector3<f64>, Vector3<f64>, Vector3<f64>, u32)> {
        let t = self.dt_s;
        let prev = self.rate;
        // Start from the analytic solution for A and Ω̇ (the linear part), i.e. Ω_k ≈ Ω_{k−1}
        // + T·Ω̇: one Newton step from there absorbs the centripetal term.
        let x0 = self.h_inv * f;
        let mut a = Vector3::new(x0[0], x0[1], x0[2]);
        let w = prev + t * Vector3::new(x0[3], x0[4], x0[5]);
        // The integrated rate excludes the running mean of Ω̇, so the measured Ω̇ is the
        // rate's increment plus that mean.
        let mean = self.ang_acc_mean;
        let mut w = w - t * mean;
        let max_rate = self.cfg.centripetal_max_rate_rad_s;
        let clamp = |v: Vector3<f64>| {
            let n = v.norm();
            if n > max_rate {
                v * (max_rate / n)
            } else {
                v
            }
        };
        let resid = |a: &Vector3<f64>, w: &Vector3<f64>| {
            f - self.model(a, &((w - prev) / t + mean), &clamp(w - offset))
        };
        let mut r = resid(&a, &w);
        let mut cost = r.norm_squared();
        let mut lambda = 1e-3;
        let mut iterations = 0;
        for _ in 0..self.cfg.max_iterations {
            iterations += 1;
            let wt = clamp(w - offset);
            let mut j = Matrix6::zeros();
            for c in 0..6 {
                let (e, p) = (&self.axis[c], &self.pos[c]);
                let dcent = p * e.dot(&wt) + e * wt.dot(p) - wt * (2.0 * e.dot(p));
                for k in 0..3 {
                    j[(c, k)] = e[k];
                    j[(c, 3 + k)] = self.h[(c, 3 + k)] / t + dcent[k];
                }
            }
            let step = if lm {
                // Damped normal equations with Marquardt's diagonal scaling; λ shrinks after a
                // step that lowers the cost and grows (step retried) after one that does not.
                let jtj = j.transpose() * j;
                let g = j.transpose() * r;
                let mut accepted = None;
                for _ in 0..10 {
                    let mut m = jtj;
                    for d in 0..6 {
                        m[(d, d)] += lambda * jtj[(d, d)];
                    }
                    let dx = m.lu().solve(&g)?;
                    let (na, nw) = (
                        a + Vector3::new(dx[0], dx[1], dx[2]),
                        w + Vector3::new(dx[3], dx[4], dx[5]),
                    );
                    let nr = resid(&na, &nw);
                    if nr.norm_squared() <= cost {
                        lambda = (lambda * 0.1).max(1e-12);
                        accepted = Some(dx);
                        break;
                    }
                    lambda *= 10.0;
                }
                accepted?
            } else {
                j.lu().solve(&r)?
            };
            a += Vector3::new(step[0], step[1], step[2]);
            let dw = Vector3::new(step[3], step[4], step[5]);
            w += dw;
            r = resid(&a, &w);
            cost = r.norm_squared();
            if dw.norm() <= self.cfg.tolerance_rad_s {
                break;
            }
        }
        Some((a, (w - prev) / t + mean, w, iterations))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Noise;

    const FS: f64 = 2000.0;

    /// Exact specific force of each channel for a body with origin acceleration `a` (body
    /// frame, gravity included), rate `w` and angular acceleration `w_dot`.
    fn channels(a: Vector3<f64>, w: Vector3<f64>, w_dot: Vector3<f64>) -> [f64; 6] {
        let cfg = KinematicsConfig::default();
        std::array::from_fn(|c| {
            let p = Vector3::from(cfg.accel_pos_body_m[c / 2]);
            let e = unit(ACCEL_AXES[c]);
            e.dot(&(a + w_dot.cross(&p) + w.cross(&w.cross(&p))))
        })
    }

    fn solver(kind: KinematicsSolver) -> DifferentialKinematics {
        // Mean removal off: these tests check the solvers against the exact kinematics.
        let cfg = KinematicsConfig {
            solver: kind,
            ang_acc_mean_tau_s: 0.0,
            ..Default::default()
        };
        DifferentialKinematics::new(&cfg, FS, "k").unwrap()
    }

    /// Rate profile: 8 Hz angular tremor on top of a slow wrist rotation of `big` rad/s.
    fn rate_at(t: f64, big: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w0 = 2.0 * std::f64::consts::PI * 8.0;
        let amp = Vector3::new(0.05, 0.08, 0.03);
        let slow = Vector3::new(0.6, -0.8, 0.3) * big;
        let w = slow + amp * (w0 * t).sin();
        let w_dot = amp * (w0 * (w0 * t).cos());
        (w, w_dot)
    }

    /// Runs `seconds` of the rate profile; returns the largest rate error up to 0.25 s, up to
    /// 0.5 s and overall, the largest A error and the most iterations. `anchored`: the
    /// centripetal term is given the true previous rate (what the fused estimator does with
    /// the orientation filter's drift estimate); otherwise the solver runs free on its own
    /// integrated rate.
    fn run(
        kind: KinematicsSolver,
        big: f64,
        seconds: f64,
        sigma: f64,
        anchored: bool,
    ) -> ([f64; 3], f64, f64, u32) {
        let mut k = solver(kind);
        let mut n = Noise::new(5);
        let (w_start, _) = rate_at(0.0, big);
        k.reset([w_start.x, w_start.y, w_start.z]);
        let (mut e_rate, mut e_acc, mut e_wdot, mut max_it) = ([0.0f64; 3], 0.0f64, 0.0f64, 0);
        let count = (seconds * FS) as usize;
        let mut w_prev = w_start;
        for i in 1..=count {
            let t = i as f64 / FS;
            let (w, w_dot) = rate_at(t, big);
            let a = Vector3::new(0.3, -9.7, 1.2);
            let mut f = channels(a, w, w_dot);
            for v in &mut f {
                *v += sigma * n.gauss();
            }
            let offset = if anchored {
                let r = Vector3::from(k.rate_rad_s()) - w_prev;
                [r.x, r.y, r.z]
            } else {
                [0.0; 3]
            };
            let o = k.step(&f, &offset).unwrap();
            let e = (Vector3::from(o.rate_rad_s) - Vector3::from(offset) - w).norm();
            if t <= 0.25 {
                e_rate[0] = e_rate[0].max(e);
            }
            if t <= 0.5 {
                e_rate[1] = e_rate[1].max(e);
            }
            e_rate[2] = e_rate[2].max(e);
            e_acc = e_acc.max((Vector3::from(o.specific_force_mps2) - a).norm());
            e_wdot = e_wdot.max((Vector3::from(o.ang_acc_rad_s2) - w_dot).norm());
            max_it = max_it.max(o.iterations);
            w_prev = w;
        }
        (e_rate, e_acc, e_wdot, max_it)
    }

    /// Right-endpoint rule bound of the full solvers for the 8 Hz tremor of `rate_at`:
    /// Ω̇ = (Ω_k − Ω_{k−1})/T is equated to the instantaneous Ω̇(t_k), an integration error of
    /// at most T·max|Ω̇| = 5e-4 s · 0.099 rad/s · 50.3 rad/s ≈ 2.5e-3 rad/s; 20 % margin for
    /// the O(T²) terms.
    const RIGHT_ENDPOINT_BOUND: f64 = 1.2 * 2.5e-3;

    #[test]
    fn anchored_full_solvers_are_exact_where_the_analytic_one_is_biased() {
        // Noise-free, 1 s of 8 Hz tremor on a 1.2 rad/s wrist rotation. The analytic solve
        // misses the centripetal term |Ω|²·|P| ≈ 1.4²·0.05 ≈ 0.1 m/s², i.e. Ω̇ wrong by up to
        // ~10 rad/s² over the 10 mm lever (free-running, that integrates to rad/s in a second).
        let (_, _, an, _) = run(KinematicsSolver::Analytic, 1.0, 1.0, 0.0, true);
        let (gn, gn_acc, gn_wdot, gn_it) = run(KinematicsSolver::GaussNewton, 1.0, 1.0, 0.0, true);
        let (lm, _, lm_wdot, lm_it) =
            run(KinematicsSolver::LevenbergMarquardt, 1.0, 1.0, 0.0, true);
        eprintln!("anchored max Ω̇ error: analytic {an}, gauss-newton {gn_wdot}, levenberg-marquardt {lm_wdot} rad/s²");
        assert!(an > 1.0, "analytic Ω̇ error {an}");
        // The full solve's Ω̇ is the rate increment over one step: its error is the change of
        // Ω̇ within the step, T·max|Ω̈| = 5e-4 · 0.099 · 50.3² ≈ 0.13 rad/s².
        assert!(gn_wdot < 0.15 && lm_wdot < 0.15, "{gn_wdot} {lm_wdot}");
        assert!(gn[2] < RIGHT_ENDPOINT_BOUND, "gauss-newton {gn:?}");
        assert!(lm[2] < RIGHT_ENDPOINT_BOUND, "levenberg-marquardt {lm:?}");
        // A is exact up to the rate error times the centripetal Jacobian (2|Ω||P| ≈ 0.14 s⁻¹·m).
        assert!(gn_acc < 0.14 * RIGHT_ENDPOINT_BOUND + 1e-9, "A {gn_acc}");
        // Newton on a nearly linear square system: quadratic convergence within a few steps.
        assert!(gn_it <= 4 && lm_it <= 5, "{gn_it} {lm_it}");
    }

    #[test]
    fn free_running_full_solve_is_unstable_at_high_rate() {
        // [NTU]'s "numerical instability": solving the full equations on the solver's own
        // integrated rate feeds every rate error δΩ back through the centripetal term, an
        // Ω̇ error of (2|Ω||P|/lever)·δΩ ≈ 2·1.4·0.05/0.01 ≈ 14/s · δΩ: the error grows
        // exponentially (up to ×e^{3.5} from 0.25 s to 0.5 s) instead of linearly as the
        // analytic solution's bias does (×2).
        let (gn, _, _, _) = run(KinematicsSolver::GaussNewton, 1.0, 1.0, 0.0, false);
        let (an, _, _, _) = run(KinematicsSolver::Analytic, 1.0, 1.0, 0.0, false);
        eprintln!(
            "free-running max rate error at 0.25 / 0.5 / 1 s: gauss-newton {gn:?}, analytic {an:?}"
        );
        assert!(gn[1] > 5.0 * gn[0], "gauss-newton {gn:?}");
        assert!(an[1] < 3.0 * an[0], "analytic {an:?}");
    }

    #[test]
    fn without_rotation_all_solvers_agree() {
        // Tremor only: the centripetal term is ≤ 0.1²·0.05 = 5e-4 m/s², and its feedback
        // rate 2·0.1·0.05/0.01 = 1/s is harmless over 0.5 s; the analytic solve carries that
        // term's integral (≤ 5e-4/0.01 · 0.5 s = 0.025 rad/s).
        let (an, _, _, _) = run(KinematicsSolver::Analytic, 0.0, 0.5, 0.0, false);
        let (gn, _, _, _) = run(KinematicsSolver::GaussNewton, 0.0, 0.5, 0.0, false);
        assert!(
            an[2] < 0.025 && gn[2] < RIGHT_ENDPOINT_BOUND,
            "{an:?} {gn:?}"
        );
    }

    #[test]
    fn noise_gives_the_predicted_random_walk() {
        // White channel noise σ: Ω̇ error per sample is σ·√diag(H⁻¹H⁻ᵀ)[3..6]; the
        // integrated rate walks with σ_Ω̇·√(t·T). Check the measured drift after 1 s against
        // the prediction within the spread of a random walk's end point (factor 3 either
        // way over 3 axes and 40 runs' RMS).
        let sigma = 0.0221;
        let mut k = solver(KinematicsSolver::GaussNewton);
        let (_, _, pred) = k.resolution(sigma, 1.0);
        let mut n = Noise::new(9);
        let mut sq = [0.0; 3];
        let runs = 40;
        for _ in 0..runs {
            k.reset([0.0; 3]);
            let mut o = KinematicsOutput::default();
            for _ in 0..2000 {
                let mut f = channels(
                    Vector3::new(0.0, 0.0, 9.8),
                    Vector3::zeros(),
                    Vector3::zeros(),
                );
                for v in &mut f {
                    *v += sigma * n.gauss();
                }
                o = k.step(&f, &[0.0; 3]).unwrap();
            }
            for i in 0..3 {
                sq[i] += o.rate_rad_s[i].powi(2);
            }
        }
        for i in 0..3 {
            let rms = (sq[i] / runs as f64).sqrt();
            // 40 samples of a χ² with 40 dof: the RMS is within ±35 % at 3σ.
            assert!(
                (rms / pred[i] - 1.0).abs() < 0.35,
                "axis {i}: {rms} vs {}",
                pred[i]
            );
        }
        // Geometry diag(r, L, r): y has the 5× longer lever, so 5× the resolution.
        assert!((pred[0] / pred[1] - 5.0).abs() < 0.5, "{pred:?}");
    }

    #[test]
    fn running_mean_turns_a_bias_ramp_into_a_bounded_offset() {
        // +10 mm/s² on channel 3 (z of chip 1, 10 mm off axis along y): (P×e_z)_x = 0.01 m,
        // so Ω̇x reads 1 rad/s² too high. Plain integration ramps the rate by 1 rad/s per
        // second; with the running mean (τ = 2 s) removed the error settles at b·τ = 2 rad/s
        // (to the discrete EMA's 1/(2·2000·2) and the settling e^{−t/τ}) and stays there.
        let still = channels(
            Vector3::new(0.0, 0.0, 9.8),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        let mut f = still;
        f[3] += 0.01;
        let run = |tau: f64, seconds: f64| {
            let cfg = KinematicsConfig {
                solver: KinematicsSolver::Analytic,
                ang_acc_mean_tau_s: tau,
                ..Default::default()
            };
            let mut k = DifferentialKinematics::new(&cfg, FS, "k").unwrap();
            for _ in 0..(seconds * FS) as usize {
                k.step(&f, &[0.0; 3]).unwrap();
            }
            k.rate_rad_s()[0]
        };
        assert!((run(0.0, 10.0) - 10.0).abs() < 1e-6, "{}", run(0.0, 10.0));
        let (a, b) = (run(2.0, 10.0), run(2.0, 20.0));
        assert!((a - 2.0).abs() < 0.02 && (b - 2.0).abs() < 1e-3, "{a} {b}");
    }

    #[test]
    fn singular_geometry_and_bad_samples_are_refused() {
        let cfg = KinematicsConfig {
            accel_pos_body_m: [[0.0; 3], [0.0, 0.0, 0.05], [0.0, 0.0, 0.1]],
            ..Default::default()
        };
        let e = DifferentialKinematics::new(&cfg, FS, "estimation.kinematics")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("estimation.kinematics.accel_pos_body_m:"),
            "{e}"
        );
        let cfg = KinematicsConfig {
            max_iterations: 0,
            ..Default::default()
        };
        assert!(DifferentialKinematics::new(&cfg, FS, "k").is_err());
        let mut k = solver(KinematicsSolver::LevenbergMarquardt);
        k.reset([0.1, 0.0, 0.0]);
        let mut f = channels(
            Vector3::new(0.0, 0.0, 9.8),
            Vector3::zeros(),
            Vector3::zeros(),
        );
        assert!(k.step(&f, &[0.0; 3]).is_some());
        f[3] = f64::NAN;
        assert!(k.step(&f, &[0.0; 3]).is_none());
        assert!(k.rate_rad_s().iter().all(|v| v.is_finite()));
    }
}
