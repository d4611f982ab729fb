//! The pipeline end to end, with real processes: what `steadytip run` records, what an outside
//! client sees on the bus, the spare publisher slots, lockstep determinism, and survival of
//! SIGKILL. Each test uses its own instance name, so they can run side by side.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use steadytip_contract::CommandSample;
use steadytip_runtime::{Bus, ClockMode};
use steadytip_tests::*;

fn wait_for_pid(needles: &[&str], timeout: Duration) -> i32 {
    let t0 = Instant::now();
    loop {
        if let Some(p) = find_pid(needles) {
            return p;
        }
        assert!(t0.elapsed() < timeout, "no process matching {needles:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn ten_second_run_records_every_channel_contiguously() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("out.mcap");
    let sum = dir.path().join("s.json");
    let inst = instance("record");
    let o = steadytip(&[
        "run",
        "--duration",
        "10",
        "--instance",
        &inst,
        "-q",
        "--record",
        rec.to_str().unwrap(),
        "--summary-json",
        sum.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));

    let s = json(&sum);
    for key in [
        "samples",
        "seq_gaps",
        "deadline_misses",
        "latency_us",
        "tip_error_rms_um",
        "restarts",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}: {s}");
    }
    for q in ["p50", "p99", "p999", "max"] {
        assert!(
            s["latency_us"][q].as_f64().is_some_and(|v| v > 0.0),
            "latency_us.{q}: {s}"
        );
    }
    // The tip error is a physical figure: positive, and below the hand motion it corrects.
    let tip = s["tip_error_rms_um"].as_f64().unwrap();
    let hand = s["hand_error_rms_um"].as_f64().unwrap();
    assert!(tip > 0.0 && tip < hand, "tip {tip} µm vs hand {hand} µm");

    // An outside reader (the official Python mcap package) sees the same.
    let out = python(&["mcap"])
        .arg(repo_root().join("shared/record/tests/check_mcap.py"))
        .arg(&rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for (ch, field) in [
        ("raw", "accel_v"),
        ("calibrated", "accel_mps2"),
        ("state", "null_tip_pos_m"),
        ("intent", "intent_pos_m"),
        ("command", "piezo_v"),
        ("truth", "tip_pos_m"),
    ] {
        let c = &py[ch];
        let n = c["unique"].as_u64().unwrap_or(0);
        if ch == "command" {
            // An input a host stall made stale is refused, not acted on: its command is
            // missing by design and counted as a gap, and none was computed from stale input.
            // How many a stall takes is the host's (1.9 % once on the loaded CI host); beyond
            // 5 % the run is not a stalled one but a broken one.
            let gaps = s["seq_gaps"][ch].as_u64().unwrap_or(0);
            assert!(
                (19_998..=20_002).contains(&(n + gaps)) && n >= 19_000,
                "{ch}: {n} samples, {gaps} gaps: {s}"
            );
            assert_eq!(s["stale_commands_acted"], 0, "{s}");
        } else {
            assert!((19_998..=20_002).contains(&n), "{ch}: {n} samples");
            assert_eq!(c["gapless"], true, "{ch}: {c}");
        }
        // Every extra message is a safe-state command (hold during a host stall), counted.
        let extra = c["count"].as_u64().unwrap() - n;
        if ch == "command" {
            assert_eq!(extra, s["safe_state_commands"].as_u64().unwrap(), "{c} {s}");
        } else {
            assert_eq!(extra, 0, "{ch}: {c}");
        }
        assert!(
            c["fields"].as_array().unwrap().iter().any(|f| f == field),
            "{ch} lacks {field}: {c}"
        );
        assert_eq!(
            s["samples"][ch].as_u64(),
            Some(n),
            "summary and file disagree on {ch}"
        );
    }
}

#[test]
fn outside_client_decodes_state_and_a_second_publisher_gets_a_spare_slot() {
    let _one_at_a_time = exclusive();
    let inst = instance("outside");
    let mut run = Command::new(bin("steadytip"))
        .args(["run", "--duration", "8", "--instance", &inst, "-q"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    wait_for_pid(&["steadytip-sim", &inst], Duration::from_secs(15));

    // A second process gets a publisher slot on `command` (spare slots: a stray publisher
    // cannot lock a restarted actuation out). What it sends never reaches the actuators:
    // tests/tests/intruder.rs floods the channel across actuation restarts and checks.
    let bus = Bus::open(&inst, "intruder", ClockMode::Realtime).unwrap();
    let out = bus.output::<CommandSample>("command");
    assert!(out.is_ok(), "a spare publisher slot: {:?}", out.err());
    drop(out);
    drop(bus);

    let out = python(&["iceoryx2"])
        .arg(repo_root().join("tests/python/subscribe_state.py"))
        .args([&inst, "2000", "6"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["count"], 2000, "{r}");
    assert_eq!(r["contiguous"], true, "{r}");
    assert_eq!(r["stamps_ordered"], true, "{r}");
    assert_eq!(r["imu_seq_is_previous"], true, "{r}");
    // A unit quaternion decoded at the right offset has norm 1 to rounding.
    assert!(r["max_quat_norm_error"].as_f64().unwrap() < 1e-9, "{r}");
    // The tip stays within the manipulator's reach of its start (sim tip home is the origin).
    assert!(r["max_tip_m"].as_f64().unwrap() < 2e-3, "{r}");
    // The handle is 0.18 m behind the tip along the tool axis.
    let h = &r["last"]["handle_pos_m"];
    let n = &r["last"]["null_tip_pos_m"];
    let d: f64 = (0..3)
        .map(|i| (h[i].as_f64().unwrap() - n[i].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((d - 0.18).abs() < 1e-3, "handle–tip distance {d} m: {r}");

    let status = run.wait().unwrap();
    assert!(status.success());
}

#[test]
fn lockstep_run_is_faster_than_realtime_and_equals_the_in_process_run() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let (a, b, sum) = (
        dir.path().join("ls.mcap"),
        dir.path().join("ip.mcap"),
        dir.path().join("s.json"),
    );
    let inst = instance("lockstep");
    let o = steadytip(&[
        "run",
        "--clock",
        "lockstep",
        "--duration",
        "20",
        "--instance",
        &inst,
        "-q",
        "--record",
        a.to_str().unwrap(),
        "--summary-json",
        sum.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let s = json(&sum);
    assert_eq!(s["samples"]["command"], 40_000, "{s}");
    // Lockstep waits for no clock: 20 s of samples take less than 20 s.
    assert!(s["wall_s"].as_f64().unwrap() < 20.0, "{s}");
    let o = steadytip(&[
        "run",
        "--in-process",
        "--duration",
        "20",
        "-q",
        "--record",
        b.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let o = steadytip(&["compare", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert!(
        o.status.success(),
        "lockstep and in-process differ:\n{}",
        text(&o)
    );
}

/// RMS angle between the inertial attitude (`state.imu_quat`) and the true handle attitude
/// of a log, after the filters' warm-up, degrees.
fn inertial_attitude_rms_deg(log: &std::path::Path) -> f64 {
    use std::collections::HashMap;
    use steadytip_contract::{StateSample, TruthSample, NO_SEQ};
    use steadytip_evaluate::tip::WARMUP_SAMPLES;
    let (mut est, mut truth) = (HashMap::new(), HashMap::new());
    for m in steadytip_record::read_messages(log).unwrap() {
        let m = m.unwrap();
        match m.topic.as_str() {
            "state" => {
                let s: StateSample = m.decode().unwrap();
                // The inertial fields are those of sample `imu_seq` (the previous one).
                if s.imu_seq != NO_SEQ {
                    assert_eq!(s.imu_seq + 1, s.header.seq, "imu fields lag one sample");
                    est.insert(s.imu_seq, s.imu_quat);
                }
            }
            "truth" => {
                let t: TruthSample = m.decode().unwrap();
                truth.insert(t.header.seq, t.handle_quat);
            }
            _ => {}
        }
    }
    let (mut sq, mut n) = (0.0, 0);
    for (seq, q) in &est {
        if let (true, Some(t)) = (*seq >= WARMUP_SAMPLES, truth.get(seq)) {
            let dot: f64 = q.iter().zip(t).map(|(a, b)| a * b).sum::<f64>().abs();
            sq += (2.0 * dot.min(1.0).acos()).to_degrees().powi(2);
            n += 1;
        }
    }
    assert!(n > 10_000, "{n} scored samples");
    (sq / n as f64).sqrt()
}

#[test]
fn the_shipped_configs_run_a_calibrated_inertial_chain_on_either_rate_source() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let mut rms = Vec::new();
    for cfg in ["default", "sim-gyro"] {
        let log = dir.path().join(format!("{cfg}.mcap"));
        let path = repo_root().join(format!("config/{cfg}.toml"));
        let o = steadytip(&[
            "run",
            "--config",
            path.to_str().unwrap(),
            "--clock",
            "lockstep",
            "--duration",
            "10",
            "--instance",
            &instance(cfg),
            "-q",
            "--record",
            log.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{cfg}: {}", text(&o));
        rms.push(inertial_attitude_rms_deg(&log));
    }
    // With the shipped calibration the fused attitude beats TRIAD alone (2.8° RMS in `bench
    // estimation`); uncalibrated it was lost (113°: the hard iron turns north). The gyro's
    // rate walks far less than the differential one, so its attitude is better still.
    assert!(rms[0] < 2.5, "differential: {rms:?}");
    assert!(rms[1] < 0.6 * rms[0], "gyro vs differential: {rms:?}");
}

#[test]
fn sigkill_of_every_process_is_survived() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let sum = dir.path().join("s.json");
    let inst = instance("kill");
    let mut run = Command::new(bin("steadytip"))
        .args([
            "run",
            "--duration",
            "9",
            "--instance",
            &inst,
            "-q",
            "--summary-json",
        ])
        .arg(&sum)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let victims = [
        ("sensing", "steadytip-sensing"),
        ("estimation", "steadytip-estimation"),
        ("tremor", "steadytip-tremor"),
        ("actuation", "steadytip-actuation"),
        ("logger", "steadytip-logger"),
        ("instrument", "steadytip-sim"),
    ];
    wait_for_pid(&["steadytip-sim", &inst], Duration::from_secs(15));
    for (_, bin) in victims {
        std::thread::sleep(Duration::from_millis(800));
        let pid = wait_for_pid(&[bin, &inst], Duration::from_secs(5));
        // SAFETY: signalling a process of our own test.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    }
    let status = run.wait().unwrap();
    assert!(status.success(), "run failed: {status:?}");
    let s = json(&sum);
    assert!(s["failure"].is_null(), "{s}");
    for (name, _) in victims {
        assert_eq!(s["restarts"][name], 1, "{name}: {s}");
    }
    // Nobody else died: exactly the six we killed, each by SIGKILL, each restarted.
    let deaths = s["deaths"].as_array().unwrap();
    assert_eq!(deaths.len(), victims.len(), "{s}");
    for d in deaths {
        assert!(d["reason"].as_str().unwrap().contains("SIGKILL"), "{d}");
        assert_eq!(d["restarted"], true, "{d}");
    }
    // The run went on to its end: the instrument resumed on its clock after its own restart.
    let last = s["samples"]["raw"].as_u64().unwrap() + s["seq_gaps"]["raw"].as_u64().unwrap();
    assert!(last >= 17_000, "raw covered only {last} of 18000 seqs: {s}");
}

/// The NTU instrument (`config/itrem.toml`): the all-accelerometer IMU alone senses the hand and
/// the stacks are driven open loop. The run must remove at least 70 % of the tremor (measured
/// 79 % at 10 s). It cannot remove much more: the IMU's noise alone, on a clamped hand, leaves
/// 0.10 of this hand's error, and the tracker read instead (open loop) leaves 0.09, so a
/// ratio under 0.12 would mean the IMU is not what drives the stacks.
#[test]
fn the_imu_alone_cancels_tremor_open_loop() {
    let _one_at_a_time = exclusive();
    let dir = tempfile::tempdir().unwrap();
    let sum = dir.path().join("s.json");
    let cfg = repo_root().join("config/itrem.toml");
    let inst = instance("itrem");
    let o = steadytip(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--clock",
        "lockstep",
        "--duration",
        "10",
        "--instance",
        &inst,
        "-q",
        "--summary-json",
        sum.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let s = json(&sum);
    let (tip, hand) = (
        s["tip_error_rms_um"].as_f64().unwrap(),
        s["hand_error_rms_um"].as_f64().unwrap(),
    );
    assert!(
        tip <= 0.3 * hand && tip > 0.12 * hand,
        "tip {tip} µm, hand {hand} µm: {s}"
    );
}
