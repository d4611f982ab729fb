//! Kinematics and limits of the 3-DOF parallel piezo manipulator between handle and tip.

use crate::error::{path, positive, ModelError};
use serde::{Deserialize, Serialize};

/// Geometry and drive of the manipulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ManipulatorConfig {
    /// Mechanical amplification from piezo extension to tip displacement (NTU design: 9.4×).
    pub amplification: f64,
    /// Full stroke of one piezo stack over the whole drive range, m.
    pub stroke_m: f64,
    /// Drive voltage that produces the full stroke; the drive range is `0..volts_per_stroke`.
    pub volts_per_stroke: f64,
    /// Direction of each actuator around the tool axis, degrees. Must be three directions
    /// 120° apart, which is what makes the closed-form inverse exact.
    pub actuator_angles_deg: [f64; 3],
}

impl Default for ManipulatorConfig {
    fn default() -> Self {
        Self {
            amplification: 9.4,
            stroke_m: 12.5e-6,
            volts_per_stroke: 100.0,
            actuator_angles_deg: [90.0, 210.0, 330.0],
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
        let field = path(section, "actuator_angles_deg");
        if !self.actuator_angles_deg.iter().all(|a| a.is_finite()) {
            return Err(ModelError::invalid(
                field,
                format!("must be finite (got {:?})", self.actuator_angles_deg),
            ));
        }
        // The closed forms are mutual inverses iff Σcos = Σsin = Σcos·sin = 0 and
        // Σcos² = Σsin² = 3/2, i.e. three directions 120° apart.
        let (c, s) = self.cos_sin();
        let sum = |f: &dyn Fn(usize) -> f64| (0..3).map(f).sum::<f64>();
        let sym = sum(&|i| c[i]).abs()
            + sum(&|i| s[i]).abs()
            + sum(&|i| c[i] * s[i]).abs()
            + (sum(&|i| c[i] * c[i]) - 1.5).abs()
            + (sum(&|i| s[i] * s[i]) - 1.5).abs();
        if sym > 1e-9 {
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
}

impl Manipulator {
    pub fn new(cfg: &ManipulatorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let (cos, sin) = cfg.cos_sin();
        Ok(Self {
            cfg: cfg.clone(),
            cos,
            sin,
            half_stroke_m: cfg.stroke_m / 2.0,
        })
    }

    pub fn config(&self) -> &ManipulatorConfig {
        &self.cfg
    }

    /// Largest extension from neutral either way, m.
    pub fn half_stroke_m(&self) -> f64 {
        self.half_stroke_m
    }

    /// Tip displacement (body frame, z along the tool axis) from piezo extensions from neutral.
    pub fn forward(&self, ext_from_neutral_m: &[f64; 3]) -> [f64; 3] {
        let a = self.cfg.amplification;
        let e = ext_from_neutral_m;
        let sx: f64 = (0..3).map(|i| e[i] * self.cos[i]).sum();
        let sy: f64 = (0..3).map(|i| e[i] * self.sin[i]).sum();
        let sz: f64 = e.iter().sum();
        [
            a * (2.0 / 3.0) * sx,
            a * (2.0 / 3.0) * sy,
            a * (1.0 / 3.0) * sz,
        ]
    }

    /// Piezo extensions from neutral that produce tip displacement `tip_m` (body frame).
    pub fn inverse(&self, tip_m: &[f64; 3]) -> [f64; 3] {
        let a = self.cfg.amplification;
        let [x, y, z] = *tip_m;
        [0, 1, 2].map(|i| (z + x * self.cos[i] + y * self.sin[i]) / a)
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

    /// Whether every extension of `tip_m` is within the stroke.
    pub fn in_workspace(&self, tip_m: &[f64; 3]) -> bool {
        tip_m.iter().all(|v| v.is_finite())
            && self
                .inverse(tip_m)
                .iter()
                .all(|e| e.abs() <= self.half_stroke_m)
    }

    /// Scales a displacement toward neutral until every piezo is within its stroke.
    ///
    /// Scaling (rather than clipping each piezo) keeps the direction of the correction, so a
    /// saturated command still pushes the tip the right way. Non-finite input gives neutral.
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
        let m_u = self.inverse(&u).iter().fold(0.0_f64, |m, e| m.max(e.abs()));
        if m_u.is_nan() || m_u <= 0.0 {
            return ([0.0; 3], true);
        }
        // Largest scale of the unit direction that fits, a hair inside so that rounding in a
        // later `inverse` cannot land the clamped point just outside the stroke.
        let s = self.half_stroke_m / m_u * (1.0 - 1e-12);
        (u.map(|v| v * s), true)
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

    #[test]
    fn forward_inverse_round_trip() {
        let m = m();
        for x in [
            [1e-5, 0.0, 0.0],
            [0.0, -3e-5, 0.0],
            [0.0, 0.0, 2e-5],
            [1.3e-5, -7e-6, 4.2e-5],
            [1.0, 2.0, 3.0],
        ] {
            let back = m.forward(&m.inverse(&x));
            let err = norm(&[back[0] - x[0], back[1] - x[1], back[2] - x[2]]);
            assert!(err <= 1e-15 * norm(&x), "{x:?} → {back:?}");
        }
    }

    #[test]
    fn single_piezo_geometry() {
        // Actuator 1 at 90°: extending it alone moves the tip along +y and +z.
        let m = m();
        let t = m.forward(&[1e-6, 0.0, 0.0]);
        assert!(t[0].abs() < 1e-20);
        assert!((t[1] - 9.4 * 2.0 / 3.0 * 1e-6).abs() < 1e-18);
        assert!((t[2] - 9.4 / 3.0 * 1e-6).abs() < 1e-18);
        // Pure z: all three extend equally by z/A.
        let e = m.inverse(&[0.0, 0.0, 9.4e-6]);
        for ei in e {
            assert!((ei - 1e-6).abs() < 1e-20);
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
        let big = [1e-3, -2e-3, 5e-4];
        let (c, sat) = m.clamp_to_workspace(&big);
        assert!(sat);
        let k = c[0] / big[0];
        assert!(k > 0.0 && k < 1.0);
        for i in 0..3 {
            assert!((c[i] - k * big[i]).abs() <= 1e-15 * big[i].abs());
        }
        let e = m.inverse(&c);
        let emax = e.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
        assert!(emax <= m.half_stroke_m() && emax > 0.999 * m.half_stroke_m());
        assert_eq!(
            m.clamp_to_workspace(&[f64::NAN, 0.0, 0.0]),
            ([0.0; 3], true)
        );
        assert_eq!(
            m.clamp_to_workspace(&[0.0, f64::INFINITY, 0.0]),
            ([0.0; 3], true)
        );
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
            let v = m.volts_from_ext(&m.inverse(&c));
            prop_assert!(v.iter().all(|v| (0.0..=100.0).contains(v)));
        }

        #[test]
        fn round_trip_is_exact(x in -1e-3..1e-3f64, y in -1e-3..1e-3f64, z in -1e-3..1e-3f64) {
            let m = m();
            let t = [x, y, z];
            let b = m.forward(&m.inverse(&t));
            let err = norm(&[b[0] - x, b[1] - y, b[2] - z]);
            prop_assert!(err <= 1e-15 * norm(&t), "{:?} → {:?}", t, b);
        }
    }
}
