//! steadytip-replay: the instrument is a recording. Publishes the recorded `raw` stream
//! (`[replay] file`, MCAP or CSV) at its recorded rate, open loop: commands are read and
//! dropped (a recording cannot react to them).
//!
//! What is published is the recorded sample bit for bit, except what belongs to this
//! delivery rather than to the measurement: `header.t_sample_ns` is moved onto this run's
//! CLOCK_MONOTONIC (the recorded intervals kept exactly: sample i is due at
//! `start + (t_i − t_0)`), `t_pub_ns` and `pub_count` are this run's, `LATE` is set if this
//! replay delivered it late, `END_OF_RUN` on the last sample played.

use clap::Parser;
use std::path::Path;
use steadytip_bridge::{replay, ReplayConfig};
use steadytip_contract::{flags, CommandSample, RawSample, Stage, PERIOD_NS};
use steadytip_runtime::clock::{now_ns, sleep_until_before, spin_until};
use steadytip_runtime::pipe::IDLE_WAKE;
use steadytip_runtime::{
    exit_on_error, signals, wait_loop, ClockMode, InstrumentArgs, Role, ServiceArgs, Shell,
};

/// In lockstep, how long to wait for command k before playing k+1 anyway.
const LOCKSTEP_WAIT_NS: u64 = 1_000_000_000;

/// steadytip-replay: a recorded raw stream as the instrument (config section `[replay]`).
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(flatten)]
    svc: ServiceArgs,
    // `--samples` plays at most this many (0 = the whole recording, or forever with
    // `looped`); `--epoch-ns`: sample seq s of a nominal-rate recording is due at
    // EPOCH + s·500 µs, so a restarted replay resumes at the sample due (default: the first
    // sample plays now).
    #[command(flatten)]
    inst: InstrumentArgs,
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    let cfg: ReplayConfig = cli.svc.section("replay")?;
    cfg.validate()?;
    let rec = replay::load(Path::new(&cfg.file))?;
    let mut shell = Shell::start("instrument", &cli.svc)?;
    let raw_out = shell.bus.output::<RawSample>("raw")?;
    let commands = shell.bus.input::<CommandSample>("command", Role::Stage)?;
    shell.ready();
    let n = rec.len() as u64;
    let budget = match (cli.inst.samples, cfg.looped) {
        (0, false) => n,
        (0, true) => u64::MAX,
        (s, false) => s.min(n),
        (s, true) => s,
    };
    let t0 = rec[0].header.t_sample_ns;
    // A looped pass lasts the recording plus one period (the last to the first sample).
    let pass_ns = rec[rec.len() - 1].header.t_sample_ns - t0 + PERIOD_NS;
    let seq_span = rec[rec.len() - 1].header.seq - rec[0].header.seq + 1;
    // Sample i of the schedule: the recorded sample, its seq and its offset from the start.
    let item = |i: u64| -> (RawSample, u64) {
        let (pass, j) = (i / n, (i % n) as usize);
        let mut r = rec[j];
        r.header.seq += pass * seq_span;
        (r, pass * pass_ns + (r_t(&rec[j]) - t0))
    };
    let publish = |mut r: RawSample, t_sample: u64, late: bool, last: bool| {
        r.header.t_sample_ns = t_sample;
        if late {
            r.header.flags |= flags::LATE;
        }
        if last {
            r.header.flags |= flags::END_OF_RUN;
        }
        r.header.t_pub_ns = [0; 5];
        r.header.stamp(Stage::Instrument, now_ns());
        raw_out.send(&r)
    };
    match cli.svc.clock {
        ClockMode::Realtime => {
            let first_seq = rec[0].header.seq;
            let start = match cli.inst.epoch_ns {
                Some(e) => e + first_seq * PERIOD_NS,
                None => now_ns(),
            };
            // A restart resumes at the first sample not yet due.
            let now = now_ns();
            let mut i = 0;
            while i < budget && start + item(i).1 < now && cli.inst.epoch_ns.is_some() {
                i += 1;
            }
            let spin_ns = cli.inst.spin_us * 1000;
            while i < budget && !signals::requested() {
                let (r, off) = item(i);
                let due = start + off;
                sleep_until_before(due, spin_ns);
                spin_until(due);
                let late = now_ns() > due + PERIOD_NS;
                // Open loop: commands are drained so their queue never fills.
                while commands.recv()?.is_some() {}
                publish(r, due, late, i + 1 == budget)?;
                shell.handled(&Default::default());
                i += 1;
            }
        }
        ClockMode::Lockstep => {
            if budget == 0 {
                return Ok(());
            }
            let mut i = 0u64;
            let (r, _) = item(0);
            let mut waiting_for = r.header.seq;
            publish(r, now_ns(), false, budget == 1)?;
            let mut sent_ns = now_ns();
            wait_loop(&commands, IDLE_WAKE, |wake| {
                let mut answered = false;
                while let Some(c) = commands.recv()? {
                    answered |= c.header.seq == waiting_for;
                }
                if wake == steadytip_runtime::Wake::Signal {
                    return Ok(false);
                }
                if answered || now_ns() - sent_ns > LOCKSTEP_WAIT_NS {
                    shell.handled(&Default::default());
                    i += 1;
                    if i >= budget {
                        return Ok(false);
                    }
                    let (r, _) = item(i);
                    waiting_for = r.header.seq;
                    publish(r, now_ns(), false, i + 1 == budget)?;
                    sent_ns = now_ns();
                }
                shell.health_tick();
                Ok(true)
            })?;
        }
    }
    Ok(())
}

fn r_t(r: &RawSample) -> u64 {
    r.header.t_sample_ns
}

fn main() {
    exit_on_error("replay", run(Cli::parse()));
}
