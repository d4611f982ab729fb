//! The instrument's own motion limit: the last line between whatever publishes on `command` and
//! the piezo drive.
//!
//! The controller already limits the slew of what it commands, but it counts time in samples:
//! after a stall it can publish a backlog of commands within microseconds, each one period's
//! slew from the last, and the drive the hardware sees jumps. [`MotionLimit`] measures the
//! commands against the instrument's own clock (the time each command takes effect) and cuts
//! the change of the drive so that the tip's speed and acceleration stay under configured
//! limits, whatever the commands' seqs or stamps say.
//!
//! Units: the limit is on the tip (m/s, m/s², per body axis, like
//! `actuation.max_slew_m_per_s`), the state and the output are drive volts. A drive change
//! `ΔV` moves the tip by `J·ΔV`, `J` the manipulator's kinematics linearised at neutral times
//! the stack's stroke per volt (`stroke_m / volts_per_stroke`). Conservative assumptions:
//! - the stack moves its mean stroke per volt. Right after a reversal the hysteresis makes it
//!   move less (a drive change first crosses the play operators' dead band), so there the
//!   limit overestimates the tip's motion and cuts earlier than needed, never later; on a long
//!   monotonic stretch the local slope can exceed the mean. The default speed is twice the
//!   actuator's own limit for the first reason (see [`MotionLimitConfig`]);
//! - the kinematics are linear (the tilts stay below 1°: the error is below 10⁻⁴ relative).
//!
//! Speed: each body axis has a budget of tip travel that refills at the speed limit and holds
//! at most one sample period's worth (`window_s`). A normal 2 kHz stream spends at most one
//! period's travel per period, so its jitter (two commands within microseconds after a late
//! one) is not cut; a burst after a stall spends the budget once and then moves at the limit
//! speed times its own duration; the tip on the instrument's sample clock never moves more than
//! the limit allows per period.
//!
//! Acceleration: the tip velocity of a step is its travel over the time since the previous
//! command, floored at `window_s` (the sample clock's resolution: a command arriving early is
//! not a faster tip). Speeding up, or reversing, by more than `max_tip_accel_m_per_s2` times
//! that time is cut. Slowing down is never cut: the limit must not drive the tip past where the
//! commands want it.
//!
//! The drive is scaled back along the commanded change (one factor for all three stacks), so a
//! cut command still moves toward its target. A non-finite voltage holds that stack's drive
//! (it is a broken command, not a request to move); a non-finite or earlier time earns no
//! budget. Voltages are clamped to the drive range before the limit, so the state never winds
//! up beyond what the amplifier can do.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use steadytip_models::kinematics::manipulator::{
    Manipulator as Kinematics, ManipulatorConfig as KinematicsConfig,
};

use crate::validate::{bad, positive, SimError};

/// `[sim.motion_limit]`: the instrument's own limit on the tip's motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MotionLimitConfig {
    /// Whether the limit acts (realtime runs; see the instrument process for lockstep).
    pub enabled: bool,
    /// Largest tip speed per body axis, m/s, on the linearised drive. Default: twice the
    /// actuator's own `actuation.max_slew_m_per_s` (50 mm/s). The controller never commands
    /// more than that in tip space, but its inverse hysteresis turns a metre of tip motion into
    /// more volts than the mean stroke per volt where the stack is least steep (just after a
    /// reversal): measured on `config/default.toml` 10 s, p50 1.16×, p99 1.9× the linear
    /// volts. At 1× the controller's own start-up slew (25 µm in one period) was cut once a
    /// run; the tremor moves the tip at 2.5 mm/s (p50), 13 mm/s at most.
    pub max_tip_speed_m_per_s: f64,
    /// Largest tip acceleration per body axis, m/s², on the linearised drive. Default: twice
    /// what the actuator's slew limit allows at most, a full reversal at 50 mm/s within one
    /// 2 kHz period (2 · 0.05 m/s · 2000 /s = 200 m/s²), for the same reason; the tremor's own
    /// is ~0.1 m/s².
    pub max_tip_accel_m_per_s2: f64,
    /// Time resolution of the limit, s: the speed budget holds this long's travel, and a step's
    /// velocity is measured over at least this long. Default: one 2 kHz sample period.
    pub window_s: f64,
}

