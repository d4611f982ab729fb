//! Arguments every service binary takes; the launcher passes them.

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

/// `realtime`: the instrument runs on the wall clock at 2 kHz; a late command acts late.
/// `lockstep`: the instrument waits for command k before producing sample k+1 — as fast as
/// the machine allows and deterministic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClockMode {
    #[default]
    Realtime,
    Lockstep,
}

impl ClockMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ClockMode::Realtime => "realtime",
            ClockMode::Lockstep => "lockstep",
        }
    }
}

#[derive(Debug, Clone, Args)]
pub struct ServiceArgs {
    /// Prefix of every service name, so several pipelines can run side by side.
    #[arg(long, default_value = "steadytip")]
    pub instance: String,
    /// Run configuration (TOML); this process reads its own section. Defaults apply without it.
    #[arg(long)]
    pub config: Option<String>,
    /// Clock mode of the run (sets QoS: lockstep applies back-pressure instead of dropping).
    #[arg(long, value_enum, default_value_t = ClockMode::Realtime)]
    pub clock: ClockMode,
    /// Pin this process to one CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// mlockall(MCL_CURRENT|MCL_FUTURE) at start.
    #[arg(long)]
    pub lock_memory: bool,
    /// Yield the CPU after each publish (for a chain that shares one CPU).
    #[arg(long)]
    pub handoff: bool,
    /// SCHED_FIFO at this priority (1–99); 0 = the normal scheduler. Where not permitted the
    /// process warns and runs on.
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
    /// The run's owner table (written by the launcher): samples from any other publisher of
    /// a channel are dropped and counted. Without it every publisher is taken.
    #[arg(long)]
    pub owners: Option<std::path::PathBuf>,
}

/// The arguments the launcher gives every instrument (simulator, replay, bridge), flattened
/// into each one's command line next to [`ServiceArgs`].
#[derive(Debug, Clone, Args)]
pub struct InstrumentArgs {
    /// Number of samples to produce, then exit 0 (0 = until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub samples: u64,
    /// CLOCK_MONOTONIC time of sample 0 (ns). A restarted instrument given the same epoch
    /// resumes at the sample now due instead of starting over. Default: now. An instrument
    /// that a device paces (the bridge) ignores it.
    #[arg(long)]
    pub epoch_ns: Option<u64>,
    /// Spin this long before each deadline instead of sleeping (the kernel wakes late).
    /// Ignored where a device paces the run.
    #[arg(long, default_value_t = crate::clock::DEFAULT_SPIN_NS / 1000)]
    pub spin_us: u64,
}

impl InstrumentArgs {
    /// How many samples to produce: `samples`, or no limit for 0.
    pub fn budget(&self) -> u64 {
        if self.samples == 0 {
            u64::MAX
        } else {
            self.samples
        }
    }
}

impl ServiceArgs {
    /// Load this process's config section (defaults when no config file was given).
    pub fn section<T: serde::de::DeserializeOwned + Default>(
        &self,
        section: &str,
    ) -> Result<T, crate::RuntimeError> {
        match &self.config {
            None => Ok(T::default()),
            Some(p) => crate::config::load_section(p, section),
        }
    }
}
