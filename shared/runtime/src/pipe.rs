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
    let mut guard = InputGuard::new(shell.bus.mode());
    let mut last_good = O::default();
    wait_loop(&input, IDLE_WAKE, |wake| {
        while let Some(sample) = input.recv()? {
            let mut out = if guard.check(&sample).is_ok() {
                last_good = step(&sample);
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

/// The whole body of a one-input, one-output service: read the config section named after the
/// stage, build the stage (bad config is refused before the bus is touched), run it.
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
    let cfg: C = args.section(stage.name())?;
    let mut s = build(&cfg)?;
    let mut shell = Shell::start(stage.name(), args)?;
    run_pipe::<I, O>(&mut shell, stage, |input| step(&mut s, input))?;
    Ok(())
}
