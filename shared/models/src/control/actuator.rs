//! The inverse hysteresis of the three stacks, in the instrument's units.

use crate::error::ModelError;
use crate::hysteresis::{Hysteresis, HysteresisModelFile, InverseHysteresis};
use crate::kinematics::manipulator::ManipulatorConfig;

/// The inverse hysteresis of the three stacks, with the unit mapping between the model file
/// (µm, V of the fitted stack) and this instrument (m from neutral, `0..volts_per_stroke`).
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorModel {
    inv: [InverseHysteresis; 3],
    /// File drive = `u_lo + v·u_per_v`.
    pub(super) u_lo: f64,
    pub(super) u_per_v: f64,
    /// File displacement at our neutral (demagnetised there), µm.
    pub(super) z_neutral_um: f64,
    /// File µm per metre of our extension.
    pub(super) um_per_m: f64,
    full_v: f64,
    dt_s: f64,
    /// Pure delay of the fitted model, s (a feed-forward leads by it).
    pub delay_s: f64,
}

impl ActuatorModel {
    pub fn new(
        m: &HysteresisModelFile,
        range_v: Option<[f64; 2]>,
        manip: &ManipulatorConfig,
        rate_hz: f64,
    ) -> Result<Self, ModelError> {
        m.validate()?;
        let full = manip.volts_per_stroke;
        let (u_lo, u_per_v, um_per_m) = match range_v {
            None => (0.0, 1.0, 1e6),
            Some([lo, hi]) => {
                // Major loop of the file's model over its range: up, then down.
                let mut fwd = Hysteresis::new(m)?;
                fwd.reset(lo);
                let dt = 1.0 / m.sample_rate_hz;
                let n = 400;
                let mut z_hi = 0.0;
                for k in 0..=n {
                    z_hi = fwd.step(lo + (hi - lo) * k as f64 / n as f64, dt);
                }
                let mut z_lo = 0.0;
                for k in 0..=n {
                    z_lo = fwd.step(hi - (hi - lo) * k as f64 / n as f64, dt);
                }
                let span_um = z_hi - z_lo;
                if !(span_um.is_finite() && span_um > 0.0) {
                    return Err(ModelError::invalid(
                        "actuation.hysteresis_input_range_v",
                        format!("the model's loop over this range has no span ({span_um} µm)"),
                    ));
                }
                (lo, (hi - lo) / full, span_um / manip.stroke_m)
            }
        };
        let u_neutral = u_lo + 0.5 * full * u_per_v;
        let mut fwd = Hysteresis::new(m)?;
        fwd.reset(u_neutral);
        let dt_s = 1.0 / rate_hz;
        let z_neutral_um = fwd.step(u_neutral, dt_s);
        let mut one = InverseHysteresis::new(m)?;
        one.reset(u_neutral);
        Ok(Self {
            inv: [one.clone(), one.clone(), one],
            u_lo,
            u_per_v,
            z_neutral_um,
            um_per_m,
            full_v: full,
            dt_s,
            delay_s: m.delay_s,
        })
    }

    /// Drive voltages for extensions from neutral (m); always finite and in `0..=full`.
    pub fn volts(&mut self, ext_from_neutral_m: &[f64; 3]) -> [f64; 3] {
        let (lo, hi) = (self.u_lo, self.u_lo + self.full_v * self.u_per_v);
        std::array::from_fn(|i| {
            let z = self.z_neutral_um + ext_from_neutral_m[i] * self.um_per_m;
            let u = self.inv[i].step_clamped(z, self.dt_s, lo, hi);
            let v = (u - self.u_lo) / self.u_per_v;
            if v.is_finite() {
                v.clamp(0.0, self.full_v)
            } else {
                0.5 * self.full_v
            }
        })
    }
}
