//! The in-process runner: the instrument and the four stages in one process, no IPC, stepped
//! in lockstep order (sample k → stages → command k applied before sample k+1). A lockstep
//! multi-process run must give the same stage outputs bit for bit (`compare`).

use crate::{summary, LaunchError, RunConfig, Summary};
use std::path::Path;
use std::time::Instant;
use steadytip_contract::{flags, Payload, PERIOD_NS};
use steadytip_models::hysteresis::HysteresisModelFile;
use steadytip_models::{Pipeline, PipelineConfig, PIPELINE_PARTS};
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
    // to read beside the multi-process hop latencies.
    let mut cost: Vec<(&str, Hist)> = std::iter::once("instrument")
        .chain(PIPELINE_PARTS)
        .map(|name| (name, Hist::default()))
        .collect();
    for k in 0..n {
        let t = k * PERIOD_NS;
        let t0 = now_ns();
        let (mut raw, mut truth) = inst.sample(k);
        cost[0].1.record(now_ns().saturating_sub(t0));
        for h in [&mut raw.header, &mut truth.header] {
            h.t_sample_ns = t;
            if k + 1 == n {
                h.flags |= flags::END_OF_RUN;
            }
        }
        let ((cal, state, intent, cmd), parts_ns) = pipe.step_timed(&raw, now_ns);
        for (c, ns) in cost[1..].iter_mut().zip(parts_ns) {
            c.1.record(ns);
        }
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
