//! Kinematics and limits of the 3-DOF parallel piezo manipulator between handle and tip.
//!
//! [NTU] ("Manipulator Design", "Manipulator Kinematics", "Workspace Analysis"): one piezo
//! stack per leg, 12.5 µm stroke, 9.4× motion amplification (leg travel > 100 µm), modelled as
//! a Lee & Shah RS-type parallel mechanism with a closed-form inverse and no internal
//! singularity; workspace X_max = Y_max = 650 µm, Z_max = 100 µm, tremor space ⌀50 µm.
//! [NTU] gives no dimensions, so this is the mechanism in its simplest exact form:
//!
//! - leg `i` (direction `θ_i` around the tool axis, 120° apart) carries a joint at radius
//!   `r = joint_radius_m` that moves along the tool axis by `d_i = A·e_i` (`e_i` the stack's
//!   extension from neutral, `A` the flexure amplification);
//! - the platform is the plane through the three joints; its centre stays on the tool axis
//!   (the monolithic flexure's radial stiffness; Lee & Shah's parasitic lateral motion of the
//!   centre is second order in the tilt, < 0.3 µm over the whole workspace);
//! - the tip sits `L = tip_length_m` ahead of the platform centre along the platform normal.
//!
//! Forward: `c = Σd/3`, `p = ⅔/r·Σ d cos θ`, `q = ⅔/r·Σ d sin θ` (the plane `z = c + p·x + q·y`,
//! exact for 120° spacing), `n = (−p, −q, 1)/√(1+p²+q²)`, tip displacement
//! `C + L·n − (0, 0, L)`. Inverse (closed form, exact): `n_xy = (x, y)/L`,
//! `n_z = √(1 − |n_xy|²)`, `p = −n_x/n_z`, `q = −n_y/n_z`, `c = z + L(1 − n_z)`,
//! `d_i = c + r(p cos θ_i + q sin θ_i)`.
//!
//! Tilting multiplies leg travel by `L/r` at the tip, so the lateral workspace is far larger
//! than the axial one. The defaults (r = 8 mm, L = 45.15 mm, inside [NTU]'s ⌀22 × 58 mm
//! body) make the lateral workspace at neutral height contain a ⌀650 µm disc ([NTU]'s
//! X_max = Y_max = 650 µm, read as the extent, like its Z_max = 100 µm, which is the 117.5 µm
//! leg travel) and the axial travel 117.5 µm.

use crate::error::{path, positive, ModelError};
use serde::{Deserialize, Serialize};

/// Geometry and drive of the manipulator (`[actuation.manipulator]`; the simulator's
/// `[sim.manipulator]` carries the same fields for the physical instrument).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ManipulatorConfig {
    /// Flexure amplification from stack extension to leg travel ([NTU]: 9.4×).
    pub amplification: f64,
    /// Full stroke of one piezo stack over the whole drive range, m ([NTU]: 12.5 µm).
    pub stroke_m: f64,
    /// Drive voltage that produces the full stroke; the drive range is `0..volts_per_stroke`.
    pub volts_per_stroke: f64,
    /// Direction of each leg around the tool axis, degrees. Must be three directions
    /// 120° apart, which is what makes the plane through the joints a closed form.
    pub actuator_angles_deg: [f64; 3],
    /// Radius of the legs' platform joints around the tool axis, m.
    pub joint_radius_m: f64,
    /// Distance from the platform centre to the tool tip along the platform normal, m.
    pub tip_length_m: f64,
}

impl Default for ManipulatorConfig {
    fn default() -> Self {
        Self {
            amplification: 9.4,
            stroke_m: 12.5e-6,
            volts_per_stroke: 100.0,
            actuator_angles_deg: [90.0, 210.0, 330.0],
            joint_radius_m: 8e-3,
            tip_length_m: 45.15e-3,
        }
    }
}

