//! The loop of a one-input, one-output stage (sensing, estimation, tremor): wake on the input's
//! event, run the pure stage on every queued sample in order, stamp, publish; in realtime a
//! sample already past the deadline is published flagged STALE_INPUT, in a quiet burst.

use crate::clock::now_ns;
use crate::guard::{active_corruption, Checked, InputGuard, REFUSED_FLAGS};
use crate::{wait_loop, ClockMode, Role, RuntimeError, ServiceArgs, Shell, Wake};
use std::time::Duration;
use steadytip_contract::{flags, Stage, PERIOD_NS};

/// An input older than this (now − its instrument sample time) is stale: actuation's
/// deadline, two periods. Upstream of actuation the same bound is exact, not a guess: a
/// sample only gets older on its way down the chain.
pub const STALE_NS: u64 = 2 * PERIOD_NS;

/// How long a consumer sleeps at most when nothing arrives: bounds how late health and a
/// shutdown request are noticed, and costs ~20 wake-ups a second when idle.
pub const IDLE_WAKE: Duration = Duration::from_millis(50);

/// Run `step` on every sample of `I`, publishing each result as `O`, until SIGINT/SIGTERM;
/// on a signal, what is already queued is still processed (nothing is lost on shutdown).
/// A sample the input guard refuses is not given to the stage: its output repeats the last
/// good one under the refused sample's header, flagged `INVALID_INPUT | CORRUPT_INPUT`.
/// An injected corruption (`guard::active_corruption`) is applied to the output last.
pub fn run_pipe<I: Checked, O: Checked>(
    shell: &mut Shell,
    stage: Stage,
    mut step: impl FnMut(&I) -> O,
) -> Result<(), RuntimeError> {
    let input = shell.bus.input::<I>(I::CHANNEL, Role::Stage)?;
    let output = shell.bus.output::<O>(O::CHANNEL)?;
    shell.ready();
    let hooks = Hooks {
        before: |_: &mut ()| Ok(()),
        step: |_: &mut (), i: &I| step(i),
        after: |_: &mut (), _: &I| {},
    };
    pipe_loop(shell, stage, &input, &output, &mut (), hooks)
}

/// As [`run_pipe`], with a secondary input `P` (read, never woken on, `Role::Polled`): before
/// each main sample every queued `P` is handed to `side` in order, so a stage sees what its
/// side input published before the main sample was made — in lockstep exactly the samples up
/// to the previous period (the estimation stage's commands: the instrument waits for command
/// k − 1 before making sample k). After each output is published, `after` gets the input the
/// stage took (not a refused one): work whose result no consumer waits for (the estimation's
/// inertial chain) runs there, off the control path.
pub fn run_pipe_with_side<I: Checked, P: steadytip_contract::Payload, O: Checked, S>(
    shell: &mut Shell,
    stage: Stage,
    s: &mut S,
    mut side: impl FnMut(&mut S, &P),
    step: impl FnMut(&mut S, &I) -> O,
    after: impl FnMut(&mut S, &I),
) -> Result<(), RuntimeError> {
    let input = shell.bus.input::<I>(I::CHANNEL, Role::Stage)?;
    let side_in = shell.bus.input::<P>(P::CHANNEL, Role::Polled)?;
    let output = shell.bus.output::<O>(O::CHANNEL)?;
    shell.ready();
    let drain = |s: &mut S| {
        while let Some(p) = side_in.recv()? {
            side(s, &p);
        }
        Ok(())
    };
    let hooks = Hooks {
        before: drain,
        step,
        after,
    };
    pipe_loop(shell, stage, &input, &output, s, hooks)
}

/// What the loop runs on the stage's state `S` for each sample: `before` it (drain a side
/// input), the stage's `step`, and `after` its output is published.
struct Hooks<B, F, A> {
    before: B,
    step: F,
    after: A,
}

