//! `steadytip identify`: find the residual of a model, trace it to the effect the model lacks,
//! add it, and report the validation error before and after each step. The method
//! is `steadytip_analysis::identify`; this file reads the data (CSV with or without a header
//! row, whitespace/tab/comma separated, or an MCAP log joined by `seq`), sets the family
//! defaults, prints, writes the report and the extended model.

use super::{Execute, Outcome};
use crate::CliError;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use steadytip_analysis::identify::{
    self, plot, DataTable, EffectKind, Identification, Options, Param, Spec,
};
use steadytip_fit::{fit, FitOptions};
use steadytip_models::hysteresis::ModelKind;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Family {
    Accel,
    Actuator,
    Tremor,
    Tracking,
    Generic,
}

impl Family {
    fn name(self) -> &'static str {
        match self {
            Family::Accel => "accel",
            Family::Actuator => "actuator",
            Family::Tremor => "tremor",
            Family::Tracking => "tracking",
            Family::Generic => "generic",
        }
    }
    /// Default output and inputs (columns of an exported log).
    fn defaults(self) -> (&'static str, &'static [&'static str]) {
        match self {
            Family::Accel => ("raw.accel_v.0", &[]),
            Family::Actuator => ("truth.piezo_ext_m.0", &["command.piezo_v.0"]),
            Family::Tremor => ("truth.tremor_m.0", &[]),
            Family::Tracking => ("truth.tip_pos_m.0", &["truth.intent_pos_m.0"]),
            Family::Generic => ("", &[]),
        }
    }
    /// MCAP columns kept as candidates (prefixes); others (simulator truth derived from the
    /// output) would leak it.
    fn mcap_prefixes(self) -> &'static [&'static str] {
        match self {
            Family::Accel => &["raw."],
            Family::Actuator => &["command.", "truth.piezo_ext_m."],
            Family::Tremor => &["truth.tremor_m.", "raw.tracker_tip_pos_m."],
            Family::Tracking => &["truth.tip_pos_m.", "truth.intent_pos_m.", "command."],
            Family::Generic => &[""],
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {
    /// Data: CSV (header row optional: without one the columns are c1, c2, …; comma, tab or
    /// space separated) or an MCAP log (channels joined by seq, columns `channel.field`).
    pub data: Option<PathBuf>,
    /// Model family: sets the default output/inputs (actuator: truth.piezo_ext_m.0 from
    /// command.piezo_v.0; accel: raw.accel_v.0; tremor: truth.tremor_m.0, with output
    /// autoregression; tracking: truth.tip_pos_m.0 from truth.intent_pos_m.0; generic: give
    /// --output and --inputs).
    #[arg(long, value_enum, default_value = "generic")]
    pub model: Family,
    /// Output column.
    #[arg(long)]
    pub output: Option<String>,
    /// Input columns, comma separated (the base model is linear in them).
    #[arg(long, value_delimiter = ',')]
    pub inputs: Option<Vec<String>>,
    /// Columns not to use at all (not even as candidate regressors), comma separated: e.g. a
    /// reference the input was computed from.
    #[arg(long, value_delimiter = ',')]
    pub exclude: Option<Vec<String>>,
    /// Sample rate, Hz (default: from the `--time` column, or a column named `t`, s).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Time column (s) of a CSV: the rate is its median step (with --rate, they must agree
    /// within 1 %). Columns here and in --output, --inputs, --exclude are named as in the
    /// header row, or by 1-based number.
    #[arg(long)]
    pub time: Option<String>,
    /// Write a markdown report with SVG plots into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Write the extended model (actuator: the hysteresis model file the actuation stage
    /// loads; otherwise a TOML of the effects and terms).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Benchmark: 10 min of 2 kHz synthetic data with five inputs (DATA not needed).
    #[arg(long)]
    pub bench: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

fn input_err(e: impl std::fmt::Display) -> CliError {
    CliError::Input(e.to_string())
}

/// The name of column `col` (a name, or a 1-based number) among `names`; an unknown one is
/// returned as given, for the table's own error to name.
fn column_name(names: &[String], col: &str) -> String {
    steadytip_datasets::table::find(names, col).map_or(col.to_string(), |i| names[i].clone())
}

const HEADER_FIELDS: [&str; 6] = [
    "seq",
    "t_sample_ns",
    "t_pub_ns",
    "flags",
    "pub_count",
    "reserved",
];

/// One channel of a log: field names, and per seq the sample time (ns) and values.
type Channel = (Vec<String>, BTreeMap<u64, (u64, Vec<f64>)>);

/// Reads an MCAP log: every channel's fields as `channel.field`, rows joined by seq.
pub fn read_mcap(path: &Path, prefixes: &[&str]) -> Result<(Vec<String>, Vec<Vec<f64>>), CliError> {
    // topic -> seq -> (t_ns, values); names per topic.
    let mut data: BTreeMap<String, Channel> = BTreeMap::new();
    for m in steadytip_record::read_messages(path)? {
        let m = m?;
        if m.topic.starts_with("health") {
            continue;
        }
        let v = m.json()?;
        let seq = v
            .get("header")
            .and_then(|h| h.get("seq"))
            .and_then(|s| s.as_u64())
            .unwrap_or(m.seq as u64);
        let t_ns = v
            .get("header")
            .and_then(|h| h.get("t_sample_ns"))
            .and_then(|s| s.as_u64())
            .unwrap_or(m.publish_time_ns);
        let mut cells = vec![];
        steadytip_record::flatten_columns("", &v, &mut cells);
        let (names, vals): (Vec<String>, Vec<f64>) = cells
            .into_iter()
            .filter(|(n, _)| {
                !HEADER_FIELDS
                    .iter()
                    .any(|h| n == h || n.starts_with(&format!("{h}.")))
            })
            .map(|(n, s)| {
                (
                    format!("{}.{n}", m.topic),
                    s.parse::<f64>().unwrap_or(f64::NAN),
                )
            })
            .unzip();
        let e = data
            .entry(m.topic.clone())
            .or_insert_with(|| (names.clone(), BTreeMap::new()));
        if e.0.len() == vals.len() {
            e.1.entry(seq).or_insert((t_ns, vals));
        }
    }
    if data.is_empty() {
        return Err(CliError::Input(format!("{}: no samples", path.display())));
    }
    // Seqs present in every channel.
    let mut seqs: Vec<u64> = data
        .values()
        .next()
        .expect("nonempty")
        .1
        .keys()
        .copied()
        .collect();
    for (_, (_, m)) in data.iter().skip(1) {
        seqs.retain(|s| m.contains_key(s));
    }
    let mut names = vec!["t".to_string()];
    let mut cols: Vec<Vec<f64>> = vec![vec![]];
    let t0 = seqs
        .first()
        .and_then(|s| data.values().next().and_then(|d| d.1.get(s)))
        .map_or(0, |v| v.0);
    for s in &seqs {
        let t = data
            .values()
            .next()
            .and_then(|d| d.1.get(s))
            .map_or(0, |v| v.0);
        cols[0].push((t as i128 - t0 as i128) as f64 * 1e-9);
    }
    for (n, m) in data.values() {
        for (j, name) in n.iter().enumerate() {
            if !prefixes.iter().any(|p| name.starts_with(p)) {
                continue;
            }
            names.push(name.clone());
            cols.push(seqs.iter().map(|s| m[s].1[j]).collect());
        }
    }
    Ok((names, cols))
}

fn load(a: &IdentifyArgs, path: &Path) -> Result<DataTable, CliError> {
    let is_mcap = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let (names, cols, rate) = if is_mcap {
        if a.time.is_some() {
            return Err(CliError::Usage(
                "--time: an MCAP log's rows are joined by seq; give --rate".into(),
            ));
        }
        let (names, cols) = read_mcap(path, a.model.mcap_prefixes())?;
        (names, cols, a.rate)
    } else {
        let t = steadytip_datasets::table::read(path).map_err(input_err)?;
        let rate = match &a.time {
            Some(c) => Some(
                t.sample_rate_hz(Some(c), a.rate)
                    .map_err(|e| CliError::Usage(format!("{}: {e}", path.display())))?,
            ),
            None => a.rate,
        };
        (t.names, t.columns, rate)
    };
    DataTable::new(names, cols, rate).map_err(input_err)
}

/// `t` without the `--exclude` columns and the `--time` column (the time base, not a
/// candidate regressor), named as in the file, before any is removed.
fn without_excluded(
    a: &IdentifyArgs,
    mut t: DataTable,
    spec: &Spec,
) -> Result<DataTable, CliError> {
    let names: Vec<String> = a
        .exclude
        .iter()
        .flatten()
        .chain(&a.time)
        .filter(|x| !x.is_empty())
        .map(|x| column_name(&t.names, x))
        .collect();
    for x in &names {
        if *x == spec.output || spec.inputs.contains(x) {
            return Err(CliError::Usage(format!(
                "--exclude {x:?}: it is the output or an input"
            )));
        }
        let i = t.index(x).ok_or_else(|| {
            input_err(format!(
                "--exclude {x:?}: not in the data; columns are {}",
                t.names.join(", ")
            ))
        })?;
        t.names.remove(i);
        t.columns.remove(i);
    }
    Ok(t)
}

fn spec_of(a: &IdentifyArgs, table: &DataTable) -> Result<Spec, CliError> {
    let (out, ins) = a.model.defaults();
    let output = column_name(&table.names, a.output.as_deref().unwrap_or(out));
    if output.is_empty() {
        return Err(CliError::Usage(format!(
            "--model generic needs --output COL (columns: {})",
            table.names.join(", ")
        )));
    }
    let inputs = a
        .inputs
        .clone()
        .unwrap_or_else(|| ins.iter().map(|s| s.to_string()).collect());
    let inputs: Vec<String> = inputs
        .into_iter()
        .filter(|s| !s.is_empty())
        .map(|s| column_name(&table.names, &s))
        .collect();
    for c in std::iter::once(&output).chain(&inputs) {
        table.column(c).map_err(input_err)?;
    }
    Ok(Spec {
        model: a.model.name().into(),
        output,
        inputs,
        autoregressive: a.model == Family::Tremor,
    })
}

#[derive(Serialize)]
struct JsonStep<'a> {
    effect: &'a str,
    description: &'a str,
    params: &'a BTreeMap<String, Param>,
    rmse_before: f64,
    rmse_after: f64,
    p_value: f64,
}

#[derive(Serialize)]
struct JsonOut<'a> {
    model: &'a str,
    output: &'a str,
    inputs: &'a [String],
    rmse_initial: f64,
    rmse_final: f64,
    noise_floor: f64,
    residual_white: bool,
    steps: Vec<JsonStep<'a>>,
    n_train: usize,
    n_validation: usize,
    rate_hz: f64,
    ljung_box_p: f64,
    elapsed_s: f64,
}

fn json(id: &Identification, elapsed: f64) -> serde_json::Value {
    let j = JsonOut {
        model: &id.model,
        output: &id.output,
        inputs: &id.inputs,
        rmse_initial: id.rmse_initial,
        rmse_final: id.rmse_final,
        noise_floor: id.noise_floor,
        residual_white: id.residual_white,
        steps: id
            .steps
            .iter()
            .map(|s| JsonStep {
                effect: &s.effect,
                description: &s.description,
                params: &s.params,
                rmse_before: s.rmse_before,
                rmse_after: s.rmse_after,
                p_value: s.p_value,
            })
            .collect(),
        n_train: id.n_train,
        n_validation: id.n_validation,
        rate_hz: id.rate_hz,
        ljung_box_p: id.final_diagnostics.ljung_box_p,
        elapsed_s: elapsed,
    };
    serde_json::to_value(&j).expect("plain data")
}

pub fn text(id: &Identification) -> String {
    let mut s = format!(
        "{} model of `{}` from [{}]: {} train + {} validation samples at {:.6} Hz\n",
        id.model,
        id.output,
        id.inputs.join(", "),
        id.n_train,
        id.n_validation,
        id.rate_hz
    );
    s += &format!(
        "validation RMSE {:.6e} (base model), noise floor {:.6e}\n",
        id.rmse_initial, id.noise_floor
    );
    if id.steps.is_empty() {
        s += "nothing significant found: the base model stands\n";
    }
    for (i, st) in id.steps.iter().enumerate() {
        s += &format!(
            "step {}: {:<14} RMSE {:.6e} -> {:.6e} ({:+.1} %), p = {:.2e}\n  {}\n",
            i + 1,
            st.effect,
            st.rmse_before,
            st.rmse_after,
            100.0 * (st.rmse_after / st.rmse_before - 1.0),
            st.p_value,
            st.description
        );
    }
    s += &format!(
        "final validation RMSE {:.6e} ({:.1} % of the base), residual {} (Ljung-Box p = {:.2e}, {:.0} % of lags outside the 95 % band)\n",
        id.rmse_final,
        100.0 * id.rmse_final / id.rmse_initial,
        if id.residual_white { "white" } else { "not white" },
        id.final_diagnostics.ljung_box_p,
        100.0 * id.final_diagnostics.acf_outside_fraction
    );
    s
}

fn report(dir: &Path, id: &Identification, data: &str) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::Io(format!("{}: {e}", dir.display())))?;
    let files = plot::write_all(dir, id).map_err(|e| CliError::Io(e.to_string()))?;
    let mut md = format!("# steadytip identify: `{data}`\n\n```\n{}```\n\n", text(id));
    md += "| step | effect | validation RMSE before | after | p-value | runners-up (validation RMSE) |\n|---|---|---|---|---|---|\n";
    for (i, s) in id.steps.iter().enumerate() {
        md += &format!(
            "| {} | {} | {:.4e} | {:.4e} | {:.2e} | {} |\n",
            i + 1,
            s.effect,
            s.rmse_before,
            s.rmse_after,
            s.p_value,
            s.ranking
                .iter()
                .skip(1)
                .take(3)
                .map(|(k, r)| format!("{k} {r:.3e}"))
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    let d = |x: &identify::Diagnostics| {
        format!(
            "RMSE {:.4e}, noise floor {:.4e}, Ljung-Box Q {:.1} (p {:.2e}), {:.0} % of lags outside ±1.96/√N; spectral peaks {}; max |xcorr| with inputs {}",
            x.rmse,
            x.noise_floor,
            x.ljung_box_q,
            x.ljung_box_p,
            100.0 * x.acf_outside_fraction,
            x.peaks
                .iter()
                .map(|(f, a)| format!("{f:.2} Hz ({a:.2e})"))
                .collect::<Vec<_>>()
                .join(", "),
            x.input_xcorr
                .iter()
                .map(|(n, k, v)| format!("{n} {v:.2} at lag {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    md += &format!(
        "\n## Residual diagnostics (validation)\n\n- before: {}\n- after: {}\n\n",
        d(&id.initial),
        d(&id.final_diagnostics)
    );
    for f in files {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        md += &format!("![{name}]({name})\n\n");
    }
    std::fs::write(dir.join("report.md"), md)
        .map_err(|e| CliError::Io(format!("{}: {e}", dir.display())))
}

#[derive(Serialize)]
struct GenericFile<'a> {
    format: u32,
    model: &'a str,
    output: &'a str,
    inputs: &'a [String],
    rate_hz: f64,
    validation_rmse_initial: f64,
    validation_rmse_final: f64,
    effect: Vec<EffectEntry<'a>>,
    term: &'a [identify::Term],
}

#[derive(Serialize)]
struct EffectEntry<'a> {
    kind: &'a str,
    description: &'a str,
    params: &'a BTreeMap<String, Param>,
}

/// The effects the actuation stage's hysteresis model file has a term for.
const ACTUATOR_EFFECTS: [EffectKind; 6] = [
    EffectKind::Delay,
    EffectKind::Rate,
    EffectKind::Hysteresis,
    EffectKind::Saturation,
    EffectKind::Harmonic,
    EffectKind::Creep,
];

/// Writes the model file; returns the found effects it cannot hold (each a line saying so,
/// also written into the file's header), never dropped silently.
fn write_model(
    out: &Path,
    a: &IdentifyArgs,
    table: &DataTable,
    id: &Identification,
) -> Result<Vec<String>, CliError> {
    let mut unrepresented = vec![];
    let text = if a.model == Family::Actuator && !id.inputs.is_empty() {
        for s in id
            .steps
            .iter()
            .filter(|s| !ACTUATOR_EFFECTS.contains(&s.kind))
        {
            unrepresented.push(format!(
                "found, not representable in the actuation stage's model: {} ({})",
                s.effect, s.description
            ));
        }
        let found = |k: EffectKind| id.steps.iter().any(|s| s.kind == k);
        let kind = if found(EffectKind::Rate) {
            ModelKind::Rdpi
        } else if found(EffectKind::Saturation) || found(EffectKind::Harmonic) {
            ModelKind::Mpi
        } else if found(EffectKind::Hysteresis) {
            ModelKind::Pi
        } else {
            ModelKind::Linear
        };
        let drive = table.column(&id.inputs[0]).map_err(input_err)?;
        let y = table.column(&id.output).map_err(input_err)?;
        // Metres → µm (the model file's unit) when the column is in metres.
        let k = if id.output.contains("_m.") || id.output.ends_with("_m") {
            1e6
        } else {
            1.0
        };
        let disp: Vec<f64> = y.iter().map(|v| v * k).collect();
        let mut o = FitOptions::new(kind);
        o.creep = found(EffectKind::Creep);
        let delay = id
            .steps
            .iter()
            .find(|s| s.kind == EffectKind::Delay)
            .and_then(|s| match s.params.get("lag_samples") {
                Some(Param::Num(v)) => Some(*v as usize),
                _ => None,
            })
            .unwrap_or(0);
        o.max_delay_samples = (delay + 2).max(3);
        let f = fit(drive, &disp, table.rate_hz, &o).map_err(input_err)?;
        let mut m = f.model;
        if let Some(fs) = m.fit.as_mut() {
            fs.data = a
                .data
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default();
        }
        let header: String = unrepresented.iter().map(|l| format!("# {l}\n")).collect();
        header + &m.to_toml_string().map_err(input_err)?
    } else {
        let g = GenericFile {
            format: 1,
            model: &id.model,
            output: &id.output,
            inputs: &id.inputs,
            rate_hz: id.rate_hz,
            validation_rmse_initial: id.rmse_initial,
            validation_rmse_final: id.rmse_final,
            effect: id
                .steps
                .iter()
                .map(|s| EffectEntry {
                    kind: &s.effect,
                    description: &s.description,
                    params: &s.params,
                })
                .collect(),
            term: &id.terms,
        };
        format!(
            "# steadytip identify: {} = sum of term.coefficient * term (regressors named as \
             in the effects)\n{}",
            id.output,
            toml::to_string(&g).map_err(|e| CliError::Io(e.to_string()))?
        )
    };
    std::fs::write(out, &text).map_err(|e| CliError::Io(format!("{}: {e}", out.display())))?;
    Ok(unrepresented)
}

fn progress_bar(quiet: bool) -> Option<indicatif::ProgressBar> {
    if quiet {
        return None;
    }
    let pb = indicatif::ProgressBar::new(0);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    Some(pb)
}

/// Synthetic benchmark data: 10 min at 2 kHz, five multisine inputs, hysteresis on the first.
fn bench_table() -> DataTable {
    let rate = 2000.0;
    let n = 600 * 2000;
    let mut cols = vec![];
    let mut names = vec![];
    for k in 0..5 {
        let f0 = 0.2 + 0.37 * k as f64;
        cols.push(
            (0..n)
                .map(|i| {
                    let t = i as f64 / rate;
                    (std::f64::consts::TAU * f0 * t).sin()
                        + 0.5 * (std::f64::consts::TAU * 2.3 * f0 * t + k as f64).sin()
                })
                .collect::<Vec<f64>>(),
        );
        names.push(format!("u{k}"));
    }
    let mut bank = steadytip_models::hysteresis::PlayBank::new(vec![0.3], cols[0][0]);
    let mut state = 12345u64;
    let y: Vec<f64> = (0..n)
        .map(|i| {
            bank.step(cols[0][i]);
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02;
            1.0 + cols
                .iter()
                .enumerate()
                .map(|(k, c)| (k + 1) as f64 * c[i])
                .sum::<f64>()
                + 0.5 * bank.state_v()[0]
                + noise
        })
        .collect();
    names.push("y".into());
    cols.push(y);
    DataTable::new(names, cols, Some(rate)).expect("valid bench table")
}

/// CPU time of this process so far, s (user + system, all threads).
fn process_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant.
    if unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) } != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

