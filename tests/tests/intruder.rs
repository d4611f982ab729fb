//! Commands only from their owner, and the instrument's own motion limit, with real processes.
//!
//! - A rogue publisher in this test process keeps a slot on `command` and floods it with
//!   full-stroke commands that look fresh, while the launcher kills and restarts actuation ten
//!   times: none of its commands may reach the actuators (`truth.command_pid` never names it,
//!   the stacks never reach its drive), and the instrument shows it saw and refused them.
//! - Actuation stopped for a second and resumed: whatever it sends afterwards, the tip on the
//!   instrument's sample clock never moves faster than the instrument's limit.

use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use steadytip_contract::{CommandSample, Header, HealthSample, Stage, TruthSample, PERIOD_NS};
use steadytip_runtime::clock::now_ns;
use steadytip_runtime::{Bus, ClockMode};
use steadytip_tests::*;

/// Stroke of one simulated stack (`sim.manipulator.stroke_m`), m.
const STROKE_M: f64 = 12.5e-6;
/// The rogue's drive: full stroke on every stack (the amplifier's range is 0–100 V).
const ROGUE_V: f64 = 99.0;
/// The rogue's seqs start here, far from any the pipeline reaches.
const ROGUE_SEQ: u64 = 0xBAD0_0000_0000;
/// `sim.motion_limit.max_tip_speed_m_per_s` (default).
const MAX_TIP_SPEED_M_PER_S: f64 = 0.1;

/// A run config: defaults, no myoclonic jerks, actuation with `controller` and restarted after
/// each of `faults`.
fn config(dir: &Path, controller: &str, faults: &str) -> std::path::PathBuf {
    let root = repo_root();
    let text = format!(
        "[sim.jerks]\nenabled = false\n\n\
         [sensing]\ncalibration_file = \"{}\"\n\n\
         [actuation]\ncontroller = \"{controller}\"\nhysteresis_file = \"{}\"\n\n\
         [processes.actuation]\nrestart = \"on-failure\"\nmax_restarts = 30\nbackoff_ms = 10\n\n{faults}",
        root.join("config/sim-calibration.toml").display(),
        root.join("config/sim-actuator.toml").display(),
    );
    let p = dir.join("run.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Kinematics of the default manipulator linearised at neutral: tip displacement per metre of
/// each stack's extension, body frame (`sim/src/motion_limit.rs` derives the same from the
/// geometry; here it is written out so the check does not trust the code it checks).
fn tip_per_ext() -> [[f64; 3]; 3] {
    let (a, r, l) = (9.4, 8e-3, 45.15e-3);
    let angles = [90.0f64, 210.0, 330.0].map(f64::to_radians);
    let lateral = l * 2.0 / 3.0 / r * a;
    [
        angles.map(|t| -lateral * t.cos()),
        angles.map(|t| -lateral * t.sin()),
        [a / 3.0; 3],
    ]
}

fn read(rec: &Path) -> (Vec<TruthSample>, Vec<HealthSample>) {
    let (mut truth, mut health) = (Vec::new(), Vec::new());
    for m in steadytip_record::read_messages(rec).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "truth" => truth.push(m.decode::<TruthSample>().unwrap()),
            "health/instrument" => health.push(m.decode::<HealthSample>().unwrap()),
            _ => {}
        }
    }
    truth.sort_by_key(|t| t.header.seq);
    (truth, health)
}

