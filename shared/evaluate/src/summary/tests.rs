use super::*;
use crate::segments::merge_segments;
use std::path::Path;
use steadytip_contract::{HealthSample, Payload, RawSample};
use steadytip_record::{LogOptions, LogWriter};

/// A command of sample `seq` whose parts (instrument, four hops) took `parts_ns`.
fn command(seq: u64, parts_ns: [u64; 5]) -> CommandSample {
    let mut c = CommandSample::default();
    c.header.seq = seq;
    c.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
    let mut t = c.header.t_sample_ns;
    for (i, p) in parts_ns.iter().enumerate() {
        t += p;
        c.header.t_pub_ns[i] = t;
    }
    c
}

fn write_log(path: &Path, f: impl FnOnce(&mut LogWriter)) -> PathBuf {
    let mut w = LogWriter::create(path, LogOptions::default()).unwrap();
    f(&mut w);
    w.finish().unwrap();
    path.to_path_buf()
}

/// A tracking command of sample `seq` published `age_ns` after its sample time.
fn aged(seq: u64, age_ns: u64, pub_count: u32) -> CommandSample {
    let mut c = CommandSample::default();
    c.header.seq = seq;
    c.header.pub_count = pub_count;
    c.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
    c.header.t_pub_ns[Stage::Actuation as usize] = c.header.t_sample_ns + age_ns;
    c.piezo_v = [50.0; 3];
    c
}

/// After a 1 s stall the backlog is worked off: 2 000 commands from samples up to 1 s
/// old, published microseconds apart. Every one older than two periods is counted, the
/// fresh ones around them are not, and the verdict names it.
#[test]
fn a_burst_of_commands_from_stale_input_is_counted() {
    let d = tempfile::tempdir().unwrap();
    let log = write_log(&d.path().join("burst.mcap"), |w| {
        let mut n = 0;
        for seq in 0..100 {
            w.write("command", &aged(seq, 60_000, n), 0).unwrap();
            n += 1;
        }
        // Samples 100..2100 were held up a second and answered in one burst.
        let burst_end = 1_000_000_000 + 2_100 * PERIOD_NS;
        for seq in 100..2_100u64 {
            let mut c = aged(seq, 0, n);
            let t = burst_end + (seq - 100) * 5_000;
            c.header.t_pub_ns[Stage::Actuation as usize] = t;
            w.write("command", &c, 0).unwrap();
            n += 1;
        }
        // Exactly at the deadline is not stale; a hair over is.
        w.write("command", &aged(2_100, 2 * PERIOD_NS, n), 0)
            .unwrap();
        w.write("command", &aged(2_101, 2 * PERIOD_NS + 1, n + 1), 0)
            .unwrap();
    });
    let mut s = analyze(std::slice::from_ref(&log)).unwrap();
    // Sample k of the burst was answered (2100 − k)·500 µs + (k − 100)·5 µs late: all
    // of them more than a millisecond.
    assert_eq!(s.stale_commands_acted, 2_000 + 1, "{s:?}");
    s.judge(0.1);
    assert!(
        s.degraded.iter().any(|r| r.contains("stale input")),
        "{:?}",
        s.degraded
    );
    // The same log without the burst is clean.
    let clean = write_log(&d.path().join("clean.mcap"), |w| {
        for seq in 0..100 {
            w.write("command", &aged(seq, 60_000, seq as u32), 0)
                .unwrap();
        }
    });
    let mut s = analyze(&[clean]).unwrap();
    s.judge(0.1);
    assert_eq!(s.stale_commands_acted, 0);
    assert!(s.degraded.is_empty(), "{:?}", s.degraded);
}

fn truth(seq: u64, pid: u32, motion_limited: u32) -> TruthSample {
    let mut t = TruthSample::default();
    t.header.seq = seq;
    t.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
    t.command_pid = pid;
    t.motion_limited = motion_limited;
    t
}

fn health(seq: u64, pid: u32, foreign: u64, limited: u64) -> HealthSample {
    let mut h = HealthSample::default();
    h.header.seq = seq;
    h.pid = pid;
    h.foreign_rejected = foreign;
    h.motion_limited = limited;
    h
}

/// The actuators took 30 periods of commands from pid 666, which this run never started
/// as actuation (pids 100 and 101); the instrument's motion limit cut 3 commands in its
/// first life and 2 in its second (its counter starting again at 0); the instrument and
/// sensing rejected outside samples.
#[test]
fn a_rogue_publisher_in_truth_and_motion_limit_cuts_are_counted() {
    let d = tempfile::tempdir().unwrap();
    let log = write_log(&d.path().join("rogue.mcap"), |w| {
        for seq in 0..200u64 {
            let pid = match seq {
                0..=9 => 0,
                50..=79 => 666,
                120.. => 101,
                _ => 100,
            };
            let limited = match seq {
                0..=99 => (seq / 30).min(3) as u32,
                100..=149 => 0,
                _ => 2,
            };
            w.write("truth", &truth(seq, pid, limited), 0).unwrap();
        }
        for (i, (p, pid, foreign)) in [
            ("instrument", 7, 5),
            ("instrument", 7, 9),
            ("instrument", 8, 4),
            ("sensing", 9, 1),
            ("actuation", 100, 0),
            ("actuation", 101, 0),
        ]
        .into_iter()
        .enumerate()
        {
            let topic = format!("health/{p}");
            w.write(&topic, &health(i as u64, pid, foreign, 0), 0)
                .unwrap();
        }
    });
    let mut s = analyze(std::slice::from_ref(&log)).unwrap();
    assert_eq!(s.rogue_commands_applied, 30, "{:?}", s.applied_command_pids);
    assert_eq!(s.motion_limit_violations, 5);
    // Last value per pid: the instrument's 9 + 4 commands; with sensing's 1 sample, 14.
    assert_eq!(s.rogue_commands_rejected, 13);
    assert_eq!(s.foreign_rejected, 14);
    // The launcher's own record decides: had it started 666 as actuation, no rogue.
    s.count_rogue(&[100, 101, 666]);
    assert_eq!(s.rogue_commands_applied, 0);
    s.count_rogue(&[100, 101]);
    assert_eq!(s.rogue_commands_applied, 30);
    s.judge(0.1);
    for what in ["outside process drove", "motion limit", "published on"] {
        assert!(
            s.degraded.iter().any(|r| r.contains(what)),
            "{what}: {:?}",
            s.degraded
        );
    }
}

