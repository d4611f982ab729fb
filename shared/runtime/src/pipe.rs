//! The loop of a one-input, one-output stage (sensing, estimation, tremor): wake on the input's
//! event, run the pure stage on every queued sample in order, stamp, publish.

use crate::clock::now_ns;
use crate::{wait_loop, Role, RuntimeError, ServiceArgs, Shell, Wake};
use std::time::Duration;
use steadytip_contract::{Payload, Stage};

/// How long a consumer sleeps at most when nothing arrives: bounds how late health and a
/// shutdown request are noticed, and costs ~20 wake-ups a second when idle.
pub const IDLE_WAKE: Duration = Duration::from_millis(50);

/// Run `step` on every sample of `I`, publishing each result as `O`, until SIGINT/SIGTERM;
/// on a signal, what is already queued is still processed (nothing is lost on shutdown).
pub fn run_pipe<I: Payload, O: Payload>(
    shell: &mut Shell,
    stage: Stage,
    mut step: impl FnMut(&I) -> O,
) -> Result<(), RuntimeError> {
    let input = shell.bus.input::<I>(I::CHANNEL, Role::Stage)?;
    let output = shell.bus.output::<O>(O::CHANNEL)?;
    shell.ready();
    wait_loop(&input, IDLE_WAKE, |wake| {
        while let Some(sample) = input.recv()? {
            let mut out = step(&sample);
            out.header_mut().t_pub_ns[stage as usize] = now_ns();
            output.send(&out)?;
            shell.handled(out.header());
        }
        shell.health_tick();
        Ok(wake != Wake::Signal)
    })
}

/// The whole body of a one-input, one-output service: read the config section named after the
/// stage, build the stage (bad config is refused before the bus is touched), run it.
pub fn serve<I: Payload, O: Payload, C, S, E>(
    args: &ServiceArgs,
    stage: Stage,
    build: impl FnOnce(&C) -> Result<S, E>,
    mut step: impl FnMut(&mut S, &I) -> O,
) -> Result<(), Box<dyn std::error::Error>>
where
    C: serde::de::DeserializeOwned + Default,
    E: std::error::Error + 'static,
{
    let cfg: C = args.section(stage.name())?;
    let mut s = build(&cfg)?;
    let mut shell = Shell::start(stage.name(), args)?;
    run_pipe::<I, O>(&mut shell, stage, |input| step(&mut s, input))?;
    Ok(())
}
