//! Accelerometer and magnetometer calibration: the file the sensing stage loads, the models it
//! evaluates, and the pure fits `steadytip calibrate` uses to make it ([NTU], "Accelerometer
//! model", "Phenomenological modeling").
//!
//! # File format (TOML, `format = "steadytip-calibration-1"`)
//!
//! ```toml
//! format = "steadytip-calibration-1"
//! model = "phenomenological"      # which accelerometer model the sensing stage uses:
//!                                  # "linear" or "phenomenological" (needs its section)
//! gravity_mps2 = 9.80665           # one g, m/s² (optional, default standard gravity)
//!
//! [linear]                         # six-position calibration, per channel (RawSample::accel_v order)
//! bias_v = [6 × V]                 # B  = (V₊g + V₋g)/2
//! scale_v_per_g = [6 × V/g]        # SF = (V₊g − V₋g)/2
//!
//! [phenomenological]               # optional: [NTU]'s cross-axis model, per channel c
//! bias_v = [6]                     # B_c
//! inplane_v_per_g = [6]            # g_c(u_o) = inplane_v_per_g·u_o + inplane_v_per_g2·u_o²
//! inplane_v_per_g2 = [6]
//! normal_v_per_g = [6]             # h_c(u_n) = normal_v_per_g·u_n + normal_v_per_g2·u_n²
//! normal_v_per_g2 = [6]
//! scale_v_per_g = [6]              # SF_c(u_n) = r0 + r1·u_n + r2·u_n²
//! scale_normal_v_per_g = [6]       # r1
//! scale_normal_v_per_g2 = [6]      # r2
//!
//! [temperature]                    # optional: B(T) = B + bias_v_per_c·(T − reference_c),
//! reference_c = 25.0               #           SF(T) = SF·(1 + scale_per_c·(T − reference_c))
//! bias_v_per_c = [6]               # (applies to whichever model is used)
//! scale_per_c = [6]
//!
//! [mag]                            # optional: hard/soft iron, B = soft_iron·(B_nominal − hard_iron)
//! hard_iron_ut = [3]
//! soft_iron = [[3], [3], [3]]      # rows
//!
//! [fit]                            # optional, informational only (what `steadytip calibrate` found)
//! ```
//!
//! The phenomenological model of channel `c` is
//! `A_c = (V_c − B_c − g_c(u_o) − h_c(u_n)) / SF_c(u_n) · g`, where `u_o` is the other in-plane
//! axis of the same chip and `u_n` the chip normal, both in g from the **linear** calibration
//! ([NTU] writes them in the other axes' volts; at ≈ 1 V/g that is the same number): `u_o`
//! is the linear value of the chip's sibling channel (`c ^ 1`), `u_n` the mean of the two
//! channels (on the other chips) that sense the normal axis. If an input channel is invalid its
//! partner sensing the same axis is used; with none, the channel is invalid.

use crate::error::{finite, non_zero, positive, ModelError};
use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};
use steadytip_contract::ACCEL_AXES;

/// The `format` string of the files this version reads and writes.
pub const FORMAT: &str = "steadytip-calibration-1";

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY_MPS2: f64 = 9.80665;

/// Which accelerometer model the sensing stage evaluates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AccelModel {
    #[default]
    Linear,
    Phenomenological,
}

/// Six-position linear calibration, per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearCal {
    /// Zero-g output `B`, V.
    pub bias_v: [f64; 6],
    /// Sensitivity `SF`, V/g (signed).
    pub scale_v_per_g: [f64; 6],
}

/// [NTU]'s phenomenological model, per channel (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PhenCal {
    pub bias_v: [f64; 6],
    pub inplane_v_per_g: [f64; 6],
    pub inplane_v_per_g2: [f64; 6],
    pub normal_v_per_g: [f64; 6],
    pub normal_v_per_g2: [f64; 6],
    pub scale_v_per_g: [f64; 6],
    pub scale_normal_v_per_g: [f64; 6],
    pub scale_normal_v_per_g2: [f64; 6],
}

