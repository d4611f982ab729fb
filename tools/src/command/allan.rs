//! `steadytip allan`: overlapping Allan deviation of recorded channels with the IEEE-952 noise
//! terms, as a table, JSON and an SVG plot.

use super::{Execute, Outcome};
use crate::CliError;
use serde::Serialize;
use std::path::{Path, PathBuf};
use steadytip_analysis::allan::{self, AllanPoint, NoiseTerms};
use steadytip_analysis::plot::{plot_allan, AllanCurve};
use steadytip_datasets::mpu6050::read_csv_table;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TimeBase {
    /// Samples in file order at one steady rate: --rate, else (samples − 1) / stamp span.
    /// Right for a sensor sampled steadily but stamped in read-out bursts.
    Index,
    /// Average into 1/rate bins on the stamps and interpolate empty bins: for streams that
    /// were really sampled at their stamps, with jitter or lost samples.
    Bin,
}

#[derive(clap::Args)]
#[command(after_help = "\
Time stamps: the Allan estimator needs uniformly spaced samples. With --time-base index \
(default) the samples are taken in file order at one rate (--rate, or (n-1)/(last stamp - first \
stamp)); this is right when the sensor sampled steadily and only the stamps are bursty, as in \
../shared/data/imu-static-mpu6050 (burst read-out times, sample count linear at ~99.3 Hz): \
resampling on such stamps would smear bursts into steps and inflate the white-noise figure. \
With --time-base bin the samples are averaged into 1/rate bins on their stamps and empty bins \
are interpolated (their count is reported): for streams that lost samples.

Inputs: an MCAP recording of steadytip (channel = TOPIC.FIELD[INDEX], e.g. \
calibrated.accel_mps2[0] or raw.accel_v[3]; a bare FIELD[INDEX] is looked up in calibrated, \
then raw; time = the sample time in each header), or any CSV with a header row, plain or gzip \
(channel = column name; time column = --time-column, else t_s, t, time or 'Time (s)' if present).

