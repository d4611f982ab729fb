//! The in-process runner: the instrument and the four stages in one process, no IPC, stepped
//! in lockstep order (sample k → stages → command k applied before sample k+1). A lockstep
//! multi-process run must give the same stage outputs bit for bit (`compare`).
//!
//! `[[faults]]` stops of sensing, estimation, tremor or actuation are simulated on the
//! sample clock: a sample that meets a stopped stage waits until the stop ends, and reaches
//! actuation then, at the age the stall gave it; actuation's clock runs on (its safe state
//! steps once a period unless it is the stopped one) and judges every input by its age
//! (`Controller::step_at`, `Controller::tick`), as the realtime process does. The stages'
//! compute takes no simulated time, and the STALE_INPUT flags the realtime stage loop puts on
//! a backlog are not simulated (actuation refuses those samples by their age alone). Other
//! faults (kills, corruptions, stops of the instrument or the logger) are not simulated.

use crate::faults::FaultAction;
use crate::{LaunchError, RunConfig};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;
use steadytip_contract::{flags, IntentSample, Payload, Stage, StateSample, PERIOD_NS};
use steadytip_evaluate::{summary, Summary};
use steadytip_models::{ModelFiles, Pipeline, PIPELINE_PARTS};
use steadytip_record::{LogOptions, LogWriter};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::hist::Hist;
use steadytip_sim::Instrument;

/// Run `cfg.samples()` samples in-process, write every channel to `record`, summarise.
pub fn run(cfg: &RunConfig, record: &Path) -> Result<Summary, LaunchError> {
    cfg.validate()?;
    if cfg.run.instrument != crate::config::InstrumentKind::Sim {
        return Err(LaunchError::Config(format!(
            "run.instrument = {:?}: the in-process runner has only the simulator",
            cfg.run.instrument
        )));
    }
    let n = cfg.samples();
    if n == 0 {
        return Err(LaunchError::Config(
            "run.duration_s: the in-process runner needs a finite duration".into(),
        ));
    }
    let t0 = Instant::now();
    let mut inst = Instrument::new(&cfg.sim).map_err(|e| LaunchError::Config(e.to_string()))?;
    let pcfg = cfg.pipeline();
    let mut pipe = ModelFiles::load(&pcfg)
        .and_then(|models| Pipeline::new(&pcfg, &models))
        .map_err(|e| LaunchError::Config(e.to_string()))?;
    if record.exists() {
        std::fs::remove_file(record)
            .map_err(|e| LaunchError::Io(format!("replace {}: {e}", record.display())))?;
    }
    let mut w = LogWriter::create(
        record,
        LogOptions {
            metadata: vec![("clock".into(), "in-process".into())],
            ..LogOptions::default()
        },
    )?;
    fn put<T: Payload>(w: &mut LogWriter, s: &T, t: u64) -> Result<(), LaunchError> {
        Ok(w.write(T::CHANNEL, s, t)?)
    }
    // Compute time of each stage per sample: what the chain costs without IPC or scheduling,
    // to read beside the multi-process hop latencies.
    let mut cost: Vec<(&str, Hist)> = std::iter::once("instrument")
        .chain(PIPELINE_PARTS)
        .map(|name| (name, Hist::default()))
        .collect();
    let stalls = Stalls::of(cfg);
    // Samples a stall held up, with the time each reaches actuation (non-decreasing).
    let mut held: VecDeque<(u64, IntentSample, StateSample)> = VecDeque::new();
    for k in 0..n {
        let t = k * PERIOD_NS;
        // What actuation does before this sample (only ever after a stall): the held samples
        // that reach it and its safe-state steps, in time order.
        loop {
            let arrival = held.front().map(|h| h.0);
            let tick = pipe
                .controller
                .next_tick_ns()
                .map(|at| stalls.resumed(Stage::Actuation, at));
            let Some(at) = arrival.into_iter().chain(tick).min().filter(|&at| at <= t) else {
                break;
            };
            let cmd = if arrival == Some(at) {
                let (_, intent, state) = held.pop_front().expect("an arrival is held");
                pipe.controller.step_at(&intent, &state, at)
            } else {
                pipe.controller.tick(at)
            };
            if let Some(mut cmd) = cmd {
                cmd.header.stamp(Stage::Actuation, at);
                pipe.estimator.observe_command(&cmd);
                inst.apply_at(&cmd, at as f64 * 1e-9);
                put(&mut w, &cmd, at)?;
            }
        }
        let t0 = now_ns();
        let (mut raw, mut truth) = inst.sample(k);
        cost[0].1.record(now_ns().saturating_sub(t0));
        for h in [&mut raw.header, &mut truth.header] {
            h.t_sample_ns = t;
            if k + 1 == n {
                h.flags |= flags::END_OF_RUN;
            }
        }
        let reaches = stalls.reaches_actuation(t);
        let (cal, state, intent) = if reaches == t && held.is_empty() {
            let ((cal, state, intent, cmd), parts_ns) = pipe.step_timed(&raw, now_ns);
            for (c, ns) in cost[1..].iter_mut().zip(parts_ns) {
                c.1.record(ns);
            }
            inst.apply(&cmd);
            put(&mut w, &cmd, t)?;
            (cal, state, intent)
        } else {
            // Held up by a stall: the stages upstream of actuation step it now (their
            // outputs do not depend on time), actuation when it gets there.
            let cal = pipe.sensing.step(&raw);
            let state = pipe.estimator.step(&cal);
            pipe.estimator.step_inertial(&cal);
            let intent = pipe.tremor.step(&state);
            held.push_back((reaches, intent, state));
            (cal, state, intent)
        };
        put(&mut w, &raw, t)?;
        put(&mut w, &cal, t)?;
        put(&mut w, &state, t)?;
        put(&mut w, &intent, t)?;
        put(&mut w, &truth, t)?;
    }
    w.finish()?;
    let mut s = summary::analyze(&[record.to_path_buf()])?;
    s.clock = "in-process".into();
    s.duration_s = n as f64 / cfg.run.rate_hz;
    s.wall_s = t0.elapsed().as_secs_f64();
    s.record = Some(record.display().to_string());
    s.stage_cost_us = cost
        .iter()
        .map(|(name, h)| (name.to_string(), h.percentiles_us()))
        .collect();
    Ok(s)
}