/// Linear temperature dependence of bias and scale factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TempCal {
    pub reference_c: f64,
    pub bias_v_per_c: [f64; 6],
    pub scale_per_c: [f64; 6],
}

/// Magnetometer hard and soft iron: `B = soft_iron · (B_nominal − hard_iron)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagCal {
    pub hard_iron_ut: [f64; 3],
    pub soft_iron: [[f64; 3]; 3],
}

/// What the fit found (not used by the sensing stage).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FitInfo {
    pub source: String,
    pub static_segments: usize,
    pub linear_rmse_mps2: Option<f64>,
    pub phenomenological_rmse_mps2: Option<f64>,
    pub note: String,
}

/// A calibration file (see the module docs for the format).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub format: String,
    #[serde(default)]
    pub model: AccelModel,
    #[serde(default = "standard_gravity")]
    pub gravity_mps2: f64,
    pub linear: LinearCal,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phenomenological: Option<PhenCal>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<TempCal>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mag: Option<MagCal>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitInfo>,
}

fn standard_gravity() -> f64 {
    STANDARD_GRAVITY_MPS2
}

fn all_finite(field: &str, v: &[f64]) -> Result<(), ModelError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(())
}

/// Channel that senses the same body axis as `c` on another chip.
pub fn partner(c: usize) -> usize {
    (0..6)
        .find(|&k| k / 2 != c / 2 && ACCEL_AXES[k] == ACCEL_AXES[c])
        .expect("every axis is sensed by two chips")
}

/// Body axis normal to the chip of channel `c`.
pub fn normal_axis(c: usize) -> usize {
    let chip = c / 2;
    3 - ACCEL_AXES[2 * chip] - ACCEL_AXES[2 * chip + 1]
}

/// The two channels sensing body axis `axis`.
pub fn axis_channels(axis: usize) -> [usize; 2] {
    let a = (0..6)
        .find(|&k| ACCEL_AXES[k] == axis)
        .expect("axis sensed");
    [a, partner(a)]
}

/// Regressor row of the phenomenological model:
/// `V = B + c1·u_o + c2·u_o² + d1·u_n + d2·u_n² + (r0 + r1·u_n + r2·u_n²)·u_a`.
pub fn phen_row(u_o: f64, u_n: f64, u_a: f64) -> [f64; 8] {
    [
        1.0,
        u_o,
        u_o * u_o,
        u_n,
        u_n * u_n,
        u_a,
        u_n * u_a,
        u_n * u_n * u_a,
    ]
}

impl PhenCal {
    /// Coefficients of channel `c` in [`phen_row`] order.
    pub fn coeffs(&self, c: usize) -> [f64; 8] {
        [
            self.bias_v[c],
            self.inplane_v_per_g[c],
            self.inplane_v_per_g2[c],
            self.normal_v_per_g[c],
            self.normal_v_per_g2[c],
            self.scale_v_per_g[c],
            self.scale_normal_v_per_g[c],
            self.scale_normal_v_per_g2[c],
        ]
    }

    pub fn set_coeffs(&mut self, c: usize, p: &[f64; 8]) {
        self.bias_v[c] = p[0];
        self.inplane_v_per_g[c] = p[1];
        self.inplane_v_per_g2[c] = p[2];
        self.normal_v_per_g[c] = p[3];
        self.normal_v_per_g2[c] = p[4];
        self.scale_v_per_g[c] = p[5];
        self.scale_normal_v_per_g[c] = p[6];
        self.scale_normal_v_per_g2[c] = p[7];
    }

    /// `(bias V, scale V/g)` of channel `c` at the given cross-axis inputs (g).
    pub fn bias_scale(&self, c: usize, u_o: f64, u_n: f64) -> (f64, f64) {
        let p = self.coeffs(c);
        (
            p[0] + p[1] * u_o + p[2] * u_o * u_o + p[3] * u_n + p[4] * u_n * u_n,
            p[5] + p[6] * u_n + p[7] * u_n * u_n,
        )
    }
}

