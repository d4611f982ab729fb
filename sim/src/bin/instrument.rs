//! The simulated instrument as a process: publishes `raw` and `truth` at 2 kHz and applies
//! each `command` to the piezo drive. It is the pacemaker of the pipeline.
//!
//! Commands only from their owner: every command comes through [`Input::recv_any`], so the
//! instrument knows its publisher's pid; one the run's owner table does not list as the
//! actuation process is dropped and counted (`health.foreign_rejected`), never applied. The
//! pid of the last command applied goes out in `truth.command_pid`, so a record shows who
//! moved the tip.
//!
//! Realtime runs also check each owned command on the instrument's own clock
//! ([`CommandGate`]): a tracking command answering a sample older than 2 periods is refused
//! (the drive holds; `health.stale_refused`), and the motion limit (`[sim.motion_limit]`,
//! [`steadytip_sim::MotionLimit`]) cuts any drive change that would move the tip faster than
//! the limit against the time the command takes effect (`health.motion_limited`, cumulative in
//! `truth.motion_limited`). Lockstep runs skip both: there the instrument waits for each
//! command before the next sample, so one command acts per sample at its sample's time, the
//! controller's slew limit is the tip's speed limit exactly, and ages on the wall clock mean
//! nothing; the run stays bit-identical to the in-process one (so `truth.command_pid` stays 0
//! there too: a pid is different in every run).

use clap::Parser;
use steadytip_contract::{flags, CommandSample, RawSample, Stage, TruthSample, PERIOD_NS};
use steadytip_runtime::clock::{now_ns, Ticker};
use steadytip_runtime::pipe::IDLE_WAKE;
use steadytip_runtime::{
    exit_on_error, owners, signals, wait_loop, ClockMode, Input, InstrumentArgs, Output, Role,
    RuntimeError, ServiceArgs, Shell, Wake,
};
use steadytip_sim::{CommandGate, Instrument, MotionLimit, SimConfig, Verdict, MAX_COMMAND_AGE_NS};

/// In lockstep, how long to wait for command k before producing k+1 anyway (a dead actuation
/// must not hang the run; the log shows the miss).
const LOCKSTEP_WAIT_NS: u64 = 1_000_000_000;

/// steadytip-sim: the simulated instrument (config section `[sim]`).
///
/// Realtime: sample k is due at EPOCH + k·500 µs on CLOCK_MONOTONIC; after a host stall the
/// samples owed are delivered at once, marked LATE, like a hardware FIFO. Lockstep: sample k+1
/// is produced as soon as command k arrived.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
    #[command(flatten)]
    inst: InstrumentArgs,
}

struct Ports {
    raw: Output<RawSample>,
    truth: Output<TruthSample>,
    commands: Input<CommandSample>,
}

impl Ports {
    /// The next queued command from the channel's owner with its publisher's pid; foreign
    /// ones are dropped and counted as [`Input::recv`] counts them.
    fn next_command(&self) -> Result<Option<(CommandSample, u32)>, RuntimeError> {
        while let Some(r) = self.commands.recv_any()? {
            if r.owned {
                return Ok(Some((r.value, r.pid)));
            }
            owners::count_foreign();
        }
        Ok(None)
    }

    /// Publish `raw` for a sample computed by [`Instrument::sample`]; return its `truth`, which
    /// the caller publishes off the critical path (the chain shares one CPU: work done after the
    /// raw wake-up and before we sleep delays the sensing stage).
    fn publish(
        &self,
        (mut raw, mut truth): (RawSample, TruthSample),
        t_sample_ns: u64,
        header_flags: u32,
        gate: &CommandGate,
    ) -> Result<TruthSample, Box<dyn std::error::Error>> {
        truth.command_pid = gate.command_pid();
        truth.motion_limited = u32::try_from(gate.motion_limited()).unwrap_or(u32::MAX);
        for h in [&mut raw.header, &mut truth.header] {
            h.t_sample_ns = t_sample_ns;
            h.flags |= header_flags;
        }
        let t = now_ns();
        raw.header.stamp(Stage::Instrument, t);
        truth.header.stamp(Stage::Instrument, t);
        // `steadytip inject --corrupt instrument`: the raw output goes bad, the truth stays.
        if let Some(mode) = steadytip_runtime::guard::active_corruption(t) {
            mode.apply(&mut raw);
        }
        self.raw.send(&raw)?;
        Ok(truth)
    }

