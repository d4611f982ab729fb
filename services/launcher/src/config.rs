//! The run configuration: one TOML file. Every process reads its own section of the same file
//! (through `steadytip_runtime::config`); the launcher validates the whole file first so that a
//! bad field is refused before anything starts, with the field named.

use crate::faults::{ChaosConfig, FaultSpec};
use crate::LaunchError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use steadytip_contract::{PERIOD_NS, PROCESSES, RATE_HZ};
use steadytip_models::{ControllerConfig, EstimatorConfig, SensingConfig, TremorConfig};
use steadytip_runtime::ClockMode;
use steadytip_sim::SimConfig;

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
    /// The first death after a healthy life restarts at once; each further restart (a crash
    /// loop: the process died before `healthy_after_s`) waits this long, doubling.
    pub backoff_ms: u64,
    pub backoff_max_ms: u64,
    /// A process that ran this long before dying was healthy: its backoff starts again (a
    /// crash loop backs off, an isolated fault restarts at once).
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
    /// shares one CPU has the lowest latency (docs/architecture.md). None = not pinned.
    pub chain_cpu: Option<usize>,
    /// CPU for the logger and the launcher (keep them off the chain's CPU).
    pub logger_cpu: Option<usize>,
    /// Each chain process yields the CPU right after it publishes, so the next stage (on the
    /// same CPU) runs at once. Only useful with `chain_cpu`.
    pub handoff: bool,
    /// mlockall in every process.
    pub lock_memory: bool,
    /// SCHED_FIFO priority (1–95) of the instrument; each later stage of the chain gets one
    /// more (actuation: +4); the logger one less (none at 1: it stays below the chain). 0 = the
    /// normal scheduler for all. On by default: without it one busy process on the chain's CPU
    /// makes the chain fall behind real time (README "RT setup"); where it is not permitted
    /// the launcher says so once and the run goes on, on the normal scheduler.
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
            realtime_priority: 10,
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

/// `config/default.toml`, built in: the configuration `steadytip run` uses without `--config`.
pub const SHIPPED_CONFIG: &str = include_str!("../../../config/default.toml");

/// The model files `config/default.toml` names, built in: (file name, text).
pub const SHIPPED_MODELS: [(&str, &str); 2] = [
    (
        "sim-calibration.toml",
        include_str!("../../../config/sim-calibration.toml"),
    ),
    (
        "sim-actuator.toml",
        include_str!("../../../config/sim-actuator.toml"),
    ),
];

/// Where the chain and the logger go on a machine whose usable CPUs are `cpus` (increasing):
/// the chain alone on the last, the logger and the launcher on the first (docs/architecture.md:
/// a chain that shares one CPU, with nothing else on it, has the lowest latency). With one
/// CPU there is nothing to separate.
pub fn placement(cpus: &[usize]) -> (Option<usize>, Option<usize>) {
    match (cpus.first(), cpus.last()) {
        (Some(&first), Some(&last)) if first != last => (Some(last), Some(first)),
        _ => (None, None),
    }
}

/// A folder only this user can use (0700, owned by this uid, not a link), holding the built-in
/// model files; a folder of that name owned by anyone else, or open to others, is refused
/// rather than trusted. `$XDG_RUNTIME_DIR/steadytip` where the session has one, else
/// `<temp>/steadytip-<uid>`.
pub fn shipped_models_dir() -> Result<std::path::PathBuf, LaunchError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    // SAFETY: getuid has no arguments and cannot fail.
    let uid = unsafe { libc::getuid() };
    let dir = match std::env::var_os("XDG_RUNTIME_DIR").filter(|d| !d.is_empty()) {
        Some(d) => std::path::Path::new(&d).join("steadytip"),
        None => std::env::temp_dir().join(format!("steadytip-{uid}")),
    };
    let io = |what: &str, e: std::io::Error| {
        LaunchError::Io(format!(
            "built-in model files: {what} {}: {e}",
            dir.display()
        ))
    };
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io("create", e)),
    }
    let meta = std::fs::symlink_metadata(&dir).map_err(|e| io("inspect", e))?;
    if !meta.is_dir() || meta.uid() != uid || meta.permissions().mode() & 0o077 != 0 {
        return Err(LaunchError::Io(format!(
            "built-in model files: {} is not a private folder of this user's (it must be a \
             folder owned by uid {uid} with mode 0700): remove it, or run with --config",
            dir.display()
        )));
    }
    for (name, text) in SHIPPED_MODELS {
        let path = dir.join(name);
        if std::fs::read_to_string(&path).is_ok_and(|t| t == text) {
            continue;
        }
        // Written whole and renamed into place: a run starting beside this one reads either
        // the old file or the new one, never half of it.
        let tmp = dir.join(format!(".{name}.{}", std::process::id()));
        std::fs::write(&tmp, text).map_err(|e| io(&format!("write {name} in"), e))?;
        std::fs::rename(&tmp, &path).map_err(|e| io(&format!("write {name} in"), e))?;
    }
    Ok(dir)
}

fn bad(field: &str, reason: String) -> LaunchError {
    LaunchError::Config(format!("{field}: {reason}"))
}