impl Default for MotionLimitConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            max_tip_speed_m_per_s: 0.1,
            max_tip_accel_m_per_s2: 400.0,
            window_s: 5e-4,
        }
    }
}

impl MotionLimitConfig {
    /// Check every field; errors name it as `sim.motion_limit.<field>`.
    pub fn validate(&self) -> Result<(), SimError> {
        positive(
            "motion_limit.max_tip_speed_m_per_s",
            self.max_tip_speed_m_per_s,
            10.0,
        )?;
        positive(
            "motion_limit.max_tip_accel_m_per_s2",
            self.max_tip_accel_m_per_s2,
            1e6,
        )?;
        positive("motion_limit.window_s", self.window_s, 1.0)
    }
}

/// What [`MotionLimit::limit`] lets through.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limited {
    /// The drive to apply, V (within the drive range, finite).
    pub drive_v: [f64; 3],
    /// Whether the limit cut the commanded change.
    pub cut: bool,
}

/// The motion limit's state: the drive it let through last, when, the tip velocity of that
/// step and the speed budget left. A pure struct: time comes in with each command.
#[derive(Debug, Clone)]
pub struct MotionLimit {
    /// Tip displacement per drive volt, body frame: `tip_m_per_v[axis][stack]`.
    tip_m_per_v: [[f64; 3]; 3],
    max_speed_m_per_s: f64,
    max_accel_m_per_s2: f64,
    window_s: f64,
    drive_range_v: [f64; 2],
    drive_v: [f64; 3],
    /// Time of the last command, s on the instrument's clock (`None` before the first).
    last_t_s: Option<f64>,
    /// Tip velocity of the last step, per body axis, m/s.
    velocity_m_per_s: [f64; 3],
    /// Tip travel each body axis may still make at once, m (≤ speed · window).
    budget_m: [f64; 3],
}

/// Relative slack below which a scale factor counts as "not cut" (rounding of the budget).
const CUT_EPS: f64 = 1e-9;
/// Tip travel below which an axis counts as not moved, m (a picometre).
const NEGLIGIBLE_M: f64 = 1e-12;