impl ManipulatorConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("manipulator")
    }

    /// Validates with field names under `section` (e.g. `actuation.manipulator`).
    pub fn validate_in(&self, section: &str) -> Result<(), ModelError> {
        positive(&path(section, "amplification"), self.amplification)?;
        positive(&path(section, "stroke_m"), self.stroke_m)?;
        positive(&path(section, "volts_per_stroke"), self.volts_per_stroke)?;
        positive(&path(section, "joint_radius_m"), self.joint_radius_m)?;
        positive(&path(section, "tip_length_m"), self.tip_length_m)?;
        // Leg travel must stay a small fraction of the joint radius, or the platform would
        // tilt by tens of degrees and the flexure model (centre on the axis) would not hold.
        let travel = self.amplification * self.stroke_m;
        if travel > 0.1 * self.joint_radius_m {
            return Err(ModelError::invalid(
                path(section, "joint_radius_m"),
                format!(
                    "must be >= 10 × the leg travel amplification·stroke_m = {travel} m (got {})",
                    self.joint_radius_m
                ),
            ));
        }
        let field = path(section, "actuator_angles_deg");
        if !self.actuator_angles_deg.iter().all(|a| a.is_finite()) {
            return Err(ModelError::invalid(
                field,
                format!("must be finite (got {:?})", self.actuator_angles_deg),
            ));
        }
        // The plane through the joints is `c = Σd/3, p = ⅔/r Σd cos, q = ⅔/r Σd sin` iff
        // Σcos = Σsin = Σcos·sin = 0 and Σcos² = Σsin² = 3/2: three directions 120° apart.
        let (c, s) = self.cos_sin();
        let sum = |f: &dyn Fn(usize) -> f64| (0..3).map(f).sum::<f64>();
        let sym = sum(&|i| c[i]).abs()
            + sum(&|i| s[i]).abs()
            + sum(&|i| c[i] * s[i]).abs()
            + (sum(&|i| c[i] * c[i]) - 1.5).abs()
            + (sum(&|i| s[i] * s[i]) - 1.5).abs();
        if sym.is_nan() || sym > 1e-9 {
            return Err(ModelError::invalid(
                field,
                format!(
                    "must be three directions 120° apart (got {:?})",
                    self.actuator_angles_deg
                ),
            ));
        }
        Ok(())
    }

    fn cos_sin(&self) -> ([f64; 3], [f64; 3]) {
        let r = self.actuator_angles_deg.map(f64::to_radians);
        (r.map(f64::cos), r.map(f64::sin))
    }
}

/// The manipulator model. Extensions are measured from neutral (half stroke, mid voltage) so
/// that a zero command means "tip where the hand puts it" and the symmetric limit
/// `|e_i| ≤ stroke/2` describes the whole workspace.
#[derive(Debug, Clone, PartialEq)]
pub struct Manipulator {
    cfg: ManipulatorConfig,
    cos: [f64; 3],
    sin: [f64; 3],
    half_stroke_m: f64,
    /// No tip displacement component can exceed this in the workspace, m (bisection bracket).
    reach_bound_m: f64,
}

impl Manipulator {
    pub fn new(cfg: &ManipulatorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let (cos, sin) = cfg.cos_sin();
        let travel = cfg.amplification * cfg.stroke_m;
        Ok(Self {
            cfg: cfg.clone(),
            cos,
            sin,
            half_stroke_m: cfg.stroke_m / 2.0,
            // Axial ≤ travel/2 + L(1 − n_z); lateral ≤ L·tilt with tilt ≤ (2/√3)·travel/r·….
            // Twice the linear bound of both is a safe margin for the small tilts allowed.
            reach_bound_m: 2.0 * travel * (1.0 + cfg.tip_length_m / cfg.joint_radius_m),
        })
    }

    pub fn config(&self) -> &ManipulatorConfig {
        &self.cfg
    }

    /// Largest extension from neutral either way, m.
    pub fn half_stroke_m(&self) -> f64 {
        self.half_stroke_m
    }

    /// An upper bound on every component of a reachable tip displacement, m.
    pub fn reach_bound_m(&self) -> f64 {
        self.reach_bound_m
    }

