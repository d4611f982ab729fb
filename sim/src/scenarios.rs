//! Scenario presets: the `config/scenarios/*.toml` files, built into the binary so that
//! `steadytip sim --scenario NAME` works from any directory. A preset is a `[sim]` table of
//! the same schema as the run config's `[sim]` section; a path to such a file works too.

use crate::config::SimError;
use std::path::Path;

/// One built-in scenario file.
#[derive(Debug, Clone, Copy)]
pub struct Preset {
    pub name: &'static str,
    /// The file's text; its first comment line says what the scenario is for.
    pub toml: &'static str,
}

macro_rules! preset {
    ($name:literal) => {
        Preset {
            name: $name,
            toml: include_str!(concat!("../../config/scenarios/", $name, ".toml")),
        }
    };
}

/// Every built-in scenario, in the order `--help` lists them.
pub const PRESETS: &[Preset] = &[preset!("hold"), preset!("pointing"), preset!("tracing")];

impl Preset {
    /// The first comment line without its `# name:` prefix.
    pub fn about(&self) -> &'static str {
        let line = self
            .toml
            .lines()
            .find_map(|l| l.strip_prefix('#'))
            .unwrap_or("")
            .trim();
        line.split_once(": ")
            .filter(|(n, _)| *n == self.name)
            .map_or(line, |(_, rest)| rest)
    }
}

fn scenario_error(reason: String) -> SimError {
    SimError::InvalidConfig {
        field: "scenario file".into(),
        reason,
        got: String::new(),
    }
}

/// The `[sim]` table of a built-in scenario (by name) or of a scenario file (by path).
pub fn load(name_or_path: &str) -> Result<toml::Table, SimError> {
    let (text, origin) = match PRESETS.iter().find(|p| p.name == name_or_path) {
        Some(p) => (p.toml.to_string(), format!("built-in scenario {}", p.name)),
        None if Path::new(name_or_path).is_file() => (
            std::fs::read_to_string(name_or_path)
                .map_err(|e| scenario_error(format!("{name_or_path}: {e}")))?,
            name_or_path.to_string(),
        ),
        None => {
            return Err(scenario_error(format!(
                "`{name_or_path}` is neither a scenario ({}) nor a file",
                PRESETS
                    .iter()
                    .map(|p| p.name)
                    .collect::<Vec<_>>()
                    .join(", ")
            )))
        }
    };
    let mut doc: toml::Table = text
        .parse()
        .map_err(|e| scenario_error(format!("{origin}: {e}")))?;
    match doc.remove("sim") {
        Some(toml::Value::Table(t)) => Ok(t),
        _ => Err(scenario_error(format!("{origin}: no [sim] table"))),
    }
}