fn pipe_loop<I: Checked, O: Checked, S, B, F, A>(
    shell: &mut Shell,
    stage: Stage,
    input: &crate::bus::Input<I>,
    output: &crate::bus::Output<O>,
    s: &mut S,
    mut hooks: Hooks<B, F, A>,
) -> Result<(), RuntimeError>
where
    B: FnMut(&mut S) -> Result<(), RuntimeError>,
    F: FnMut(&mut S, &I) -> O,
    A: FnMut(&mut S, &I),
{
    let mut guard = InputGuard::new(shell.bus.mode());
    let realtime = shell.bus.mode() == ClockMode::Realtime;
    let mut last_good = O::default();
    wait_loop(input, IDLE_WAKE, |wake| {
        // Quiet sends since the last wake-up of the consumers.
        let mut unnotified = false;
        while let Some(sample) = input.recv()? {
            (hooks.before)(s)?;
            let taken = guard.check(&sample).is_ok();
            let mut out = if taken {
                last_good = (hooks.step)(s, &sample);
                last_good
            } else {
                let mut o = last_good;
                *o.header_mut() = *sample.header();
                o.header_mut().flags |= REFUSED_FLAGS;
                o
            };
            let now = now_ns();
            // A sample older than the deadline when it reaches this stage is older still at
            // actuation, which refuses it: no consumer can act on it in time. It is still
            // stepped (the filters stay continuous, and stepping costs ~1–3 µs) and published
            // (the log keeps every sample), flagged STALE_INPUT so that nothing downstream
            // acts on it, but quietly: no wake-up, no handoff yield. A stall's backlog (up to
            // a queue, 2048 samples) then goes through each stage in one burst and one wake-up
            // of the next, instead of one context switch per sample per stage, and the chain
            // is on the newest sample within milliseconds (measured in the freshness test).
            // Skipping stale samples instead would clear it faster still but leave a gap in
            // every filter and in the log.
            let stale = realtime
                && (sample.header().flags & flags::STALE_INPUT != 0
                    || now.saturating_sub(sample.header().t_sample_ns) > STALE_NS);
            if stale {
                out.header_mut().flags |= flags::STALE_INPUT;
            }
            out.header_mut().stamp(stage, now);
            if let Some(mode) = active_corruption(now) {
                mode.apply(&mut out);
            }
            if stale {
                output.send_quiet(&out)?;
                unnotified = true;
            } else {
                output.send(&out)?;
                unnotified = false;
            }
            if taken {
                (hooks.after)(s, &sample);
            }
            shell.handled(out.header());
        }
        if unnotified {
            output.notify();
        }
        shell.health_tick();
        Ok(wake != Wake::Signal)
    })?;
    shell.health_now();
    Ok(())
}

/// Read the config section named after the stage and build the stage (bad config is refused
/// before the bus is touched), then start the shell.
fn start<C, S, E>(
    args: &ServiceArgs,
    stage: Stage,
    build: impl FnOnce(&C) -> Result<S, E>,
) -> Result<(S, Shell), Box<dyn std::error::Error>>
where
    C: serde::de::DeserializeOwned + Default,
    E: std::error::Error + 'static,
{
    let cfg: C = args.section(stage.name())?;
    let s = build(&cfg)?;
    Ok((s, Shell::start(stage.name(), args)?))
}

/// The whole body of a one-input, one-output service: build the stage from its config section
/// ([`start`]), run it.
pub fn serve<I: Checked, O: Checked, C, S, E>(
    args: &ServiceArgs,
    stage: Stage,
    build: impl FnOnce(&C) -> Result<S, E>,
    mut step: impl FnMut(&mut S, &I) -> O,
) -> Result<(), Box<dyn std::error::Error>>
where
    C: serde::de::DeserializeOwned + Default,
    E: std::error::Error + 'static,
{
    let (mut s, mut shell) = start(args, stage, build)?;
    run_pipe::<I, O>(&mut shell, stage, |input| step(&mut s, input))?;
    Ok(())
}

/// As [`serve`], with a secondary input `P` handed to `side` and off-path work `after` each
/// publish (see [`run_pipe_with_side`]).
pub fn serve_with_side<I: Checked, P: steadytip_contract::Payload, O: Checked, C, S, E>(
    args: &ServiceArgs,
    stage: Stage,
    build: impl FnOnce(&C) -> Result<S, E>,
    step: impl FnMut(&mut S, &I) -> O,
    side: impl FnMut(&mut S, &P),
    after: impl FnMut(&mut S, &I),
) -> Result<(), Box<dyn std::error::Error>>
where
    C: serde::de::DeserializeOwned + Default,
    E: std::error::Error + 'static,
{
    let (mut s, mut shell) = start(args, stage, build)?;
    run_pipe_with_side::<I, P, O, S>(&mut shell, stage, &mut s, side, step, after)?;
    Ok(())
}
