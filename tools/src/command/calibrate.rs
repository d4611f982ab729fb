//! `steadytip calibrate`: fits the accelerometer (linear and/or [NTU]'s phenomenological
//! model) and magnetometer (hard/soft iron) calibration from a recorded calibration procedure
//! (the `raw` channel of an MCAP log: six static ±g positions, then slow rolls) and writes the
//! calibration file the sensing stage loads (`[sensing] calibration_file`). Static segments and
//! their gravity directions are found in the voltages themselves; nothing else of the log (no
//! truth, no sim config) is read. See `steadytip_fit::calibration`.

use super::{Execute, Outcome};
use crate::CliError;
use serde_json::Value;
use std::path::{Path, PathBuf};
use steadytip_fit::calibration::{fit_procedure, FitOptions, ProcedureSample};
use steadytip_models::calibration::{AccelModel, Calibration, FitInfo};
use steadytip_models::SensingConfig;

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModelArg {
    Linear,
    Phenomenological,
    Both,
}

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Recording of the calibration procedure (MCAP with a `raw` channel).
    pub recording: PathBuf,
    /// Model(s) to fit; the file uses the phenomenological one when fitted.
    #[arg(long, value_enum, default_value = "both")]
    pub model: ModelArg,
    /// Write the calibration file here (TOML).
    #[arg(long)]
    pub out: PathBuf,
    /// Channel holding the raw voltages.
    #[arg(long, default_value = "raw")]
    pub channel: String,
}

fn num(v: &Value, path: &[&str], i: Option<usize>) -> f64 {
    let mut x = v;
    for p in path {
        x = match x.get(p) {
            Some(y) => y,
            None => return f64::NAN,
        };
    }
    if let Some(i) = i {
        x = match x.get(i) {
            Some(y) => y,
            None => return f64::NAN,
        };
    }
    // Non-finite values are logged as null.
    x.as_f64().unwrap_or(f64::NAN)
}

/// The raw samples of `channel`, converted with the nominal magnetometer and temperature
/// numbers of `nominal`.
pub fn read_raw(
    path: &Path,
    channel: &str,
    nominal: &SensingConfig,
) -> Result<Vec<ProcedureSample>, CliError> {
    if !path.exists() {
        return Err(CliError::Input(format!("{}: no such file", path.display())));
    }
    let reader = steadytip_record::read_messages(path)
        .map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
    let mut out = Vec::new();
    let mut topics = std::collections::BTreeSet::new();
    for m in reader {
        let m = m.map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
        if m.topic != channel {
            topics.insert(m.topic);
            continue;
        }
        let v = m
            .json()
            .map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
        if v.get("accel_v").is_none() {
            return Err(CliError::Input(format!(
                "{}: channel {channel} has no accel_v field: not raw instrument samples",
                path.display()
            )));
        }
        let accel_v = std::array::from_fn(|c| num(&v, &["accel_v"], Some(c)));
        let mag_ut = std::array::from_fn(|j| {
            (num(&v, &["mag_v"], Some(j)) - nominal.mag_bias_v[j]) / nominal.mag_scale_v_per_ut[j]
        });
        let temp_c =
            (num(&v, &["temp_v"], None) - nominal.temp_offset_v) / nominal.temp_scale_v_per_c;
        out.push(ProcedureSample {
            accel_v,
            mag_ut,
            temp_c,
        });
    }
    if out.is_empty() {
        return Err(CliError::Input(format!(
            "{}: no samples on channel {channel} (channels: {})",
            path.display(),
            topics.into_iter().collect::<Vec<_>>().join(", ")
        )));
    }
    Ok(out)
}

