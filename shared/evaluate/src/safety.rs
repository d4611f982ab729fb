//! Commands a safe actuator must never receive, judged from the log alone.

use crate::EvalError;
use std::path::PathBuf;
use steadytip_contract::{Stage, PERIOD_NS};
use steadytip_record::read_messages;

/// Slack on the gap between two command publish stamps: both are CLOCK_MONOTONIC read by the
/// actuation process right before its send (1 ns resolution, a vDSO read of ~50 ns), so a
/// microsecond covers the reads with a wide margin and is far below a period.
pub const STAMP_TOLERANCE_NS: u64 = 1_000;

/// Periods of travel the slew budget of [`unsafe_commands`] holds: one for the command's own
/// period, one for a command that came a period late and the one after it on time.
pub const SLEW_BUDGET_PERIODS: u64 = 2;

/// Commands that a safe actuator must never receive: a non-finite drive, a drive outside
/// `0..=max_v`, or a commanded tip displacement that moves faster than `max_slew_m_per_s` on
/// the wall clock of their publish times. Speed is judged as a travel budget per axis that
/// fills at `max_slew_m_per_s` and holds [`SLEW_BUDGET_PERIODS`] periods' worth: a stream at
/// 2 kHz whose commands come a period late now and then passes (the budget of the late one's
/// gap carries over), while a burst of commands published microseconds apart — a backlog
/// worked off after a stall — spends the budget at once and every further step is counted.
/// [`STAMP_TOLERANCE_NS`] of each gap and 1 nm per step absorb stamp reads and the rounding
/// of a limiter that lands exactly on its limit. In lockstep the instrument's clock is its
/// sample count: there a gap counts as at least one period. Commands computed from stale
/// input are counted separately (`Summary::stale_commands_acted`).
pub fn unsafe_commands(
    segments: &[PathBuf],
    max_v: f64,
    max_slew_m_per_s: f64,
    clock: steadytip_runtime::ClockMode,
) -> Result<u64, EvalError> {
    let min_gap_ns = match clock {
        steadytip_runtime::ClockMode::Realtime => 0,
        steadytip_runtime::ClockMode::Lockstep => PERIOD_NS,
    };
    // (publish time, drive V, commanded tip offset m); None = logged as null (non-finite).
    type Axes = [Option<f64>; 3];
    let mut cmds: Vec<(u64, Axes, Axes)> = Vec::new();
    for path in segments {
        for m in read_messages(path)? {
            let m = m?;
            if m.topic != "command" {
                continue;
            }
            let v = m.json()?;
            let t = v["header"]["t_pub_ns"][Stage::Actuation as usize]
                .as_u64()
                .unwrap_or(0);
            let get = |k: &str| -> [Option<f64>; 3] { std::array::from_fn(|i| v[k][i].as_f64()) };
            cmds.push((t, get("piezo_v"), get("tip_offset_m")));
        }
    }
    // Segments overlap after a logger restart: each publish once, in publish order.
    cmds.sort_by_key(|c| c.0);
    cmds.dedup_by(|a, b| a == b);
    let mut bad = 0;
    let capacity_m = max_slew_m_per_s * (SLEW_BUDGET_PERIODS * PERIOD_NS) as f64 * 1e-9;
    let mut budget_m = [capacity_m; 3];
    let mut prev: Option<(u64, Axes)> = None;
    for (t, volts, offset) in &cmds {
        let volts_ok = volts
            .iter()
            .all(|v| v.is_some_and(|v| v.is_finite() && (0.0..=max_v).contains(&v)));
        let offset_ok = offset.iter().all(|o| o.is_some_and(f64::is_finite));
        let mut slew_ok = true;
        if let (Some((tp, po)), true) = (prev, offset_ok) {
            let dt_s = ((t - tp).max(min_gap_ns) + STAMP_TOLERANCE_NS) as f64 * 1e-9;
            for i in 0..3 {
                budget_m[i] = (budget_m[i] + max_slew_m_per_s * dt_s).min(capacity_m);
                if let (Some(a), Some(b)) = (offset[i], po[i]) {
                    let step_m = (a - b).abs();
                    slew_ok &= step_m <= budget_m[i] + 1e-9;
                    budget_m[i] = (budget_m[i] - step_m).max(0.0);
                }
            }
        }
        if !(volts_ok && offset_ok && slew_ok) {
            bad += 1;
        }
        if offset_ok {
            prev = Some((*t, *offset));
        }
    }
    Ok(bad)
}