impl Execute for IdentifyArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        // Every candidate allocates and frees columns of the record's length (9.6 MB for ten
        // minutes at 2 kHz). glibc serves blocks that large with mmap and returns them at once, so
        // each one is faulted in and zeroed again by the kernel (a quarter of the CPU time of
        // `--bench`); from the heap, freed blocks are reused.
        // SAFETY: mallopt only changes allocator tuning parameters; no memory is touched.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
            libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        }
        let (table, spec, label) = if a.bench {
            let t = bench_table();
            let spec = Spec {
                model: "generic".into(),
                output: "y".into(),
                inputs: (0..5).map(|k| format!("u{k}")).collect(),
                autoregressive: false,
            };
            (t, spec, "bench (synthetic)".to_string())
        } else {
            let path = a.data.as_ref().ok_or_else(|| {
                CliError::Usage("give DATA (a CSV or MCAP file), or --bench".into())
            })?;
            let t = load(&a, path)?;
            let spec = spec_of(&a, &t)?;
            let t = without_excluded(&a, t, &spec)?;
            (t, spec, path.display().to_string())
        };
        let pb = progress_bar(a.quiet || table.rows() < 100_000);
        let t0 = Instant::now();
        let cpu0 = process_cpu_s();
        let mut cb = |step: usize, done: usize, total: usize, what: &str| {
            if let Some(pb) = &pb {
                pb.set_prefix(format!("step {step}"));
                pb.set_length(total as u64);
                pb.set_position(done as u64);
                pb.set_message(what.to_string());
            }
        };
        let id =
            identify::identify(&table, &spec, &Options::default(), &mut cb).map_err(input_err)?;
        let elapsed = t0.elapsed().as_secs_f64();
        let cpu_s = process_cpu_s() - cpu0;
        if let Some(pb) = &pb {
            pb.finish_and_clear();
        }
        if a.bench {
            eprintln!(
            "bench: {} samples x {} inputs ({:.0} s at {} Hz): identify in {elapsed:.2} s wall, {cpu_s:.2} s CPU (wall exceeds CPU only when the machine is shared), {} step(s): {}",
            table.rows(),
            spec.inputs.len(),
            table.rows() as f64 / table.rate_hz,
            table.rate_hz,
            id.steps.len(),
            id.steps.iter().map(|s| s.effect.as_str()).collect::<Vec<_>>().join(", ")
        );
        }
        if let Some(dir) = &a.report {
            report(dir, &id, &label)?;
            eprintln!("wrote {}", dir.join("report.md").display());
        }
        let mut unrepresented = vec![];
        if let Some(out) = &a.out {
            unrepresented = write_model(out, &a, &table, &id)?;
            eprintln!("wrote {}", out.display());
        }
        let mut report = json(&id, elapsed);
        report["not_representable"] = serde_json::json!(unrepresented);
        let mut text = text(&id);
        for l in &unrepresented {
            text.push_str(l);
            text.push('\n');
        }
        Ok(Outcome {
            text,
            report: Some(report),
            ..Outcome::text(String::new())
        })
    }
}