    /// Radius of the largest disc around neutral in the lateral plane (z = 0) that the tip
    /// reaches in every direction, m. The weakest direction is toward a leg: there that leg
    /// alone carries the tilt, `r·tan(tilt)`, plus the lift `L(1 − cos(tilt))` that keeps the
    /// tip at z = 0 as it swings on its sphere, so the reach is `L·sin(tilt)` at the tilt where
    /// the two fill the half leg travel `D` (solved by bisection: the sum grows with the tilt).
    pub fn lateral_reach_m(&self) -> f64 {
        let (r, l) = (self.cfg.joint_radius_m, self.cfg.tip_length_m);
        let d = self.cfg.amplification * self.half_stroke_m;
        let need = |rho: f64| {
            let nz = (1.0 - rho * rho).sqrt();
            r * rho / nz + l * rho * rho / (1.0 + nz) - d
        };
        let (mut lo, mut hi) = (0.0_f64, (d / r).min(0.999));
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if need(mid) <= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo * l
    }

    /// Leg travels from neutral `d_i` → platform (c, p, q) → tip displacement.
    fn tip_from_legs(&self, d: &[f64; 3]) -> [f64; 3] {
        let r = self.cfg.joint_radius_m;
        let l = self.cfg.tip_length_m;
        let c = (d[0] + d[1] + d[2]) / 3.0;
        let p = (2.0 / (3.0 * r)) * (0..3).map(|i| d[i] * self.cos[i]).sum::<f64>();
        let q = (2.0 / (3.0 * r)) * (0..3).map(|i| d[i] * self.sin[i]).sum::<f64>();
        let t2 = p * p + q * q;
        let s = (1.0 + t2).sqrt();
        // L(1/s − 1) = −L·t²/(s(1+s)), without the cancellation of 1/s − 1 near 1.
        [-l * p / s, -l * q / s, c - l * t2 / (s * (1.0 + s))]
    }

    /// Tip displacement (body frame, z along the tool axis) from stack extensions from neutral.
    pub fn forward(&self, ext_from_neutral_m: &[f64; 3]) -> [f64; 3] {
        let a = self.cfg.amplification;
        self.tip_from_legs(&ext_from_neutral_m.map(|e| a * e))
    }

    /// Stack extensions from neutral that put the tip at displacement `tip_m` (body frame),
    /// closed form. A lateral displacement at or beyond the tip length has no solution; it
    /// gives non-finite extensions, which [`Self::in_workspace`] rejects.
    pub fn inverse(&self, tip_m: &[f64; 3]) -> [f64; 3] {
        let r = self.cfg.joint_radius_m;
        let l = self.cfg.tip_length_m;
        let a = self.cfg.amplification;
        let [x, y, z] = *tip_m;
        let (nx, ny) = (x / l, y / l);
        let rho2 = nx * nx + ny * ny;
        let nz = if rho2 < 1.0 {
            (1.0 - rho2).sqrt()
        } else {
            f64::NAN
        };
        let (p, q) = (-nx / nz, -ny / nz);
        // L(1 − n_z) = L·ρ²/(1 + n_z), without cancellation.
        let c = z + l * rho2 / (1.0 + nz);
        [0, 1, 2].map(|i| (c + r * (p * self.cos[i] + q * self.sin[i])) / a)
    }

    /// Drive voltages for extensions from neutral. Clamped to the drive range, and a
    /// non-finite extension maps to neutral, so whatever reaches the amplifier is safe.
    pub fn volts_from_ext(&self, ext_from_neutral_m: &[f64; 3]) -> [f64; 3] {
        let full = self.cfg.volts_per_stroke;
        ext_from_neutral_m.map(|e| {
            let v = 0.5 * full + e * full / self.cfg.stroke_m;
            if v.is_finite() {
                v.clamp(0.0, full)
            } else {
                0.5 * full
            }
        })
    }

    /// Extensions from neutral produced by drive voltages (inverse of [`Self::volts_from_ext`]
    /// inside the drive range).
    pub fn ext_from_volts(&self, volts: &[f64; 3]) -> [f64; 3] {
        let full = self.cfg.volts_per_stroke;
        volts.map(|v| (v - 0.5 * full) * self.cfg.stroke_m / full)
    }