/// A publisher on `command` in this process, as a stray local tool would be: it retries
/// getting a slot every 1 ms and sends fresh-looking full-stroke commands at ~2 kHz until
/// `stop`, counting them in `sent`.
fn rogue(inst: String, stop: Arc<AtomicBool>, sent: Arc<AtomicU64>) {
    // Not before the run exists: a node under its instance before the launcher starts would
    // make it refuse the instance as taken.
    while find_pid(&["steadytip-sim", &inst]).is_none() {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let bus = loop {
        match Bus::open(&inst, "rogue", ClockMode::Realtime) {
            Ok(b) => break b,
            Err(_) if !stop.load(Ordering::Relaxed) => std::thread::sleep(Duration::from_millis(1)),
            Err(_) => return,
        }
    };
    let mut n = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let Ok(out) = bus.output::<CommandSample>("command") else {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        };
        while !stop.load(Ordering::Relaxed) {
            let t = now_ns();
            let mut header = Header {
                seq: ROGUE_SEQ + n,
                // Stamped as if computed from the newest sample: only the owner check stops it.
                t_sample_ns: t,
                ..Header::default()
            };
            header.t_pub_ns[Stage::Actuation as usize] = t;
            let cmd = CommandSample {
                header,
                piezo_v: [ROGUE_V; 3],
                tip_offset_m: [0.0; 3],
            };
            if out.send(&cmd).is_err() {
                break;
            }
            n += 1;
            sent.store(n, Ordering::Relaxed);
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}

#[test]
fn a_rogue_publisher_never_reaches_the_actuators_across_ten_actuation_restarts() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let kills: String = (0..10)
        .map(|i| {
            format!(
                "[[faults]]\nat_s = {:.1}\nprocess = \"actuation\"\naction = \"kill\"\n\n",
                1.0 + 0.8 * i as f64
            )
        })
        .collect();
    // The uncompensated controller commands the neutral drive: the stacks then rest near half
    // stroke, and any of the rogue's commands that got through shows as a stack near full
    // stroke (tremor compensation, and the warm-up of each restarted actuation, legitimately
    // take them to ~90 %, so the normal controller would hide it).
    let cfg = config(dir.path(), "none", &kills);
    let (rec, sum) = (dir.path().join("r.mcap"), dir.path().join("s.json"));
    let inst = instance("intruder");
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let rogue_thread = {
        let (inst, stop, sent) = (inst.clone(), stop.clone(), sent.clone());
        std::thread::spawn(move || rogue(inst, stop, sent))
    };
    let t0 = Instant::now();
    let o = Command::new(bin("steadytip"))
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--duration", "12", "-q", "--instance", &inst, "--record"])
        .arg(&rec)
        .arg("--summary-json")
        .arg(&sum)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    rogue_thread.join().unwrap();
    let sent = sent.load(Ordering::Relaxed);
    let s = json(&sum);
    // The rogue was there for the whole run (2 kHz, less what this loaded machine delays).
    assert!(
        sent as f64 > 0.5 * 2000.0 * t0.elapsed().as_secs_f64().min(12.0) * 0.5,
        "the rogue sent only {sent} commands\n{}",
        text(&o)
    );
    let faults = s["faults"].as_array().expect("summary lists the faults");
    assert_eq!(faults.len(), 10, "{}", s["faults"]);

    let (truth, health) = read(&rec);
    if let Ok(keep) = std::env::var("INTRUDER_KEEP") {
        std::fs::copy(&rec, keep).unwrap();
    }
    assert!(truth.len() > 20_000, "{} truth samples", truth.len());
    let rogue_pid = std::process::id();
    let by_rogue = truth.iter().filter(|t| t.command_pid == rogue_pid).count();
    assert_eq!(
        by_rogue, 0,
        "{by_rogue} samples follow a command of the rogue"
    );
    // The commands that were applied came from the launcher's actuation processes: the first
    // one and each restart (the owner table moved to every new pid without a gap).
    let mut pids: Vec<u32> = truth.iter().map(|t| t.command_pid).collect();
    pids.sort_unstable();
    pids.dedup();
    pids.retain(|&p| p != 0);
    assert!(
        pids.len() >= 11,
        "actuation pids applied: {pids:?} (10 kills should give 11)\n{}",
        s["faults"]
    );
    // The rogue asks for full stroke; actuation for the neutral drive, where the stacks rest
    // at ~57 % of the stroke (measured 7.19 µm). One rogue command, even cut to the motion
    // limit's budget (50 µm of tip, ~43 V), would take them past 70 %.
    let (worst, at) = truth
        .iter()
        .map(|t| {
            (
                t.piezo_ext_m.iter().fold(0.0f64, |m, e| m.max(*e)),
                t.header.seq,
            )
        })
        .fold((0.0, 0), |a, b| if b.0 > a.0 { b } else { a });
    assert!(
        worst < 0.7 * STROKE_M,
        "a stack reached {:.2} µm of {:.1} at sample {at}: the rogue's drive",
        worst * 1e6,
        STROKE_M * 1e6
    );
    // Proof it was publishing into the instrument all along: the instrument counted it.
    let rejected = health.iter().map(|h| h.foreign_rejected).max().unwrap_or(0);
    assert!(
        rejected as f64 > 0.5 * sent as f64,
        "instrument rejected {rejected} of the rogue's {sent} commands"
    );
}

#[test]
fn actuation_stopped_for_a_second_never_moves_the_tip_faster_than_the_instruments_limit() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(
        dir.path(),
        "predictive",
        "[[faults]]\nat_s = 1.5\nprocess = \"actuation\"\naction = \"stop\"\nfor_s = 1.0\n",
    );
    let rec = dir.path().join("r.mcap");
    let inst = instance("stopped");
    let o = Command::new(bin("steadytip"))
        .args(["run", "--config"])
        .arg(&cfg)
        .args(["--duration", "5", "-q", "--instance", &inst, "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    let (truth, health) = read(&rec);
    assert!(
        truth.len() > 8_000,
        "{} truth samples\n{}",
        truth.len(),
        text(&o)
    );
    let j = tip_per_ext();
    let period_s = PERIOD_NS as f64 * 1e-9;
    let mut fastest = (0.0f64, 0u64);
    for w in truth.windows(2) {
        if w[1].header.seq != w[0].header.seq + 1 {
            continue;
        }
        let de: [f64; 3] = std::array::from_fn(|i| w[1].piezo_ext_m[i] - w[0].piezo_ext_m[i]);
        for row in &j {
            let v = (0..3).map(|i| row[i] * de[i]).sum::<f64>().abs() / period_s;
            if v > fastest.0 {
                fastest = (v, w[1].header.seq);
            }
        }
    }
    eprintln!(
        "fastest tip {:.1} mm/s at sample {}",
        fastest.0 * 1e3,
        fastest.1
    );
    // The limit is on the drive; the stack follows it through the amplifier's lag and the
    // resonance, which can overshoot a step by a few percent.
    assert!(
        fastest.0 <= MAX_TIP_SPEED_M_PER_S * 1.1,
        "tip at {:.1} mm/s at sample {} (limit {:.0} mm/s)",
        fastest.0 * 1e3,
        fastest.1,
        MAX_TIP_SPEED_M_PER_S * 1e3
    );
    assert!(
        !health.is_empty(),
        "the instrument's health is in the record"
    );
}