impl Calibration {
    /// A linear calibration with the given numbers and nothing else.
    pub fn linear(bias_v: [f64; 6], scale_v_per_g: [f64; 6]) -> Self {
        Self {
            format: FORMAT.into(),
            model: AccelModel::Linear,
            gravity_mps2: STANDARD_GRAVITY_MPS2,
            linear: LinearCal {
                bias_v,
                scale_v_per_g,
            },
            phenomenological: None,
            temperature: None,
            mag: None,
            fit: None,
        }
    }

    /// Parses and validates a calibration file's text; `name` is used in messages.
    pub fn from_toml(name: &str, text: &str) -> Result<Self, ModelError> {
        let c: Calibration = toml::from_str(text)
            .map_err(|e| ModelError::InvalidData(format!("calibration file {name}: {e}")))?;
        c.validate()
            .map_err(|e| ModelError::InvalidData(format!("calibration file {name}: {e}")))?;
        Ok(c)
    }

    /// The file text, with a comment line naming the format.
    pub fn to_toml(&self) -> String {
        format!(
            "# steadytip calibration file ({FORMAT}): see steadytip_models::calibration for the \
             format.\n{}",
            toml::to_string(self).expect("plain data")
        )
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        if self.format != FORMAT {
            return Err(ModelError::invalid(
                "format",
                format!("must be \"{FORMAT}\" (got \"{}\")", self.format),
            ));
        }
        positive("gravity_mps2", self.gravity_mps2)?;
        all_finite("linear.bias_v", &self.linear.bias_v)?;
        for (i, v) in self.linear.scale_v_per_g.iter().enumerate() {
            non_zero(&format!("linear.scale_v_per_g[{i}]"), *v)?;
        }
        if let Some(p) = &self.phenomenological {
            for (name, a) in [
                ("bias_v", &p.bias_v),
                ("inplane_v_per_g", &p.inplane_v_per_g),
                ("inplane_v_per_g2", &p.inplane_v_per_g2),
                ("normal_v_per_g", &p.normal_v_per_g),
                ("normal_v_per_g2", &p.normal_v_per_g2),
                ("scale_normal_v_per_g", &p.scale_normal_v_per_g),
                ("scale_normal_v_per_g2", &p.scale_normal_v_per_g2),
            ] {
                all_finite(&format!("phenomenological.{name}"), a)?;
            }
            for c in 0..6 {
                non_zero(
                    &format!("phenomenological.scale_v_per_g[{c}]"),
                    p.scale_v_per_g[c],
                )?;
                // The scale factor must keep its sign over the whole ±1 g of the normal axis,
                // or the model divides by ~0 somewhere in the range.
                for u in [-1.0, -0.5, 0.0, 0.5, 1.0] {
                    let (_, sf) = p.bias_scale(c, 0.0, u);
                    if sf * p.scale_v_per_g[c] <= 0.0 || sf.abs() < 0.5 * p.scale_v_per_g[c].abs() {
                        return Err(ModelError::invalid(
                            format!("phenomenological.scale_normal_v_per_g[{c}]"),
                            format!("scale factor at u_n = {u} g is {sf} V/g: not usable"),
                        ));
                    }
                }
            }
        } else if self.model == AccelModel::Phenomenological {
            return Err(ModelError::invalid(
                "model",
                "\"phenomenological\" needs a [phenomenological] section",
            ));
        }
        if let Some(t) = &self.temperature {
            finite("temperature.reference_c", t.reference_c)?;
            all_finite("temperature.bias_v_per_c", &t.bias_v_per_c)?;
            all_finite("temperature.scale_per_c", &t.scale_per_c)?;
        }
        if let Some(m) = &self.mag {
            all_finite("mag.hard_iron_ut", &m.hard_iron_ut)?;
            for (i, r) in m.soft_iron.iter().enumerate() {
                all_finite(&format!("mag.soft_iron[{i}]"), r)?;
            }
            let det = Matrix3::from_fn(|i, j| m.soft_iron[i][j]).determinant();
            if !(det.is_finite() && det.abs() > 1e-6) {
                return Err(ModelError::invalid(
                    "mag.soft_iron",
                    format!("must be invertible (determinant {det})"),
                ));
            }
        }
        Ok(())
    }

