//! The 3-DOF piezo-driven parallel manipulator between handle and tip.
//!
//! Each stack's extension follows its drive voltage through a first-order lag (the stack's
//! capacitance charged through the amplifier's output impedance). The lag is discretised exactly
//! for a drive held constant over a sample period: `e ← target + (e − target)·exp(−T/τ)`.
//! Hysteresis is not modelled here (see the report of this crate).

use nalgebra::Vector3;

use crate::config::SimConfig;

/// Piezo stacks and the kinematics that maps their extensions to a tip displacement.
#[derive(Debug, Clone)]
pub struct Manipulator {
    stroke_m: f64,
    volts_per_stroke: f64,
    amplification: f64,
    cos_sin: [(f64, f64); 3],
    /// `exp(−T/τ)`: fraction of the remaining error kept after one sample period.
    decay: f64,
    /// Absolute extension of each stack, m (0 at 0 V, `stroke_m` at `volts_per_stroke`).
    ext_m: [f64; 3],
    /// Extension each stack is heading for under the held drive.
    target_m: [f64; 3],
}

impl Manipulator {
    /// Stacks at neutral (half stroke) and driven at the neutral voltage.
    pub fn new(cfg: &SimConfig, period_s: f64) -> Self {
        let neutral = 0.5 * cfg.stroke_m;
        let decay = if cfg.piezo_time_constant_s > 0.0 {
            (-period_s / cfg.piezo_time_constant_s).exp()
        } else {
            0.0
        };
        Self {
            stroke_m: cfg.stroke_m,
            volts_per_stroke: cfg.volts_per_stroke,
            amplification: cfg.amplification,
            cos_sin: cfg.actuator_angles_deg.map(|a| {
                let r = a.to_radians();
                (r.cos(), r.sin())
            }),
            decay,
            ext_m: [neutral; 3],
            target_m: [neutral; 3],
        }
    }

    /// Extension a drive voltage leads to in steady state. The amplifier cannot leave
    /// `0..volts_per_stroke`, so the voltage is clamped; a non-finite voltage (a corrupted
    /// command) is treated as the neutral drive, which is what a safe amplifier falls back to.
    pub fn steady_extension_m(&self, v: f64) -> f64 {
        let v = if v.is_finite() {
            v.clamp(0.0, self.volts_per_stroke)
        } else {
            0.5 * self.volts_per_stroke
        };
        self.stroke_m * (v / self.volts_per_stroke)
    }

    /// Hold these drive voltages from now on.
    pub fn drive(&mut self, piezo_v: &[f64; 3]) {
        // `stroke·(V/V_full)`: the neutral 50 V gives exactly `0.5·stroke`, so a neutral command
        // leaves the tip exactly at the null tip.
        self.target_m = piezo_v.map(|v| self.steady_extension_m(v));
    }

    /// Advance the stacks by one sample period. Returns false if nothing changed (the lag has
    /// reached its floating-point fixed point), which lets a long fast-forward stop early while
    /// staying bit-identical to stepping every sample.
    pub fn step(&mut self) -> bool {
        let mut changed = false;
        for (e, t) in self.ext_m.iter_mut().zip(self.target_m) {
            let next = t + (*e - t) * self.decay;
            changed |= next != *e;
            *e = next;
        }
        changed
    }

    /// Absolute extension of each stack.
    pub fn extension_m(&self) -> [f64; 3] {
        self.ext_m
    }

    /// Tip displacement from neutral in the body frame for the current extensions.
    pub fn displacement_body_m(&self) -> Vector3<f64> {
        self.kinematics(self.ext_m)
    }

    /// Forward kinematics (linearised): with `e_i` the extension from neutral,
    /// `x = A·⅔·Σ e_i cos θ_i`, `y = A·⅔·Σ e_i sin θ_i`, `z = A·⅓·Σ e_i`. For actuators at
    /// 120° spacing this inverts exactly to `e_i = (x cos θ_i + y sin θ_i + z)/A`.
    pub fn kinematics(&self, ext_abs_m: [f64; 3]) -> Vector3<f64> {
        let mut d = Vector3::zeros();
        for (ext, (c, s)) in ext_abs_m.iter().zip(self.cos_sin) {
            let e = ext - 0.5 * self.stroke_m;
            d += Vector3::new(2.0 / 3.0 * e * c, 2.0 / 3.0 * e * s, e / 3.0);
        }
        self.amplification * d
    }
}
