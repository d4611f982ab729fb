//! Fresh data only, with real processes: one realtime run (`config/default.toml`) in which
//! sensing, estimation, tremor and actuation are each stopped (SIGSTOP) for a second. Read
//! back from its record: no command computed from an input older than two periods reaches
//! the instrument — the stall's backlog is refused, actuation holds and ramps to neutral
//! instead (flagged STALE_INPUT) — and after each stall tracking resumes from the newest
//! sample within milliseconds, not after working off the backlog.

use std::path::Path;
use steadytip_contract::{flags, CommandSample, Stage, PERIOD_NS};
use steadytip_tests::{exclusive, instance, json, repo_root, steadytip, text};

/// Actuation's deadline: an input older than two periods is stale.
const STALE_NS: u64 = 2 * PERIOD_NS;
/// How soon after SIGCONT tracking must be back: the backlog of a 1 s stall is 2000 samples
/// per stage, stepped at ~1–3 µs each without a wake-up per sample, plus the scheduler's
/// delays on a loaded 2-core machine. Measured on the 2-core VM over nine runs: 5–38 ms after
/// a tremor or actuation stall, 33–149 ms after a sensing or estimation stall. Working off the
/// backlog in real time instead would take the stall's whole second.
const RESUME_WITHIN_NS: u64 = 250_000_000;
const STALLED: [&str; 4] = ["sensing", "estimation", "tremor", "actuation"];

/// `config/default.toml` with its model files made absolute (the copy lives elsewhere) and
/// one 1 s stop of each stage, 2 s apart.
fn config(dir: &Path) -> std::path::PathBuf {
    let shipped = repo_root().join("config/default.toml");
    let mut cfg: toml::Table = toml::from_str(&std::fs::read_to_string(&shipped).unwrap()).unwrap();
    for (section, key) in [
        ("sensing", "calibration_file"),
        ("actuation", "hysteresis_file"),
    ] {
        let t = cfg[section].as_table_mut().unwrap();
        let f = t[key].as_str().unwrap().to_string();
        let abs = repo_root().join("config").join(f);
        t.insert(key.into(), abs.display().to_string().into());
    }
    let faults = STALLED
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut f = toml::Table::new();
            f.insert("at_s".into(), (1.5 + 2.0 * i as f64).into());
            f.insert("process".into(), (*p).into());
            f.insert("action".into(), "stop".into());
            f.insert("for_s".into(), 1.0.into());
            toml::Value::Table(f)
        })
        .collect();
    cfg.insert("faults".into(), toml::Value::Array(faults));
    let path = dir.join("run.toml");
    std::fs::write(&path, toml::to_string(&cfg).unwrap()).unwrap();
    path
}

/// Every command of a record.
fn commands(log: &Path) -> Vec<CommandSample> {
    steadytip_record::read_messages(log)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.topic == "command")
        .map(|m| m.decode().unwrap())
        .collect()
}

fn age_ns(c: &CommandSample) -> u64 {
    c.header.t_pub_ns[Stage::Actuation as usize].saturating_sub(c.header.t_sample_ns)
}

/// Commands published from inputs older than the deadline without saying so (STALE_INPUT):
/// what the instrument must never get. A tracking command (not HOLD or RAMP_TO_NEUTRAL) that
/// old is counted even when flagged.
fn stale_acted(cmds: &[CommandSample]) -> Vec<&CommandSample> {
    let safe = flags::HOLD | flags::RAMP_TO_NEUTRAL;
    cmds.iter()
        .filter(|c| age_ns(c) > STALE_NS)
        .filter(|c| c.header.flags & flags::STALE_INPUT == 0 || c.header.flags & safe == 0)
        .collect()
}

/// A command computed from a fresh input: tracking, neither safe state nor stale.
fn tracking(c: &CommandSample) -> bool {
    c.header.flags & (flags::HOLD | flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT) == 0
}