    /// `(ΔB V, scale multiplier)` of channel `c` at temperature `temp_c` (none: reference).
    fn temp_terms(&self, c: usize, temp_c: Option<f64>) -> (f64, f64) {
        match (&self.temperature, temp_c) {
            (Some(t), Some(tc)) if tc.is_finite() => {
                let d = tc - t.reference_c;
                (t.bias_v_per_c[c] * d, 1.0 + t.scale_per_c[c] * d)
            }
            _ => (0.0, 1.0),
        }
    }

    /// Linear-model values of all channels, g (`None` where the input is not `ok`).
    pub fn linear_g(&self, v: &[f64; 6], ok: &[bool; 6], temp_c: Option<f64>) -> [Option<f64>; 6] {
        std::array::from_fn(|c| {
            if !ok[c] {
                return None;
            }
            let (db, ks) = self.temp_terms(c, temp_c);
            let u = (v[c] - self.linear.bias_v[c] - db) / (self.linear.scale_v_per_g[c] * ks);
            u.is_finite().then_some(u)
        })
    }

    /// Calibrated specific force of every channel, m/s², with the configured model;
    /// `None` where the channel (or, for the phenomenological model, all sources of one of its
    /// cross-axis inputs) is not usable.
    pub fn accel_mps2(
        &self,
        v: &[f64; 6],
        ok: &[bool; 6],
        temp_c: Option<f64>,
    ) -> [Option<f64>; 6] {
        let lin = self.linear_g(v, ok, temp_c);
        let g = self.gravity_mps2;
        match (&self.model, &self.phenomenological) {
            (AccelModel::Phenomenological, Some(p)) => std::array::from_fn(|c| {
                lin[c]?;
                let (u_o, u_n) = cross_inputs(&lin, c)?;
                let (db, ks) = self.temp_terms(c, temp_c);
                let (b, sf) = p.bias_scale(c, u_o, u_n);
                let a = (v[c] - b - db) / (sf * ks) * g;
                a.is_finite().then_some(a)
            }),
            _ => lin.map(|u| u.map(|u| u * g)),
        }
    }

    /// Magnetometer correction of a field in nominal µT.
    pub fn mag_ut(&self, nominal_ut: [f64; 3]) -> [f64; 3] {
        match &self.mag {
            None => nominal_ut,
            Some(m) => {
                let d = Vector3::from(nominal_ut) - Vector3::from(m.hard_iron_ut);
                let w = Matrix3::from_fn(|i, j| m.soft_iron[i][j]);
                (w * d).into()
            }
        }
    }
}

/// `(u_o, u_n)` of channel `c` from the linear values (g) of all channels; `None` if an input
/// has no valid source.
pub fn cross_inputs(lin: &[Option<f64>; 6], c: usize) -> Option<(f64, f64)> {
    let sib = c ^ 1;
    let u_o = lin[sib].or(lin[partner(sib)])?;
    let [a, b] = axis_channels(normal_axis(c));
    let u_n = match (lin[a], lin[b]) {
        (Some(x), Some(y)) => 0.5 * (x + y),
        (Some(x), None) | (None, Some(x)) => x,
        (None, None) => return None,
    };
    Some((u_o, u_n))
}

/// Six-position linear calibration from the mean voltages with each channel's axis up and
/// down: `SF = (V₊g − V₋g)/2`, `B = (V₊g + V₋g)/2`.
pub fn linear_from_six(v_up: &[f64; 6], v_down: &[f64; 6]) -> LinearCal {
    LinearCal {
        bias_v: std::array::from_fn(|c| 0.5 * (v_up[c] + v_down[c])),
        scale_v_per_g: std::array::from_fn(|c| 0.5 * (v_up[c] - v_down[c])),
    }
}

