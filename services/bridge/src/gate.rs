//! What the bridge lets through to the device: the instrument's own safety, the same as the
//! simulator process applies (sim `MotionLimit`), on the bridge's clock.
//!
//! - A tracking command (no `STALE_INPUT` flag) whose sample is older than two periods when it
//!   reaches the bridge was computed from data the tip has long left: it is not sent. The
//!   device holds its last drive, and if the host side keeps failing to answer in time the
//!   bridge's host timeout sends the safe output. Actuation's own safe state (hold, ramp to
//!   neutral) is flagged `STALE_INPUT` and repeats an old header on purpose: it passes.
//! - Every drive that goes out, commands and safe frames alike, passes the motion limit at
//!   the time it is sent: a burst of commands (a stalled host catching up, a rogue publisher)
//!   cannot jump the tip faster than the limit.
//!
//! A pure struct: time comes in as an argument (CLOCK_MONOTONIC ns, the bridge's clock).

use steadytip_contract::{flags, CommandSample, PERIOD_NS};
use steadytip_sim::{ManipulatorConfig, MotionLimit, MotionLimitConfig, SimError};

/// A tracking command older than this on arrival is refused: actuation's own deadline.
pub const MAX_COMMAND_AGE_NS: u64 = 2 * PERIOD_NS;

/// What [`CommandGate::command`] decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gated {
    /// Not sent: a tracking command whose sample was `age_ns` old.
    Stale { age_ns: u64 },
    /// Send this drive, V; `cut` when the motion limit cut the commanded change, `rejoining`
    /// when it did so on the way back from the bridge's own drive.
    Send {
        drive_v: [f64; 3],
        cut: bool,
        rejoining: bool,
    },
}

#[derive(Debug, Clone)]
pub struct CommandGate {
    limit: MotionLimit,
    /// The drive the device holds is the bridge's own (the safe drive it starts in, a safe
    /// output): until a command passes the limit uncut, its cuts are the ramp back to the
    /// commands, not commands that asked for too much motion.
    rejoining: bool,
}

impl CommandGate {
    /// The gate for the manipulator `manipulator` (its geometry and drive range), the device
    /// holding `start_v` (before the first command: the safe drive).
    pub fn new(
        cfg: &MotionLimitConfig,
        manipulator: &ManipulatorConfig,
        start_v: [f64; 3],
    ) -> Result<Self, SimError> {
        let a = &manipulator.amplifier;
        Ok(CommandGate {
            limit: MotionLimit::new(
                cfg,
                &manipulator.kinematics_config(),
                [a.min_v, a.max_v],
                start_v,
            )?,
            rejoining: true,
        })
    }

    /// Command `c` answering a sample taken at `t_sample_ns`, about to go out at `now_ns`.
    pub fn command(&mut self, c: &CommandSample, t_sample_ns: u64, now_ns: u64) -> Gated {
        let age_ns = now_ns.saturating_sub(t_sample_ns);
        if c.header.flags & flags::STALE_INPUT == 0 && age_ns > MAX_COMMAND_AGE_NS {
            return Gated::Stale { age_ns };
        }
        let l = self.limit.limit(&c.piezo_v, now_ns as f64 * 1e-9);
        let rejoining = self.rejoining && l.cut;
        self.rejoining = rejoining;
        Gated::Send {
            drive_v: l.drive_v,
            cut: l.cut,
            rejoining,
        }
    }

    /// The bridge's own drive about to go out at `now_ns` (a safe frame): limited, and taken
    /// as sent.
    pub fn drive(&mut self, piezo_v: &[f64; 3], now_ns: u64) -> [f64; 3] {
        self.rejoining = true;
        self.limit.limit(piezo_v, now_ns as f64 * 1e-9).drive_v
    }

    /// The drive let through last, V.
    pub fn drive_v(&self) -> [f64; 3] {
        self.limit.drive_v()
    }

    /// Tip displacement of a drive change, m (the limit's linearised kinematics).
    pub fn tip_change_m(&self, dv: &[f64; 3]) -> [f64; 3] {
        self.limit.tip_change_m(dv)
    }
}