#[test]
fn the_checker_counts_a_burst_of_stale_commands() {
    // A synthetic log of what the base pipeline sent after a stall: the backlog's commands,
    // tracking, one a microsecond, 1 s down to 2.5 ms old, none flagged: all counted.
    let t0 = 10_000_000_000;
    let burst: Vec<CommandSample> = (0..2000u64)
        .map(|k| {
            let mut c = CommandSample::default();
            c.header.t_sample_ns = t0 + k * PERIOD_NS;
            c.header.t_pub_ns[Stage::Actuation as usize] = t0 + 2000 * PERIOD_NS + k * 1000;
            c
        })
        .collect();
    let n = stale_acted(&burst).len();
    assert_eq!(n, 2000);
    // One within its deadline is not.
    let mut fresh = burst[1999];
    fresh.header.t_sample_ns = fresh.header.t_pub_ns[Stage::Actuation as usize] - STALE_NS;
    assert!(stale_acted(&[fresh]).is_empty());
    // The safe state's own commands carry the last acted sample's time: old, and flagged.
    let mut hold = burst[0];
    hold.header.flags = flags::HOLD | flags::STALE_INPUT;
    assert!(stale_acted(&[hold]).is_empty());
    // A stale tracking command does not escape by carrying the flag.
    let mut flagged = burst[0];
    flagged.header.flags = flags::STALE_INPUT;
    assert_eq!(stale_acted(&[flagged]).len(), 1);
    assert!(!tracking(&flagged) && !tracking(&hold) && tracking(&burst[0]));
}

#[test]
fn a_one_second_stop_of_any_stage_sends_no_command_from_stale_input_and_tracking_resumes() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let (log, sum) = (dir.path().join("f.mcap"), dir.path().join("s.json"));
    let cfg = config(dir.path());
    let o = steadytip(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--duration",
        "9.5",
        "--instance",
        &instance("fresh"),
        "-q",
        "--record",
        log.to_str().unwrap(),
        "--summary-json",
        sum.to_str().unwrap(),
    ]);
    // The verdict on the run is the summary's; what this test checks is in the record.
    assert!(log.exists() && sum.exists(), "{}", text(&o));
    let s = json(&sum);
    let cmds = commands(&log);
    assert!(cmds.len() > 10_000, "{} commands: {}", cmds.len(), text(&o));

    let bad = stale_acted(&cmds);
    let worst_ms = bad.iter().map(|c| age_ns(c)).max().unwrap_or(0) as f64 * 1e-6;
    assert!(
        bad.is_empty(),
        "{} commands from inputs older than 2 periods (oldest {worst_ms:.1} ms), first {:?}",
        bad.len(),
        bad.first()
    );

    let faults = s["faults"].as_array().unwrap();
    assert_eq!(faults.len(), STALLED.len(), "{}", s["faults"]);
    for f in faults {
        let p = f["process"].as_str().unwrap();
        assert_eq!(f["skipped"], false, "{f}");
        let stop_ns = f["t_ns"].as_u64().unwrap();
        let cont_ns = stop_ns + (f["for_s"].as_f64().unwrap() * 1e9) as u64;
        // Tracking again soon after SIGCONT: a fresh command of a sample made after the stop.
        let first = cmds
            .iter()
            .filter(|c| tracking(c) && c.header.t_sample_ns > stop_ns)
            .map(|c| c.header.t_pub_ns[Stage::Actuation as usize])
            .filter(|&t| t >= cont_ns)
            .min();
        let resume_ms = first.map(|t| (t - cont_ns) as f64 * 1e-6);
        eprintln!("{p}: tracking again {resume_ms:?} ms after SIGCONT");
        assert!(
            first.is_some_and(|t| t - cont_ns <= RESUME_WITHIN_NS),
            "{p}: tracking resumed {resume_ms:?} ms after SIGCONT"
        );
        // While an upstream stage was stopped, actuation held then ramped, one command per
        // period (a few late wake-ups aside) instead of going silent.
        if p != "actuation" {
            let safe = cmds
                .iter()
                .filter(|c| c.header.flags & flags::STALE_INPUT != 0)
                .filter(|c| {
                    let t = c.header.t_pub_ns[Stage::Actuation as usize];
                    t > stop_ns + 10_000_000 && t < cont_ns
                })
                .count();
            assert!(
                safe > 1000,
                "{p}: {safe} safe-state commands during the stop"
            );
        }
    }
}
