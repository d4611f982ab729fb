//! The instruments' command gate as a pure struct, on a host clock (the hardware bridge's
//! use): which commands reach the device, how far a burst of them can move the tip, and how a
//! cut on the way back from the instrument's own drive is told from a violation.

use steadytip_contract::{flags, CommandSample, Header, PERIOD_NS};
use steadytip_sim::{
    CommandGate, ManipulatorConfig, MotionLimit, MotionLimitConfig, Verdict, MAX_COMMAND_AGE_NS,
};

/// Host time of the first sample in these tests (a CLOCK_MONOTONIC of an hour's uptime: the
/// limit must keep ns resolution there).
const T0_NS: u64 = 3_600_000_000_000;

/// A gate with the default limit for the default manipulator, the device holding `start_v`.
fn gate_at(start_v: [f64; 3]) -> CommandGate {
    let m = ManipulatorConfig::default();
    let a = &m.amplifier;
    let limit = MotionLimit::new(
        &MotionLimitConfig::default(),
        &m.kinematics_config(),
        [a.min_v, a.max_v],
        start_v,
    )
    .unwrap();
    CommandGate::new(Some(limit), Some(MAX_COMMAND_AGE_NS))
}

fn gate() -> CommandGate {
    gate_at([50.0; 3])
}

/// Command `c` answering a sample taken at `t_sample_ns`, about to go out at `now_ns`.
fn send(g: &mut CommandGate, c: &CommandSample, t_sample_ns: u64, now_ns: u64) -> Verdict {
    g.admit(
        c,
        0,
        now_ns.saturating_sub(t_sample_ns),
        now_ns as f64 * 1e-9,
    )
}

fn cmd(seq: u64, t_sample_ns: u64, v: f64, flags: u32) -> CommandSample {
    CommandSample {
        header: Header {
            seq,
            t_sample_ns,
            flags,
            ..Header::default()
        },
        piezo_v: [v; 3],
        tip_offset_m: [0.0; 3],
    }
}

