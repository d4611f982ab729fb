//! The run configuration: one TOML file. Every process reads its own section of the same file
//! (through `steadytip_runtime::config`); the launcher validates the whole file first so that a
//! bad field is refused before anything starts, with the field named.

use crate::faults::{ChaosConfig, FaultSpec};
use crate::LaunchError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use steadytip_contract::RATE_HZ;
use steadytip_models::{ControllerConfig, EstimatorConfig, SensingConfig, TremorConfig};
use steadytip_runtime::ClockMode;
use steadytip_sim::SimConfig;

/// The processes of a pipeline, in start order (the instrument last: it sets the pace).
pub const PROCESSES: [&str; 6] = [
    "logger",
    "sensing",
    "estimation",
    "tremor",
    "actuation",
    "instrument",
];

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// A death ends the run.
    Never,
    /// Restart after an abnormal exit (a signal or a non-zero code).
    #[default]
    OnFailure,
    /// Restart after any exit, except when the launcher itself is stopping the run.
    Always,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProcessPolicy {
    pub restart: Restart,
    /// Restarts allowed in one run; one more death ends the run.
    pub max_restarts: u32,
    /// Delay before the first restart; doubles with each restart of the same process.
    pub backoff_ms: u64,
    pub backoff_max_ms: u64,
    /// A process that ran this long before dying was healthy: its backoff starts again from
    /// `backoff_ms` (a crash loop backs off, an isolated fault restarts at once).
    pub healthy_after_s: f64,
}

impl Default for ProcessPolicy {
    fn default() -> Self {
        ProcessPolicy {
            restart: Restart::OnFailure,
            max_restarts: 5,
            backoff_ms: 10,
            // A restart must come within the publishers' history (2048 samples = 1 s) or the
            // logger loses samples: a 100-kill soak with a 1 s cap lost 3338.
            backoff_max_ms: 200,
            healthy_after_s: 1.0,
        }
    }
}

/// Which process plays the instrument.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum InstrumentKind {
    #[default]
    Sim,
    /// A hardware front end on the wire protocol (`[bridge]`, `steadytip-bridge`).
    Bridge,
    /// A recorded raw stream, open loop (`[replay]`, `steadytip-replay`).
    Replay,
}

impl InstrumentKind {
    /// The binary that plays the instrument.
    pub fn binary(self) -> &'static str {
        match self {
            InstrumentKind::Sim => "steadytip-sim",
            InstrumentKind::Bridge => "steadytip-bridge",
            InstrumentKind::Replay => "steadytip-replay",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Prefix of every service name of this pipeline.
    pub instance: String,
    pub clock: ClockMode,
    /// Length of the run; 0 = until Ctrl-C.
    pub duration_s: f64,
    pub instrument: InstrumentKind,
    /// Sample rate; fixed by the contract (`PERIOD_NS`), stated here so a config says it.
    pub rate_hz: f64,
    /// CPU for the whole control chain (instrument → actuation). Measured here: a chain that
    /// shares one CPU has the lowest latency (ARCHITECTURE.md). None = not pinned.
    pub chain_cpu: Option<usize>,
    /// CPU for the logger and the launcher (keep them off the chain's CPU).
    pub logger_cpu: Option<usize>,
    /// Each chain process yields the CPU right after it publishes, so the next stage (on the
    /// same CPU) runs at once. Only useful with `chain_cpu`.
    pub handoff: bool,
    /// mlockall in every process.
    pub lock_memory: bool,
    /// SCHED_FIFO priority (1–95) of the instrument; each later stage of the chain gets one
    /// more (actuation: +4); the logger stays on the normal scheduler. 0 = the normal
    /// scheduler for all. Opt-in (README "RT setup").
    pub realtime_priority: u8,
    /// The instrument spins this long before each sample deadline instead of sleeping.
    pub timer_spin_us: u64,
    /// How long every process has to come up before the run is refused.
    pub startup_timeout_s: f64,
    /// The run degrades (exit 1) when the instrument publishes a sample this many periods
    /// after its sample time. 200 (100 ms): a VM's occasional 30–50 ms host stall passes, a
    /// run that cannot keep up (seconds behind) does not.
    pub max_behind_periods: u64,
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            instance: "steadytip".into(),
            clock: ClockMode::Realtime,
            duration_s: 0.0,
            instrument: InstrumentKind::Sim,
            rate_hz: RATE_HZ,
            chain_cpu: None,
            logger_cpu: None,
            handoff: false,
            lock_memory: false,
            realtime_priority: 0,
            timer_spin_us: steadytip_runtime::clock::DEFAULT_SPIN_NS / 1000,
            startup_timeout_s: 10.0,
            max_behind_periods: 200,
        }
    }
}

