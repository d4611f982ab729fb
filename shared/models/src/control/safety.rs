//! The safety layer every law passes through: freshness on the sample clock, the slew
//! limit on the wall clock, and hold then ramp to neutral when the inputs stop.

use super::*;

/// Two periods: an input whose age (publish time − its instrument sample time) is more than
/// this is stale, whatever the moment it arrived (the README's deadline). The sample time,
/// not the arrival: a queue that held a sample for a second delivers it "just now".
pub const STALE_PERIODS: u64 = 2;

/// Where the controller stands on the clock: the sample time of the last input it acted on,
/// and how many safe-state steps it took since that input went stale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) struct Freshness {
    /// `t_sample_ns` of the last input acted on (None: none yet, or the run ended: silence is
    /// not a fault then).
    pub(super) last_sample_ns: Option<u64>,
    /// Safe-state steps taken since it went stale.
    pub(super) steps: u64,
}

/// At most this many safe-state steps are taken for one late tick (a stall of the process
/// itself): the ramp is then long over (0.05 s = 100 steps at 2 kHz), the loop bounded.
pub(super) const MAX_CATCH_UP_STEPS: u64 = 1000;

impl Controller {
    /// Age beyond which an input is stale, ns ([`STALE_PERIODS`] periods).
    pub fn stale_after_ns(&self) -> u64 {
        STALE_PERIODS * self.period_ns
    }

    /// Continue from the displacement another life of this stage last commanded (a restarted
    /// actuation: the stacks still hold it). Every later command starts from there under the
    /// slew limit, so the hand-over is no jump; without it the first command would move from
    /// neutral. A non-finite displacement is ignored; one outside the workspace is clamped.
    pub fn resume_from(&mut self, tip_offset_m: [f64; 3]) {
        if tip_offset_m.iter().all(|v| v.is_finite()) {
            self.disp_body_m = self.manip.clamp_to_workspace(&tip_offset_m).0;
        }
    }

    /// Whether an input of sample time `t_sample_ns` (and these flags) may still be acted on
    /// by a command published at `now_ns`: not older than the deadline, and not already
    /// flagged stale by an upstream stage (which saw it too old: it is older still here).
    pub fn is_fresh(&self, header: &Header, now_ns: u64) -> bool {
        header.flags & flags::STALE_INPUT == 0
            && now_ns.saturating_sub(header.t_sample_ns) <= self.stale_after_ns()
    }

    /// One control period without fresh inputs: hold, then ramp to neutral, then stay there.
    pub fn on_stale(&mut self) -> CommandSample {
        self.degrade(self.last_header, flags::STALE_INPUT | self.refused_cause)
    }

    /// An input the caller does not act on (stale, or refused by its guard): nothing is
    /// computed from it, but a corrupt one marks the safe state's commands `CORRUPT_INPUT`
    /// until an input is acted on again, so the log says the safe state answered corruption.
    pub fn refuse(&mut self, header: &Header) {
        self.refused_cause |= header.flags & flags::CORRUPT_INPUT;
    }

    /// A pair of inputs on a realtime clock, for a command published at `now_ns` (the same
    /// clock as the inputs' `t_sample_ns`): the command of [`Self::step`] if the inputs are
    /// fresh ([`Self::is_fresh`], both of them: a state older than its intent is paired when
    /// the intent's own was lost), else `None` — the inputs are refused, nothing is computed
    /// from them, and the safe state goes on at [`Self::tick`]'s pace.
    pub fn step_at(
        &mut self,
        intent: &IntentSample,
        state: &StateSample,
        now_ns: u64,
    ) -> Option<CommandSample> {
        if !(self.is_fresh(&intent.header, now_ns) && self.is_fresh(&state.header, now_ns)) {
            self.refuse(&intent.header);
            self.refuse(&state.header);
            return None;
        }
        self.open_wall_budget(now_ns);
        let before = self.disp_body_m;
        let cmd = self.step(intent, state);
        self.spend(before);
        self.close_wall_budget();
        Some(cmd)
    }

    /// The slew limit on the wall clock as well as per sample: a budget of one period's
    /// travel that refills at `max_slew_m_per_s`. Two commands published microseconds apart
    /// (a short backlog of fresh inputs, the first commands of a restarted stage) share one
    /// period's travel instead of moving a period's worth each; at 2 kHz the budget is always
    /// full and nothing changes.
    fn open_wall_budget(&mut self, now_ns: u64) {
        let budget = match self.wall_budget {
            None => self.max_step_m,
            Some((last_ns, b)) => {
                let refill =
                    self.max_step_m * now_ns.saturating_sub(last_ns) as f64 / self.period_ns as f64;
                (b + refill).min(self.max_step_m)
            }
        };
        self.wall_budget = Some((now_ns, budget));
        self.step_cap_m = budget;
    }

    /// Take what the command moved (largest axis, as the slew limit scales) from the budget.
    fn spend(&mut self, before_m: [f64; 3]) {
        let moved = (0..3).fold(0.0_f64, |a, i| {
            a.max((self.disp_body_m[i] - before_m[i]).abs())
        });
        self.step_cap_m = (self.step_cap_m - moved).max(0.0);
    }