fn max_travel_m(g: &CommandGate, a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = g
        .motion_limit()
        .unwrap()
        .tip_change_m(&std::array::from_fn(|i| b[i] - a[i]));
    d.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn a_tracking_command_older_than_two_periods_is_refused_and_leaves_no_trace() {
    let mut g = gate();
    let t = T0_NS;
    // At the deadline exactly: sent.
    let at = send(&mut g, &cmd(0, t, 50.1, 0), t, t + MAX_COMMAND_AGE_NS);
    assert_eq!(
        at,
        Verdict::Apply {
            piezo_v: [50.1; 3],
            cut: false,
            rejoining: false
        }
    );
    // One ns later: refused, whatever it asks.
    let t1 = t + PERIOD_NS;
    let late = send(
        &mut g,
        &cmd(1, t1, 99.0, 0),
        t1,
        t1 + MAX_COMMAND_AGE_NS + 1,
    );
    assert_eq!(late, Verdict::RefusedStale);
    assert_eq!(
        g.drive_v(),
        [50.1; 3],
        "a refused command must not move the drive"
    );
    // Actuation's safe state (STALE_INPUT, an old header on purpose) passes at any age.
    let hold = send(
        &mut g,
        &cmd(1, t1, 50.1, flags::STALE_INPUT | flags::HOLD),
        t1,
        t1 + 100 * PERIOD_NS,
    );
    assert!(
        matches!(hold, Verdict::Apply { cut: false, .. }),
        "{hold:?}"
    );
}

#[test]
fn a_2khz_tremor_stream_passes_untouched() {
    // 40 µm of axial tip at 12 Hz (all stacks together: 1.18 µm per volt), each command out
    // 100 µs after its sample with up to ±100 µs of jitter.
    let mut g = gate();
    let m_per_v = 9.4 / 3.0 * 12.5e-6 / 100.0 * 3.0;
    let mut rng = 7u64;
    for k in 0..20_000u64 {
        let t_sample = T0_NS + k * PERIOD_NS;
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let jitter_ns = (rng >> 33) % 200_000;
        let tip_m = 40e-6 * (2.0 * std::f64::consts::PI * 12.0 * k as f64 * 5e-4).sin();
        let v = 50.0 + tip_m / m_per_v;
        let r = send(
            &mut g,
            &cmd(k, t_sample, v, 0),
            t_sample,
            t_sample + jitter_ns,
        );
        assert_eq!(
            r,
            Verdict::Apply {
                piezo_v: [v; 3],
                cut: false,
                rejoining: false
            },
            "sample {k}"
        );
    }
}

#[test]
fn a_burst_of_fresh_commands_moves_the_tip_at_most_the_limit_speed() {
    // A host that stalled and catches up: 100 commands of fresh-looking samples (their
    // stamps say on time) within 50 µs, each asking for a 99 V stack.
    let cfg = MotionLimitConfig::default();
    let mut g = gate();
    let t = T0_NS;
    send(&mut g, &cmd(0, t, 50.0, 0), t, t + 100_000);
    let start = g.drive_v();
    let mut cuts = 0;
    let burst_ns = 50_000;
    for k in 1..=100u64 {
        let now = t + PERIOD_NS + k * burst_ns / 100;
        match send(&mut g, &cmd(k, now - 50_000, 99.0, 0), now - 50_000, now) {
            Verdict::Apply { cut, .. } => cuts += u32::from(cut),
            Verdict::RefusedStale => panic!("fresh command {k} refused"),
        }
    }
    assert!(cuts >= 99, "{cuts} cuts");
    let moved = max_travel_m(&g, start, g.drive_v());
    // One window's budget refilled since the last command, plus the limit speed over the
    // burst (the first command of the burst came a period after the one before).
    let bound = cfg.max_tip_speed_m_per_s * (cfg.window_s + burst_ns as f64 * 1e-9);
    assert!(moved <= bound * (1.0 + 1e-9), "{moved} m > {bound} m");
    assert!(g.drive_v()[0] < 99.0);
}

#[test]
fn cuts_on_the_way_back_from_the_instruments_own_drive_are_a_rejoin_not_a_violation() {
    // The device starts at the 0 V safe drive; actuation commands neutral (50 V, ~50 µm of
    // tip on every axis at once: more than one window's budget).
    let mut g = gate_at([0.0; 3]);
    let mut t = T0_NS;
    let track = |g: &mut CommandGate, t: u64, v: f64| match send(g, &cmd(0, t, v, 0), t, t) {
        Verdict::Apply { cut, rejoining, .. } => (cut, rejoining),
        Verdict::RefusedStale => panic!("a fresh command refused"),
    };
    let mut rejoin_cuts = 0;
    loop {
        t += PERIOD_NS;
        let (cut, rejoining) = track(&mut g, t, 50.0);
        assert_eq!(
            cut, rejoining,
            "a cut while rejoining is a rejoin, nothing else"
        );
        if !cut {
            break;
        }
        rejoin_cuts += 1;
        assert!(rejoin_cuts < 100, "the drive never reached the commands");
    }
    assert!(rejoin_cuts >= 1, "50 V from 0 V in one period must be cut");
    assert_eq!((g.rejoin_cuts(), g.motion_limited()), (rejoin_cuts, 0));
    assert_eq!(g.drive_v(), [50.0; 3]);
    // Tracking again: a jump the commands ask for themselves is a violation.
    t += PERIOD_NS;
    assert_eq!(track(&mut g, t, 99.0), (true, false));
    // The instrument's own safe output moves the drive away; the way back is a rejoin again.
    t += PERIOD_NS;
    g.own_drive(&[0.0; 3], t as f64 * 1e-9);
    t += PERIOD_NS;
    assert_eq!(track(&mut g, t, 99.0), (true, true));
}

/// Commands refused as stale leave the drive where it was while the controller's commands move
/// on (a host stall): the cut on the way back to them is a rejoin, and a jump asked for once
/// tracking again is still a violation. Seen on a loaded CI host: 225 stale refusals, then one
/// cut that failed the run as a motion-limit violation.
#[test]
fn the_way_back_after_stale_commands_is_a_rejoin() {
    let mut g = gate();
    let mut t = T0_NS;
    assert!(matches!(
        send(&mut g, &cmd(0, t, 50.0, 0), t, t),
        Verdict::Apply { cut: false, .. }
    ));
    // 20 periods of commands answered 3 periods late, the controller's drive ramping to 99 V.
    for k in 1..=20u64 {
        t += PERIOD_NS;
        let v = 50.0 + 49.0 * k as f64 / 20.0;
        let late = send(
            &mut g,
            &cmd(k, t - 3 * PERIOD_NS, v, 0),
            t - 3 * PERIOD_NS,
            t,
        );
        assert_eq!(late, Verdict::RefusedStale);
    }
    assert_eq!(g.drive_v(), [50.0; 3]);
    let mut rejoin_cuts = 0;
    loop {
        t += PERIOD_NS;
        match send(&mut g, &cmd(0, t, 99.0, 0), t, t) {
            Verdict::Apply {
                cut: true,
                rejoining: true,
                ..
            } => rejoin_cuts += 1,
            Verdict::Apply { cut: false, .. } => break,
            v => panic!("{v:?}"),
        }
        assert!(rejoin_cuts < 100, "the drive never reached the commands");
    }
    assert!(rejoin_cuts >= 1, "49 V in one period must be cut");
    assert_eq!((g.rejoin_cuts(), g.motion_limited()), (rejoin_cuts, 0));
    t += PERIOD_NS;
    assert!(matches!(
        send(&mut g, &cmd(0, t, 0.0, 0), t, t),
        Verdict::Apply {
            cut: true,
            rejoining: false,
            ..
        }
    ));
    assert_eq!(g.motion_limited(), 1);
}
