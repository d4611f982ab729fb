//! The ASAP-like optical tracker of [Micron]: tip and handle 6-DOF at 2 kHz from pulsed LEDs
//! triangulated by position-sensitive detectors, "< 10 µm RMS error".
//!
//! Each reading is the true pose `latency_samples` samples ago plus white noise. Dropouts
//! (occlusions of the LEDs) arrive as a Poisson process and last a uniform random time; during
//! one the tracker reports `tracker_valid = 0` and NaN poses (there is no measurement to report).
//! Dropouts are a pure function of time (hashed per one-second slot), so any sample can be
//! produced without replaying the ones before it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{bad, in_range, SimError};

/// Longest configurable latency, samples (1 s at 2 kHz).
pub const MAX_LATENCY_SAMPLES: u32 = 2000;
/// Longest dropout, s.
pub const MAX_DROPOUT_S: f64 = 10.0;

/// White measurement noise of the tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerNoiseConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Position noise per axis (tip and handle), RMS, m ([Micron]: < 10 µm RMS).
    pub pos_m: f64,
    /// Orientation noise per axis (small rotation), RMS, rad.
    pub rot_rad: f64,
}

impl Default for TrackerNoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            pos_m: 10e-6,
            rot_rad: 1e-5,
        }
    }
}

/// Dropouts: the LEDs are occluded and the tracker reports nothing valid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DropoutConfig {
    /// The effect is on.
    pub enabled: bool,
    /// Mean number of dropouts per second (Poisson rate), 1/s.
    pub rate_per_s: f64,
    /// Shortest dropout, s.
    pub duration_min_s: f64,
    /// Longest dropout, s (uniform between min and max).
    pub duration_max_s: f64,
}

impl Default for DropoutConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            rate_per_s: 0.2,
            duration_min_s: 0.002,
            duration_max_s: 0.05,
        }
    }
}

/// The optical tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Age of each reading, samples of 500 µs (0 = the pose of the same sample; default 1:
    /// one PSD frame of demodulation and triangulation).
    pub latency_samples: u32,
    /// Measurement noise.
    pub noise: TrackerNoiseConfig,
    /// Occlusion dropouts.
    pub dropout: DropoutConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            latency_samples: 1,
            noise: TrackerNoiseConfig::default(),
            dropout: DropoutConfig::default(),
        }
    }
}

impl TrackerConfig {
    /// Check every field; the error names the first bad one as `sim.tracker.<…>`.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.latency_samples > MAX_LATENCY_SAMPLES {
            return Err(bad(
                "tracker.latency_samples",
                &format!("must be <= {MAX_LATENCY_SAMPLES}"),
                self.latency_samples,
            ));
        }
        in_range("tracker.noise.pos_m", self.noise.pos_m, 0.0, 0.1)?;
        in_range("tracker.noise.rot_rad", self.noise.rot_rad, 0.0, 0.1)?;
        let d = &self.dropout;
        in_range("tracker.dropout.rate_per_s", d.rate_per_s, 0.0, 100.0)?;
        in_range(
            "tracker.dropout.duration_min_s",
            d.duration_min_s,
            0.0,
            MAX_DROPOUT_S,
        )?;
        in_range(
            "tracker.dropout.duration_max_s",
            d.duration_max_s,
            d.duration_min_s,
            MAX_DROPOUT_S,
        )?;
        Ok(())
    }
}

/// Events of a Poisson process, hashed per slot of `slot_s` so that the events near any time
/// are found without replaying the past. Slot `n` holds `Poisson(rate·slot_s)` events at
/// uniform times inside it; each event also carries two uniform numbers for its attributes.
#[derive(Debug, Clone)]
pub struct PoissonEvents {
    key: u64,
    rate_per_s: f64,
    slot_s: f64,
}

/// One event of a [`PoissonEvents`] process.
#[derive(Debug, Clone, Copy)]
pub struct Event {
    /// Arrival time, s.
    pub t_s: f64,
    /// Uniform numbers in [0, 1) for the event's attributes.
    pub u: [f64; 4],
}

impl PoissonEvents {
    /// Events at `rate_per_s`, slots of `slot_s`, keyed by `key`.
    pub fn new(key: u64, rate_per_s: f64, slot_s: f64) -> Self {
        Self {
            key,
            rate_per_s,
            slot_s,
        }
    }

    /// Call `f` with every event arriving in `[t0_s, t1_s]`, in slot order.
    pub fn for_each_in(&self, t0_s: f64, t1_s: f64, mut f: impl FnMut(&Event)) {
        if self.rate_per_s <= 0.0 || t1_s < t0_s {
            return;
        }
        let lambda = self.rate_per_s * self.slot_s;
        let Ok(poisson) = Poisson::new(lambda) else {
            return;
        };
        // Saturating float → int conversions: no panic for absurd times; at most a few slots.
        let first = (t0_s / self.slot_s).floor().max(0.0) as u64;
        let last = (t1_s / self.slot_s).floor().max(0.0) as u64;
        for slot in first..=last.min(first.saturating_add(16)) {
            let mut rng =
                ChaCha8Rng::seed_from_u64(self.key ^ slot.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let n = (poisson.sample(&mut rng) as u64).min(64);
            for _ in 0..n {
                let t_s = (slot as f64 + rng.random::<f64>()) * self.slot_s;
                let u = [rng.random(), rng.random(), rng.random(), rng.random()];
                if (t0_s..=t1_s).contains(&t_s) {
                    f(&Event { t_s, u });
                }
            }
        }
    }
}

/// Decides whether the tracker sees its markers at a given time.
#[derive(Debug, Clone)]
pub struct Dropouts {
    events: Option<PoissonEvents>,
    min_s: f64,
    max_s: f64,
}

impl Dropouts {
    /// Dropouts of `cfg`, keyed by `key` (drawn from the simulation seed).
    pub fn new(cfg: &DropoutConfig, key: u64) -> Self {
        Self {
            events: cfg
                .enabled
                .then(|| PoissonEvents::new(key, cfg.rate_per_s, 1.0)),
            min_s: cfg.duration_min_s,
            max_s: cfg.duration_max_s,
        }
    }

    /// True when a dropout covers `t_s`.
    pub fn lost(&self, t_s: f64) -> bool {
        let Some(ev) = &self.events else {
            return false;
        };
        let mut lost = false;
        ev.for_each_in(t_s - self.max_s, t_s, |e| {
            let d = self.min_s + (self.max_s - self.min_s) * e.u[0];
            lost |= t_s < e.t_s + d;
        });
        lost
    }
}