    /// Apply every command that has arrived. A command acts when it arrived, not when this
    /// loop gets to it: its arrival is its actuation publish stamp (the IPC hop, ~10 µs, is
    /// below the physics sub-step), kept within [`earliest_ns`, now] — it cannot have arrived
    /// before the sample it answers went out nor after we read it — and put on the sample
    /// clock (sample 0 at the epoch). An arrival the physics has already passed acts at once.
    /// Each goes through the gate at the time it takes effect; returns the gate's (stale
    /// refusals, motion cuts) of this call.
    fn apply_commands(
        &self,
        inst: &mut Instrument,
        gate: &mut CommandGate,
        ticker: &Ticker,
        earliest_ns: u64,
    ) -> Result<(u64, u64), Box<dyn std::error::Error>> {
        let received_ns = now_ns();
        let (stale0, cut0) = (gate.stale_refused(), gate.motion_limited());
        while let Some((mut cmd, pid)) = self.next_command()? {
            let stamp = cmd.header.t_pub_ns[Stage::Actuation as usize];
            let arrival_ns = if stamp == 0 {
                received_ns
            } else {
                stamp.clamp(earliest_ns.min(received_ns), received_ns)
            };
            let t_s = arrival_ns.saturating_sub(ticker.due_ns(0)) as f64 * 1e-9;
            let age_ns = arrival_ns.saturating_sub(cmd.header.t_sample_ns);
            let effect_s = t_s.max(inst.physics_time_s());
            match gate.admit(&cmd, pid, age_ns, effect_s) {
                Verdict::Apply { piezo_v, .. } => {
                    cmd.piezo_v = piezo_v;
                    inst.apply_at(&cmd, t_s);
                }
                Verdict::RefusedStale => {}
            }
        }
        Ok((gate.stale_refused() - stale0, gate.motion_limited() - cut0))
    }
}

fn end_flag(k: u64, budget: u64) -> u32 {
    if k + 1 == budget {
        flags::END_OF_RUN
    } else {
        0
    }
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: SimConfig = cli.svc.section("sim")?;
    let mut inst = Instrument::new(&cfg)?;
    let mut shell = Shell::start("instrument", &cli.svc)?;
    let ports = Ports {
        raw: shell.bus.output::<RawSample>("raw")?,
        truth: shell.bus.output::<TruthSample>("truth")?,
        commands: shell.bus.input::<CommandSample>("command", Role::Stage)?,
    };
    let mut gate = match cli.svc.clock {
        ClockMode::Realtime => CommandGate::new(
            cfg.motion_limit
                .enabled
                .then(|| MotionLimit::for_sim(&cfg.motion_limit, &cfg.manipulator))
                .transpose()?,
            Some(MAX_COMMAND_AGE_NS),
        ),
        ClockMode::Lockstep => CommandGate::new(None, None),
    };
    shell.ready();
    let budget = cli.inst.budget();
    let result = match cli.svc.clock {
        ClockMode::Realtime => realtime(
            &mut shell,
            &ports,
            &mut inst,
            &mut gate,
            budget,
            cli.inst.epoch_ns,
            cli.inst.spin_us * 1000,
        ),
        ClockMode::Lockstep => lockstep(&mut shell, &ports, &mut inst, &mut gate, budget),
    };
    // The final counts (foreign commands, refusals, cuts) reach the log before the process goes.
    shell.health_now();
    result
}