/// Least-squares fit of one channel's phenomenological coefficients from
/// `(u_o, u_n, u_a, V)` points (u in g): errors if the points do not determine all eight.
pub fn fit_phen_channel(points: &[(f64, f64, f64, f64)]) -> Result<[f64; 8], ModelError> {
    if points.len() < 8 {
        return Err(ModelError::InvalidData(format!(
            "phenomenological fit needs at least 8 points (got {})",
            points.len()
        )));
    }
    let n = points.len();
    let mut rows = Vec::with_capacity(n * 8);
    let mut ys = Vec::with_capacity(n);
    for &(o, nn, a, v) in points {
        rows.extend_from_slice(&phen_row(o, nn, a));
        ys.push(v);
    }
    let x = DMatrix::from_row_slice(n, 8, &rows);
    let svd = x.svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    if smin.is_nan() || smin <= 1e-6 * smax {
        return Err(ModelError::InvalidData(format!(
            "phenomenological fit is not determined by these static positions (condition {:.1e}): \
             it needs tilted positions (the rolls of the calibration procedure) besides the six \
             ±g ones",
            smax / smin
        )));
    }
    let p = svd
        .solve(&DVector::from_vec(ys), 1e-12)
        .map_err(|e| ModelError::InvalidData(format!("least squares: {e}")))?;
    Ok(std::array::from_fn(|i| p[i]))
}