/// The whole run-config file. Unknown keys anywhere are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub run: RunSection,
    pub sim: SimConfig,
    pub sensing: SensingConfig,
    pub estimation: EstimatorConfig,
    pub tremor: TremorConfig,
    pub actuation: ControllerConfig,
    /// The hardware bridge (read only with `run.instrument = "bridge"`).
    pub bridge: steadytip_bridge::BridgeConfig,
    /// The replayed recording (read only with `run.instrument = "replay"`).
    pub replay: steadytip_bridge::ReplayConfig,
    /// Restart policy per process name (see [`PROCESSES`]); missing ones get the default.
    pub processes: BTreeMap<String, ProcessPolicy>,
    /// Faults to inject at given times (`[[faults]]` tables).
    pub faults: Vec<FaultSpec>,
    /// Random faults drawn from a seed.
    pub chaos: ChaosConfig,
}

fn bad(field: &str, reason: String) -> LaunchError {
    LaunchError::Config(format!("{field}: {reason}"))
}

impl RunConfig {
    /// Load and validate a run config; `None` is the built-in default.
    ///
    /// The files a config names (`actuation.hysteresis_file`, `sensing.calibration_file`) are
    /// relative to the config file's folder, as an `include` would be: `steadytip run --config
    /// config/default.toml` from the repository root and a test starting in a crate folder
    /// load the same model. They are made absolute here, because every process reads the copy
    /// of the config the launcher writes into the run folder.
    pub fn load(path: Option<&str>) -> Result<RunConfig, LaunchError> {
        let mut cfg: RunConfig = match path {
            None => RunConfig::default(),
            Some(p) => steadytip_runtime::config::load(p)
                .map_err(|e| LaunchError::Config(e.to_string()))?,
        };
        if let Some(p) = path {
            cfg.resolve_files(std::path::Path::new(p).parent().unwrap_or(".".as_ref()))?;
        }
        cfg.validate().map_err(|e| {
            LaunchError::Config(format!("config {}: {e}", path.unwrap_or("(default)")))
        })?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), LaunchError> {
        let r = &self.run;
        if r.rate_hz != RATE_HZ {
            return Err(bad(
                "run.rate_hz",
                format!(
                    "must be {RATE_HZ} (the contract's PERIOD_NS); got {}",
                    r.rate_hz
                ),
            ));
        }
        for (name, rate) in [
            ("estimation.rate_hz", self.estimation.rate_hz),
            ("tremor.rate_hz", self.tremor.rate_hz),
            ("actuation.rate_hz", self.actuation.rate_hz),
        ] {
            if rate != r.rate_hz {
                return Err(bad(
                    name,
                    format!("must equal run.rate_hz ({}); got {rate}", r.rate_hz),
                ));
            }
        }
        if !(r.duration_s.is_finite() && (0.0..=1e7).contains(&r.duration_s)) {
            return Err(bad(
                "run.duration_s",
                format!(
                    "must be in 0..1e7 s (0 = until Ctrl-C); got {}",
                    r.duration_s
                ),
            ));
        }
        if r.timer_spin_us >= steadytip_contract::PERIOD_NS / 1000 {
            return Err(bad(
                "run.timer_spin_us",
                format!("must be below the period (500 µs); got {}", r.timer_spin_us),
            ));
        }
        if r.realtime_priority > 95 {
            return Err(bad(
                "run.realtime_priority",
                format!(
                    "must be 0 (normal scheduler) or a SCHED_FIFO priority 1..=95 (the chain \
                     takes it to +4); got {}",
                    r.realtime_priority
                ),
            ));
        }
        if !(r.startup_timeout_s.is_finite() && r.startup_timeout_s > 0.0) {
            return Err(bad(
                "run.startup_timeout_s",
                format!("must be > 0; got {}", r.startup_timeout_s),
            ));
        }
        if r.instance.is_empty()
            || r.instance.len() > 64
            || !r
                .instance
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(
                "run.instance",
                format!(
                    "must be 1..64 characters of [A-Za-z0-9_-]; got {:?}",
                    r.instance
                ),
            ));
        }
        for name in self.processes.keys() {
            if !PROCESSES.contains(&name.as_str()) {
                return Err(bad(
                    &format!("processes.{name}"),
                    format!("unknown process; expected one of {}", PROCESSES.join(", ")),
                ));
            }
        }
        for (name, p) in &self.processes {
            if !(p.healthy_after_s.is_finite() && p.healthy_after_s >= 0.0) {
                return Err(bad(
                    &format!("processes.{name}.healthy_after_s"),
                    format!("must be ≥ 0; got {}", p.healthy_after_s),
                ));
            }
            if p.backoff_ms > p.backoff_max_ms {
                return Err(bad(
                    &format!("processes.{name}.backoff_ms"),
                    "must be ≤ backoff_max_ms".into(),
                ));
            }
        }
        crate::faults::validate(&self.faults, &self.chaos, self.run.duration_s)?;
        self.sim
            .validate()
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        self.sensing
            .validate()
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        self.estimation
            .validate()
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        self.tremor
            .validate()
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        self.actuation
            .validate()
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        // The model the actuation process will load: refused here, before anything starts,
        // rather than by that process after the others are up.
        if let Some(f) = &self.actuation.hysteresis_file {
            let field = "actuation.hysteresis_file";
            let text = std::fs::read_to_string(f).map_err(|e| bad(field, format!("{f}: {e}")))?;
            steadytip_models::hysteresis::HysteresisModelFile::from_toml_str(&text)
                .map_err(|e| bad(field, format!("{f}: {e}")))?;
        }
        match r.instrument {
            InstrumentKind::Sim => {}
            InstrumentKind::Bridge => self
                .bridge
                .validate()
                .map_err(|e| LaunchError::Config(e.to_string()))?,
            InstrumentKind::Replay => self
                .replay
                .validate()
                .map_err(|e| LaunchError::Config(e.to_string()))?,
        }
        Ok(())
    }

    /// Makes the relative file names of the config absolute against `dir` (see [`Self::load`]).
    pub fn resolve_files(&mut self, dir: &std::path::Path) -> Result<(), LaunchError> {
        for (field, file) in [
            (
                "actuation.hysteresis_file",
                &mut self.actuation.hysteresis_file,
            ),
            (
                "sensing.calibration_file",
                &mut self.sensing.calibration_file,
            ),
        ] {
            let Some(f) = file.as_mut() else { continue };
            let joined = dir.join(&*f);
            let abs = std::path::absolute(&joined)
                .map_err(|e| bad(field, format!("{}: {e}", joined.display())))?;
            *f = abs.display().to_string();
        }
        Ok(())
    }

    pub fn policy(&self, process: &str) -> ProcessPolicy {
        self.processes.get(process).cloned().unwrap_or_default()
    }

    /// Samples the instrument produces (0 = unbounded).
    pub fn samples(&self) -> u64 {
        (self.run.duration_s * self.run.rate_hz).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RunConfig, LaunchError> {
        let c: RunConfig = steadytip_runtime::config::parse("t.toml", text)
            .map_err(|e| LaunchError::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    #[test]
    fn the_default_config_file_is_valid_and_complete() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml");
        let c = RunConfig::load(Some(path)).unwrap();
        assert_eq!(c.run.instance, "steadytip");
        assert_eq!(c.run.instrument, InstrumentKind::Sim);
        // The default run drives the stacks through the inverse of the simulated stack's
        // model, found beside the config whatever the working directory (tests run in the
        // crate's folder, the README's commands in the repository root).
        let f = c
            .actuation
            .hysteresis_file
            .as_deref()
            .expect("a hysteresis model");
        assert!(std::path::Path::new(f).is_absolute(), "{f}");
        let text = std::fs::read_to_string(f).unwrap();
        steadytip_models::hysteresis::HysteresisModelFile::from_toml_str(&text).unwrap();
    }

    #[test]
    fn relative_files_resolve_against_the_config_folder() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("cfg/models")).unwrap();
        let model = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/sim-actuator.toml"
        );
        std::fs::copy(model, dir.path().join("cfg/models/stack.toml")).unwrap();
        let path = dir.path().join("cfg/run.toml");
        let load = |text: &str| {
            std::fs::write(&path, text).unwrap();
            RunConfig::load(Some(path.to_str().unwrap()))
        };
        let c = load("[actuation]\nhysteresis_file = \"models/stack.toml\"\n").unwrap();
        assert_eq!(
            c.actuation.hysteresis_file.as_deref(),
            Some(dir.path().join("cfg/models/stack.toml").to_str().unwrap())
        );
        // An absolute name is kept as it is.
        let abs = std::path::absolute(model).unwrap().display().to_string();
        let c = load(&format!("[actuation]\nhysteresis_file = {abs:?}\n")).unwrap();
        assert_eq!(c.actuation.hysteresis_file.as_deref(), Some(abs.as_str()));
        // A missing or invalid model is refused at load, the field and file named.
        let e = load("[actuation]\nhysteresis_file = \"nothing.toml\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("actuation.hysteresis_file") && e.contains("nothing.toml"),
            "{e}"
        );
        std::fs::write(dir.path().join("cfg/bad.toml"), "format = 1\n").unwrap();
        let e = load("[actuation]\nhysteresis_file = \"bad.toml\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("actuation.hysteresis_file"), "{e}");
        // A config with no file names nothing.
        assert!(parse("").unwrap().actuation.hysteresis_file.is_none());
    }

    #[test]
    fn bad_fields_are_named() {
        let e = parse("[run]\nrate_hz = 5000.0\n").unwrap_err().to_string();
        assert!(e.contains("run.rate_hz"), "{e}");
        let e = parse("[run]\nclok = \"lockstep\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("clok"), "{e}");
        let e = parse("[processes.sensin]\nrestart = \"never\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("processes.sensin"), "{e}");
        let e = parse("[processes.sensing]\nrestart = \"sometimes\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sometimes"), "{e}");
        let e = parse("[run]\nduration_s = -1.0\n").unwrap_err().to_string();
        assert!(e.contains("run.duration_s"), "{e}");
        let e = parse("[run]\ninstance = \"a/b\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("run.instance"), "{e}");
        let e = parse("[estimation]\nrate_hz = 1000.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("estimation.rate_hz"), "{e}");
        assert!(parse("").is_ok());
    }
}
