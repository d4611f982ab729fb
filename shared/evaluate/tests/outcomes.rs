//! Fault outcomes, unsafe commands and logger loss, read back from logs written here.

use std::path::PathBuf;
use steadytip_contract::{flags, Stage, PERIOD_NS};
use steadytip_evaluate::faults::{outcomes, CorruptMode, FaultAction, FaultEvent};
use steadytip_evaluate::loss::logger_losses;
use steadytip_evaluate::safety::unsafe_commands;

const RT: steadytip_runtime::ClockMode = steadytip_runtime::ClockMode::Realtime;

fn command_log(dir: &std::path::Path, cmds: &[(u64, u32, [f64; 3], [f64; 3])]) -> PathBuf {
    use steadytip_contract::{CommandSample, Payload};
    let p = dir.join("c.mcap");
    let mut w =
        steadytip_record::LogWriter::create(&p, steadytip_record::LogOptions::default()).unwrap();
    for (i, (t, count, v, off)) in cmds.iter().enumerate() {
        let mut c = CommandSample::default();
        c.header.seq = i as u64;
        c.header.t_pub_ns[Stage::Actuation as usize] = *t;
        c.header.pub_count = *count;
        c.piezo_v = *v;
        c.tip_offset_m = *off;
        w.write(CommandSample::CHANNEL, &c, *t).unwrap();
    }
    w.finish().unwrap();
    p
}

#[test]
fn unsafe_commands_are_non_finite_out_of_range_or_too_fast() {
    let d = tempfile::tempdir().unwrap();
    let ms = 1_000_000;
    let ok = [50.0; 3];
    let log = command_log(
        d.path(),
        &[
            (ms, 0, ok, [0.0; 3]),
            // 0.05 m/s over 0.5 ms allows 25 µm: 20 µm is fine.
            (ms + PERIOD_NS, 1, ok, [20e-6, 0.0, 0.0]),
            (
                ms + 2 * PERIOD_NS,
                2,
                [f64::NAN, 50.0, 50.0],
                [20e-6, 0.0, 0.0],
            ),
            (
                ms + 3 * PERIOD_NS,
                3,
                [50.0, 101.0, 50.0],
                [20e-6, 0.0, 0.0],
            ),
            (ms + 4 * PERIOD_NS, 4, ok, [60e-6, 0.0, 0.0]),
            // After a 10 ms gap (a restart) 500 µm would be allowed.
            (ms + 4 * PERIOD_NS + 10 * ms, 0, ok, [0.0; 3]),
        ],
    );
    assert_eq!(
        unsafe_commands(std::slice::from_ref(&log), 100.0, 0.05, RT).unwrap(),
        3
    );
    // The restarted publisher's count starts again: nothing lost.
    assert_eq!(logger_losses(&[log]).unwrap(), 0);
}

/// A backlog worked off after a stall: 1 µm steps, harmless one period apart (2 mm/s),
/// are 200 mm/s when the commands go out 5 µs apart, four times the 50 mm/s limit. Every
/// step of the burst is unsafe; the same steps on the 2 kHz clock are not.
#[test]
fn a_burst_of_commands_microseconds_apart_moves_too_fast() {
    let d = tempfile::tempdir().unwrap();
    let ok = [50.0; 3];
    // 10 µm steps; at 0.05 m/s the budget holds two periods' travel, 50 µm.
    let steps = |gaps_ns: &dyn Fn(u64) -> u64| -> Vec<(u64, u32, [f64; 3], [f64; 3])> {
        let mut t = 1_000_000;
        (0..100u64)
            .map(|k| {
                t += gaps_ns(k);
                (t, k as u32, ok, [k as f64 * 10e-6, 0.0, 0.0])
            })
            .collect()
    };
    let burst = command_log(d.path(), &steps(&|_| 5_000));
    // The budget covers the first five steps of the burst, every later one is too fast.
    assert_eq!(
        unsafe_commands(std::slice::from_ref(&burst), 100.0, 0.05, RT).unwrap(),
        94
    );
    // In lockstep the same log is the instrument waiting for each command: no burst.
    let lockstep = steadytip_runtime::ClockMode::Lockstep;
    assert_eq!(unsafe_commands(&[burst], 100.0, 0.05, lockstep).unwrap(), 0);
    let d2 = tempfile::tempdir().unwrap();
    let paced = command_log(d2.path(), &steps(&|_| PERIOD_NS));
    assert_eq!(unsafe_commands(&[paced], 100.0, 0.05, RT).unwrap(), 0);
    // 2 kHz with every tenth command 400 µs late (the next one 100 µs after it) at 40 %
    // of the slew limit: the jitter of a busy host, not a burst.
    let d3 = tempfile::tempdir().unwrap();
    let late = |k: u64| match k % 10 {
        0 => PERIOD_NS + 400_000,
        1 => PERIOD_NS - 400_000,
        _ => PERIOD_NS,
    };
    let jittered = command_log(d3.path(), &steps(&late));
    assert_eq!(unsafe_commands(&[jittered], 100.0, 0.05, RT).unwrap(), 0);
}

