//! The 3-DOF piezo-driven parallel manipulator between handle and tip ([NTU], "Manipulator
//! Design": one stack per axis, 12.5 µm stroke, 9.4× amplification, total stroke > 100 µm).
//!
//! Time: the physics runs on a sub-step grid of `substeps_per_sample` steps per 2 kHz sample
//! (20 kHz by default). A command is a drive voltage triple that acts from the first sub-step
//! boundary at or after its arrival time, plus the pure delay; the DAC holds it until the next
//! one (zero-order hold — what the hardware does; the amplifier's lag then smooths it). Pending
//! commands wait in a queue ordered by activation sub-step; two that fall on the same sub-step
//! leave only the later, so the queue is bounded by the latency window.
//!
//! Kinematics: the tilt-and-heave parallel mechanism of [`steadytip_models::kinematics::manipulator`]
//! ([NTU]'s 3-DOF parallel manipulator, closed-form inverse, workspace ⌀650 µm laterally and
//! 117.5 µm axially with the defaults): the same struct the actuation stage inverts, here run
//! forward on the stacks' extensions from their rest extension. The geometry fields below are
//! the physical instrument's; the actuation stage has its own copy (its belief), equal by
//! default. The workspace is the image of the stacks' travel `0..stroke` (hard stops in
//! [`crate::piezo`]), so saturation is per stack, as in the hardware.

use std::collections::VecDeque;

use nalgebra::Vector3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::drive::{Drive, DriveConfig};
use crate::piezo::{
    AmplifierConfig, CreepConfig, DelayConfig, DynamicsConfig, HysteresisConfig, PiezoModel,
    StackState,
};
use crate::validate::{bad, in_range, positive, SimError};
use steadytip_models::kinematics::manipulator::{
    Manipulator as Kinematics, ManipulatorConfig as KinematicsConfig,
};
use steadytip_models::ModelError;

/// Geometry, timing and every switchable effect of the manipulator: `[sim.manipulator]` and its
/// sub-tables `amplifier`, `hysteresis`, `creep`, `dynamics`, `delay`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ManipulatorConfig {
    /// Travel of one piezo stack between its hard stops, m ([NTU]: 12.5 µm).
    pub stroke_m: f64,
    /// Flexure amplification from stack extension to leg travel ([NTU]: 9.4×).
    pub amplification: f64,
    /// Direction of each leg in the body x-y plane, degrees (three directions 120° apart).
    pub actuator_angles_deg: [f64; 3],
    /// Radius of the legs' platform joints around the tool axis, m.
    pub joint_radius_m: f64,
    /// Platform centre to tool tip along the platform normal, m (the lever of the tilt).
    pub tip_length_m: f64,
    /// Physics sub-steps per 2 kHz sample (≥ 5: ≥ 10 kHz integration).
    pub substeps_per_sample: u32,
    /// Lockstep and in-process runs: a command acts this long after the sample it answers, s
    /// (the realtime chain's measured ~30–75 µs; realtime runs use the true arrival time).
    pub lockstep_latency_s: f64,
    /// The amplifier (range, lag, slew).
    pub amplifier: AmplifierConfig,
    /// Rate-dependent modified Prandtl–Ishlinskii hysteresis.
    pub hysteresis: HysteresisConfig,
    /// Creep.
    pub creep: CreepConfig,
    /// Mechanical resonance.
    pub dynamics: DynamicsConfig,
    /// Pure delay of the drive.
    pub delay: DelayConfig,
}

impl Default for ManipulatorConfig {
    fn default() -> Self {
        Self {
            stroke_m: 12.5e-6,
            amplification: KinematicsConfig::default().amplification,
            actuator_angles_deg: KinematicsConfig::default().actuator_angles_deg,
            joint_radius_m: KinematicsConfig::default().joint_radius_m,
            tip_length_m: KinematicsConfig::default().tip_length_m,
            substeps_per_sample: 10,
            lockstep_latency_s: 5e-5,
            amplifier: AmplifierConfig::default(),
            hysteresis: HysteresisConfig::default(),
            creep: CreepConfig::default(),
            dynamics: DynamicsConfig::default(),
            delay: DelayConfig::default(),
        }
    }
}

