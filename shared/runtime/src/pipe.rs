//! The loop of a one-input, one-output stage (sensing, estimation, tremor): wake on the input's
//! event, run the pure stage on every queued sample in order, stamp, publish.

use crate::clock::now_ns;
use crate::guard::{active_corruption, Checked, InputGuard, REFUSED_FLAGS};
use crate::{wait_loop, Role, RuntimeError, ServiceArgs, Shell, Wake};
use std::time::Duration;
use steadytip_contract::Stage;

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
    pipe_loop(
        shell,
        stage,
        &input,
        &output,
        &mut (),
        |_| Ok(()),
        |_, i| step(i),
    )
}

/// As [`run_pipe`], with a secondary input `P` (read, never woken on, `Role::Polled`): before
/// each main sample every queued `P` is handed to `side` in order, so a stage sees what its
/// side input published before the main sample was made — in lockstep exactly the samples up
/// to the previous period (the estimation stage's commands: the instrument waits for command
/// k − 1 before making sample k).
pub fn run_pipe_with_side<I: Checked, P: steadytip_contract::Payload, O: Checked, S>(
    shell: &mut Shell,
    stage: Stage,
    s: &mut S,
    mut side: impl FnMut(&mut S, &P),
    step: impl FnMut(&mut S, &I) -> O,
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
    pipe_loop(shell, stage, &input, &output, s, drain, step)
}

fn pipe_loop<I: Checked, O: Checked, S>(
    shell: &mut Shell,
    stage: Stage,
    input: &crate::bus::Input<I>,
    output: &crate::bus::Output<O>,
    s: &mut S,
    mut before: impl FnMut(&mut S) -> Result<(), RuntimeError>,
    mut step: impl FnMut(&mut S, &I) -> O,
) -> Result<(), RuntimeError> {
    let mut guard = InputGuard::new(shell.bus.mode());
    let mut last_good = O::default();
    wait_loop(input, IDLE_WAKE, |wake| {
        while let Some(sample) = input.recv()? {
            before(s)?;
            let mut out = if guard.check(&sample).is_ok() {
                last_good = step(s, &sample);
                last_good
            } else {
                let mut o = last_good;
                *o.header_mut() = *sample.header();
                o.header_mut().flags |= REFUSED_FLAGS;
                o
            };
            let now = now_ns();
            out.header_mut().t_pub_ns[stage as usize] = now;
            if let Some(mode) = active_corruption(now) {
                mode.apply(&mut out);
            }
            output.send(&out)?;
            shell.handled(out.header());
        }
        shell.health_tick();
        Ok(wake != Wake::Signal)
    })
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

/// As [`serve`], with a secondary input `P` handed to `side` (see [`run_pipe_with_side`]).
pub fn serve_with_side<I: Checked, P: steadytip_contract::Payload, O: Checked, C, S, E>(
    args: &ServiceArgs,
    stage: Stage,
    build: impl FnOnce(&C) -> Result<S, E>,
    step: impl FnMut(&mut S, &I) -> O,
    side: impl FnMut(&mut S, &P),
) -> Result<(), Box<dyn std::error::Error>>
where
    C: serde::de::DeserializeOwned + Default,
    E: std::error::Error + 'static,
{
    let (mut s, mut shell) = start(args, stage, build)?;
    run_pipe_with_side::<I, P, O, S>(&mut shell, stage, &mut s, side, step)?;
    Ok(())
}