/// The instrument published a sample 150 ms after its time: behind by more than 100 ms.
#[test]
fn falling_behind_real_time_is_measured_and_judged() {
    let d = tempfile::tempdir().unwrap();
    let log = write_log(&d.path().join("late.mcap"), |w| {
        for seq in 0..10u64 {
            let mut r = RawSample::default();
            r.header.seq = seq;
            r.header.t_sample_ns = 1_000_000_000 + seq * PERIOD_NS;
            let late = if seq == 5 { 150_000_000 } else { 30_000 };
            r.header.t_pub_ns[Stage::Instrument as usize] = r.header.t_sample_ns + late;
            w.write(RawSample::CHANNEL, &r, 0).unwrap();
        }
    });
    let mut s = analyze(&[log]).unwrap();
    assert!((s.fell_behind_s - 0.15).abs() < 1e-9, "{}", s.fell_behind_s);
    s.judge(0.2);
    assert!(s.degraded.is_empty(), "{:?}", s.degraded);
    s.judge(0.1);
    assert!(
        s.degraded
            .iter()
            .any(|r| r.contains("fell behind real time")),
        "{:?}",
        s.degraded
    );
}

/// A logger killed mid-run leaves two segments that overlap; in both, safe-state
/// commands repeat the header (seq, sample time) of the last tracking command. Merged,
/// every one of them is kept once, and the summary of the merged log is the summary of
/// the segments.
#[test]
fn merging_segments_keeps_every_safe_state_command() {
    let d = tempfile::tempdir().unwrap();
    let mut all = Vec::new();
    let mut n = 0u32;
    // One command per period; the samples the stall withheld never come.
    let at = |n: u32| 1_000_000_000 + u64::from(n) * PERIOD_NS;
    for seq in 0..300u64 {
        let mut c = aged(seq, 40_000, n);
        c.header.t_sample_ns = at(n) - 40_000;
        c.header.t_pub_ns[Stage::Actuation as usize] = at(n);
        all.push(c);
        n += 1;
        if seq % 100 == 50 {
            // Input stale: hold, then ramp, each step repeating the last input's header.
            let last = c;
            for k in 1..=6u64 {
                let mut c = last;
                c.header.pub_count = n;
                c.header.t_pub_ns[Stage::Actuation as usize] = at(n);
                c.header.flags = flags::STALE_INPUT
                    | if k < 3 {
                        flags::HOLD
                    } else {
                        flags::RAMP_TO_NEUTRAL
                    };
                all.push(c);
                n += 1;
            }
        }
    }
    let seg = |name: &str, cmds: &[CommandSample]| {
        write_log(&d.path().join(name), |w| {
            for c in cmds {
                w.write("command", c, 0).unwrap();
            }
        })
    };
    // The second segment starts with the history a restarted logger takes back.
    let segs = [seg("a.mcap", &all[..200]), seg("b.mcap", &all[150..])];
    let live = analyze(&segs).unwrap();
    assert_eq!(live.safe_state_commands, 18);
    let merged = d.path().join("merged.mcap");
    merge_segments(&segs, &merged).unwrap();
    let offline = analyze(std::slice::from_ref(&merged)).unwrap();
    assert_eq!(offline.safe_state_commands, 18);
    let json = |s: &Summary| {
        let mut v = serde_json::to_value(s).unwrap();
        v.as_object_mut().unwrap().remove("segments");
        v
    };
    assert_eq!(json(&live), json(&offline));
    // Every publish of the run once: no hole in the publish count either.
    assert_eq!(crate::loss::logger_losses(&[merged]).unwrap(), 0);
}

/// 1 % of the samples lose 300 µs in the tremor hop, the rest run at 40 µs: the tail is
/// those samples, each with the tremor hop as its largest part and the other parts at
/// their usual 40 − 8 µs.
#[test]
fn the_tail_names_the_part_that_took_the_time() {
    let mut acc = Acc::default();
    let fast = [4_000, 9_000, 9_000, 8_000, 10_000];
    let slow = [4_000, 9_000, 9_000, 308_000, 10_000];
    for seq in 0..20_000 {
        acc.command(&command(seq, if seq % 100 == 7 { slow } else { fast }));
    }
    let slowest = acc.slowest_ns.iter().map(|r| r.0).collect();
    let t = LatencyTail::of(slowest, 200);
    assert_eq!(t.samples, 200, "{t:?}");
    assert_eq!(t.largest_part["tremor"], 200, "{t:?}");
    assert!((t.threshold_us - 340.0).abs() < 1e-9, "{t:?}");
    assert!((t.largest_part_median_us - 308.0).abs() < 1e-9, "{t:?}");
    assert!((t.rest_median_us - 32.0).abs() < 1e-9, "{t:?}");
    // A safe-state command (repeating an old header) is no response: not counted.
    let mut stale = command(20_000, slow);
    stale.header.flags |= flags::STALE_INPUT;
    acc.command(&stale);
    assert_eq!(acc.latency_on_time.count, 20_000);
}