    fn close_wall_budget(&mut self) {
        if let Some((t, _)) = self.wall_budget {
            self.wall_budget = Some((t, self.step_cap_m));
        }
        self.step_cap_m = f64::INFINITY;
    }

    /// The safe state's clock at `now_ns`: once the last input acted on is stale, one
    /// safe-state step ([`Self::on_stale`]: hold, then ramp to neutral) per period, the first
    /// when that input's age passes the deadline. Returns the command to publish if a step
    /// fell due since the last call; after a late call (a stall of the caller) the missed
    /// steps are taken at once and one command returned for them, so the ramp follows the
    /// clock, not the number of wake-ups. `None` before any input, after the end of the run,
    /// and while fresh.
    pub fn tick(&mut self, now_ns: u64) -> Option<CommandSample> {
        let last = self.fresh.last_sample_ns?;
        let due = now_ns
            .saturating_sub(last + self.stale_after_ns())
            .div_ceil(self.period_ns);
        if due <= self.fresh.steps {
            return None;
        }
        let missed = (due - self.fresh.steps).min(MAX_CATCH_UP_STEPS);
        self.open_wall_budget(now_ns);
        let mut cmd = CommandSample::default();
        for _ in 0..missed {
            let before = self.disp_body_m;
            cmd = self.on_stale();
            self.spend(before);
        }
        self.close_wall_budget();
        self.fresh.steps = due;
        Some(cmd)
    }

    /// The first moment [`Self::tick`] has a step to take (ns, the clock of `now_ns`): the
    /// caller's timer. `None` when nothing is pending.
    pub fn next_tick_ns(&self) -> Option<u64> {
        let last = self.fresh.last_sample_ns?;
        Some(last + self.stale_after_ns() + self.fresh.steps * self.period_ns + 1)
    }

    /// Shared by stale and invalid inputs; `cause` says which it was.
    pub(super) fn degrade(&mut self, mut header: Header, cause: u32) -> CommandSample {
        // The integral was built against a tip we can no longer see; starting afresh is safer
        // than resuming with a stale correction.
        self.law = self.fresh_law.clone();
        self.stale_periods = self.stale_periods.saturating_add(1);
        if self.stale_periods <= self.hold_periods {
            header.flags |= flags::HOLD | cause;
        } else {
            let k = self.stale_periods - self.hold_periods;
            if k == 1 {
                self.ramp_from_m = self.disp_body_m;
            }
            let remaining = if self.ramp_periods == 0 {
                0.0
            } else {
                1.0 - (f64::from(k) / f64::from(self.ramp_periods)).min(1.0)
            };
            let goal = self.ramp_from_m.map(|v| v * remaining);
            // A ramp shorter than the slew limit allows is stretched, never a jump.
            let (disp, _) = self.slew_from_last(&goal);
            self.disp_body_m = disp;
            header.flags |= flags::RAMP_TO_NEUTRAL | cause;
        }
        self.command(header)
    }

    /// Moves from the last commanded displacement toward `goal` by at most one period's slew
    /// on every axis. The step is scaled as a whole, so the result lies on the segment between
    /// two workspace points and therefore inside the (convex) workspace.
    pub(super) fn slew_from_last(&self, goal: &[f64; 3]) -> ([f64; 3], bool) {
        let from = self.disp_body_m;
        let delta = [0, 1, 2].map(|i| goal[i] - from[i]);
        let m = delta.iter().fold(0.0_f64, |a, d| a.max(d.abs()));
        let max_step = self.max_step_m.min(self.step_cap_m);
        if m <= max_step {
            return (*goal, false);
        }
        let s = max_step / m;
        let out = [0, 1, 2].map(|i| from[i] + delta[i] * s);
        if self.manip.in_workspace(&out) {
            (out, true)
        } else {
            // Rounding put a boundary point a hair outside.
            (self.manip.clamp_to_workspace(&out).0, true)
        }
    }
}

/// The handle orientation if the inputs can be acted on: all used values finite, a
/// quaternion that is plausibly a rotation, and a tracked tip (without it the feedback would
/// act on an extrapolation).
pub(super) fn usable_pose(
    intent: &IntentSample,
    state: &StateSample,
) -> Option<UnitQuaternion<f64>> {
    // A corrupt input (refused by a stage shell's guard) is never acted on.
    let lost = (intent.header.flags | state.header.flags)
        & (flags::TRACKER_LOST | flags::CORRUPT_INPUT)
        != 0;
    let finite = intent
        .intent_pos_m
        .iter()
        .chain(&intent.tremor_m)
        .chain(&intent.tremor_pred_m)
        .chain(&state.tip_pos_m)
        .chain(&state.tip_vel_mps)
        .chain(&state.null_tip_pos_m)
        .chain(&state.null_tip_vel_mps)
        .chain(&state.null_tip_acc_mps2)
        .chain(&state.handle_quat)
        .all(|v| v.is_finite());
    if lost || !finite {
        return None;
    }
    let [w, x, y, z] = state.handle_quat;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    (0.5..=2.0)
        .contains(&n)
        .then(|| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}
