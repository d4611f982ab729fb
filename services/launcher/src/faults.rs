//! Fault injection written in the run config: `[[faults]]` at given times and a `[chaos]`
//! schedule drawn from a seed, both executed by the supervisor (it is every process's parent).
//! What each fault did is read back from the log by `steadytip_evaluate::faults`.

use crate::LaunchError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use steadytip_contract::PROCESSES;
pub use steadytip_evaluate::faults::{CorruptMode, FaultAction};

/// The processes whose output can be corrupted: those upstream of actuation. Actuation's
/// `command` is the last line of defence itself, and the logger publishes no samples.
pub const CORRUPTIBLE: [&str; 4] = ["instrument", "sensing", "estimation", "tremor"];

/// One scheduled fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// Seconds after the pipeline is up.
    pub at_s: f64,
    /// One of the processes (see `PROCESSES`).
    pub process: String,
    pub action: FaultAction,
    /// Length of a stop or a corruption, s (ignored for kill).
    #[serde(default)]
    pub for_s: f64,
    /// How a corrupt fault corrupts: nan | out_of_range | seq_jump | time_backwards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<CorruptMode>,
}

/// Random faults: `kills`, `stops` (of 2 ms up to `stop_max_s`) and `corrupts` (of 2 ms up to
/// `corrupt_max_s`, a mode drawn from the four), uniformly in time over `start_s..end_s`, each
/// on a process drawn from `processes` (corruptions: from those of them in [`CORRUPTIBLE`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChaosConfig {
    pub kills: u32,
    pub stops: u32,
    pub seed: u64,
    pub start_s: f64,
    /// 0 = one second before the end of the run.
    pub end_s: f64,
    /// Empty = every process.
    pub processes: Vec<String>,
    pub stop_max_s: f64,
    pub corrupts: u32,
    pub corrupt_max_s: f64,
}

impl Default for ChaosConfig {
    fn default() -> Self {
        ChaosConfig {
            kills: 0,
            stops: 0,
            seed: 1,
            start_s: 1.0,
            end_s: 0.0,
            processes: Vec::new(),
            stop_max_s: 0.05,
            corrupts: 0,
            corrupt_max_s: 0.05,
        }
    }
}

impl ChaosConfig {
    fn count(&self) -> u64 {
        u64::from(self.kills) + u64::from(self.stops) + u64::from(self.corrupts)
    }

    fn processes(&self) -> Vec<String> {
        if self.processes.is_empty() {
            PROCESSES.iter().map(|p| p.to_string()).collect()
        } else {
            self.processes.clone()
        }
    }

    /// The chaos processes whose output can be corrupted.
    fn corruptible(&self) -> Vec<String> {
        self.processes()
            .into_iter()
            .filter(|p| CORRUPTIBLE.contains(&p.as_str()))
            .collect()
    }
}

/// Shortest random stop, s.
const MIN_CHAOS_STOP_S: f64 = 0.002;
/// Most random faults one run may draw (the schedule is held in memory).
const MAX_CHAOS_FAULTS: u64 = 1_000_000;

fn bad(field: &str, reason: String) -> LaunchError {
    LaunchError::Config(format!("{field}: {reason}"))
}

fn check_process(field: &str, p: &str) -> Result<(), LaunchError> {
    if PROCESSES.contains(&p) {
        Ok(())
    } else {
        Err(bad(
            field,
            format!(
                "unknown process {p:?}; expected one of {}",
                PROCESSES.join(", ")
            ),
        ))
    }
}