impl RunConfig {
    /// The control path's sections.
    pub fn pipeline(&self) -> steadytip_models::PipelineConfig {
        steadytip_models::PipelineConfig {
            sensing: self.sensing.clone(),
            estimation: self.estimation.clone(),
            tremor: self.tremor.clone(),
            actuation: self.actuation.clone(),
        }
    }

    /// The limits this run's log is judged against.
    pub fn limits(&self) -> steadytip_evaluate::Limits {
        steadytip_evaluate::Limits {
            clock: self.run.clock,
            max_v: self.actuation.manipulator.volts_per_stroke,
            max_slew_m_per_s: self.actuation.max_slew_m_per_s,
            max_behind_s: self.run.max_behind_periods as f64 * PERIOD_NS as f64 * 1e-9,
        }
    }

    /// Load and validate a run config; `None` is the built-in default: the shipped
    /// `config/default.toml` ([`RunConfig::shipped`]), placed on this machine's CPUs.
    ///
    /// The files a config names (`actuation.hysteresis_file`, `sensing.calibration_file`) are
    /// relative to the config file's folder, as an `include` would be: `steadytip run --config
    /// config/default.toml` from the repository root and a test starting in a crate folder
    /// load the same model. They are made absolute here, because every process reads the copy
    /// of the config the launcher writes into the run folder.
    pub fn load(path: Option<&str>) -> Result<RunConfig, LaunchError> {
        let Some(p) = path else {
            let cfg = RunConfig::shipped(&steadytip_runtime::rt::allowed_cpus())?;
            cfg.validate()
                .map_err(|e| LaunchError::Config(format!("config (default): {e}")))?;
            return Ok(cfg);
        };
        let mut cfg: RunConfig =
            steadytip_runtime::config::load(p).map_err(|e| LaunchError::Config(e.to_string()))?;
        cfg.resolve_files(std::path::Path::new(p).parent().unwrap_or(".".as_ref()))?;
        cfg.validate()
            .map_err(|e| LaunchError::Config(format!("config {p}: {e}")))?;
        Ok(cfg)
    }

    /// The shipped default, for a machine whose usable CPUs are `cpus`: the text of
    /// `config/default.toml` built in, its model files written to a private folder of this
    /// user's ([`shipped_models_dir`]) so the processes can read them, and the placement the
    /// file states for the 2-CPU machines (chain on CPU 1, logger and launcher on CPU 0) made
    /// from the CPUs there are: the chain on the last, the logger and launcher on the first,
    /// nothing pinned with one CPU. So a run without `--config` is the shipped run, not a
    /// weaker one (unpinned, no models, the normal scheduler).
    pub fn shipped(cpus: &[usize]) -> Result<RunConfig, LaunchError> {
        let mut cfg: RunConfig =
            steadytip_runtime::config::parse("config/default.toml (built in)", SHIPPED_CONFIG)
                .map_err(|e| LaunchError::Config(e.to_string()))?;
        let dir = shipped_models_dir()?;
        cfg.resolve_files(&dir)?;
        let (chain, logger) = placement(cpus);
        cfg.run.chain_cpu = chain;
        cfg.run.logger_cpu = logger;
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
        // The model files the stage processes will load: refused here, before anything
        // starts, rather than by a process after the others are up.
        steadytip_models::ModelFiles::load(&self.pipeline())
            .map_err(|e| LaunchError::Config(e.to_string()))?;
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
    fn the_built_in_default_is_the_shipped_config_file() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/default.toml");
        let mut file = RunConfig::load(Some(path)).unwrap();
        // The file's placement is the one for the 2-CPU machines it was measured on.
        let mut built_in = RunConfig::shipped(&[0, 1]).unwrap();
        built_in.validate().unwrap();
        // Modulo where the model files are: the same files, byte for byte.
        for (a, b) in [
            (
                &mut built_in.actuation.hysteresis_file,
                &mut file.actuation.hysteresis_file,
            ),
            (
                &mut built_in.sensing.calibration_file,
                &mut file.sensing.calibration_file,
            ),
        ] {
            let (a, b) = (a.take().unwrap(), b.take().unwrap());
            assert_ne!(a, b, "the built-in model is not read from the repository");
            assert_eq!(
                std::fs::read(&a).unwrap(),
                std::fs::read(&b).unwrap(),
                "{a} vs {b}"
            );
        }
        assert_eq!(built_in, file);
        // The shipped default is on SCHED_FIFO, and so is the serde default of a config file
        // that does not say.
        assert_eq!(file.run.realtime_priority, 10);
        assert_eq!(RunSection::default().realtime_priority, 10);
        // `load(None)` is that, placed on this machine's CPUs.
        let here = RunConfig::load(None).unwrap();
        let (chain, logger) = placement(&steadytip_runtime::rt::allowed_cpus());
        assert_eq!((here.run.chain_cpu, here.run.logger_cpu), (chain, logger));
        let dir = shipped_models_dir().unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700, "{}", dir.display());
    }

    #[test]
    fn the_chain_gets_the_last_cpu_and_the_logger_the_first() {
        assert_eq!(placement(&[0, 1]), (Some(1), Some(0)));
        assert_eq!(placement(&[2, 3, 5]), (Some(5), Some(2)));
        // One CPU (or an empty mask, which sched_getaffinity never gives): nothing pinned.
        assert_eq!(placement(&[3]), (None, None));
        assert_eq!(placement(&[]), (None, None));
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
