//! The model files a pipeline config names — `sensing.calibration_file` and
//! `actuation.hysteresis_file` — read and checked in one place. Stages do no I/O: every shell
//! (a stage's process, the in-process runner, a bench, the launcher's check before start) loads
//! them here and hands the parsed models to the stage constructors. An error names the field
//! and the file.

use crate::calibration::Calibration;
use crate::hysteresis::HysteresisModelFile;
use crate::{ControllerConfig, ModelError, PipelineConfig, SensingConfig};

fn read(field: &str, f: &str) -> Result<String, ModelError> {
    std::fs::read_to_string(f).map_err(|e| ModelError::invalid(field, format!("{f}: {e}")))
}

/// The parsed `sensing.calibration_file` (`None` when the config names none).
pub fn calibration(cfg: &SensingConfig) -> Result<Option<Calibration>, ModelError> {
    let Some(f) = &cfg.calibration_file else {
        return Ok(None);
    };
    let field = "sensing.calibration_file";
    Calibration::from_toml(f, &read(field, f)?)
        .map(Some)
        .map_err(|e| ModelError::invalid(field, e.to_string()))
}

/// The parsed `actuation.hysteresis_file` (`None` when the config names none).
pub fn hysteresis(cfg: &ControllerConfig) -> Result<Option<HysteresisModelFile>, ModelError> {
    let Some(f) = &cfg.hysteresis_file else {
        return Ok(None);
    };
    let field = "actuation.hysteresis_file";
    HysteresisModelFile::from_toml_str(&read(field, f)?)
        .map(Some)
        .map_err(|e| ModelError::invalid(field, format!("{f}: {e}")))
}

/// Every model file of a pipeline config, parsed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ModelFiles {
    pub calibration: Option<Calibration>,
    pub hysteresis: Option<HysteresisModelFile>,
}

impl ModelFiles {
    pub fn load(cfg: &PipelineConfig) -> Result<Self, ModelError> {
        Ok(Self {
            calibration: calibration(&cfg.sensing)?,
            hysteresis: hysteresis(&cfg.actuation)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Sensing;

    #[test]
    fn a_missing_or_bad_file_is_named_with_its_field_and_a_stage_never_reads_one() {
        assert_eq!(
            ModelFiles::load(&PipelineConfig::default()).unwrap(),
            ModelFiles::default()
        );
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.toml").display().to_string();
        let mut cfg = PipelineConfig::default();
        cfg.sensing.calibration_file = Some(missing.clone());
        let e = ModelFiles::load(&cfg).unwrap_err().to_string();
        assert!(
            e.contains("sensing.calibration_file") && e.contains(&missing),
            "{e}"
        );
        let e = Sensing::new(&cfg.sensing).unwrap_err().to_string();
        assert!(e.contains("loaded by the caller"), "{e}");

        let bad = dir.path().join("bad.toml");
        std::fs::write(&bad, "kind = \"nothing\"\n").unwrap();
        let mut cfg = PipelineConfig::default();
        cfg.actuation.hysteresis_file = Some(bad.display().to_string());
        let e = ModelFiles::load(&cfg).unwrap_err().to_string();
        assert!(
            e.contains("actuation.hysteresis_file") && e.contains("bad.toml"),
            "{e}"
        );
    }
}