impl ManipulatorConfig {
    /// Check every field; errors name it as `sim.manipulator.<field>`.
    pub fn validate(&self) -> Result<(), SimError> {
        let s = "manipulator";
        let f = |n: &str| format!("{s}.{n}");
        positive(&f("stroke_m"), self.stroke_m, 1e-2)?;
        positive(&f("amplification"), self.amplification, 1e3)?;
        positive(&f("joint_radius_m"), self.joint_radius_m, 1.0)?;
        positive(&f("tip_length_m"), self.tip_length_m, 1.0)?;
        if !(5..=1000).contains(&self.substeps_per_sample) {
            return Err(bad(
                &f("substeps_per_sample"),
                "must be in 5..=1000 (physics at >= 10 kHz)",
                self.substeps_per_sample,
            ));
        }
        in_range(&f("lockstep_latency_s"), self.lockstep_latency_s, 0.0, 0.05)?;
        self.amplifier.validate(&f("amplifier"))?;
        // The remaining geometry checks (120° spacing, small tilts) are the kinematics' own.
        self.kinematics_config()
            .validate_in(s)
            .map_err(|e| match e {
                // Its reason already quotes the value.
                ModelError::InvalidConfig { field, reason } => SimError::InvalidConfig {
                    field: format!("sim.{field}"),
                    got: reason,
                    reason: "invalid geometry".into(),
                },
                other => bad(s, &other.to_string(), ""),
            })?;
        let span = self.amplifier.max_v - self.amplifier.min_v;
        self.hysteresis.validate(&f("hysteresis"), span)?;
        self.creep.validate(&f("creep"))?;
        self.dynamics.validate(&f("dynamics"))?;
        self.delay.validate(&f("delay"))
    }

    /// The geometry as the shared kinematics takes it (the drive range is the amplifier's).
    pub fn kinematics_config(&self) -> KinematicsConfig {
        KinematicsConfig {
            amplification: self.amplification,
            stroke_m: self.stroke_m,
            volts_per_stroke: self.amplifier.max_v - self.amplifier.min_v,
            actuator_angles_deg: self.actuator_angles_deg,
            joint_radius_m: self.joint_radius_m,
            tip_length_m: self.tip_length_m,
        }
    }
}

/// Longest gap [`Manipulator::advance_to`] integrates while the open-loop drive runs (2²² samples
/// ≈ 35 min of sim time, ~1 s of wall time); a longer one restarts the stacks from rest that
/// many samples before the target, which no physical memory of the model outlasts except the
/// play operators' record of extremes not wiped out since.
pub const MAX_DRIVEN_CATCH_UP_SAMPLES: u64 = 1 << 22;
/// Hard bound on queued commands (a flood of stamps in the window is coalesced before this).
const MAX_PENDING: usize = 4096;

/// Piezo stacks, their drive and the kinematics that maps extensions to a tip displacement.
#[derive(Debug, Clone)]
pub struct Manipulator {
    model: PiezoModel,
    stacks: [StackState; 3],
    rest: StackState,
    /// Extension of a stack at rest at the neutral drive: the kinematic zero.
    rest_ext_m: f64,
    kinematics: Kinematics,
    substeps_per_sample: u64,
    /// Sub-steps of pure delay.
    delay_substeps: u64,
    lockstep_latency_s: f64,
    /// Physics time, in sub-steps since sample 0.
    substep: u64,
    /// Sample at which the physics is (`substep = seq·substeps_per_sample`).
    seq: u64,
    /// (activation sub-step incl. delay, sanitised drive).
    pending: VecDeque<(u64, [f64; 3])>,
    drive: Option<Drive>,
    /// Whether the last sub-step changed the state (false: a fixed point).
    moving: bool,
}

