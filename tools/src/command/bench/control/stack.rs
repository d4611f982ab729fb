//! Open-loop identification of the simulated stack, for the inverse the benches drive with.

use super::*;

/// Play operators `bench control` (and `bench hysteresis`, which writes the run config's
/// model) identify by default. The tremor drives the stacks in small loops (~±17 V around
/// the 50 V neutral), and the model's thresholds are spread over the whole ±45 V excitation,
/// so only the operators below the loop's amplitude shape those loops: with 16 the
/// inverse left ~0.05 µm per stack (the tilt lever makes it ~2.4 µm at the tip, measured by
/// `--breakdown`), with 32 ~1.5 µm; beyond 32 the gain is within 10 %.
pub const IDENTIFY_OPERATORS: usize = 32;

/// Samples of the open-loop identification record [`identify`] fits (20 s at 2 kHz).
pub const IDENTIFY_SAMPLES: u64 = 40_000;

/// Open-loop identification of stack 0 of the simulated manipulator: drive V → extension µm,
/// `kind` with `operators` play operators, fitted on the first 3/4 of 20 s.
pub fn identify(
    seed: u64,
    kind: ModelKind,
    operators: usize,
    creep: bool,
) -> Result<(HysteresisModelFile, f64), CliError> {
    let (drive, ext) = identification_record("actuator-id", seed, IDENTIFY_SAMPLES)?;
    fit_stack(&drive, &ext, kind, operators, creep)
}

/// The record of scenario `scenario` (`actuator-id`: hand clamped, the simulator drives the stacks open
/// loop with its non-stationary multisine) for stack 0: `(drive_v[k], ext_um[k])` pairs the
/// drive written at sample k with the extension at sample k + 1 (the drive held over one
/// period), `samples − 1` of them.
pub fn identification_record(
    scenario: &str,
    seed: u64,
    samples: u64,
) -> Result<(Vec<f64>, Vec<f64>), CliError> {
    let mut cfg = sim_config(scenario, seed, &SimConfig::default())?;
    if !cfg.drive.enabled {
        return Err(CliError::Usage(format!(
            "scenario {scenario}: [sim.drive] is not enabled (no open-loop excitation to identify from)"
        )));
    }
    cfg.seed = seed;
    let mut inst = Instrument::new(&cfg).map_err(|e| CliError::Usage(e.to_string()))?;
    let (mut drive, mut ext) = (Vec::new(), Vec::new());
    let mut prev = None;
    for k in 0..samples {
        let (_, truth) = inst.sample(k);
        if let Some(v) = prev {
            drive.push(v);
            ext.push(truth.piezo_ext_m[0] * 1e6);
        }
        prev = inst.open_loop_command(k).map(|c| c.piezo_v[0]);
    }
    Ok((drive, ext))
}

/// Fits `kind` on the first 3/4 of an identification record; returns the model (its `[fit]`
/// section filled) and its RMSE on the last quarter, µm (the model run over the whole record,
/// so its states at the start of the quarter come from the fitted part).
pub fn fit_stack(
    drive: &[f64],
    ext: &[f64],
    kind: ModelKind,
    operators: usize,
    creep: bool,
) -> Result<(HysteresisModelFile, f64), CliError> {
    let cut = drive.len() * 3 / 4;
    let mut o = FitOptions::new(kind);
    o.operators = Some(operators.max(2));
    o.deadzones = Some((operators / 3).max(3));
    o.creep = creep;
    o.max_delay_samples = 2;
    o.warmup_s = 0.5;
    let mut model = fit(&drive[..cut], &ext[..cut], 2000.0, &o)
        .map_err(|e| CliError::Failed(format!("identification of the simulated stack: {e}")))?
        .model;
    // Validation: run the fitted model over the whole record, score the last quarter.
    let z = steadytip_models::hysteresis::simulate(&model, drive)
        .map_err(|e| CliError::Failed(format!("identification of the simulated stack: {e}")))?;
    let d = (model.delay_s * 2000.0).round() as usize;
    let from = cut.max(d);
    let val = ErrorStats::of(&z[from..], &ext[from..]);
    if let (Some(v), Some(f)) = (val, model.fit.as_mut()) {
        f.validation_samples = drive.len() - from;
        f.validation_rmse_um = v.rmse_um;
        f.validation_max_um = v.max_um;
        f.validation_pp_um = v.pp_um;
    }
    Ok((model, val.map_or(f64::NAN, |v| v.rmse_um)))
}
