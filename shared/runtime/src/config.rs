//! The one config loader: every process reads the same run-config TOML and takes its section.
//! Unknown keys and bad values are refused with the file, the line and the field named.

use crate::RuntimeError;
use serde::de::DeserializeOwned;

/// Read and parse a whole TOML file into `T`.
pub fn load<T: DeserializeOwned>(path: &str) -> Result<T, RuntimeError> {
    let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::Config {
        path: path.to_string(),
        msg: format!("cannot read: {e}"),
    })?;
    parse(path, &text)
}

/// Parse TOML text (named `path` in errors) into `T`.
pub fn parse<T: DeserializeOwned>(path: &str, text: &str) -> Result<T, RuntimeError> {
    toml::from_str(text).map_err(|e| RuntimeError::Config {
        path: path.to_string(),
        msg: e.to_string(),
    })
}

/// Read one table `[section]` of a TOML file into `T`; a missing section is `T::default()`.
pub fn load_section<T: DeserializeOwned + Default>(
    path: &str,
    section: &str,
) -> Result<T, RuntimeError> {
    let text = std::fs::read_to_string(path).map_err(|e| RuntimeError::Config {
        path: path.to_string(),
        msg: format!("cannot read: {e}"),
    })?;
    let table: toml::Table = parse(path, &text)?;
    match table.get(section) {
        None => Ok(T::default()),
        Some(v) => v
            .clone()
            .try_into()
            .map_err(|e: toml::de::Error| RuntimeError::Config {
                path: path.to_string(),
                msg: format!("[{section}]: {}", e.message()),
            }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Default, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct S {
        rate_hz: f64,
    }

    #[test]
    fn sections_unknown_keys_and_missing_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, "[a]\nrate_hz = 3.0\n[b]\nrat_hz = 1.0\n").unwrap();
        let p = p.to_str().unwrap();
        assert_eq!(load_section::<S>(p, "a").unwrap(), S { rate_hz: 3.0 });
        assert_eq!(load_section::<S>(p, "zzz").unwrap(), S::default());
        let e = load_section::<S>(p, "b").unwrap_err().to_string();
        assert!(e.contains("rat_hz") && e.contains("[b]"), "{e}");
        let e = load_section::<S>("/nonexistent/x.toml", "a")
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/x.toml"), "{e}");
    }
}
