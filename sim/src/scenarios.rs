//! Scenario presets: the `config/scenarios/*.toml` files, built into the binary so that
//! `steadytip sim --scenario NAME` works from any directory. A preset is a `[sim]` table of
//! the same schema as the run config's `[sim]` section; a path to such a file works too.

use crate::validate::SimError;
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
pub const PRESETS: &[Preset] = &[
    preset!("hold"),
    preset!("ferrous-tool"),
    preset!("pointing"),
    preset!("tracing"),
    preset!("calibration"),
    preset!("clamped"),
    preset!("actuator-id"),
    preset!("replay"),
];

impl Preset {
    /// The first sentence of the file's header comment, without its `Scenario "name":`
    /// prefix.
    pub fn about(&self) -> String {
        let text: Vec<&str> = self
            .toml
            .lines()
            .map_while(|l| l.strip_prefix('#'))
            .map(str::trim)
            .collect();
        let text = text.join(" ");
        let text = text
            .split_once(": ")
            .map_or(text.as_str(), |(_, rest)| rest);
        let end = text.find(". ").map_or(text.len(), |i| i + 1);
        text[..end].to_string()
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