#[allow(clippy::too_many_arguments)]
fn realtime(
    shell: &mut Shell,
    ports: &Ports,
    inst: &mut Instrument,
    gate: &mut CommandGate,
    budget: u64,
    epoch_ns: Option<u64>,
    spin_ns: u64,
) -> Result<(), Box<dyn std::error::Error>> {
    let (mut ticker, mut k) = match epoch_ns {
        // A restart: resume at the first sample not yet due on the original clock.
        Some(e) => {
            let t = Ticker::new(e, PERIOD_NS);
            let k = t.next_tick_at(now_ns());
            inst.fast_forward(k);
            (t, k)
        }
        None => (Ticker::new(now_ns(), PERIOD_NS), 0),
    };
    ticker.spin_ns = spin_ns;
    let mut truth: Option<TruthSample> = None;
    while k < budget && !signals::requested() {
        // In the window before the deadline that would otherwise be spun away: the previous
        // sample's truth goes out, and sample k is computed. It depends only on the commands
        // that arrived before it is due — normally the answer to k−1, long since here — so
        // the chain starts the moment the tick comes instead of ~4 µs later (the cost of
        // `Instrument::sample`, `steadytip run --in-process`). A command still arriving in the
        // spin acts at the sample (as any arrival the physics has passed: at once).
        let earliest_ns = ticker.due_ns(k.saturating_sub(1));
        let mut counts = (0, 0);
        let (late_ns, sample) = ticker.wait_with(k, || {
            truth
                .take()
                .map_or(Ok(()), |t| ports.truth.send(&t).map_err(Into::into))
                .and_then(|()| ports.apply_commands(inst, gate, &ticker, earliest_ns))
                .map(|c| {
                    counts = c;
                    inst.sample(k)
                })
        });
        let sample = sample?;
        let (stale, cut) = ports.apply_commands(inst, gate, &ticker, earliest_ns)?;
        shell.stale_refused(counts.0 + stale);
        shell.motion_limited(counts.1 + cut);
        let mut f = end_flag(k, budget);
        if late_ns > PERIOD_NS {
            f |= flags::LATE;
        }
        truth = Some(ports.publish(sample, ticker.due_ns(k), f, gate)?);
        shell.handled(&Default::default());
        k += 1;
    }
    if let Some(t) = truth {
        ports.truth.send(&t)?;
    }
    Ok(())
}

fn lockstep(
    shell: &mut Shell,
    ports: &Ports,
    inst: &mut Instrument,
    gate: &mut CommandGate,
    budget: u64,
) -> Result<(), Box<dyn std::error::Error>> {
    if budget == 0 {
        return Ok(());
    }
    let mut k = 0u64;
    let truth = ports.publish(inst.sample(k), now_ns(), end_flag(k, budget), gate)?;
    ports.truth.send(&truth)?;
    let mut sent_ns = now_ns();
    let mut result: Result<(), Box<dyn std::error::Error>> = Ok(());
    wait_loop(&ports.commands, IDLE_WAKE, |wake| {
        let mut answered = false;
        while let Some((cmd, _pid)) = ports.next_command()? {
            // The lockstep gate has no limit and no age check: it passes the command as sent.
            // `truth.command_pid` stays 0, as in the in-process run: a pid differs from run to
            // run, and a lockstep record must equal the in-process one bit for bit (the owner
            // check above still drops every foreign command).
            if let Verdict::Apply { .. } = gate.admit(&cmd, 0, 0, 0.0) {
                inst.apply(&cmd);
            }
            answered |= cmd.header.seq == k;
        }
        if wake == Wake::Signal {
            return Ok(false);
        }
        if answered || now_ns() - sent_ns > LOCKSTEP_WAIT_NS {
            shell.handled(&Default::default());
            k += 1;
            if k >= budget {
                return Ok(false);
            }
            match ports.publish(inst.sample(k), now_ns(), end_flag(k, budget), gate) {
                Ok(truth) => ports.truth.send(&truth)?,
                Err(e) => {
                    result = Err(e);
                    return Ok(false);
                }
            }
            sent_ns = now_ns();
        }
        shell.health_tick();
        Ok(true)
    })?;
    result
}

fn main() {
    exit_on_error("instrument", run(Cli::parse()));
}
