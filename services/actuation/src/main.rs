//! Actuation process: set point + state → piezo drive, and the safe state when inputs stop.

use clap::Parser;
use std::collections::VecDeque;
use steadytip_contract::{flags, CommandSample, IntentSample, Stage, StateSample, PERIOD_NS};
use steadytip_models::hysteresis::HysteresisModelFile;
use steadytip_models::{Controller, ControllerConfig};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::guard::{InputGuard, REFUSED_FLAGS};
use steadytip_runtime::pipe::IDLE_WAKE;
use steadytip_runtime::{
    exit_on_error, wait_loop_with_timer, ClockMode, DeadlineTimer, Role, RuntimeError, ServiceArgs,
    Shell, Wake,
};

/// Input older than this is stale (ARCHITECTURE.md principle 4: two periods).
const STALE_NS: u64 = 2 * PERIOD_NS;
/// How long an intent waits for the state of the same sample before acting on an older one.
const PAIR_WAIT_NS: u64 = PERIOD_NS;
/// How long to poll for a state that is being published at this moment.
const PAIR_SPIN_NS: u64 = 50_000;
/// States kept for pairing: as many as a subscriber queue holds (`bus` QoS), so that however
/// far the tremor stage falls behind estimation (a stall of its process), the state of every
/// queued intent is still here. 16 (8 ms) lost the commands of a tremor stall.
const STATE_RING: usize = 2048;

