//! Actuation process: set point + state → piezo drive, and the safe state when inputs stop.

use clap::Parser;
use std::collections::VecDeque;
use steadytip_contract::{CommandSample, IntentSample, Stage, StateSample, PERIOD_NS};

use steadytip_models::{files, Controller, ControllerConfig};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::guard::{InputGuard, REFUSED_FLAGS};
use steadytip_runtime::pipe::IDLE_WAKE;
use steadytip_runtime::{
    exit_on_error, wait_loop_with_timer, ClockMode, DeadlineTimer, Role, RuntimeError, ServiceArgs,
    Shell, Wake,
};

/// How long before its publish the freshness of an input is judged, ns: the controller is
/// asked about the moment the command goes out, not the moment it is computed, so that an
/// input it accepts is still within its deadline when the command is stamped (the step and
/// the send take ~2–5 µs). A longer delay (a preemption) is caught after the step: that
/// command is dropped and the step undone.
const PUBLISH_MARGIN_NS: u64 = 10_000;
/// How long an intent waits for the state of the same sample before acting on an older one.
const PAIR_WAIT_NS: u64 = PERIOD_NS;
/// How long to poll for a state that is being published at this moment.
const PAIR_SPIN_NS: u64 = 50_000;
/// States kept for pairing: as many as a subscriber queue holds (`bus` QoS), so that however
/// far the tremor stage falls behind estimation (a stall of its process), the state of every
/// queued intent is still here. 16 (8 ms) lost the commands of a tremor stall.
const STATE_RING: usize = 2048;

/// steadytip actuation: subscribes `intent` (wakes on it) and `state`, publishes `command`
/// (config section `[actuation]`). In realtime mode an input older than two periods (by its
/// instrument sample time) is never acted on: while no fresh input comes, it publishes one
/// command per period, hold, then ramp to neutral.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
    /// The tip displacement (m, three numbers on one line) the previous life of this process
    /// last commanded, written by the launcher when it died: the restarted controller
    /// continues from it instead of jumping from neutral. A missing file is a first start.
    #[arg(long)]
    resume_from: Option<std::path::PathBuf>,
}

/// The hand-over file: three finite numbers, or nothing to resume from.
fn read_resume(path: &std::path::Path) -> Result<Option<[f64; 3]>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("--resume-from {}: {e}", path.display())),
    };
    let v: Vec<f64> = text
        .split_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|e| format!("--resume-from {}: {e}", path.display()))?;
    match v[..] {
        [x, y, z] if v.iter().all(|a| a.is_finite()) => Ok(Some([x, y, z])),
        _ => Err(format!(
            "--resume-from {}: want three finite numbers, got {text:?}",
            path.display()
        )),
    }
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: ControllerConfig = cli.svc.section("actuation")?;
    // The stage does no I/O: the shell reads the optional hysteresis model.
    let model = files::hysteresis(&cfg)?;
    let mut ctl = Controller::with_actuator_model(&cfg, model.as_ref())?;
    // A bad hand-over must not keep the stage from coming back: it starts from neutral then,
    // and the instrument's own motion limit takes the step.
    match cli.resume_from.as_deref().map(read_resume).transpose() {
        Ok(Some(Some(offset_m))) => ctl.resume_from(offset_m),
        Ok(_) => {}
        Err(e) => steadytip_runtime::stderr_line(&format!(
            "steadytip-actuation: warning: {e}: starting from neutral"
        )),
    }
    let mut shell = Shell::start("actuation", &cli.svc)?;
    let intents = shell.bus.input::<IntentSample>("intent", Role::Stage)?;
    let states_in = shell.bus.input::<StateSample>("state", Role::Polled)?;
    let commands = shell.bus.output::<CommandSample>("command")?;
    shell.ready();

    let realtime = cli.svc.clock == ClockMode::Realtime;
    // Lockstep never goes stale: the instrument waits for us. In realtime an input is fresh
    // while its age (now − its instrument sample time, never its arrival) is at most two
    // periods (`Controller::step_at`); a stale one is refused and counted, and the model's
    // safe state takes over until fresh input returns. A timer armed at the moment the last
    // input acted on goes stale (and then at each further safe-state step) wakes us on time:
    // a WaitSet timeout is whole milliseconds (epoll), so a timeout alone would bring the safe
    // state up to a millisecond after the input went stale. The timeout only paces health
    // when everything is quiet.
    let timer = DeadlineTimer::new()?;
    let timeout = IDLE_WAKE;
    // Intent k must be paired with state k. Both come from the same estimation output, but
    // iceoryx2 fills the subscribers' queues one after another, so tremor can have published
    // intent k before state k is in our queue: an intent waits for its state.
    let mut states: VecDeque<StateSample> = VecDeque::with_capacity(STATE_RING);
    let mut pending: VecDeque<(IntentSample, u64)> = VecDeque::new();
    // The controller as it was after the last command sent: a step whose command turns out
    // too late to send is undone from it.
    let mut before = ctl.clone();
    // The moment a command decided now would be published (see PUBLISH_MARGIN_NS).
    let publish_ns = || now_ns() + PUBLISH_MARGIN_NS;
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
        let mut refused = 0;
        while let Some((intent, since_ns)) = pending.front().copied() {
            // A stale intent is refused before any pairing: waiting for its state would only
            // make it older, and a stall's backlog (up to a queue of them) must clear at once.
            if realtime && !ctl.is_fresh(&intent.header, publish_ns()) {
                pending.pop_front();
                ctl.refuse(&intent.header);
                refused += 1;
                continue;
            }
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
            let cmd = if realtime {
                ctl.step_at(&intent, &state, publish_ns())
            } else {
                Some(ctl.step(&intent, &state))
            };
            let Some(mut cmd) = cmd else {
                refused += 1;
                continue;
            };
            // Judged at the moment it was decided; a preemption between that and the stamp
            // can still have aged an input past its deadline: then the command is not sent
            // and the controller goes back to where it was before the step.
            let t = now_ns();
            if realtime && !(ctl.is_fresh(&intent.header, t) && ctl.is_fresh(&state.header, t)) {
                ctl.clone_from(&before);
                refused += 1;
                continue;
            }
            cmd.header.stamp(Stage::Actuation, t);
            commands.send(&cmd)?;
            shell.handled(&cmd.header);
            // Off the control path: the controller as it is before its next step.
            before.clone_from(&ctl);
        }
        shell.stale_refused(refused);
        if realtime {
            // The model keeps the safe state's clock: hold, then ramp to neutral, one step per
            // period once the last input acted on is stale; the shell only publishes it.
            if let Some(mut cmd) = ctl.tick(publish_ns()) {
                cmd.header.stamp(Stage::Actuation, now_ns());
                commands.send(&cmd)?;
                shell.handled(&cmd.header);
                before.clone_from(&ctl);
            }
            // Wake for the next safe-state step, or when an intent waiting for its state
            // gives up (PAIR_WAIT_NS). Re-armed only when it moves (once per command).
            let stale_at = ctl
                .next_tick_ns()
                .map(|t| t.saturating_sub(PUBLISH_MARGIN_NS));
            let pair_at = pending.front().map(|p| p.1 + PAIR_WAIT_NS + 1);
            match stale_at.into_iter().chain(pair_at).min() {
                Some(at) => timer.arm_at(at, 0)?,
                None => timer.disarm()?,
            }
        }
        shell.health_tick();
        Ok(wake != Wake::Signal)
    })?;
    // The final counts (stale_refused above all) reach the log.
    shell.health_now();
    Ok(())
}

fn main() {
    exit_on_error("actuation", run(Cli::parse()));
}