/// Validate the explicit faults and the chaos section against a run of `duration_s`
/// (0 = unbounded).
pub fn validate(
    faults: &[FaultSpec],
    chaos: &ChaosConfig,
    duration_s: f64,
) -> Result<(), LaunchError> {
    for (i, f) in faults.iter().enumerate() {
        let field = format!("faults[{i}]");
        check_process(&format!("{field}.process"), &f.process)?;
        if !(f.at_s.is_finite() && f.at_s >= 0.0) {
            return Err(bad(
                &format!("{field}.at_s"),
                format!("must be ≥ 0; got {}", f.at_s),
            ));
        }
        if !(f.for_s.is_finite() && (0.0..=60.0).contains(&f.for_s)) {
            return Err(bad(
                &format!("{field}.for_s"),
                format!("must be in 0..=60 s; got {}", f.for_s),
            ));
        }
        if f.action != FaultAction::Kill && f.for_s <= 0.0 {
            return Err(bad(
                &format!("{field}.for_s"),
                "a stop or a corruption needs a length > 0".into(),
            ));
        }
        match (f.action, f.mode) {
            (FaultAction::Corrupt, None) => {
                return Err(bad(
                    &format!("{field}.mode"),
                    "a corrupt fault needs mode = \"nan\" | \"out_of_range\" | \"seq_jump\" | \
                     \"time_backwards\""
                        .into(),
                ))
            }
            (FaultAction::Corrupt, Some(_)) if !CORRUPTIBLE.contains(&f.process.as_str()) => {
                return Err(bad(
                    &format!("{field}.process"),
                    format!(
                        "{:?} cannot be corrupted; expected one of {} (actuation is the \
                         last line of defence, the logger publishes no samples)",
                        f.process,
                        CORRUPTIBLE.join(", ")
                    ),
                ))
            }
            (FaultAction::Kill | FaultAction::Stop, Some(_)) => {
                return Err(bad(
                    &format!("{field}.mode"),
                    "only a corrupt fault has a mode".into(),
                ))
            }
            _ => {}
        }
    }
    let count = chaos.count();
    if count > MAX_CHAOS_FAULTS {
        return Err(bad(
            "chaos.kills",
            format!("kills + stops + corrupts must be at most {MAX_CHAOS_FAULTS}; got {count}"),
        ));
    }
    if count > 0 {
        for (i, p) in chaos.processes.iter().enumerate() {
            check_process(&format!("chaos.processes[{i}]"), p)?;
        }
        let end = chaos_end_s(chaos, duration_s);
        if duration_s == 0.0 && chaos.end_s == 0.0 {
            return Err(bad(
                "chaos.end_s",
                "needed when the run has no duration".into(),
            ));
        }
        if !(chaos.start_s.is_finite()
            && chaos.start_s >= 0.0
            && end.is_finite()
            && end > chaos.start_s)
        {
            return Err(bad(
                "chaos.start_s",
                format!(
                    "must be ≥ 0 and before the end of the chaos window ({end} s); got {}",
                    chaos.start_s
                ),
            ));
        }
        longest_fault("chaos.stop_max_s", "stops", chaos.stop_max_s)?;
        if chaos.corrupts > 0 {
            longest_fault("chaos.corrupt_max_s", "corruptions", chaos.corrupt_max_s)?;
            if chaos.corruptible().is_empty() {
                return Err(bad(
                    "chaos.corrupts",
                    format!(
                        "none of chaos.processes can be corrupted; corruptible: {}",
                        CORRUPTIBLE.join(", ")
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The longest random stop or corruption: drawn from `MIN_CHAOS_STOP_S..=max_s`.
fn longest_fault(field: &str, what: &str, max_s: f64) -> Result<(), LaunchError> {
    if max_s.is_finite() && (MIN_CHAOS_STOP_S..=60.0).contains(&max_s) {
        Ok(())
    } else {
        Err(bad(
            field,
            format!(
                "must be in [{MIN_CHAOS_STOP_S}, 60] s ({what} last at least 2 ms); got {max_s}"
            ),
        ))
    }
}

fn chaos_end_s(chaos: &ChaosConfig, duration_s: f64) -> f64 {
    if chaos.end_s > 0.0 {
        chaos.end_s
    } else {
        duration_s - 1.0
    }
}

/// Every fault of the run, explicit and random, in time order. Deterministic for a seed.
pub fn schedule(faults: &[FaultSpec], chaos: &ChaosConfig, duration_s: f64) -> Vec<FaultSpec> {
    let mut all = faults.to_vec();
    if chaos.count() > 0 {
        let mut rng = ChaCha8Rng::seed_from_u64(chaos.seed);
        let procs = chaos.processes();
        let end = chaos_end_s(chaos, duration_s);
        for i in 0..u64::from(chaos.kills) + u64::from(chaos.stops) {
            let at_s = rng.random_range(chaos.start_s..end);
            let process = procs[rng.random_range(0..procs.len())].clone();
            let stop = i >= u64::from(chaos.kills);
            all.push(FaultSpec {
                at_s,
                process,
                action: if stop {
                    FaultAction::Stop
                } else {
                    FaultAction::Kill
                },
                for_s: if stop {
                    rng.random_range(MIN_CHAOS_STOP_S..=chaos.stop_max_s)
                } else {
                    0.0
                },
                mode: None,
            });
        }
        // Drawn after the kills and stops, so adding corruptions leaves a seed's kill and stop
        // schedule as it was.
        let targets = chaos.corruptible();
        for _ in 0..chaos.corrupts {
            let at_s = rng.random_range(chaos.start_s..end);
            let process = targets[rng.random_range(0..targets.len())].clone();
            all.push(FaultSpec {
                at_s,
                process,
                action: FaultAction::Corrupt,
                for_s: rng.random_range(MIN_CHAOS_STOP_S..=chaos.corrupt_max_s),
                mode: Some(CorruptMode::ALL[rng.random_range(0..CorruptMode::ALL.len())]),
            });
        }
    }
    all.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    all
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chaos_is_deterministic_sorted_and_inside_its_window() {
        let c = ChaosConfig {
            kills: 40,
            stops: 10,
            seed: 7,
            ..ChaosConfig::default()
        };
        let a = schedule(&[], &c, 20.0);
        assert_eq!(a, schedule(&[], &c, 20.0));
        assert_ne!(
            a,
            schedule(
                &[],
                &ChaosConfig {
                    seed: 8,
                    ..c.clone()
                },
                20.0
            )
        );
        assert_eq!(a.len(), 50);
        assert!(a.windows(2).all(|w| w[0].at_s <= w[1].at_s));
        assert!(a.iter().all(|f| f.at_s >= 1.0 && f.at_s < 19.0));
        assert_eq!(
            a.iter().filter(|f| f.action == FaultAction::Stop).count(),
            10
        );
        assert!(a
            .iter()
            .filter(|f| f.action == FaultAction::Stop)
            .all(|f| f.for_s > 0.0 && f.for_s <= 0.05));
        // Corruptions: only corruptible targets, every one with a mode; the kills and stops of
        // the seed unchanged.
        let cc = ChaosConfig {
            corrupts: 200,
            processes: vec!["actuation".into(), "sensing".into(), "tremor".into()],
            ..c.clone()
        };
        let b = schedule(&[], &cc, 20.0);
        let corrupt: Vec<_> = b
            .iter()
            .filter(|f| f.action == FaultAction::Corrupt)
            .collect();
        assert_eq!(corrupt.len(), 200);
        assert!(corrupt
            .iter()
            .all(|f| (f.process == "sensing" || f.process == "tremor")
                && f.mode.is_some()
                && f.for_s >= MIN_CHAOS_STOP_S
                && f.for_s <= 0.05
                && f.at_s >= 1.0
                && f.at_s < 19.0));
        for m in CorruptMode::ALL {
            assert!(
                corrupt.iter().any(|f| f.mode == Some(m)),
                "{m:?} never drawn"
            );
        }
        let kills_and_stops: Vec<FaultSpec> = b
            .iter()
            .filter(|f| f.action != FaultAction::Corrupt)
            .cloned()
            .collect();
        let no_corrupts = ChaosConfig {
            corrupts: 0,
            ..cc.clone()
        };
        assert_eq!(kills_and_stops, schedule(&[], &no_corrupts, 20.0));
        assert!(validate(&[], &cc, 20.0).is_ok());
        let e = validate(
            &[],
            &ChaosConfig {
                processes: vec!["actuation".into(), "logger".into()],
                ..cc.clone()
            },
            20.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("chaos.corrupts"), "{e}");
        let e = validate(
            &[],
            &ChaosConfig {
                corrupt_max_s: 0.0,
                ..cc
            },
            20.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("chaos.corrupt_max_s"), "{e}");
    }

    #[test]
    fn bad_faults_are_named() {
        let f = |p: &str, at: f64, a: FaultAction, d: f64| FaultSpec {
            at_s: at,
            process: p.into(),
            action: a,
            for_s: d,
            mode: None,
        };
        let c = ChaosConfig::default();
        let e = validate(&[f("sensin", 1.0, FaultAction::Kill, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].process"), "{e}");
        let e = validate(&[f("sensing", -1.0, FaultAction::Kill, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].at_s"), "{e}");
        let e = validate(&[f("sensing", 1.0, FaultAction::Stop, 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].for_s"), "{e}");
        let c = ChaosConfig {
            kills: 3,
            ..ChaosConfig::default()
        };
        let e = validate(&[], &c, 0.0).unwrap_err();
        assert!(e.to_string().contains("chaos.end_s"), "{e}");
        let e = validate(&[], &c, 1.5).unwrap_err();
        assert!(e.to_string().contains("chaos.start_s"), "{e}");
        assert!(validate(&[], &c, 10.0).is_ok());
        let c = ChaosConfig::default();
        let corrupt = |p: &str, mode: Option<CorruptMode>, d: f64| FaultSpec {
            mode,
            ..f(p, 1.0, FaultAction::Corrupt, d)
        };
        let e = validate(&[corrupt("sensing", None, 0.5)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].mode"), "{e}");
        let e = validate(
            &[corrupt("actuation", Some(CorruptMode::Nan), 0.5)],
            &c,
            10.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("faults[0].process"), "{e}");
        let e = validate(&[corrupt("sensing", Some(CorruptMode::Nan), 0.0)], &c, 10.0).unwrap_err();
        assert!(e.to_string().contains("faults[0].for_s"), "{e}");
        let e = validate(
            &[FaultSpec {
                mode: Some(CorruptMode::Nan),
                ..f("sensing", 1.0, FaultAction::Kill, 0.0)
            }],
            &c,
            10.0,
        )
        .unwrap_err();
        assert!(e.to_string().contains("faults[0].mode"), "{e}");
        assert!(validate(
            &[corrupt("tremor", Some(CorruptMode::SeqJump), 0.5)],
            &c,
            10.0
        )
        .is_ok());
        // From TOML, the way a run config gives it.
        let spec: FaultSpec = toml::from_str(
            "at_s = 2.0\nprocess = \"estimation\"\naction = \"corrupt\"\nmode = \"time_backwards\"\nfor_s = 0.3",
        )
        .unwrap();
        assert_eq!(spec.mode, Some(CorruptMode::TimeBackwards));
        assert!(toml::from_str::<FaultSpec>(
            "at_s = 2.0\nprocess = \"estimation\"\naction = \"corrupt\"\nmode = \"zero\""
        )
        .is_err());
    }
}