/// The `[[faults]]` stops of the four stages, on the sample clock (ns since sample 0).
struct Stalls(Vec<(Stage, u64, u64)>);

impl Stalls {
    fn of(cfg: &RunConfig) -> Stalls {
        let stages = [
            Stage::Sensing,
            Stage::Estimation,
            Stage::Tremor,
            Stage::Actuation,
        ];
        Stalls(
            cfg.faults
                .iter()
                .filter(|f| f.action == FaultAction::Stop)
                .filter_map(|f| {
                    let stage = stages.into_iter().find(|s| s.name() == f.process)?;
                    let from = (f.at_s * 1e9).round() as u64;
                    Some((stage, from, from + (f.for_s * 1e9).round() as u64))
                })
                .collect(),
        )
    }

    /// When `stage` can run something due at `at_ns`: at once, or when its stop ends.
    fn resumed(&self, stage: Stage, at_ns: u64) -> u64 {
        self.0
            .iter()
            .filter(|(s, from, until)| *s == stage && (*from..*until).contains(&at_ns))
            .map(|s| s.2)
            .fold(at_ns, u64::max)
    }

    /// When a sample made at `t_ns` reaches actuation's input and actuation runs: each stage
    /// on the way takes it when it runs again.
    fn reaches_actuation(&self, t_ns: u64) -> u64 {
        [
            Stage::Sensing,
            Stage::Estimation,
            Stage::Tremor,
            Stage::Actuation,
        ]
        .into_iter()
        .fold(t_ns, |at, stage| self.resumed(stage, at))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::FaultSpec;
    use steadytip_contract::CommandSample;
    use steadytip_record::read_messages;

    fn stop(process: &str, at_s: f64, for_s: f64) -> FaultSpec {
        FaultSpec {
            at_s,
            process: process.into(),
            action: FaultAction::Stop,
            for_s,
            mode: None,
        }
    }

    /// Commands of a record: (t_pub of actuation or 0, t_sample, flags).
    fn commands(log: &Path) -> Vec<(u64, u64, u32)> {
        read_messages(log)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.topic == "command")
            .map(|m| {
                let c: CommandSample = m.decode().unwrap();
                let h = c.header;
                (
                    h.t_pub_ns[Stage::Actuation as usize],
                    h.t_sample_ns,
                    h.flags,
                )
            })
            .collect()
    }

    #[test]
    fn injected_stalls_never_let_a_stale_input_drive_and_tracking_resumes_after_each() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("ip.mcap");
        let mut cfg = RunConfig::default();
        cfg.run.duration_s = 5.0;
        let stalls = [
            ("sensing", 1.0),
            ("estimation", 2.0),
            ("tremor", 3.0),
            ("actuation", 4.0),
        ];
        cfg.faults = stalls.iter().map(|(p, at)| stop(p, *at, 0.5)).collect();
        run(&cfg, &log).unwrap();
        let cmds = commands(&log);
        let stale_ns = 2 * PERIOD_NS;
        let safe = flags::HOLD | flags::RAMP_TO_NEUTRAL;
        for (t_pub, t_sample, fl) in &cmds {
            // Every command is published within the deadline of its input, or is a
            // safe-state step flagged stale.
            if t_pub.saturating_sub(*t_sample) > stale_ns {
                assert_ne!(fl & flags::STALE_INPUT, 0, "{t_pub} {t_sample} {fl:#x}");
                assert_ne!(fl & safe, 0, "{t_pub} {t_sample} {fl:#x}");
            }
        }
        for (p, at_s) in stalls {
            let (from, until) = ((at_s * 1e9) as u64, ((at_s + 0.5) * 1e9) as u64);
            // During the stall: one safe-state command per period from two periods after
            // the last input (actuation's own stall: none, it is stopped), none tracking.
            let during: Vec<_> = cmds
                .iter()
                .filter(|c| c.0 > from + stale_ns && c.0 < until)
                .collect();
            assert!(during.iter().all(|c| c.2 & safe != 0), "{p}");
            let want = if p == "actuation" { 0 } else { 998 };
            assert!(
                during.len().abs_diff(want) <= 2,
                "{p}: {} safe-state steps",
                during.len()
            );
            // Right after it: tracking again from the newest sample (published at the
            // stall's end, its age under a period), then every sample on time.
            let after: Vec<_> = cmds
                .iter()
                .filter(|c| c.0 >= until || c.1 >= until)
                .collect();
            let first = after.iter().find(|c| c.2 & safe == 0).unwrap();
            assert!(
                first.0 == 0 || first.0 <= until,
                "{p}: first fresh {first:?}"
            );
            assert!(first.1 + stale_ns >= until, "{p}: {first:?}");
            assert!(
                after.iter().take(200).skip(10).all(|c| c.2 & safe == 0),
                "{p}: tracking did not resume"
            );
        }
        // Without faults the runner is the lockstep order itself: every command on time.
        cfg.faults.clear();
        run(&cfg, &log).unwrap();
        let cmds = commands(&log);
        assert_eq!(cmds.len() as u64, cfg.samples());
        assert!(
            cmds.iter().all(|c| c.0 == 0),
            "no command off the lockstep path"
        );
    }
}