/// Ellipsoid fit of magnetometer readings (µT): hard iron = centre, soft iron = the symmetric
/// matrix that maps the ellipsoid onto a sphere of the same volume-equivalent radius.
pub fn fit_mag(points: &[[f64; 3]]) -> Result<MagCal, ModelError> {
    if points.len() < 20 {
        return Err(ModelError::InvalidData(format!(
            "magnetometer fit needs at least 20 orientations (got {})",
            points.len()
        )));
    }
    // x'Ax + b'x = 1 with A symmetric: 9 unknowns [a11 a22 a33 a12 a13 a23 b1 b2 b3].
    // Centred and scaled first for conditioning.
    let n = points.len() as f64;
    let mean: Vector3<f64> = points
        .iter()
        .map(|p| Vector3::from(*p))
        .sum::<Vector3<f64>>()
        / n;
    let scale = (points
        .iter()
        .map(|p| (Vector3::from(*p) - mean).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    if !(scale.is_finite() && scale > 0.0) {
        return Err(ModelError::InvalidData(
            "magnetometer readings do not vary".into(),
        ));
    }
    let mut rows = Vec::new();
    for p in points {
        let q = (Vector3::from(*p) - mean) / scale;
        let (x, y, z) = (q.x, q.y, q.z);
        rows.extend_from_slice(&[
            x * x,
            y * y,
            z * z,
            2.0 * x * y,
            2.0 * x * z,
            2.0 * y * z,
            x,
            y,
            z,
        ]);
    }
    let m = DMatrix::from_row_slice(points.len(), 9, &rows);
    let svd = m.svd(true, true);
    let (lo, hi) = (svd.singular_values.min(), svd.singular_values.max());
    if lo.is_nan() || lo <= 1e-6 * hi {
        return Err(ModelError::InvalidData(
            "magnetometer orientations do not cover enough directions for a hard/soft-iron fit"
                .into(),
        ));
    }
    let s = svd
        .solve(&DVector::from_element(points.len(), 1.0), 1e-12)
        .map_err(|e| ModelError::InvalidData(format!("least squares: {e}")))?;
    let a = Matrix3::new(s[0], s[3], s[4], s[3], s[1], s[5], s[4], s[5], s[2]);
    let b = Vector3::new(s[6], s[7], s[8]);
    let a_inv = a
        .try_inverse()
        .ok_or_else(|| ModelError::InvalidData("degenerate magnetometer ellipsoid".into()))?;
    let centre = -0.5 * a_inv * b;
    let k = 1.0 + (centre.transpose() * a * centre)[0];
    let e = SymmetricEigen::new(a / k);
    if e.eigenvalues.iter().any(|l| *l <= 0.0) {
        return Err(ModelError::InvalidData(
            "magnetometer readings do not lie on an ellipsoid".into(),
        ));
    }
    // (x−c)'(A/k)(x−c) = 1: W = (A/k)^{1/2} maps onto the unit sphere; radius from the volume.
    let radius = e
        .eigenvalues
        .iter()
        .map(|l| l.powf(-0.5))
        .product::<f64>()
        .cbrt();
    let sqrt = e.eigenvectors
        * Matrix3::from_diagonal(&e.eigenvalues.map(|l| l.sqrt()))
        * e.eigenvectors.transpose();
    let w = sqrt * radius;
    let h = mean + centre * scale;
    Ok(MagCal {
        hard_iron_ut: h.into(),
        soft_iron: std::array::from_fn(|i| std::array::from_fn(|j| w[(i, j)])),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phen_example() -> PhenCal {
        let mut p = PhenCal::default();
        for c in 0..6 {
            let k = c as f64;
            p.set_coeffs(
                c,
                &[
                    2.5 + 0.01 * k,
                    0.02 - 0.005 * k,
                    0.03,
                    -0.02 + 0.004 * k,
                    0.035,
                    1.0 + 0.003 * k,
                    0.011,
                    -0.02,
                ],
            );
        }
        p
    }

    #[test]
    fn channel_topology() {
        assert_eq!(partner(0), 4);
        assert_eq!(partner(1), 3);
        assert_eq!(normal_axis(0), 1);
        assert_eq!(normal_axis(2), 0);
        assert_eq!(normal_axis(4), 2);
        assert_eq!(axis_channels(2), [1, 3]);
    }

    #[test]
    fn phen_fit_recovers_known_coefficients() {
        let truth = phen_example();
        let mut pts = Vec::new();
        // Directions on the sphere, as the six positions and the rolls give.
        for i in 0..400 {
            let th = std::f64::consts::PI * (i as f64 + 0.5) / 400.0;
            let ph = 2.399_963 * i as f64;
            pts.push([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()]);
        }
        for c in 0..6 {
            let want = truth.coeffs(c);
            let data: Vec<_> = pts
                .iter()
                .map(|u| {
                    let (uo, un, ua) = (u[ACCEL_AXES[c ^ 1]], u[normal_axis(c)], u[ACCEL_AXES[c]]);
                    let r = phen_row(uo, un, ua);
                    let v: f64 = r.iter().zip(&want).map(|(a, b)| a * b).sum();
                    (uo, un, ua, v)
                })
                .collect();
            let got = fit_phen_channel(&data).unwrap();
            for k in 0..8 {
                assert!((got[k] - want[k]).abs() < 1e-9, "ch {c} coeff {k}: {got:?}");
            }
        }
        // Only the six ±g positions: underdetermined, refused.
        let six: Vec<_> = (0..6)
            .map(|k| {
                let mut u = [0.0; 3];
                u[k / 2] = if k % 2 == 0 { 1.0 } else { -1.0 };
                (u[1], u[2], u[0], 2.5 + u[0])
            })
            .cycle()
            .take(60)
            .collect();
        let e = fit_phen_channel(&six).unwrap_err().to_string();
        assert!(e.contains("tilted"), "{e}");
    }

    #[test]
    fn phen_model_inverts_its_own_forward_model() {
        let p = phen_example();
        let lin = LinearCal {
            bias_v: p.bias_v,
            scale_v_per_g: p.scale_v_per_g,
        };
        let cal = Calibration {
            model: AccelModel::Phenomenological,
            linear: lin,
            phenomenological: Some(p.clone()),
            ..Calibration::linear([0.0; 6], [1.0; 6])
        };
        cal.validate().unwrap();
        let u = Vector3::new(0.3, -0.5, 0.8).normalize();
        // Forward with the linear values of the other channels as inputs: iterate to the
        // fixed point that the sensing stage inverts in one pass.
        let mut v = [0.0; 6];
        for _ in 0..50 {
            let lin = cal.linear_g(&v, &[true; 6], None);
            v = std::array::from_fn(|c| {
                let (uo, un) = cross_inputs(&lin, c).unwrap();
                let (b, sf) = p.bias_scale(c, uo, un);
                b + sf * u[ACCEL_AXES[c]]
            });
        }
        let a = cal.accel_mps2(&v, &[true; 6], None);
        for c in 0..6 {
            let want = u[ACCEL_AXES[c]] * STANDARD_GRAVITY_MPS2;
            assert!((a[c].unwrap() - want).abs() < 1e-9, "{c}: {a:?}");
        }
        // An invalid sibling falls back on its partner; no source at all → invalid.
        let mut ok = [true; 6];
        ok[1] = false;
        let a2 = cal.accel_mps2(&v, &ok, None);
        assert!(a2[1].is_none() && a2[0].is_some());
        ok[3] = false;
        let a3 = cal.accel_mps2(&v, &ok, None);
        assert!(a3[0].is_none(), "no source for chip 0's other axis");
    }

    #[test]
    fn temperature_terms_apply() {
        let mut cal = Calibration::linear([2.5; 6], [1.0; 6]);
        cal.temperature = Some(TempCal {
            reference_c: 25.0,
            bias_v_per_c: [0.001; 6],
            scale_per_c: [0.01; 6],
        });
        let v = [2.5 + 0.01 + 1.1; 6];
        let a = cal.accel_mps2(&v, &[true; 6], Some(35.0));
        assert!((a[0].unwrap() / STANDARD_GRAVITY_MPS2 - 1.0).abs() < 1e-12);
        let a = cal.accel_mps2(&[2.5 + 1.0; 6], &[true; 6], None);
        assert!((a[0].unwrap() / STANDARD_GRAVITY_MPS2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn mag_fit_recovers_hard_and_soft_iron() {
        let s = Matrix3::new(1.02, 0.01, 0.0, 0.01, 0.98, 0.005, 0.0, 0.005, 1.01);
        let h = Vector3::new(2.0, -1.5, 0.8);
        let pts: Vec<[f64; 3]> = (0..300)
            .map(|i| {
                let th = std::f64::consts::PI * (i as f64 + 0.5) / 300.0;
                let ph = 2.399_963 * i as f64;
                let b = 50.0 * Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                (s * b + h).into()
            })
            .collect();
        let m = fit_mag(&pts).unwrap();
        for i in 0..3 {
            assert!((m.hard_iron_ut[i] - h[i]).abs() < 1e-6, "{m:?}");
        }
        let w = Matrix3::from_fn(|i, j| m.soft_iron[i][j]);
        let ws = w * s;
        // W·S is a multiple of the identity (the symmetric S is recovered up to scale).
        let k = ws[(0, 0)];
        assert!((ws - Matrix3::identity() * k).norm() < 1e-6, "{ws}");
        assert!(fit_mag(&pts[..5]).is_err());
    }

    #[test]
    fn file_round_trips_and_is_checked() {
        let mut cal = Calibration::linear([2.5; 6], [1.0; 6]);
        cal.model = AccelModel::Phenomenological;
        assert!(cal.validate().unwrap_err().to_string().contains("needs"));
        cal.phenomenological = Some(phen_example());
        cal.mag = Some(MagCal {
            hard_iron_ut: [1.0, 2.0, 3.0],
            soft_iron: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        });
        let text = cal.to_toml();
        let back = Calibration::from_toml("x", &text).unwrap();
        assert_eq!(back, cal);
        let e = Calibration::from_toml("x.toml", "format = \"other\"").unwrap_err();
        assert!(e.to_string().contains("x.toml"), "{e}");
        let bad = text.replace(FORMAT, "steadytip-calibration-0");
        assert!(Calibration::from_toml("x", &bad).is_err());
        let bad = text.replacen("scale_v_per_g = [1.0", "scale_v_per_g = [0.0", 1);
        assert!(Calibration::from_toml("x", &bad).is_err());
    }
}
