//! Open-loop drive generator `[sim.drive]`: when enabled the simulator drives the piezos itself
//! (commands from the pipeline are ignored), like [NTU]'s actuator-identification experiment
//! ("Tracking multiple frequency non-stationary sinusoids").
//!
//! The drive of sample k is written to the DAC at the sample time `t_k` and held (zero-order
//! hold) for one period, exactly like a command; it is a pure function of `t_k`, so any sample
//! can be reproduced without the ones before it, and it is available as a
//! [`CommandSample`](steadytip_contract::CommandSample) through
//! [`Instrument::open_loop_command`](crate::Instrument::open_loop_command) so that a recording
//! carries the voltages an identification tool fits against `truth.piezo_ext_m`.
//!
//! Multisine: each stack gets its own `components` sinusoids with log-uniform centre
//! frequencies `f_j` in `band_hz`, instantaneous frequency `f_j·(1 + δ_j sin(2π f_mj t + ψ_j))`
//! (phase integrated in closed form) and amplitude `a_j·(1 + m sin(2π f_aj t + χ_j))`, all
//! drawn from `seed`; the sum is scaled so that its peak cannot exceed `amplitude_v`.

use std::f64::consts::TAU;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{bad, in_range, positive, SimError};

/// Shape of the open-loop drive.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Waveform {
    /// Sum of sinusoids with slowly varying frequencies and amplitudes (identification).
    #[default]
    Multisine,
    /// `center + amplitude·sin(2π f t)` on every stack (rate-dependent loops).
    Sine,
    /// Symmetric triangle starting upward from the centre on every stack (quasi-static loops:
    /// constant |rate| on each branch).
    Triangle,
}

/// The open-loop drive. Units in the field names; all stacks get the same `center_v` and
/// `amplitude_v`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DriveConfig {
    /// Whether the simulator drives the piezos itself (commands are then ignored).
    pub enabled: bool,
    /// Shape of the drive.
    pub waveform: Waveform,
    /// Seed of the multisine's frequencies, phases and modulations (independent of `sim.seed`
    /// so the same drive can be replayed with other hand motion or noise).
    pub seed: u64,
    /// Centre voltage, V.
    pub center_v: f64,
    /// Peak deviation from the centre, V (the multisine never exceeds it).
    pub amplitude_v: f64,
    /// Frequency of `sine` and `triangle`, Hz.
    pub frequency_hz: f64,
    /// Band `[low, high]` of the multisine's centre frequencies, Hz.
    pub band_hz: [f64; 2],
    /// Number of sinusoids per stack in the multisine.
    pub components: u32,
    /// Relative frequency wander δ of each multisine component (0 = stationary, < 1).
    pub frequency_wander: f64,
    /// Depth m of each component's slow amplitude modulation (0 = constant, ≤ 1).
    pub amplitude_modulation: f64,
    /// Upper bound of the slow modulation frequencies (drawn in `[0.2, 1]×` this), Hz.
    pub modulation_hz: f64,
    /// Raised-cosine fade-in of the deviation from the centre, s (0 = start at full amplitude).
    pub fade_in_s: f64,
}

impl Default for DriveConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            waveform: Waveform::Multisine,
            seed: 1,
            center_v: 50.0,
            amplitude_v: 40.0,
            frequency_hz: 1.0,
            // [NTU]'s tracking tests span the tremor band; 0.5 Hz adds the slow
            // (voluntary-motion) end where creep and the static loop dominate.
            band_hz: [0.5, 12.0],
            components: 4,
            frequency_wander: 0.2,
            amplitude_modulation: 0.5,
            modulation_hz: 0.2,
            fade_in_s: 0.5,
        }
    }
}