impl MotionLimit {
    /// A limit for the manipulator of `geometry` (the drive range is `drive_range_v`, whose
    /// span is `geometry.volts_per_stroke`), the drive held at `start_v` (finite, in range;
    /// else the middle of the range), at rest, with a full budget.
    pub fn new(
        cfg: &MotionLimitConfig,
        geometry: &KinematicsConfig,
        drive_range_v: [f64; 2],
        start_v: [f64; 3],
    ) -> Result<Self, SimError> {
        cfg.validate()?;
        let [lo, hi] = drive_range_v;
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return Err(bad(
                "motion_limit",
                "the drive range must be two finite voltages, ascending",
                drive_range_v,
            ));
        }
        let kin = Kinematics::new(geometry).map_err(|e| bad("motion_limit", &e.to_string(), ""))?;
        // Linearise at neutral with a step far inside the stroke but far above rounding.
        let step_m = geometry.stroke_m * 1e-3;
        let m_per_v = geometry.stroke_m / geometry.volts_per_stroke;
        let mut tip_m_per_v = [[0.0; 3]; 3];
        for stack in 0..3 {
            let mut e = [0.0; 3];
            e[stack] = step_m;
            let d = kin.forward(&e);
            for axis in 0..3 {
                tip_m_per_v[axis][stack] = d[axis] / step_m * m_per_v;
            }
        }
        let mid = 0.5 * (lo + hi);
        let drive_v = start_v.map(|v| if v.is_finite() { v.clamp(lo, hi) } else { mid });
        Ok(Self {
            tip_m_per_v,
            max_speed_m_per_s: cfg.max_tip_speed_m_per_s,
            max_accel_m_per_s2: cfg.max_tip_accel_m_per_s2,
            window_s: cfg.window_s,
            drive_range_v,
            drive_v,
            last_t_s: None,
            velocity_m_per_s: [0.0; 3],
            budget_m: [cfg.max_tip_speed_m_per_s * cfg.window_s; 3],
        })
    }

    /// The limit for the simulated manipulator (`sim.manipulator`), drive at its neutral.
    pub fn for_sim(
        cfg: &MotionLimitConfig,
        manipulator: &crate::manipulator::ManipulatorConfig,
    ) -> Result<Self, SimError> {
        let a = &manipulator.amplifier;
        Self::new(
            cfg,
            &manipulator.kinematics_config(),
            [a.min_v, a.max_v],
            [a.neutral_v; 3],
        )
    }

    /// The drive let through last, V.
    pub fn drive_v(&self) -> [f64; 3] {
        self.drive_v
    }

    /// Tip displacement, body frame, m, of a drive change `dv` (the linearised kinematics).
    pub fn tip_change_m(&self, dv: &[f64; 3]) -> [f64; 3] {
        std::array::from_fn(|axis| (0..3).map(|s| self.tip_m_per_v[axis][s] * dv[s]).sum())
    }

    /// Limit the command `piezo_v` that takes effect at `t_s` (s, the instrument's clock).
    pub fn limit(&mut self, piezo_v: &[f64; 3], t_s: f64) -> Limited {
        let [lo, hi] = self.drive_range_v;
        let target: [f64; 3] = std::array::from_fn(|i| {
            let v = piezo_v[i];
            if v.is_finite() {
                v.clamp(lo, hi)
            } else {
                self.drive_v[i]
            }
        });
        // Time since the last command; a non-finite or earlier time earns nothing.
        let dt_s = match self.last_t_s {
            Some(last) if t_s.is_finite() && t_s > last => t_s - last,
            _ => 0.0,
        };
        if t_s.is_finite() && self.last_t_s.is_none_or(|last| t_s > last) {
            self.last_t_s = Some(t_s);
        }
        let cap_m = self.max_speed_m_per_s * self.window_s;
        for b in &mut self.budget_m {
            *b = (*b + self.max_speed_m_per_s * dt_s).min(cap_m);
        }
        let over_s = dt_s.max(self.window_s);
        let dv: [f64; 3] = std::array::from_fn(|i| target[i] - self.drive_v[i]);
        let dtip = self.tip_change_m(&dv);
        let mut scale: f64 = 1.0;
        for (axis, &step_m) in dtip.iter().enumerate() {
            let d = step_m.abs();
            // Rounding of the kinematics leaves ~1e-20 m on axes a command does not move: not a
            // motion to budget.
            if d <= NEGLIGIBLE_M {
                continue;
            }
            scale = scale.min(self.budget_m[axis] / d);
            // Velocity along this step's direction the last step had; reaching more than
            // that plus accel·time is cut, slowing down is not.
            let along = self.velocity_m_per_s[axis] * step_m.signum();
            let reach_m_per_s = (along + self.max_accel_m_per_s2 * over_s).max(0.0);
            scale = scale.min(reach_m_per_s * over_s / d);
        }
        let scale = scale.clamp(0.0, 1.0);
        let cut = scale < 1.0 - CUT_EPS;
        let scale = if cut { scale } else { 1.0 };
        let drive_v: [f64; 3] = if cut {
            std::array::from_fn(|i| (self.drive_v[i] + scale * dv[i]).clamp(lo, hi))
        } else {
            target
        };
        for (axis, &step_m) in dtip.iter().enumerate() {
            self.budget_m[axis] = (self.budget_m[axis] - (scale * step_m).abs()).max(0.0);
            self.velocity_m_per_s[axis] = scale * step_m / over_s;
        }
        self.drive_v = drive_v;
        Limited { drive_v, cut }
    }
}

/// What the instrument does with one command from the channel's owner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Apply this drive (the command's own, or cut by the motion limit).
    Apply {
        /// The drive to apply, V.
        piezo_v: [f64; 3],
        /// Whether the motion limit cut it.
        cut: bool,
        /// Whether the cut was on the way back from the instrument's own drive (the drive it
        /// started with, or one set by [`CommandGate::own_drive`]): a rejoin, not a command
        /// asking for too much motion. Until a command passes uncut, every cut is one.
        rejoining: bool,
    },
    /// A tracking command computed from a sample older than the deadline: the drive holds.
    RefusedStale,
}

/// A tracking command answering a sample older than this on arrival is refused: the actuation
/// stage's own deadline (two periods), which it must never exceed. Used by every instrument
/// that takes commands (the simulator process, the hardware bridge).
pub const MAX_COMMAND_AGE_NS: u64 = 2 * steadytip_contract::PERIOD_NS;

