//! `steadytip sim`: datasets from the simulated instrument, open loop (no pipeline).
//!
//! The config is built in three layers: the scenario's `[sim]` table, then each `--set
//! key=value` (the value is TOML: `0.5`, `true`, `"circle"`, `[1, 2, 3]`), then `--seed`. The
//! resolved config is written beside the recording as `FILE.sim.toml` — the recording itself
//! carries only what the sensors saw and the truth, so tools that read it stay blind to the
//! effects that made it; the sidecar makes the run reproducible
//! (`steadytip sim --scenario FILE.sim.toml`).

use super::{Execute, Outcome};
use crate::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::Value;
use std::path::PathBuf;
use std::time::Instant;
use steadytip_contract::{flags, Payload, PERIOD_NS, RATE_HZ};
use steadytip_record::{LogOptions, LogWriter};
use steadytip_sim::{scenarios, Instrument, SimConfig};

#[derive(clap::Args)]
pub struct SimArgs {
    /// A built-in scenario (listed below) or a scenario file with a `[sim]` table.
    #[arg(long, default_value = "hold")]
    pub scenario: String,
    /// Simulated seconds.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Seed of every random draw (overrides the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override one config value: `--set imu.noise.enabled=false` (dotted path below `sim`,
    /// TOML value). Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Write the recording here (MCAP: channels raw and truth, and command — the drive — when
    /// `drive.enabled`). Refused if it exists.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Print the resolved config as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// What a sim run produced.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SimReport {
    pub samples: u64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub record: Option<String>,
}

/// Apply one `key=value` to the `[sim]` table, creating intermediate tables.
fn set_value(table: &mut toml::Table, assignment: &str) -> Result<(), CliError> {
    let (key, value) = assignment
        .split_once('=')
        .ok_or_else(|| CliError::Usage(format!("--set {assignment}: expected KEY=VALUE")))?;
    let key = key.trim();
    let key = key.strip_prefix("sim.").unwrap_or(key);
    // A bare word that is not TOML (`--set scenario=circle`) is meant as a string.
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut t) => t.remove("v").expect("just parsed"),
        Err(_) => toml::Value::String(value.trim().to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(CliError::Usage(format!(
            "--set {assignment}: bad key `{key}`"
        )));
    }
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| {
            CliError::Usage(format!("--set {assignment}: sim.{p} is not a table"))
        })?;
    }
    t.insert(parts[parts.len() - 1].to_string(), value);
    Ok(())
}

/// The resolved sim config of these arguments, validated.
pub fn resolve(a: &SimArgs) -> Result<SimConfig, CliError> {
    let mut table = scenarios::load(&a.scenario).map_err(|e| CliError::Usage(e.to_string()))?;
    for s in &a.sets {
        set_value(&mut table, s)?;
    }
    if let Some(seed) = a.seed {
        table.insert("seed".into(), toml::Value::Integer(seed as i64));
    }
    let cfg: SimConfig = toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| CliError::Usage(format!("sim: {}", e.message())))?;
    cfg.validate().map_err(|e| CliError::Usage(e.to_string()))?;
    Ok(cfg)
}

impl Execute for SimArgs {
    fn run(self) -> Result<Outcome, CliError> {
        if self.print_config {
            let cfg = resolve(&self)?;
            let text = toml::to_string(&cfg).map_err(|e| CliError::Io(e.to_string()))?;
            return Ok(Outcome::text(format!("[sim]\n{text}")));
        }
        let r = simulate(&self)?;
        let text = match &r.record {
            Some(rec) => format!(
                "{} samples ({:.1} s simulated) in {:.2} s wall -> {rec}\n",
                r.samples, r.sim_s, r.wall_s
            ),
            None => String::new(),
        };
        Ok(Outcome::report(&r, text))
    }
}

pub fn simulate(a: &SimArgs) -> Result<SimReport, CliError> {
    let cfg = resolve(a)?;
    if !(a.duration.is_finite() && a.duration > 0.0 && a.duration <= 86_400.0) {
        return Err(CliError::Usage(format!(
            "--duration {}: must be > 0 and at most a day",
            a.duration
        )));
    }
    let record = a
        .record
        .as_ref()
        .ok_or_else(|| CliError::Usage("--record FILE.mcap is required".into()))?;
    let sidecar = record.with_extension("sim.toml");
    if sidecar.exists() {
        return Err(CliError::Usage(format!(
            "{} exists: refusing to overwrite",
            sidecar.display()
        )));
    }
    let n = (a.duration * RATE_HZ).round() as u64;
    let t0 = Instant::now();
    let mut inst = Instrument::new(&cfg).map_err(|e| CliError::Usage(e.to_string()))?;
    let mut w = LogWriter::create(
        record,
        LogOptions {
            metadata: vec![
                ("clock".into(), "open-loop".into()),
                ("scenario".into(), a.scenario.clone()),
            ],
            ..LogOptions::default()
        },
    )?;
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(n).with_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} samples {elapsed} (eta {eta})")
                .expect("static template"),
        )
    };
    for k in 0..n {
        let t = k * PERIOD_NS;
        let (mut raw, mut truth) = inst.sample(k);
        for h in [&mut raw.header, &mut truth.header] {
            h.t_sample_ns = t;
            if k + 1 == n {
                h.flags |= flags::END_OF_RUN;
            }
        }
        w.write(steadytip_contract::RawSample::CHANNEL, &raw, t)?;
        w.write(steadytip_contract::TruthSample::CHANNEL, &truth, t)?;
        // With `[sim.drive]` on, the sim drives its own piezos: log the drive as the command
        // an identification tool fits against `truth.piezo_ext_m`.
        if let Some(mut cmd) = inst.open_loop_command(k) {
            cmd.header.t_sample_ns = t;
            w.write(steadytip_contract::CommandSample::CHANNEL, &cmd, t)?;
        }
        if k % 2000 == 0 {
            bar.set_position(k);
        }
    }
    w.finish()?;
    bar.finish_and_clear();
    let text = toml::to_string(&cfg).map_err(|e| CliError::Io(e.to_string()))?;
    std::fs::write(
        &sidecar,
        format!(
            "# Resolved config of {} (steadytip sim --scenario {}).\n[sim]\n{text}",
            record.display(),
            a.scenario
        ),
    )
    .map_err(|e| CliError::Io(format!("write {}: {e}", sidecar.display())))?;
    Ok(SimReport {
        samples: n,
        sim_s: n as f64 / RATE_HZ,
        wall_s: t0.elapsed().as_secs_f64(),
        record: Some(record.display().to_string()),
    })
}