impl Manipulator {
    /// Stacks at rest at the neutral drive, physics at sample 0.
    pub fn new(
        cfg: &ManipulatorConfig,
        drive: &DriveConfig,
        period_s: f64,
    ) -> Result<Self, SimError> {
        cfg.validate()?;
        drive.validate(cfg.amplifier.min_v, cfg.amplifier.max_v)?;
        positive("period_s", period_s, 1.0)?;
        let n = u64::from(cfg.substeps_per_sample);
        let h_s = period_s / n as f64;
        let model = PiezoModel::new(
            cfg.stroke_m,
            h_s,
            &cfg.amplifier,
            &cfg.hysteresis,
            &cfg.creep,
            &cfg.dynamics,
        );
        let rest = model.rest_state();
        let delay_substeps = if cfg.delay.enabled {
            (cfg.delay.delay_s / h_s).round() as u64
        } else {
            0
        };
        Ok(Self {
            rest_ext_m: rest.ext_m,
            stacks: [rest.clone(), rest.clone(), rest.clone()],
            rest,
            model,
            kinematics: Kinematics::new(&cfg.kinematics_config())
                .map_err(|e| bad("manipulator", &e.to_string(), ""))?,
            substeps_per_sample: n,
            delay_substeps,
            lockstep_latency_s: cfg.lockstep_latency_s,
            substep: 0,
            seq: 0,
            pending: VecDeque::new(),
            drive: drive.enabled.then(|| Drive::new(drive)),
            moving: false,
        })
    }

    /// Physics sub-step, s.
    pub fn substep_s(&self) -> f64 {
        self.model.substep_s()
    }

    /// Pure delay, in sub-steps.
    pub fn delay_substeps(&self) -> u64 {
        self.delay_substeps
    }

    /// The configured lockstep latency, s.
    pub fn lockstep_latency_s(&self) -> f64 {
        self.lockstep_latency_s
    }

    /// The sample the physics has reached.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Whether the open-loop drive runs (commands are then ignored).
    pub fn driven(&self) -> bool {
        self.drive.is_some()
    }

    /// The open-loop drive of sample `seq` (written to the DAC at its sample time), if enabled.
    pub fn drive_voltages(&self, seq: u64) -> Option<[f64; 3]> {
        let t = seq as f64 * self.substep_s() * self.substeps_per_sample as f64;
        self.drive
            .as_ref()
            .map(|d| d.voltages(t).map(|v| self.model.sanitize(v)))
    }

    /// Schedule drive voltages that arrive at sim time `t_s` (seconds since sample 0). They act
    /// from the first sub-step boundary at or after `t_s`, plus the pure delay. An arrival
    /// before the current physics time (or a non-finite one) acts now: physics cannot rewind.
    /// Voltages are clamped to the amplifier range, non-finite ones replaced by neutral.
    /// Ignored while the open-loop drive runs.
    pub fn command_at(&mut self, piezo_v: &[f64; 3], t_s: f64) {
        if self.drive.is_some() {
            return;
        }
        let h = self.substep_s();
        let k = if t_s.is_finite() {
            // `ceil` of a time just past a boundary by rounding must not lose a sub-step:
            // snap to the boundary when within 1 ppm of it.
            let x = t_s / h;
            let r = x.round();
            let k = if (x - r).abs() < 1e-6 { r } else { x.ceil() };
            // f64 → u64 saturates; cap far beyond any run so the sum below cannot overflow.
            (k.max(0.0) as u64).min(u64::MAX / 4)
        } else {
            0
        };
        let at = k.max(self.substep).saturating_add(self.delay_substeps);
        let v = piezo_v.map(|v| self.model.sanitize(v));
        self.schedule(at, v);
    }

    /// Schedule a command answering the sample at `seq`: it acts `lockstep_latency_s` after
    /// that sample's time (lockstep and in-process runs).
    pub fn command_after_sample(&mut self, piezo_v: &[f64; 3], seq: u64) {
        let period = self.substep_s() * self.substeps_per_sample as f64;
        self.command_at(piezo_v, seq as f64 * period + self.lockstep_latency_s);
    }