impl DriveConfig {
    /// Check every field against the amplifier range `min_v..=max_v`.
    pub(crate) fn validate(&self, min_v: f64, max_v: f64) -> Result<(), SimError> {
        let s = "drive";
        in_range(&format!("{s}.center_v"), self.center_v, min_v, max_v)?;
        let room = (self.center_v - min_v).min(max_v - self.center_v);
        in_range(&format!("{s}.amplitude_v"), self.amplitude_v, 0.0, room)?;
        positive(&format!("{s}.frequency_hz"), self.frequency_hz, 1e4)?;
        let [lo, hi] = self.band_hz;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi && hi <= 1e4) {
            return Err(bad(
                &format!("{s}.band_hz"),
                "must be finite with 0 < low <= high <= 1e4",
                self.band_hz,
            ));
        }
        if !(1..=64).contains(&self.components) {
            return Err(bad(
                &format!("{s}.components"),
                "must be in 1..=64",
                self.components,
            ));
        }
        if !(self.frequency_wander.is_finite()
            && self.frequency_wander >= 0.0
            && self.frequency_wander < 1.0)
        {
            return Err(bad(
                &format!("{s}.frequency_wander"),
                "must be finite and in 0..1",
                self.frequency_wander,
            ));
        }
        in_range(
            &format!("{s}.amplitude_modulation"),
            self.amplitude_modulation,
            0.0,
            1.0,
        )?;
        positive(&format!("{s}.modulation_hz"), self.modulation_hz, 1e3)?;
        in_range(&format!("{s}.fade_in_s"), self.fade_in_s, 0.0, 1e3)
    }
}

#[derive(Debug, Clone)]
struct Component {
    amp: f64,
    f_hz: f64,
    wander: f64,
    f_mod_hz: f64,
    psi: f64,
    phase0: f64,
    f_am_hz: f64,
    chi: f64,
}

/// The drive generator: voltages as a pure function of time.
#[derive(Debug, Clone)]
pub struct Drive {
    cfg: DriveConfig,
    /// Per stack: components and `1 / Σ a_j (1 + m)` (peak normalisation).
    stacks: [(Vec<Component>, f64); 3],
}

impl Drive {
    /// Draw the multisine from `cfg.seed` (the config must be valid).
    pub fn new(cfg: &DriveConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let [lo, hi] = cfg.band_hz;
        let stacks = std::array::from_fn(|_| {
            let comps: Vec<Component> = (0..cfg.components)
                .map(|_| Component {
                    // Amplitudes within 2× of each other so that no component vanishes.
                    amp: rng.random_range(0.5..=1.0),
                    f_hz: lo * (hi / lo).powf(rng.random::<f64>()),
                    wander: cfg.frequency_wander * rng.random_range(0.5..=1.0),
                    f_mod_hz: cfg.modulation_hz * rng.random_range(0.2..=1.0),
                    psi: TAU * rng.random::<f64>(),
                    phase0: TAU * rng.random::<f64>(),
                    f_am_hz: cfg.modulation_hz * rng.random_range(0.2..=1.0),
                    chi: TAU * rng.random::<f64>(),
                })
                .collect();
            let peak: f64 = comps
                .iter()
                .map(|c| c.amp * (1.0 + cfg.amplitude_modulation))
                .sum();
            (comps, 1.0 / peak)
        });
        Self {
            cfg: cfg.clone(),
            stacks,
        }
    }

    /// Drive voltages at time `t_s`, V.
    pub fn voltages(&self, t_s: f64) -> [f64; 3] {
        let c = &self.cfg;
        let fade = if c.fade_in_s > 0.0 && t_s < c.fade_in_s {
            0.5 - 0.5 * (std::f64::consts::PI * t_s.max(0.0) / c.fade_in_s).cos()
        } else {
            1.0
        };
        let unit = |stack: usize| -> f64 {
            match c.waveform {
                Waveform::Sine => (TAU * c.frequency_hz * t_s).sin(),
                Waveform::Triangle => {
                    // Phase in cycles, shifted so the wave starts at 0 going up.
                    let p = (c.frequency_hz * t_s + 0.25).rem_euclid(1.0);
                    if p < 0.5 {
                        4.0 * p - 1.0
                    } else {
                        3.0 - 4.0 * p
                    }
                }
                Waveform::Multisine => {
                    let (comps, norm) = &self.stacks[stack];
                    let sum: f64 = comps
                        .iter()
                        .map(|k| {
                            // ∫ 2π f (1 + δ sin(2π f_m τ + ψ)) dτ, in closed form.
                            let phase = k.phase0 + TAU * k.f_hz * t_s
                                - k.f_hz * k.wander / k.f_mod_hz
                                    * ((TAU * k.f_mod_hz * t_s + k.psi).cos() - k.psi.cos());
                            let env = 1.0
                                + c.amplitude_modulation * (TAU * k.f_am_hz * t_s + k.chi).sin();
                            k.amp * env * phase.sin()
                        })
                        .sum();
                    sum * norm
                }
            }
        };
        std::array::from_fn(|i| c.center_v + c.amplitude_v * fade * unit(i))
    }
}