/// steadytip actuation: subscribes `intent` (wakes on it) and `state`, publishes `command`
/// (config section `[actuation]`). In realtime mode, when `intent` stops for more than two
/// periods it keeps publishing one command per period: hold, then ramp to neutral.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: ControllerConfig = cli.svc.section("actuation")?;
    // The stage does no I/O: the shell reads the optional hysteresis model.
    let model = match &cfg.hysteresis_file {
        Some(f) => {
            let text = std::fs::read_to_string(f)
                .map_err(|e| format!("actuation.hysteresis_file: {f}: {e}"))?;
            Some(
                HysteresisModelFile::from_toml_str(&text)
                    .map_err(|e| format!("actuation.hysteresis_file: {f}: {e}"))?,
            )
        }
        None => None,
    };
    let mut ctl = Controller::with_actuator_model(&cfg, model.as_ref())?;
    let mut shell = Shell::start("actuation", &cli.svc)?;
    let intents = shell.bus.input::<IntentSample>("intent", Role::Stage)?;
    let states_in = shell.bus.input::<StateSample>("state", Role::Polled)?;
    let commands = shell.bus.output::<CommandSample>("command")?;
    shell.ready();

    let realtime = cli.svc.clock == ClockMode::Realtime;
    // Lockstep never goes stale: the instrument waits for us. In realtime a timer armed at
    // the moment the input goes stale (and then at each further safe-state step) wakes us on
    // time: a WaitSet timeout is whole milliseconds (epoll), so the former 1.125 ms timeout
    // fired at 2 ms and the safe state came ~1 ms after the input went stale (p50 1.10 ms in
    // the 100-kill soak). The timeout now only paces health when everything is quiet.
    let timer = DeadlineTimer::new()?;
    let timeout = IDLE_WAKE;
    // Intent k must be paired with state k. Both come from the same estimation output, but
    // iceoryx2 fills the subscribers' queues one after another, so tremor can have published
    // intent k before state k is in our queue: an intent waits for its state.
    let mut states: VecDeque<StateSample> = VecDeque::with_capacity(STATE_RING);
    let mut pending: VecDeque<(IntentSample, u64)> = VecDeque::new();
    let mut last_input_ns: Option<u64> = None;
    // Safe-state steps taken since the input last arrived.
    let mut stale_steps = 0u64;
    // Both inputs pass the guard every stage shell applies (the tremor and estimation
    // processes could be the corrupt ones): a refused sample is flagged CORRUPT_INPUT, and
    // the controller goes to its safe state instead of acting on it.
    let mut intent_guard = InputGuard::new(cli.svc.clock);
    let mut state_guard = InputGuard::new(cli.svc.clock);
    let mut drain_states = |states: &mut VecDeque<StateSample>| -> Result<bool, RuntimeError> {
        let mut got = false;
        while let Some(mut s) = states_in.recv()? {
            if state_guard.check(&s).is_err() {
                s.header.flags |= REFUSED_FLAGS;
            }
            // The ring stays sorted by seq (binary search below): a seq that goes back means
            // the instrument started over, and the older states belong to another run.
            if states.back().is_some_and(|b| b.header.seq >= s.header.seq) {
                states.clear();
            }
            if states.len() == STATE_RING {
                states.pop_front();
            }
            states.push_back(s);
            got = true;
        }
        Ok(got)
    };
    wait_loop_with_timer(&intents, &timer, timeout, |wake| {
        drain_states(&mut states)?;
        while let Some(mut intent) = intents.recv()? {
            if intent_guard.check(&intent).is_err() {
                intent.header.flags |= REFUSED_FLAGS;
            }
            pending.push_back((intent, now_ns()));
        }
        while let Some((intent, since_ns)) = pending.front().copied() {
            let k = intent.header.seq;
            // States arrive in seq order: the newest tells whether state k can still come.
            if states.back().is_none_or(|s| s.header.seq < k) {
                // Estimation is writing state k into our queue right now (the race above):
                // it is microseconds away, and nothing else would wake us for it.
                let until = now_ns() + PAIR_SPIN_NS;
                while now_ns() < until && !drain_states(&mut states)? {
                    std::thread::yield_now();
                }
            }
            // State k, or the newest one before it if k was lost or is late beyond reason.
            let (state, matched) = match states.binary_search_by_key(&k, |s| s.header.seq) {
                Ok(i) => (Some(states[i]), true),
                Err(0) => (None, false),
                Err(i) => (Some(states[i - 1]), false),
            };
            let newer_exists = states.back().is_some_and(|s| s.header.seq > k);
            if !matched && !newer_exists && now_ns() - since_ns <= PAIR_WAIT_NS {
                break;
            }
            pending.pop_front();
            let Some(state) = state else {
                continue; // no state at all for this intent: nothing to act on
            };
            let mut cmd = ctl.step(&intent, &state);
            cmd.header.t_pub_ns[Stage::Actuation as usize] = now_ns();
            commands.send(&cmd)?;
            shell.handled(&cmd.header);
            // After the end of the run, silence is not a fault.
            last_input_ns = (intent.header.flags & flags::END_OF_RUN == 0).then(now_ns);
            stale_steps = 0;
        }
        if realtime {
            if let Some(t) = last_input_ns {
                // One safe-state step per period elapsed since the input went stale; after a
                // late wake-up the missed steps are taken at once and one command sent for them.
                let now = now_ns();
                let due = now.saturating_sub(t + STALE_NS).div_ceil(PERIOD_NS);
                if due > stale_steps {
                    let mut cmd = ctl.on_stale();
                    for _ in stale_steps + 1..due.min(stale_steps + 1000) {
                        cmd = ctl.on_stale();
                    }
                    stale_steps = due;
                    cmd.header.t_pub_ns[Stage::Actuation as usize] = now;
                    commands.send(&cmd)?;
                    shell.handled(&cmd.header);
                }
            }
            // The next moment `due` above grows: the input goes stale (> 2 periods), then
            // every period after. Re-armed only when it moves (once per command).
            // An intent waiting for its state gives up after PAIR_WAIT_NS: wake for that too.
            let stale_at = last_input_ns.map(|t| t + STALE_NS + stale_steps * PERIOD_NS + 1);
            let pair_at = pending.front().map(|p| p.1 + PAIR_WAIT_NS + 1);
            match stale_at.into_iter().chain(pair_at).min() {
                Some(at) => timer.arm_at(at, 0)?,
                None => timer.disarm()?,
            }
        }
        shell.health_tick();
        Ok(wake != Wake::Signal)
    })?;
    Ok(())
}

fn main() {
    exit_on_error("actuation", run(Cli::parse()));
}