Noise terms (slope method, IEEE Std 952): N = white noise (angle / velocity random walk) = \
sigma at tau = 1 s on the slope -1/2 line, units*sqrt(s); B = bias instability = sigma_min / \
0.664, with its tau; K = rate random walk = sigma at tau = 3 s on the slope +1/2 line, \
units/sqrt(s). A term is omitted when the curve does not show its region.")]
pub struct AllanArgs {
    /// Recording (.mcap) or CSV (optionally gzipped) with a header row.
    pub file: PathBuf,
    /// Channel(s) to analyse (repeatable). Default: every non-time column of a CSV; the six
    /// calibrated accelerometer axes of a recording.
    #[arg(long = "channel")]
    pub channels: Vec<String>,
    /// Sample rate, Hz (see the time base below). Required when there are no time stamps.
    #[arg(long)]
    pub rate: Option<f64>,
    #[arg(long, value_enum, default_value = "index")]
    pub time_base: TimeBase,
    /// Time column of a CSV, s.
    #[arg(long)]
    pub time_column: Option<String>,
    /// Multiply every value by this first (e.g. 0.0174533 for °/s → rad/s).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Averaging times, s (comma-separated; rounded to whole samples). Default: octaves.
    #[arg(long, value_delimiter = ',')]
    pub taus: Vec<f64>,
    /// Write the log-log plot here (SVG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// The result for one channel.
#[derive(Debug, Serialize)]
pub struct ChannelAllan {
    pub channel: String,
    pub samples: usize,
    pub rate_hz: f64,
    pub time_base: TimeBase,
    /// Bins filled by interpolation (time base `bin` only).
    pub empty_bins: usize,
    pub points: Vec<AllanPoint>,
    pub terms: NoiseTerms,
}

/// One channel's raw series.
struct Series {
    name: String,
    t_s: Option<Vec<f64>>,
    y: Vec<f64>,
}

fn cfg_err(s: impl Into<String>) -> CliError {
    CliError::Usage(s.into())
}

fn is_mcap(path: &Path) -> Result<bool, CliError> {
    use std::io::Read;
    let mut f =
        std::fs::File::open(path).map_err(|e| cfg_err(format!("{}: {e}", path.display())))?;
    let mut magic = [0u8; 8];
    let n = f.read(&mut magic).unwrap_or(0);
    Ok(n == 8 && magic == [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'])
}

/// Splits `topic.field[i]` / `field[i]` / `field`.
fn parse_channel(spec: &str) -> Result<(Option<String>, String, Option<usize>), CliError> {
    let (head, index) = match spec.find('[') {
        Some(open) => {
            let close = spec
                .strip_suffix(']')
                .ok_or_else(|| cfg_err(format!("channel {spec:?}: expected FIELD[INDEX]")))?;
            let idx: usize = close[open + 1..]
                .parse()
                .map_err(|_| cfg_err(format!("channel {spec:?}: index is not a number")))?;
            (&spec[..open], Some(idx))
        }
        None => (spec, None),
    };
    match head.rsplit_once('.') {
        Some((topic, field)) => Ok((Some(topic.to_string()), field.to_string(), index)),
        None => Ok((None, head.to_string(), index)),
    }
}

fn read_mcap(path: &Path, channels: &[String]) -> Result<Vec<Series>, CliError> {
    let specs: Vec<String> = if channels.is_empty() {
        (0..6)
            .map(|i| format!("calibrated.accel_mps2[{i}]"))
            .collect()
    } else {
        channels.to_vec()
    };
    let parsed = specs
        .iter()
        .map(|s| parse_channel(s))
        .collect::<Result<Vec<_>, _>>()?;
    // Collect the messages of the topics involved once (a bare field may be in either).
    let topics = ["calibrated", "raw"];
    let mut data: std::collections::BTreeMap<String, Vec<(f64, serde_json::Value)>> =
        Default::default();
    let reader = steadytip_record::read_messages(path)?;
    for msg in reader {
        let msg = msg?;
        let wanted = parsed.iter().any(|(t, _, _)| match t {
            Some(t) => *t == msg.topic,
            None => topics.contains(&msg.topic.as_str()),
        });
        if !wanted {
            continue;
        }
        let v = msg.json()?;
        data.entry(msg.topic.clone())
            .or_default()
            .push((msg.publish_time_ns as f64 * 1e-9, v));
    }
    let mut out = Vec::new();
    for (spec, (topic, field, index)) in specs.iter().zip(parsed) {
        let candidates: Vec<String> = match topic {
            Some(t) => vec![t],
            None => topics.iter().map(|s| s.to_string()).collect(),
        };
        let mut found = None;
        for t in &candidates {
            let Some(msgs) = data.get(t) else { continue };
            let Some(first) = msgs.first() else { continue };
            if pick(&first.1, &field, index).is_none() {
                continue;
            }
            let mut ts = Vec::with_capacity(msgs.len());
            let mut y = Vec::with_capacity(msgs.len());
            for (t_s, v) in msgs {
                ts.push(*t_s);
                // A non-finite value was logged as null: keep it as NaN so the analysis
                // names it instead of silently dropping the sample.
                y.push(pick(v, &field, index).unwrap_or(f64::NAN));
            }
            found = Some(Series {
                name: spec.clone(),
                t_s: Some(ts),
                y,
            });
            break;
        }
        out.push(found.ok_or_else(|| {
            cfg_err(format!(
                "{}: no channel {spec:?} (topics with data: {})",
                path.display(),
                data.keys().cloned().collect::<Vec<_>>().join(", ")
            ))
        })?);
    }
    Ok(out)
}

fn pick(v: &serde_json::Value, field: &str, index: Option<usize>) -> Option<f64> {
    let f = v.get(field)?;
    match index {
        Some(i) => f.get(i)?.as_f64(),
        None => f.as_f64(),
    }
}

fn read_csv(
    path: &Path,
    channels: &[String],
    time_column: Option<&str>,
) -> Result<Vec<Series>, CliError> {
    let first_line = {
        use std::io::BufRead;
        let r =
            steadytip_datasets::mpu6050::open_maybe_gz(path).map_err(|e| cfg_err(e.to_string()))?;
        let mut line = String::new();
        std::io::BufReader::new(r)
            .read_line(&mut line)
            .map_err(|e| cfg_err(format!("{}: {e}", path.display())))?;
        line
    };
    let delimiter = if first_line.matches(';').count() > first_line.matches(',').count() {
        b';'
    } else {
        b','
    };
    let table = read_csv_table(path, delimiter).map_err(|e| cfg_err(e.to_string()))?;
    if table.rows() == 0 {
        return Err(cfg_err(format!("{}: no data rows", path.display())));
    }
    let time_idx = match time_column {
        Some(name) => Some(
            table
                .index(name)
                .ok_or_else(|| cfg_err(table.column(name).unwrap_err().to_string()))?,
        ),
        None => ["t_s", "t", "time", "Time (s)"]
            .iter()
            .find_map(|n| table.index(n)),
    };
    let t_s = time_idx.map(|j| table.columns[j].clone());
    let names: Vec<String> = if channels.is_empty() {
        table
            .headers
            .iter()
            .enumerate()
            .filter(|(j, h)| Some(*j) != time_idx && !h.is_empty())
            .map(|(_, h)| h.clone())
            .collect()
    } else {
        channels.to_vec()
    };
    names
        .into_iter()
        .map(|n| {
            let y = table
                .column(&n)
                .map_err(|e| cfg_err(e.to_string()))?
                .to_vec();
            Ok(Series {
                name: n,
                t_s: t_s.clone(),
                y,
            })
        })
        .collect()
}

/// Runs the analysis of every requested channel of `a.file`.
pub fn analyse(a: &AllanArgs) -> Result<Vec<ChannelAllan>, CliError> {
    if let Some(r) = a.rate {
        if !(r.is_finite() && r > 0.0) {
            return Err(cfg_err(format!("--rate: must be finite and > 0 (got {r})")));
        }
    }
    if !a.scale.is_finite() || a.scale == 0.0 {
        return Err(cfg_err(format!(
            "--scale: must be finite and non-zero (got {})",
            a.scale
        )));
    }
    let series = if is_mcap(&a.file)? {
        read_mcap(&a.file, &a.channels)?
    } else {
        read_csv(&a.file, &a.channels, a.time_column.as_deref())?
    };
    let mut out = Vec::new();
    for s in series {
        let what = |e: steadytip_analysis::AnalysisError| {
            cfg_err(format!("{}: channel {}: {e}", a.file.display(), s.name))
        };
        if let Some(i) = s.y.iter().position(|v| !v.is_finite()) {
            return Err(cfg_err(format!(
                "{}: channel {}: data row {} is {} (remove or fill bad rows first)",
                a.file.display(),
                s.name,
                i + 1,
                s.y[i]
            )));
        }
        let y: Vec<f64> = s.y.iter().map(|v| v * a.scale).collect();
        let stamp_rate = s.t_s.as_ref().and_then(|t| {
            let span = t.last()? - t.first()?;
            (span.is_finite() && span > 0.0 && t.len() > 1).then(|| (t.len() - 1) as f64 / span)
        });
        let (rate_hz, values, empty_bins) = match a.time_base {
            TimeBase::Index => {
                let rate = a.rate.or(stamp_rate).ok_or_else(|| {
                    cfg_err(format!(
                        "{}: channel {}: no usable time stamps: give --rate",
                        a.file.display(),
                        s.name
                    ))
                })?;
                (rate, y, 0)
            }
            TimeBase::Bin => {
                let t = s.t_s.as_ref().ok_or_else(|| {
                    cfg_err(format!(
                        "{}: --time-base bin needs a time column",
                        a.file.display()
                    ))
                })?;
                let rate = a
                    .rate
                    .or(stamp_rate)
                    .ok_or_else(|| cfg_err(format!("{}: give --rate", a.file.display())))?;
                let r = allan::resample_binned(t, &y, rate).map_err(what)?;
                (rate, r.values, r.empty_bins)
            }
        };
        let factors = if a.taus.is_empty() {
            allan::octave_factors(values.len())
        } else {
            allan::factors_for_taus(&a.taus, rate_hz, values.len())
        };
        let points = allan::overlapping_adev(&values, rate_hz, &factors).map_err(what)?;
        let terms = allan::noise_terms(&points);
        out.push(ChannelAllan {
            channel: s.name,
            samples: values.len(),
            rate_hz,
            time_base: a.time_base,
            empty_bins,
            points,
            terms,
        });
    }
    Ok(out)
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or_else(|| "—".to_string(), |v| format!("{v:.4e}"))
}

impl Execute for AllanArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        let results = analyse(&a)?;
        if let Some(p) = &a.plot {
            let curves: Vec<AllanCurve<'_>> = results
                .iter()
                .map(|r| AllanCurve {
                    label: &r.channel,
                    points: &r.points,
                    terms: Some(r.terms),
                })
                .collect();
            let title = format!(
                "Overlapping Allan deviation: {}",
                a.file.file_name().and_then(|n| n.to_str()).unwrap_or("")
            );
            plot_allan(p, &title, "Allan deviation", &curves)
                .map_err(|e| CliError::Io(e.to_string()))?;
        }
        use std::fmt::Write as _;
        let mut text = String::new();
        for r in &results {
            let _ = writeln!(
                text,
                "{}: {} samples at {:.4} Hz (time base {:?}{})",
                r.channel,
                r.samples,
                r.rate_hz,
                r.time_base,
                if r.empty_bins > 0 {
                    format!(", {} empty bins interpolated", r.empty_bins)
                } else {
                    String::new()
                }
            );
            let _ = writeln!(
                text,
                "  {:>12} {:>8} {:>12} {:>9}",
                "tau_s", "m", "adev", "edf"
            );
            for p in &r.points {
                let _ = writeln!(
                    text,
                    "  {:>12.5} {:>8} {:>12.5e} {:>9.1}",
                    p.tau_s, p.m, p.adev, p.edf_white
                );
            }
            let _ = writeln!(
            text,
            "  N (white, units*sqrt(s)) {}   B (bias instability) {} at tau {} s   K (rate random walk, units/sqrt(s)) {}",
            fmt_opt(r.terms.white_n),
            fmt_opt(r.terms.bias_instability_b),
            r.terms
                .bias_instability_tau_s
                .map_or_else(|| "—".into(), |t| format!("{t:.1}")),
            fmt_opt(r.terms.rate_random_walk_k)
        );
        }
        Ok(Outcome::report(&results, text))
    }
}
