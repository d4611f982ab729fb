//! The in-process runner: the instrument and the four stages in one process, no IPC, stepped
//! in lockstep order (sample k → stages → command k applied before sample k+1). A lockstep
//! multi-process run must give the same stage outputs bit for bit (`compare`).

use crate::{summary, LaunchError, RunConfig, Summary};
use std::path::Path;
use std::time::Instant;
use steadytip_contract::{flags, Payload, PERIOD_NS};
use steadytip_models::hysteresis::HysteresisModelFile;
use steadytip_models::{Pipeline, PipelineConfig};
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
    let model = match &cfg.actuation.hysteresis_file {
        Some(f) => {
            let text = std::fs::read_to_string(f)
                .map_err(|e| LaunchError::Config(format!("actuation.hysteresis_file: {f}: {e}")))?;
            Some(
                HysteresisModelFile::from_toml_str(&text).map_err(|e| {
                    LaunchError::Config(format!("actuation.hysteresis_file: {f}: {e}"))
                })?,
            )
        }
        None => None,
    };
    let mut pipe = Pipeline::with_actuator_model(
        &PipelineConfig {
            sensing: cfg.sensing.clone(),
            estimation: cfg.estimation.clone(),
            tremor: cfg.tremor.clone(),
            actuation: cfg.actuation.clone(),
        },
        model.as_ref(),
    )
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
    // to read beside the multi-process hop latencies. The estimation's inertial chain runs
    // after its state is out, so it has a row of its own, off the path.
    let mut cost: Vec<(&str, Hist)> = [
        "instrument",
        "sensing",
        "estimation",
        "tremor",
        "actuation",
        "inertial (off path)",
    ]
    .into_iter()
    .map(|name| (name, Hist::default()))
    .collect();
    let mut timed = |i: usize, t0: u64| cost[i].1.record(now_ns().saturating_sub(t0));
    for k in 0..n {
        let t = k * PERIOD_NS;
        let t0 = now_ns();
        let (mut raw, mut truth) = inst.sample(k);
        timed(0, t0);
        for h in [&mut raw.header, &mut truth.header] {
            h.t_sample_ns = t;
            if k + 1 == n {
                h.flags |= flags::END_OF_RUN;
            }
        }
        let t0 = now_ns();
        let cal = pipe.sensing.step(&raw);
        timed(1, t0);
        let t0 = now_ns();
        let state = pipe.estimator.step(&cal);
        timed(2, t0);
        let t0 = now_ns();
        pipe.estimator.step_inertial(&cal);
        timed(5, t0);
        let t0 = now_ns();
        let intent = pipe.tremor.step(&state);
        timed(3, t0);
        let t0 = now_ns();
        let cmd = pipe.controller.step(&intent, &state);
        pipe.estimator.observe_command(&cmd);
        timed(4, t0);
        inst.apply(&cmd);
        put(&mut w, &raw, t)?;
        put(&mut w, &cal, t)?;
        put(&mut w, &state, t)?;
        put(&mut w, &intent, t)?;
        put(&mut w, &cmd, t)?;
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