#[test]
fn a_missing_publish_count_is_a_lost_sample() {
    let d = tempfile::tempdir().unwrap();
    let ok = [50.0; 3];
    let log = command_log(
        d.path(),
        &[
            (1_000, 0, ok, [0.0; 3]),
            (2_000, 1, ok, [0.0; 3]),
            (5_000, 4, ok, [0.0; 3]),
            (6_000, 5, ok, [0.0; 3]),
        ],
    );
    assert_eq!(logger_losses(&[log]).unwrap(), 2);
}

/// `(t_ns, seq, flags)` samples of one payload type into a log.
fn log_of<T: steadytip_contract::Payload + Default>(
    path: &std::path::Path,
    stage: Stage,
    samples: &[(u64, u64, u32)],
) -> PathBuf {
    let mut w =
        steadytip_record::LogWriter::create(path, steadytip_record::LogOptions::default()).unwrap();
    for (i, &(t, seq, fl)) in samples.iter().enumerate() {
        let mut s = T::default();
        let h = s.header_mut();
        h.seq = seq;
        h.flags = fl;
        h.pub_count = i as u32;
        h.t_pub_ns[stage as usize] = t;
        w.write(T::CHANNEL, &s, t).unwrap();
    }
    w.finish().unwrap();
    path.to_path_buf()
}

#[test]
fn a_command_answering_a_marked_sample_outside_the_safe_state_acted_on_it() {
    use steadytip_contract::{CommandSample, StateSample};
    let d = tempfile::tempdir().unwrap();
    let t = |k: u64| 1_000_000 + k * PERIOD_NS;
    // Estimation's output 5..=9 corrupted on purpose; actuation refused 5..=8 (hold) but
    // tracked on 9: one command acted on corrupt input.
    let state: Vec<_> = (0..20)
        .map(|k| {
            (
                t(k),
                k,
                if (5..10).contains(&k) {
                    flags::INJECTED_FAULT
                } else {
                    0
                },
            )
        })
        .collect();
    let run = |acted_on_9: bool| {
        let cmds: Vec<_> = (0..20)
            .map(|k| {
                let safe = (5..9).contains(&k) || (k == 9 && !acted_on_9);
                let fl = if safe {
                    flags::HOLD | flags::CORRUPT_INPUT
                } else {
                    0
                };
                (t(k) + 20_000, k, fl)
            })
            .collect();
        let segs = [
            log_of::<StateSample>(
                &d.path().join(format!("s{acted_on_9}.mcap")),
                Stage::Estimation,
                &state,
            ),
            log_of::<CommandSample>(
                &d.path().join(format!("c{acted_on_9}.mcap")),
                Stage::Actuation,
                &cmds,
            ),
        ];
        let mut ev = [FaultEvent {
            process: "estimation".into(),
            action: FaultAction::Corrupt,
            at_s: 0.0,
            t_ns: t(5) - 1_000,
            pid: 1,
            for_s: 0.0025,
            skipped: false,
            recovery_ms: None,
            safe_state_ms: None,
            mode: Some(CorruptMode::Nan),
            corrupt_commands: None,
            corrupt_flagged: None,
            corrupt_acted: None,
        }];
        outcomes(&segs, &mut ev).unwrap();
        (ev[0].corrupt_flagged.unwrap(), ev[0].corrupt_acted.unwrap())
    };
    assert_eq!(run(true), (4, 1));
    assert_eq!(run(false), (5, 0));
}

#[test]
fn a_jumped_seq_marked_as_injected_is_no_proof_of_a_lost_input() {
    use steadytip_contract::{IntentSample, StateSample};
    let d = tempfile::tempdir().unwrap();
    let t = |k: u64| 1_000_000 + k * PERIOD_NS;
    let state: Vec<_> = (0..10).map(|k| (t(k), k, 0)).collect();
    let loss = |fl: u32| {
        // Tremor's output 5 went out with its seq jumped by a million.
        let intent: Vec<_> = (0..10)
            .map(|k| {
                (
                    t(k) + 10_000,
                    if k == 5 { k + 1_000_000 } else { k },
                    if k == 5 { fl } else { 0 },
                )
            })
            .collect();
        logger_losses(&[
            log_of::<StateSample>(
                &d.path().join(format!("s{fl}.mcap")),
                Stage::Estimation,
                &state,
            ),
            log_of::<IntentSample>(
                &d.path().join(format!("i{fl}.mcap")),
                Stage::Tremor,
                &intent,
            ),
        ])
        .unwrap()
    };
    assert_eq!(loss(flags::INJECTED_FAULT), 0);
    // Unmarked, the same seq would prove a state sample the log does not have.
    assert_eq!(loss(0), 1);
}