impl Execute for CalibrateArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        let nominal = SensingConfig::default();
        let samples = read_raw(&a.recording, &a.channel, &nominal)?;
        let opt = FitOptions {
            phenomenological: a.model != ModelArg::Linear,
            rail_v: nominal.accel_rail_v,
            gravity_mps2: nominal.gravity_mps2,
            ..FitOptions::default()
        };
        let r = fit_procedure(&samples, &opt)
            .map_err(|e| CliError::Input(format!("{}: {e}", a.recording.display())))?;
        let mut cal = Calibration::linear(r.linear.bias_v, r.linear.scale_v_per_g);
        cal.gravity_mps2 = opt.gravity_mps2;
        if let Some(p) = &r.phenomenological {
            cal.model = AccelModel::Phenomenological;
            cal.phenomenological = Some(p.clone());
        }
        cal.mag = r.mag.clone();
        cal.fit = Some(FitInfo {
            source: a.recording.display().to_string(),
            static_segments: r.segments.len(),
            linear_rmse_mps2: Some(r.linear_score.held_out_rmse_mps2),
            phenomenological_rmse_mps2: r
                .phenomenological_score
                .as_ref()
                .map(|s| s.held_out_rmse_mps2),
            note: format!(
                "RMSE per sample on the static segments vs g·(gravity direction found in the \
             data); phenomenological leave-one-segment-out. Temperature span {:.2} °C: no \
             temperature coefficients fitted.",
                r.temperature_span_c
            ),
        });
        cal.validate()
            .map_err(|e| CliError::Input(format!("fitted calibration is not usable: {e}")))?;
        std::fs::write(&a.out, cal.to_toml())
            .map_err(|e| CliError::Io(format!("write {}: {e}", a.out.display())))?;

        let mut v = serde_json::to_value(&r).unwrap_or_default();
        v["out"] = Value::String(a.out.display().to_string());
        let mut o = String::new();
        let holds = r.segments.iter().filter(|s| s.position.is_some()).count();
        outln!(o, "{}: {} samples, {} static segments ({} at ±g positions, {} rolls/tilted), {} static samples",
        a.recording.display(),
        samples.len(),
        r.segments.len(),
        holds,
        r.segments.len() - holds,
        r.static_samples
    );
        outln!(
            o,
            "accelerometer RMSE per sample, mm/s² (rated noise ADXL-203: 22.1):"
        );
        outln!(
            o,
            "  model              held-out   in-sample   per channel (held-out)"
        );
        let line = |o: &mut String, name: &str, s: &steadytip_fit::calibration::Score| {
            outln!(
                o,
                "  {name:<18} {:>8.1}   {:>9.1}   {}",
                s.held_out_rmse_mps2 * 1e3,
                s.in_sample_rmse_mps2 * 1e3,
                s.per_channel_held_out_mps2
                    .iter()
                    .map(|x| format!("{:.1}", x * 1e3))
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        };
        line(&mut o, "linear", &r.linear_score);
        if let Some(s) = &r.phenomenological_score {
            line(&mut o, "phenomenological", s);
            outln!(
                o,
                "  reduction: {:.1} % ([NTU]: 300 → 31 mm/s², 89.7 %)",
                100.0 * (1.0 - s.held_out_rmse_mps2 / r.linear_score.held_out_rmse_mps2)
            );
        }
        match &r.mag {
            Some(m) => outln!(
                o,
                "magnetometer: hard iron [{:.2}, {:.2}, {:.2}] µT, soft iron fitted",
                m.hard_iron_ut[0],
                m.hard_iron_ut[1],
                m.hard_iron_ut[2]
            ),
            None => outln!(
                o,
                "magnetometer: not fitted ({})",
                r.mag_note.as_deref().unwrap_or("")
            ),
        }
        outln!(
            o,
            "temperature span {:.2} °C: too small for temperature coefficients (none written)",
            r.temperature_span_c
        );
        outln!(
            o,
            "wrote {} (model = {})",
            a.out.display(),
            if cal.model == AccelModel::Phenomenological {
                "phenomenological"
            } else {
                "linear"
            }
        );
        Ok(Outcome::report(&v, o))
    }
}