    /// Whether the inverse of `tip_m` exists and every extension is within the stroke.
    pub fn in_workspace(&self, tip_m: &[f64; 3]) -> bool {
        tip_m.iter().all(|v| v.is_finite())
            && self
                .inverse(tip_m)
                .iter()
                .all(|e| e.abs() <= self.half_stroke_m)
    }

    /// Scales a displacement toward neutral until every stack is within its stroke.
    ///
    /// Scaling (rather than clipping each stack) keeps the direction of the correction, so a
    /// saturated command still pushes the tip the right way. The kinematics is not linear,
    /// so the scale is found by bisection along the ray (neutral is inside, and the ray leaves
    /// the workspace once: each leg's travel is monotone in the scale for tilts this small);
    /// 64 halvings of a bracket no larger than [`Self::reach_bound_m`] put it within 1e-19 m
    /// of the boundary, always on the inside. Non-finite input gives neutral.
    /// Returns the clamped displacement and whether it was changed.
    pub fn clamp_to_workspace(&self, tip_m: &[f64; 3]) -> ([f64; 3], bool) {
        if !tip_m.iter().all(|v| v.is_finite()) {
            return ([0.0; 3], true);
        }
        if self.in_workspace(tip_m) {
            return (*tip_m, false);
        }
        // Normalise first so that huge (but finite) inputs cannot overflow in the kinematics.
        // `n > 0` here: the zero displacement is in the workspace.
        let n = tip_m.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let u = tip_m.map(|v| v / n);
        // Along `u` (largest component ±1) nothing beyond the reach bound is reachable.
        let (mut lo, mut hi) = (0.0_f64, n.min(self.reach_bound_m));
        if self.in_workspace(&u.map(|v| v * hi)) {
            // Only if n ≤ reach bound and the far point is inside after all (rounding at the
            // boundary): then the input itself was inside — handled above. Defensive.
            lo = hi;
        }
        for _ in 0..64 {
            if hi - lo <= f64::EPSILON * hi {
                break;
            }
            let mid = 0.5 * (lo + hi);
            if self.in_workspace(&u.map(|v| v * mid)) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (u.map(|v| v * lo), true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn m() -> Manipulator {
        Manipulator::new(&ManipulatorConfig::default()).unwrap()
    }

    fn norm(v: &[f64; 3]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    fn sub(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
        [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
    }

    #[test]
    fn forward_inverse_round_trip() {
        let m = m();
        for x in [
            [1e-5, 0.0, 0.0],
            [0.0, -3e-5, 0.0],
            [0.0, 0.0, 2e-5],
            [1.3e-5, -7e-6, 4.2e-5],
            [3e-4, 1e-4, -2e-5],
            // Far outside the stroke, but the closed forms still invert each other.
            [5e-3, -2e-3, 1e-3],
        ] {
            let back = m.forward(&m.inverse(&x));
            assert!(
                norm(&sub(&back, &x)) <= 1e-14 * norm(&x),
                "{x:?} → {back:?}"
            );
        }
    }

    #[test]
    fn single_leg_and_axial_geometry() {
        // Leg 1 (at 90°) alone: the platform tilts about x, its +y edge up, so the normal —
        // and the tip, L ahead — swings toward −y; the centre rises by d/3.
        let m = m();
        let (r, l, a) = (8e-3, 45.15e-3, 9.4);
        let e = 1e-6;
        let t = m.forward(&[e, 0.0, 0.0]);
        let q = 2.0 * a * e / (3.0 * r);
        let s = (1.0 + q * q).sqrt();
        assert!(t[0].abs() < 1e-20);
        assert!((t[1] + l * q / s).abs() < 1e-18, "{t:?}");
        assert!((t[2] - (a * e / 3.0 - l * (1.0 - 1.0 / s))).abs() < 5e-17);
        // The lever: lateral motion is L/r·(2/3) times the leg travel, not the axial 1/3.
        assert!((t[1].abs() / (a * e) / (2.0 * l / (3.0 * r)) - 1.0).abs() < 1e-5);
        // Pure z: all three extend equally by z/A, exactly.
        for ei in m.inverse(&[0.0, 0.0, 9.4e-6]) {
            assert!((ei - 1e-6).abs() < 1e-20);
        }
    }

    #[test]
    fn workspace_is_the_seeds() {
        // [NTU] "Workspace Analysis": X_max = Y_max = 650 µm, Z_max = 100 µm (> 100 µm
        // total stroke), tremor space ⌀50 µm.
        let m = m();
        let reach = m.lateral_reach_m();
        assert!((2.0 * reach - 650e-6).abs() < 2e-6, "lateral ⌀ {reach}");
        // Every direction in the lateral plane reaches the disc, and not much further.
        for k in 0..72 {
            let a = (k as f64 * 5.0).to_radians();
            let dir = [a.cos(), a.sin(), 0.0];
            assert!(m.in_workspace(&dir.map(|v| v * reach * 0.999_999)), "{k}");
            let (c, sat) = m.clamp_to_workspace(&dir.map(|v| v * 1e-3));
            assert!(sat);
            let rr = norm(&c);
            // The hexagon's corners are 2/√3 of its apothem away.
            assert!(rr >= reach * 0.999_999 && rr <= reach * 1.16, "{k}: {rr}");
        }
        // Axial: the whole leg travel, 117.5 µm.
        let (z_hi, _) = m.clamp_to_workspace(&[0.0, 0.0, 1.0]);
        let (z_lo, _) = m.clamp_to_workspace(&[0.0, 0.0, -1.0]);
        assert!(((z_hi[2] - z_lo[2]) - 9.4 * 12.5e-6).abs() < 1e-12);
        // The tremor space ⌀50 µm fits with the whole axial travel but 25 µm to spare.
        for k in 0..36 {
            let a = (k as f64 * 10.0).to_radians();
            for z in [-45e-6, 0.0, 45e-6] {
                assert!(m.in_workspace(&[25e-6 * a.cos(), 25e-6 * a.sin(), z]));
            }
        }
    }

    #[test]
    fn volts_map_neutral_and_limits() {
        let m = m();
        assert_eq!(m.volts_from_ext(&[0.0; 3]), [50.0; 3]);
        let v = m.volts_from_ext(&[6.25e-6, -6.25e-6, 1.0]);
        assert!((v[0] - 100.0).abs() < 1e-12 && v[1].abs() < 1e-12 && v[2] == 100.0);
        assert_eq!(m.volts_from_ext(&[f64::NAN; 3]), [50.0; 3]);
        let e = m.ext_from_volts(&[75.0, 50.0, 0.0]);
        assert!((e[0] - 3.125e-6).abs() < 1e-18 && e[1] == 0.0 && (e[2] + 6.25e-6).abs() < 1e-18);
    }

    #[test]
    fn clamp_keeps_direction_and_flags() {
        let m = m();
        let small = [1e-6, 2e-6, 3e-6];
        assert_eq!(m.clamp_to_workspace(&small), (small, false));
        for big in [
            [1e-3, -2e-3, 5e-4],
            [4e-4, 0.0, 0.0],
            [0.0, 0.0, -1e-4],
            [0.1, 0.1, 0.1],
        ] {
            let (c, sat) = m.clamp_to_workspace(&big);
            assert!(sat);
            let n = big.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
            let k = c.iter().fold(0.0_f64, |a, v| a.max(v.abs())) / n;
            assert!(k > 0.0 && k < 1.0);
            for i in 0..3 {
                assert!((c[i] - k * big[i]).abs() <= 1e-15 * n, "{big:?} → {c:?}");
            }
            // On the boundary: the busiest stack is at its stop.
            let e = m.inverse(&c);
            let emax = e.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
            assert!(emax <= m.half_stroke_m() && emax > (1.0 - 1e-12) * m.half_stroke_m());
        }
        assert_eq!(
            m.clamp_to_workspace(&[f64::NAN, 0.0, 0.0]),
            ([0.0; 3], true)
        );
        assert_eq!(
            m.clamp_to_workspace(&[0.0, f64::INFINITY, 0.0]),
            ([0.0; 3], true)
        );
        // Beyond the tip length the inverse has no solution: outside, and clamped inside.
        assert!(!m.in_workspace(&[0.05, 0.0, 0.0]));
        assert!(m.inverse(&[0.05, 0.0, 0.0]).iter().all(|e| e.is_nan()));
        assert!(m.in_workspace(&m.clamp_to_workspace(&[0.05, 0.0, 0.0]).0));
    }

    #[test]
    fn rejects_bad_config() {
        let mut c = ManipulatorConfig {
            actuator_angles_deg: [0.0, 90.0, 180.0],
            ..Default::default()
        };
        let e = Manipulator::new(&c).unwrap_err().to_string();
        assert!(e.starts_with("manipulator.actuator_angles_deg:"), "{e}");
        c = ManipulatorConfig {
            actuator_angles_deg: [10.0, 130.0, 250.0],
            ..Default::default()
        };
        assert!(Manipulator::new(&c).is_ok());
        c.stroke_m = 0.0;
        assert!(c
            .validate_in("actuation.manipulator")
            .unwrap_err()
            .to_string()
            .starts_with("actuation.manipulator.stroke_m:"));
        for (f, name) in [
            (
                (|c: &mut ManipulatorConfig| c.tip_length_m = f64::NAN) as fn(&mut _),
                "tip_length_m",
            ),
            (|c| c.joint_radius_m = -1.0, "joint_radius_m"),
            // 117.5 µm of leg travel on a 1 mm radius would tilt the platform by 7°.
            (|c| c.joint_radius_m = 1e-3, "joint_radius_m"),
        ] {
            let mut c = ManipulatorConfig::default();
            f(&mut c);
            let e = Manipulator::new(&c).unwrap_err().to_string();
            assert!(e.starts_with(&format!("manipulator.{name}:")), "{e}");
        }
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -1e-3..1e-3f64,
            2 => proptest::num::f64::ANY,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-f64::MAX),
        ]
    }

    proptest! {
        #[test]
        fn clamped_tip_is_within_stroke(x in any_f64(), y in any_f64(), z in any_f64()) {
            let m = m();
            let tip = [x, y, z];
            let (c, sat) = m.clamp_to_workspace(&tip);
            prop_assert!(c.iter().all(|v| v.is_finite()));
            prop_assert!(m.in_workspace(&c), "{:?} → {:?}", tip, c);
            if !tip.iter().all(|v| v.is_finite()) {
                prop_assert!(sat);
                prop_assert_eq!(c, [0.0; 3]);
            } else if !sat {
                prop_assert_eq!(c, tip);
            }
            let e = m.inverse(&c);
            prop_assert!(e.iter().all(|e| e.is_finite() && e.abs() <= m.half_stroke_m()));
            let v = m.volts_from_ext(&e);
            prop_assert!(v.iter().all(|v| (0.0..=100.0).contains(v)));
        }

        #[test]
        fn round_trip_is_exact(x in -4e-4..4e-4f64, y in -4e-4..4e-4f64, z in -1e-4..1e-4f64) {
            let m = m();
            let t = [x, y, z];
            let b = m.forward(&m.inverse(&t));
            prop_assert!(norm(&sub(&b, &t)) <= 1e-14 * norm(&t).max(1e-12), "{:?} → {:?}", t, b);
        }

        #[test]
        fn stack_space_round_trip(e0 in -6.25e-6..6.25e-6f64, e1 in -6.25e-6..6.25e-6f64,
                                  e2 in -6.25e-6..6.25e-6f64) {
            // Every stack state is a workspace point, and the inverse recovers it.
            let m = m();
            let e = [e0, e1, e2];
            let t = m.forward(&e);
            let back = m.inverse(&t);
            prop_assert!(norm(&sub(&back, &e)) <= 1e-18, "{:?} → {:?}", e, back);
        }
    }
}