/// The instrument's checks on each command from the channel's owner, in order: a tracking
/// command (not flagged `STALE_INPUT`) answering a sample older than `max_age_ns` on arrival is
/// refused — the actuation stage should never send one, this is the second line; a safe-state
/// command (hold, ramp to neutral: flagged `STALE_INPUT`, already slew-limited by the
/// controller) is always let through; then the motion limit. Counts what it did and remembers
/// the publisher of the last command applied. A pure struct: ages and times come in.
///
/// The instrument starts at a drive of its own (the simulator at neutral, the bridge's device
/// at its safe drive), and may take its own drive again (the bridge's safe output on a host
/// timeout, a hold while it refuses stale commands): the cuts on the way back to the commands
/// are counted as rejoins
/// ([`Self::rejoin_cuts`]), every other cut as the motion limit acting
/// ([`Self::motion_limited`], a command that asked for too much motion).
#[derive(Debug, Clone)]
pub struct CommandGate {
    limit: Option<MotionLimit>,
    max_age_ns: Option<u64>,
    motion_limited: u64,
    rejoin_cuts: u64,
    stale_refused: u64,
    command_pid: u32,
    rejoining: bool,
    /// The drive let through last, V (NaN before the first, without a limit).
    drive_v: [f64; 3],
}

impl CommandGate {
    /// A gate with `limit` (none: drives pass as commanded) refusing tracking commands older
    /// than `max_age_ns` (none: no age check).
    pub fn new(limit: Option<MotionLimit>, max_age_ns: Option<u64>) -> Self {
        let drive_v = limit.as_ref().map_or([f64::NAN; 3], MotionLimit::drive_v);
        Self {
            drive_v,
            limit,
            max_age_ns,
            motion_limited: 0,
            rejoin_cuts: 0,
            stale_refused: 0,
            command_pid: 0,
            rejoining: true,
        }
    }

    /// Judge `cmd`, published by `pid`, whose answered sample is `age_ns` old when it takes
    /// effect at `t_s` (s on the instrument's sample clock).
    pub fn admit(
        &mut self,
        cmd: &steadytip_contract::CommandSample,
        pid: u32,
        age_ns: u64,
        t_s: f64,
    ) -> Verdict {
        let safe_state = cmd.header.flags & steadytip_contract::flags::STALE_INPUT != 0;
        if !safe_state && self.max_age_ns.is_some_and(|max| age_ns > max) {
            self.stale_refused += 1;
            // The drive holds where the instrument left it while the commands move on: the way
            // back to them is a rejoin, as from the instrument's own drive.
            self.rejoining = true;
            return Verdict::RefusedStale;
        }
        self.command_pid = pid;
        let (piezo_v, cut) = match &mut self.limit {
            None => (cmd.piezo_v, false),
            Some(l) => {
                let r = l.limit(&cmd.piezo_v, t_s);
                (r.drive_v, r.cut)
            }
        };
        self.drive_v = piezo_v;
        self.rejoining &= cut;
        if self.rejoining {
            self.rejoin_cuts += 1;
        } else {
            self.motion_limited += u64::from(cut);
        }
        Verdict::Apply {
            piezo_v,
            cut,
            rejoining: self.rejoining,
        }
    }

    /// The instrument's own drive `piezo_v` about to go out at `t_s` (a safe output, a
    /// shutdown ramp): through the motion limit, taken as applied; the commands after it
    /// rejoin.
    pub fn own_drive(&mut self, piezo_v: &[f64; 3], t_s: f64) -> [f64; 3] {
        self.rejoining = true;
        self.drive_v = match &mut self.limit {
            None => *piezo_v,
            Some(l) => l.limit(piezo_v, t_s).drive_v,
        };
        self.drive_v
    }

    /// The drive let through last, V (NaN before the first, for a gate without a limit).
    pub fn drive_v(&self) -> [f64; 3] {
        self.drive_v
    }

    /// The motion limit, if the gate has one.
    pub fn motion_limit(&self) -> Option<&MotionLimit> {
        self.limit.as_ref()
    }

    /// Commands the motion limit cut so far, rejoins aside.
    pub fn motion_limited(&self) -> u64 {
        self.motion_limited
    }