    fn schedule(&mut self, at: u64, v: [f64; 3]) {
        // Keep the queue ordered; an entry at the same sub-step is replaced (the later command
        // wins, as on a DAC written twice within one sub-step).
        let pos = self.pending.partition_point(|(k, _)| *k < at);
        if let Some((k, old)) = self.pending.get_mut(pos) {
            if *k == at {
                *old = v;
                return;
            }
        }
        if self.pending.len() >= MAX_PENDING {
            // Only a flood of distinct stamps gets here: drop the oldest pending command,
            // which the next one would supersede a few sub-steps later anyway.
            self.pending.pop_front();
        }
        let pos = self.pending.partition_point(|(k, _)| *k < at);
        self.pending.insert(pos, (at, v));
    }

    /// Advance the physics to the time of sample `seq`. An earlier `seq` is ignored.
    ///
    /// Skips ahead, bit-identically, while nothing can change: no open-loop drive, a sample whose
    /// sub-steps left every state variable unchanged, and no pending command due before.
    pub fn advance_to(&mut self, seq: u64) {
        if seq <= self.seq {
            return;
        }
        if self.drive.is_some() && seq - self.seq > MAX_DRIVEN_CATCH_UP_SAMPLES {
            self.stacks = [self.rest.clone(), self.rest.clone(), self.rest.clone()];
            self.pending.clear();
            self.seq = seq - MAX_DRIVEN_CATCH_UP_SAMPLES;
            self.substep = self.seq.saturating_mul(self.substeps_per_sample);
        }
        while self.seq < seq {
            if !self.moving && self.drive.is_none() {
                // At a fixed point nothing changes until the next pending command acts: jump to
                // the sample in which it does (or to `seq`). This also keeps a command stamped
                // far in the future from making a long fast-forward crawl.
                let next = match self.pending.front() {
                    None => seq,
                    Some(&(k, _)) => (k / self.substeps_per_sample).clamp(self.seq, seq),
                };
                if next > self.seq {
                    self.seq = next;
                    self.substep = next.saturating_mul(self.substeps_per_sample);
                    continue;
                }
            }
            if let Some(v) = self.drive_voltages(self.seq) {
                let at = self.substep.saturating_add(self.delay_substeps);
                self.schedule(at, v);
            }
            let mut moving = false;
            for _ in 0..self.substeps_per_sample {
                while let Some(&(k, v)) = self.pending.front() {
                    if k > self.substep {
                        break;
                    }
                    self.pending.pop_front();
                    for (s, v) in self.stacks.iter_mut().zip(v) {
                        s.drive_v = v;
                    }
                }
                for s in &mut self.stacks {
                    moving |= self.model.step(s);
                }
                // Saturates only past u64::MAX / substeps samples (~10¹¹ years).
                self.substep = self.substep.saturating_add(1);
            }
            self.moving = moving;
            self.seq += 1;
        }
    }

    /// The drive the amplifiers hold now (after clamping and the delay), V.
    pub fn held_drive_v(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.stacks[i].drive_v)
    }

    /// Stack voltages (amplifier outputs), V.
    pub fn stack_v(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.stacks[i].stack_v)
    }

    /// The full state of each stack (for tests and diagnostics).
    pub fn stack_states(&self) -> &[StackState; 3] {
        &self.stacks
    }

    /// Absolute extension of each stack, m (`0..=stroke`).
    pub fn extension_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.stacks[i].ext_m)
    }

    /// Extension of a stack at rest at the neutral drive (the kinematic zero), m.
    pub fn rest_extension_m(&self) -> f64 {
        self.rest_ext_m
    }

    /// Tip displacement from neutral in the body frame for the current extensions.
    pub fn displacement_body_m(&self) -> Vector3<f64> {
        self.kinematics(self.extension_m())
    }

    /// Forward kinematics (see the module doc) of absolute extensions.
    pub fn kinematics(&self, ext_abs_m: [f64; 3]) -> Vector3<f64> {
        Vector3::from(
            self.kinematics
                .forward(&ext_abs_m.map(|e| e - self.rest_ext_m)),
        )
    }

    /// The shared kinematics struct of this instrument's geometry.
    pub fn geometry(&self) -> &Kinematics {
        &self.kinematics
    }
}