/// `--help` text: the scenarios, then every config value with its default and meaning, read
/// from the config's JSON schema (doc comments) so the list cannot fall behind the code.
pub fn help_text() -> String {
    let mut s = String::from("Scenarios (--scenario):\n");
    for p in scenarios::PRESETS {
        s += &format!("  {:<14} {}\n", p.name, p.about());
    }
    s += "\nConfig values (--set KEY=VALUE; the scenario files set some of them). Every effect \
          has an `enabled` switch; the pipeline never reads these:\n";
    let schema = serde_json::to_value(schemars::schema_for!(SimConfig)).unwrap_or(Value::Null);
    let defaults = serde_json::to_value(SimConfig::default()).unwrap_or(Value::Null);
    let mut rows = Vec::new();
    walk(&schema, &schema, &defaults, "", &mut rows);
    let width = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
    for (key, default, about) in rows {
        s += &format!("  {key:<width$}  = {default:<14} {about}\n");
    }
    s
}

/// Resolve a `$ref` into the root's `$defs`.
fn deref<'a>(root: &'a Value, v: &'a Value) -> &'a Value {
    match v.get("$ref").and_then(Value::as_str) {
        Some(r) => r
            .strip_prefix("#/$defs/")
            .and_then(|name| root.get("$defs")?.get(name))
            .unwrap_or(v),
        None => v,
    }
}

fn first_line(v: &Value) -> String {
    v.get("description")
        .and_then(Value::as_str)
        .map(|d| d.split("\n\n").next().unwrap_or(d).replace('\n', " "))
        .unwrap_or_default()
}

fn walk(root: &Value, schema: &Value, default: &Value, path: &str, rows: &mut Vec<Row>) {
    let schema = deref(root, schema);
    match (schema.get("properties"), default) {
        (Some(Value::Object(props)), Value::Object(values)) => {
            for (name, prop) in props {
                let sub = if path.is_empty() {
                    name.clone()
                } else {
                    format!("{path}.{name}")
                };
                let Some(v) = values.get(name) else { continue };
                if let Value::Object(_) = v {
                    walk(root, prop, v, &sub, rows);
                } else {
                    let mut about = first_line(prop);
                    if about.is_empty() {
                        about = first_line(deref(root, prop));
                    }
                    rows.push((sub, v.to_string(), about));
                }
            }
        }
        _ => rows.push((path.to_string(), default.to_string(), first_line(schema))),
    }
}

type Row = (String, String, String);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_creates_nested_tables_and_parses_toml_values() {
        let mut t = toml::Table::new();
        set_value(&mut t, "a.b.c=0.5").unwrap();
        set_value(&mut t, "sim.flag=true").unwrap();
        set_value(&mut t, "word=circle").unwrap();
        assert_eq!(t["a"]["b"]["c"].as_float(), Some(0.5));
        assert_eq!(t["flag"].as_bool(), Some(true));
        assert_eq!(t["word"].as_str(), Some("circle"));
        assert!(set_value(&mut t, "novalue").is_err());
        assert!(set_value(&mut t, "a..b=1").is_err());
        assert!(
            set_value(&mut t, "flag.x=1").is_err(),
            "flag is not a table"
        );
    }

    #[test]
    fn help_lists_every_default_value() {
        let h = help_text();
        let defaults = serde_json::to_value(SimConfig::default()).unwrap();
        fn leaves(p: &str, v: &Value, out: &mut Vec<String>) {
            match v {
                Value::Object(m) => m.iter().for_each(|(k, x)| {
                    leaves(
                        &if p.is_empty() {
                            k.clone()
                        } else {
                            format!("{p}.{k}")
                        },
                        x,
                        out,
                    )
                }),
                _ => out.push(p.to_string()),
            }
        }
        let mut keys = Vec::new();
        leaves("", &defaults, &mut keys);
        for k in keys {
            assert!(
                h.lines()
                    .any(|l| l.trim_start().starts_with(&format!("{k} "))),
                "{k} missing from --help:\n{h}"
            );
        }
        for p in scenarios::PRESETS {
            assert!(h.contains(p.name));
        }
        let schema = serde_json::to_value(schemars::schema_for!(SimConfig)).unwrap();
        let mut rows = Vec::new();
        walk(&schema, &schema, &defaults, "", &mut rows);
        let undocumented: Vec<_> = rows
            .iter()
            .filter(|r| r.2.is_empty())
            .map(|r| &r.0)
            .collect();
        assert!(undocumented.is_empty(), "no doc comment: {undocumented:?}");
    }
}