    /// Commands cut on the way back from the instrument's own drive so far.
    pub fn rejoin_cuts(&self) -> u64 {
        self.rejoin_cuts
    }

    /// Tracking commands refused as stale so far.
    pub fn stale_refused(&self) -> u64 {
        self.stale_refused
    }

    /// Publisher pid of the last command applied (0 before the first).
    pub fn command_pid(&self) -> u32 {
        self.command_pid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::manipulator::ManipulatorConfig;

    const T_S: f64 = 5e-4;

    fn limit() -> MotionLimit {
        MotionLimit::for_sim(&MotionLimitConfig::default(), &ManipulatorConfig::default()).unwrap()
    }

    /// Largest per-axis tip travel between two drives, m.
    fn travel_m(l: &MotionLimit, a: &[f64; 3], b: &[f64; 3]) -> f64 {
        let d = l.tip_change_m(&std::array::from_fn(|i| b[i] - a[i]));
        d.iter().fold(0.0, |m, x| m.max(x.abs()))
    }

    #[test]
    fn tip_per_volt_matches_the_geometry() {
        // One stack's volt moves the tip laterally by L·⅔/r·A·stroke/span·cos θ and axially
        // by A/3·stroke/span.
        let l = limit();
        let g = ManipulatorConfig::default().kinematics_config();
        let per_v = g.stroke_m / g.volts_per_stroke;
        let axial = g.amplification / 3.0 * per_v;
        for s in 0..3 {
            assert!((l.tip_m_per_v[2][s] - axial).abs() < 1e-3 * axial);
        }
        let lateral = g.tip_length_m * 2.0 / 3.0 / g.joint_radius_m * g.amplification * per_v;
        let norm = (l.tip_m_per_v[0][0].powi(2) + l.tip_m_per_v[1][0].powi(2)).sqrt();
        assert!(
            (norm - lateral).abs() < 1e-3 * lateral,
            "{norm} vs {lateral}"
        );
    }

    #[test]
    fn a_burst_of_commands_moves_at_most_the_speed_times_its_duration() {
        let cfg = MotionLimitConfig::default();
        let mut l = limit();
        // Settle at rest, then spend the budget: the burst starts 1 µs after the last command.
        l.limit(&[50.0; 3], 0.0);
        let first = l.limit(&[50.0; 3], T_S);
        assert!(!first.cut);
        let start = l.limit(&[99.0; 3], T_S + 1e-6).drive_v;
        let duration_s = 10e-6;
        let mut cuts = 0;
        let mut last = start;
        for k in 1..=100 {
            let r = l.limit(&[99.0; 3], T_S + 1e-6 + duration_s * k as f64 / 100.0);
            cuts += u32::from(r.cut);
            last = r.drive_v;
        }
        assert_eq!(cuts, 100);
        let bound = cfg.max_tip_speed_m_per_s * duration_s;
        let moved = travel_m(&l, &start, &last);
        assert!(moved <= bound * (1.0 + 1e-9), "{moved} > {bound}");
        // And the whole step from rest (budget included) is one window's travel plus that.
        let total = travel_m(&l, &[50.0; 3], &last);
        let cap = cfg.max_tip_speed_m_per_s * (cfg.window_s + 1e-6 + duration_s);
        assert!(total <= cap * (1.0 + 1e-9), "{total} > {cap}");
        // One window's axial travel is 50 µm of the 117.5 µm: about 43 V of the 49 V asked.
        assert!(last[0] < 94.0, "short of the 99 V asked: {last:?}");
    }

    #[test]
    fn a_burst_after_a_stall_spends_one_window_then_the_speed() {
        let cfg = MotionLimitConfig::default();
        let mut l = limit();
        l.limit(&[50.0; 3], 0.0);
        // A 1 s stall, then 2000 commands within 20 µs each a little further.
        let mut prev = l.drive_v();
        let mut total_m = 0.0;
        for k in 0..2000 {
            let v = 50.0 + 0.02 * k as f64;
            let r = l.limit(&[v, 50.0, 50.0], 1.0 + 1e-8 * k as f64);
            total_m += travel_m(&l, &prev, &r.drive_v);
            prev = r.drive_v;
        }
        let cap = cfg.max_tip_speed_m_per_s * (cfg.window_s + 2e-5);
        assert!(total_m <= cap * (1.0 + 1e-9), "{total_m} > {cap}");
    }

    #[test]
    fn a_slow_ramp_passes_untouched() {
        // The tremor the pipeline cancels: 40 µm amplitude at 12 Hz on every axis, as a
        // 2 kHz staircase with ±150 µs of arrival jitter.
        let mut l = limit();
        let g = ManipulatorConfig::default().kinematics_config();
        let mid = 50.0;
        let mut rng = 12345u64;
        for k in 0..20_000u64 {
            let t = k as f64 * T_S;
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let jitter_s = ((rng >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 3e-4;
            let tip = 40e-6 * (2.0 * std::f64::consts::PI * 12.0 * t).sin();
            // Axial tip motion: all stacks together by tip/A.
            let v = mid + tip / g.amplification / g.stroke_m * g.volts_per_stroke;
            let cmd = [v, mid - 0.1 * (v - mid), mid + 0.1 * (v - mid)];
            let r = l.limit(&cmd, t + 1e-4 + jitter_s);
            assert!(!r.cut, "cut at sample {k}");
            assert_eq!(r.drive_v, cmd);
        }
    }

    #[test]
    fn the_actuators_own_slew_passes() {
        // The controller at its slew limit on one axis, 25 µm of tip per period axially, through
        // an inverse hysteresis that asks 1.9× the mean volts (the p99 measured in a run).
        let mut l = limit();
        let g = ManipulatorConfig::default().kinematics_config();
        let per_period_v = 0.05 * T_S / g.amplification / g.stroke_m * g.volts_per_stroke;
        let ramp = |l: &mut MotionLimit, factor: f64| {
            let mut v = 5.0;
            l.limit(&[v; 3], 0.0);
            (1..=2).any(|k| {
                v += factor * per_period_v;
                assert!(v < 100.0, "inside the range");
                l.limit(&[v; 3], k as f64 * T_S).cut
            })
        };
        assert!(!ramp(&mut l, 1.9));
        // Just over the limit (2 × the slew on the linearised drive) is cut: the check can fail.
        assert!(ramp(&mut limit(), 2.05));
    }

    #[test]
    fn a_reversal_at_full_speed_within_one_window_is_an_acceleration_cut() {
        let cfg = MotionLimitConfig {
            max_tip_accel_m_per_s2: 10.0,
            ..Default::default()
        };
        let g = ManipulatorConfig::default().kinematics_config();
        let mut l = MotionLimit::for_sim(&cfg, &ManipulatorConfig::default()).unwrap();
        let step_v = 0.01 * T_S / g.amplification / g.stroke_m * g.volts_per_stroke;
        let mut v = 50.0;
        // Speed up gently to 10 mm/s axially (2 m/s²: 10 mm/s over 5 ms).
        let mut k = 0;
        let mut speed = 0.0;
        while speed < 1.0 {
            k += 1;
            speed = (speed + 0.1f64).min(1.0);
            v += step_v * speed;
            assert!(!l.limit(&[v; 3], k as f64 * T_S).cut, "speeding up at {k}");
        }
        // Reverse at once: −10 mm/s would be a 20 mm/s change in 0.5 ms = 40 m/s².
        let before = l.drive_v();
        let r = l.limit(&[v - step_v; 3], (k + 1) as f64 * T_S);
        assert!(r.cut, "{r:?}");
        // It holds instead (slowing down to 0 is always allowed; reaching −10 mm/s is not).
        let moved = l.tip_change_m(&std::array::from_fn(|i| r.drive_v[i] - before[i]))[2];
        let reach = (10.0 * T_S - 0.01f64).max(0.0) * T_S;
        assert!(moved.abs() <= reach + 1e-15, "{moved}");
        // Stopping, though, is never cut.
        let mut l2 = MotionLimit::for_sim(&cfg, &ManipulatorConfig::default()).unwrap();
        let mut v2 = 50.0;
        for k in 1..=10 {
            v2 += step_v * (k as f64 * 0.1).min(1.0);
            l2.limit(&[v2; 3], k as f64 * T_S);
        }
        assert!(!l2.limit(&[v2; 3], 11.0 * T_S).cut);
    }

    #[test]
    fn a_non_finite_command_does_not_poison_the_state() {
        let mut l = limit();
        l.limit(&[50.0; 3], 0.0);
        let r = l.limit(&[f64::NAN, f64::INFINITY, 51.0], T_S);
        assert!(r.drive_v.iter().all(|v| v.is_finite()));
        assert_eq!(r.drive_v[..2], [50.0, 50.0]);
        assert_eq!(r.drive_v[2], 51.0);
        // A non-finite time earns no budget but leaves the clock alone.
        let r = l.limit(&[50.0, 50.0, 51.0], f64::NAN);
        assert!(!r.cut);
        let r = l.limit(&[50.5, 50.0, 51.0], 2.0 * T_S);
        assert!(!r.cut, "{r:?}");
        assert!(l.drive_v().iter().all(|v| v.is_finite()));
        assert!(l.budget_m.iter().all(|b| b.is_finite()));
        assert!(l.velocity_m_per_s.iter().all(|v| v.is_finite()));
        // Out-of-range voltages are clamped, not integrated.
        for k in 0..4000 {
            l.limit(&[1e9, -1e9, 1e300], 3.0 * T_S + k as f64 * T_S);
        }
        assert_eq!(l.drive_v(), [100.0, 0.0, 100.0]);
    }

    #[test]
    fn time_going_backwards_earns_no_budget() {
        let cfg = MotionLimitConfig::default();
        let mut l = limit();
        l.limit(&[50.0; 3], 1.0);
        let start = l.drive_v();
        for k in 0..100 {
            l.limit(&[99.0; 3], 1.0 - k as f64 * 1e-3);
        }
        let moved = travel_m(&l, &start, &l.drive_v());
        assert!(moved <= cfg.max_tip_speed_m_per_s * cfg.window_s * (1.0 + 1e-9));
    }

    #[test]
    fn the_config_names_its_field() {
        let cfg = MotionLimitConfig {
            max_tip_speed_m_per_s: f64::NAN,
            ..Default::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("sim.motion_limit.max_tip_speed_m_per_s"), "{e}");
    }

    fn cmd(v: f64, flags: u32) -> steadytip_contract::CommandSample {
        steadytip_contract::CommandSample {
            header: steadytip_contract::Header {
                flags,
                ..Default::default()
            },
            piezo_v: [v; 3],
            tip_offset_m: [0.0; 3],
        }
    }

    #[test]
    fn the_gate_refuses_stale_tracking_but_applies_safe_state() {
        let two_periods_ns = 1_000_000;
        let mut g = CommandGate::new(Some(limit()), Some(two_periods_ns));
        assert!(matches!(
            g.admit(&cmd(50.5, 0), 7, 100_000, 0.0),
            Verdict::Apply { cut: false, .. }
        ));
        assert_eq!(g.command_pid(), 7);
        // Computed from a sample 1.0 ms + 1 ns old: refused, the drive and the pid hold.
        assert_eq!(
            g.admit(&cmd(51.0, 0), 8, two_periods_ns + 1, T_S),
            Verdict::RefusedStale
        );
        assert_eq!((g.stale_refused(), g.command_pid()), (1, 7));
        // The same age on a safe-state command (hold / ramp to neutral) is applied.
        let safe = cmd(50.4, steadytip_contract::flags::STALE_INPUT);
        assert_eq!(
            g.admit(&safe, 8, 1_000_000_000, 2.0 * T_S),
            Verdict::Apply {
                piezo_v: [50.4; 3],
                cut: false,
                rejoining: false
            }
        );
        assert_eq!((g.stale_refused(), g.command_pid()), (1, 8));
        // A jump is cut and counted.
        let r = g.admit(&cmd(99.0, 0), 8, 0, 2.0 * T_S + 1e-6);
        assert!(matches!(r, Verdict::Apply { cut: true, .. }), "{r:?}");
        assert_eq!(g.motion_limited(), 1);
        // Without a limit and an age check it passes everything untouched.
        let mut open = CommandGate::new(None, None);
        assert_eq!(
            open.admit(&cmd(99.0, 0), 9, u64::MAX, 0.0),
            Verdict::Apply {
                piezo_v: [99.0; 3],
                cut: false,
                rejoining: false
            }
        );
    }
}
