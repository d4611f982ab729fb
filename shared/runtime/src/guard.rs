//! What every stage shell checks before it lets a sample into its stage, and the corruption
//! `steadytip inject --corrupt` makes a process apply to its own output to test that check.
//!
//! The guard (a pure state machine, no clock, no I/O) refuses a sample whose values are
//! non-finite or physically impossible for a handheld instrument in front of its tracker, or
//! whose header breaks the instrument's clock: `seq` going back or jumping without its sample
//! time moving by the same number of periods, or sample time going backwards. A legitimate
//! gap (a restarted instrument resumes on its original clock, a full queue drops the oldest
//! samples, a host stall delivers owed samples late) keeps `t_sample = epoch + seq · period`,
//! so it passes.

use crate::{ClockMode, RuntimeError};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use steadytip_contract::{
    flags, CalibratedSample, Header, IntentSample, Payload, RawSample, StateSample, PERIOD_NS,
};

/// Largest position magnitude a sample may carry, m: the instrument works within centimetres
/// of the tracker's origin; a metre is already impossible.
pub const MAX_POS_M: f64 = 1.0;
/// Largest tip or handle speed, m/s (a hand moves at most a few m/s).
pub const MAX_SPEED_MPS: f64 = 20.0;
/// Largest raw sensor voltage, V (the ADXL-203 and the magnetometer run on 5 V).
pub const MAX_RAW_V: f64 = 50.0;
/// Largest quaternion component (unit quaternions have |q_i| ≤ 1; 2 leaves room for an
/// unnormalised but usable estimate).
pub const MAX_QUAT: f64 = 2.0;
/// Largest calibrated acceleration, m/s² (100 g: far beyond the sensor's range).
pub const MAX_ACCEL_MPS2: f64 = 1000.0;
/// Largest body angular rate, rad/s (≈ 16 turns a second: no hand turns an instrument so fast).
pub const MAX_RATE_RAD_S: f64 = 100.0;
/// How far the sample time may be from `seq · period` after the last accepted sample, ns:
/// half a period, so an instrument with jittery hardware timestamps still passes.
pub const CLOCK_TOLERANCE_NS: u64 = PERIOD_NS / 2;

/// A payload the guard can check and the corruption can overwrite.
pub trait Checked: Payload {
    /// Calls `f(value, max_abs)` for every value with a physical bound.
    fn bounded_values(&self, f: &mut dyn FnMut(f64, f64));
    /// The values an `nan` / `out_of_range` corruption overwrites.
    fn primary_values(&mut self) -> Vec<&mut f64>;
}

fn each(f: &mut dyn FnMut(f64, f64), v: &[f64], max: f64) {
    for x in v {
        f(*x, max);
    }
}

impl Checked for RawSample {
    fn bounded_values(&self, f: &mut dyn FnMut(f64, f64)) {
        each(f, &self.accel_v, MAX_RAW_V);
        each(f, &self.mag_v, MAX_RAW_V);
        each(f, &[self.temp_v], MAX_RAW_V);
        // A tracker that lost the markers reports NaN poses with tracker_valid = 0: that is
        // an occlusion, which sensing flags TRACKER_LOST, not a corrupt sample.
        if self.tracker_valid != 0 {
            each(f, &self.tracker_tip_pos_m, MAX_POS_M);
            each(f, &self.tracker_handle_pos_m, MAX_POS_M);
            each(f, &self.tracker_handle_quat, MAX_QUAT);
        }
        // An instrument without a gyroscope may leave its field at anything.
        if self.gyro_valid != 0 {
            each(f, &self.gyro_rad_s, MAX_RATE_RAD_S);
        }
    }
    fn primary_values(&mut self) -> Vec<&mut f64> {
        self.accel_v
            .iter_mut()
            .chain(self.tracker_tip_pos_m.iter_mut())
            .collect()
    }
}

impl Checked for CalibratedSample {
    fn bounded_values(&self, f: &mut dyn FnMut(f64, f64)) {
        each(f, &self.accel_mps2, MAX_ACCEL_MPS2);
        each(f, &self.tip_pos_m, MAX_POS_M);
        each(f, &self.handle_pos_m, MAX_POS_M);
        each(f, &self.handle_quat, MAX_QUAT);
        each(f, &self.gyro_rad_s, MAX_RATE_RAD_S);
    }
    fn primary_values(&mut self) -> Vec<&mut f64> {
        self.tip_pos_m
            .iter_mut()
            .chain(self.handle_pos_m.iter_mut())
            .collect()
    }
}

impl Checked for StateSample {
    fn bounded_values(&self, f: &mut dyn FnMut(f64, f64)) {
        each(f, &self.tip_pos_m, MAX_POS_M);
        each(f, &self.null_tip_pos_m, MAX_POS_M);
        each(f, &self.handle_pos_m, MAX_POS_M);
        each(f, &self.tip_vel_mps, MAX_SPEED_MPS);
        each(f, &self.null_tip_vel_mps, MAX_SPEED_MPS);
        each(f, &self.handle_quat, MAX_QUAT);
    }
    fn primary_values(&mut self) -> Vec<&mut f64> {
        self.tip_pos_m
            .iter_mut()
            .chain(self.null_tip_pos_m.iter_mut())
            .collect()
    }
}

impl Checked for IntentSample {
    fn bounded_values(&self, f: &mut dyn FnMut(f64, f64)) {
        each(f, &self.intent_pos_m, MAX_POS_M);
        each(f, &self.tremor_m, MAX_POS_M);
        each(f, &self.tremor_pred_m, MAX_POS_M);
    }
    fn primary_values(&mut self) -> Vec<&mut f64> {
        self.intent_pos_m
            .iter_mut()
            .chain(self.tremor_pred_m.iter_mut())
            .collect()
    }
}

/// Why the guard refused a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    NonFinite,
    OutOfRange,
    /// `seq` not after the last accepted one, or moved by a different number of periods than
    /// the sample time.
    SeqJump,
    TimeBackwards,
}

/// Consecutive refused samples, each on the clock of the one before, after which the guard
/// takes their clock as the reference: 1 s. Without it a stage restarted while its input was
/// corrupt (first sample = the reference) would refuse the clean stream for ever; with it a
/// lasting clock change fails safe for a second, then resumes.
pub const RESYNC_SAMPLES: u64 = 2000;

/// Checks one input channel of a stage.
#[derive(Debug, Clone, Default)]
pub struct InputGuard {
    /// (seq, t_sample_ns) of the last accepted sample.
    last: Option<(u64, u64)>,
    /// The clock the refused samples run on: (seq, t_sample_ns) of the latest, and how many
    /// in a row agreed with it.
    candidate: Option<(u64, u64, u64)>,
    pub refused: u64,
    /// Realtime: sample k is due at `epoch + k·period`, which the check holds the stream to.
    /// Lockstep: a sample's time is when the instrument produced it (after the previous
    /// command), on no grid, so only the order of `seq` and time is checked.
    on_grid: bool,
}

fn on_clock(prev: (u64, u64), seq: u64, t_ns: u64, on_grid: bool) -> Result<(), Refusal> {
    let (pseq, pt) = prev;
    if t_ns < pt {
        return Err(Refusal::TimeBackwards);
    }
    if seq <= pseq {
        return Err(Refusal::SeqJump);
    }
    if !on_grid {
        return Ok(());
    }
    let expected = (seq - pseq).saturating_mul(PERIOD_NS);
    if (t_ns - pt).abs_diff(expected) > CLOCK_TOLERANCE_NS {
        return Err(Refusal::SeqJump);
    }
    Ok(())
}

impl InputGuard {
    pub fn new(mode: ClockMode) -> InputGuard {
        InputGuard {
            on_grid: mode == ClockMode::Realtime,
            ..InputGuard::default()
        }
    }

    /// Accept or refuse `s`. Only accepted samples move the reference the next one is
    /// compared with, so a corrupt run of samples is refused as a whole.
    pub fn check<T: Checked>(&mut self, s: &T) -> Result<(), Refusal> {
        let (seq, t) = (s.header().seq, s.header().t_sample_ns);
        let r = self.judge(s);
        match r {
            Ok(()) => {
                self.last = Some((seq, t));
                self.candidate = None;
            }
            Err(Refusal::SeqJump | Refusal::TimeBackwards) => {
                let run = match self.candidate {
                    Some((cs, ct, n)) if on_clock((cs, ct), seq, t, self.on_grid).is_ok() => n + 1,
                    _ => 1,
                };
                if run >= RESYNC_SAMPLES {
                    self.last = Some((seq, t));
                    self.candidate = None;
                    return Ok(());
                }
                self.candidate = Some((seq, t, run));
                self.refused += 1;
            }
            Err(_) => self.refused += 1,
        }
        r
    }

    fn judge<T: Checked>(&self, s: &T) -> Result<(), Refusal> {
        let mut worst = Ok(());
        s.bounded_values(&mut |v, max| {
            if !v.is_finite() {
                worst = Err(Refusal::NonFinite);
            } else if v.abs() > max && worst.is_ok() {
                worst = Err(Refusal::OutOfRange);
            }
        });
        worst?;
        let h = s.header();
        match self.last {
            Some(prev) => on_clock(prev, h.seq, h.t_sample_ns, self.on_grid),
            None => Ok(()),
        }
    }
}

/// The flags a refused sample's output carries.
pub const REFUSED_FLAGS: u32 = flags::INVALID_INPUT | flags::CORRUPT_INPUT;

/// Ways an injected fault corrupts a process's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CorruptMode {
    /// The primary values become NaN.
    Nan,
    /// The primary values become 1000 (m or V): physically impossible.
    OutOfRange,
    /// `seq` jumps ahead by a million, the sample time does not.
    SeqJump,
    /// The sample time goes 10 ms back.
    TimeBackwards,
}

impl CorruptMode {
    pub const ALL: [CorruptMode; 4] = [
        CorruptMode::Nan,
        CorruptMode::OutOfRange,
        CorruptMode::SeqJump,
        CorruptMode::TimeBackwards,
    ];

    pub fn name(self) -> &'static str {
        match self {
            CorruptMode::Nan => "nan",
            CorruptMode::OutOfRange => "out_of_range",
            CorruptMode::SeqJump => "seq_jump",
            CorruptMode::TimeBackwards => "time_backwards",
        }
    }

    pub fn parse(s: &str) -> Result<CorruptMode, RuntimeError> {
        CorruptMode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| RuntimeError::Config {
                path: "corrupt mode".into(),
                msg: format!("{s:?}: expected one of nan, out_of_range, seq_jump, time_backwards"),
            })
    }

    fn code(self) -> u32 {
        self as u32 + 1
    }

    fn from_code(c: u32) -> Option<CorruptMode> {
        CorruptMode::ALL.into_iter().find(|m| m.code() == c)
    }

    /// Corrupt one outgoing sample.
    pub fn apply<T: Checked>(self, s: &mut T) {
        s.header_mut().flags |= flags::INJECTED_FAULT;
        match self {
            CorruptMode::Nan => s.primary_values().into_iter().for_each(|v| *v = f64::NAN),
            CorruptMode::OutOfRange => s.primary_values().into_iter().for_each(|v| *v = 1000.0),
            CorruptMode::SeqJump => {
                let h: &mut Header = s.header_mut();
                h.seq = h.seq.wrapping_add(1_000_000);
            }
            CorruptMode::TimeBackwards => {
                let h: &mut Header = s.header_mut();
                h.t_sample_ns = h.t_sample_ns.saturating_sub(10_000_000);
            }
        }
    }
}

// ---- The corruption request, delivered by a queued realtime signal ----
//
// `steadytip inject --corrupt` and the launcher's `[[faults]] action = "corrupt"` send
// `CORRUPT_SIGNAL` with `sigqueue`, the value carrying mode and length; the handler stores
// when the corruption ends. Every shell honours it on its own output: the corruption happens
// inside the target process, through its one publisher (a second publisher is refused by
// design).

/// SIGRTMIN + 2 (glibc keeps SIGRTMIN and SIGRTMIN + 1 for its threads on some systems).
pub fn corrupt_signal() -> libc::c_int {
    libc::SIGRTMIN() + 2
}

/// Longest corruption one request can ask for, ms (fits the 20 bits of the signal value).
pub const MAX_CORRUPT_MS: u32 = (1 << 20) - 1;

static CORRUPT_UNTIL_NS: AtomicU64 = AtomicU64::new(0);
static CORRUPT_MODE: AtomicU32 = AtomicU32::new(0);

/// The signal value of a request: mode in the top bits, length in ms in the low 20.
pub fn encode_request(mode: CorruptMode, for_ms: u32) -> i32 {
    ((mode.code() << 20) | for_ms.min(MAX_CORRUPT_MS)) as i32
}

fn decode_request(v: i32) -> Option<(CorruptMode, u32)> {
    let v = v as u32;
    Some((CorruptMode::from_code(v >> 20)?, v & MAX_CORRUPT_MS))
}

extern "C" fn on_corrupt(_sig: libc::c_int, info: *mut libc::siginfo_t, _ctx: *mut libc::c_void) {
    // SAFETY: the kernel passes a valid siginfo for an SA_SIGINFO handler; si_value is set by
    // sigqueue (a plain kill leaves it 0, which decodes to no request).
    let value = unsafe { (*info).si_value().sival_ptr as usize as i32 };
    if let Some((mode, ms)) = decode_request(value) {
        // clock_gettime is async-signal-safe.
        let now = crate::clock::now_ns();
        CORRUPT_MODE.store(mode.code(), Ordering::Relaxed);
        CORRUPT_UNTIL_NS.store(now + u64::from(ms) * 1_000_000, Ordering::Release);
    }
}

/// Listen for corruption requests (every shell does, at start).
pub fn install_corrupt_handler() {
    // SAFETY: installs an SA_SIGINFO handler that only touches atomics and the clock.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_corrupt as *const () as usize;
        sa.sa_flags = libc::SA_SIGINFO | libc::SA_RESTART;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(corrupt_signal(), &sa, std::ptr::null_mut());
    }
}

/// The corruption this process must apply to the output it publishes at `now_ns`, if any.
pub fn active_corruption(now_ns: u64) -> Option<CorruptMode> {
    if now_ns < CORRUPT_UNTIL_NS.load(Ordering::Acquire) {
        CorruptMode::from_code(CORRUPT_MODE.load(Ordering::Relaxed))
    } else {
        None
    }
}

/// Ask process `pid` to corrupt its output for `for_ms`.
pub fn request_corruption(pid: i32, mode: CorruptMode, for_ms: u32) -> std::io::Result<()> {
    let value = libc::sigval {
        sival_ptr: encode_request(mode, for_ms) as isize as *mut libc::c_void,
    };
    // SAFETY: sigqueue takes a pid, a signal number and a value by copy.
    if unsafe { libc::sigqueue(pid, corrupt_signal(), value) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(seq: u64) -> RawSample {
        let mut r = RawSample::default();
        r.header.seq = seq;
        r.header.t_sample_ns = 7_000_000 + seq * PERIOD_NS;
        r.accel_v = [2.5; 6];
        r.tracker_valid = 1;
        r.tracker_tip_pos_m = [0.01, 0.02, 0.1];
        r.tracker_handle_quat = [1.0, 0.0, 0.0, 0.0];
        r
    }

    #[test]
    fn good_samples_and_clock_consistent_gaps_pass() {
        let mut g = InputGuard::new(ClockMode::Realtime);
        for k in 0..10 {
            assert_eq!(g.check(&raw(k)), Ok(()));
        }
        // A restarted instrument resumes 400 samples later on the same clock.
        assert_eq!(g.check(&raw(410)), Ok(()));
        // An occluded tracker reports NaN with tracker_valid = 0: not corrupt.
        let mut r = raw(411);
        r.tracker_valid = 0;
        r.tracker_tip_pos_m = [f64::NAN; 3];
        assert_eq!(g.check(&r), Ok(()));
        assert_eq!(g.refused, 0);
    }

    #[test]
    fn every_corruption_mode_is_refused_and_the_clean_stream_resumes() {
        for mode in CorruptMode::ALL {
            let mut g = InputGuard::new(ClockMode::Realtime);
            for k in 0..5 {
                g.check(&raw(k)).unwrap();
            }
            for k in 5..25 {
                let mut r = raw(k);
                mode.apply(&mut r);
                assert_ne!(r.header.flags & flags::INJECTED_FAULT, 0);
                // The guard must catch it from the sample itself, not from the marker.
                r.header.flags &= !flags::INJECTED_FAULT;
                let e = g.check(&r).unwrap_err();
                let want: &[Refusal] = match mode {
                    CorruptMode::Nan => &[Refusal::NonFinite],
                    CorruptMode::OutOfRange => &[Refusal::OutOfRange],
                    CorruptMode::SeqJump => &[Refusal::SeqJump],
                    // 10 ms back: behind the last good sample, then (20 samples on) level
                    // with it but 20 periods short.
                    CorruptMode::TimeBackwards => &[Refusal::TimeBackwards, Refusal::SeqJump],
                };
                assert!(want.contains(&e), "{mode:?} at {k}: {e:?}");
            }
            assert_eq!(g.refused, 20);
            // The corruption ends: the next clean sample is consistent with the last good one.
            assert_eq!(g.check(&raw(25)), Ok(()), "{mode:?}");
        }
    }

    #[test]
    fn a_lasting_clock_change_is_taken_after_a_second() {
        let mut g = InputGuard::new(ClockMode::Realtime);
        g.check(&raw(0)).unwrap();
        // From here on seq is a million ahead (a guard that took a corrupt sample as its
        // reference sees the clean stream like this).
        let jumped = |k: u64| {
            let mut r = raw(k);
            r.header.seq += 1_000_000;
            r
        };
        for k in 1..RESYNC_SAMPLES {
            assert!(g.check(&jumped(k)).is_err(), "{k}");
        }
        assert_eq!(g.check(&jumped(RESYNC_SAMPLES)), Ok(()));
        assert_eq!(g.check(&jumped(RESYNC_SAMPLES + 1)), Ok(()));
        // Values are never resynchronised: NaN stays refused however long it lasts.
        let mut r = jumped(RESYNC_SAMPLES + 2);
        r.accel_v[0] = f64::NAN;
        assert_eq!(g.check(&r), Err(Refusal::NonFinite));
    }

    #[test]
    fn lockstep_checks_order_not_the_grid() {
        // Lockstep stamps a sample when it is produced: any spacing, never backwards.
        let mut g = InputGuard::new(ClockMode::Lockstep);
        let mut r = raw(0);
        assert!(g.check(&r).is_ok());
        for (seq, dt) in [(1, 37_000), (2, 3 * PERIOD_NS), (3, 1)] {
            r.header.seq = seq;
            r.header.t_sample_ns += dt;
            assert!(g.check(&r).is_ok(), "seq {seq}");
        }
        r.header.t_sample_ns -= 1;
        r.header.seq = 4;
        assert_eq!(g.check(&r), Err(Refusal::TimeBackwards));
        r.header.t_sample_ns += 10;
        r.header.seq = 3;
        assert_eq!(g.check(&r), Err(Refusal::SeqJump));
    }

    #[test]
    fn seq_without_time_and_repeats_are_refused() {
        let mut g = InputGuard::new(ClockMode::Realtime);
        g.check(&raw(10)).unwrap();
        assert_eq!(g.check(&raw(10)), Err(Refusal::SeqJump));
        let mut r = raw(11);
        r.header.t_sample_ns += PERIOD_NS; // a period off
        assert_eq!(g.check(&r), Err(Refusal::SeqJump));
        let mut r = raw(11);
        r.header.t_sample_ns += PERIOD_NS / 4; // jitter within tolerance
        assert_eq!(g.check(&r), Ok(()));
    }

    #[test]
    fn every_output_type_is_checked_on_its_primary_values() {
        fn refused<T: Checked + Default>(mode: CorruptMode) -> bool {
            let mut s = T::default();
            mode.apply(&mut s);
            InputGuard::new(ClockMode::Realtime).check(&s).is_err()
        }
        for mode in [CorruptMode::Nan, CorruptMode::OutOfRange] {
            assert!(refused::<RawSample>(mode));
            assert!(refused::<CalibratedSample>(mode));
            assert!(refused::<StateSample>(mode));
            assert!(refused::<IntentSample>(mode));
        }
    }

    #[test]
    fn requests_round_trip_through_the_signal_value() {
        for mode in CorruptMode::ALL {
            assert_eq!(
                decode_request(encode_request(mode, 1234)),
                Some((mode, 1234))
            );
            assert_eq!(CorruptMode::parse(mode.name()).unwrap(), mode);
        }
        assert_eq!(decode_request(0), None, "a plain kill is no request");
        assert!(CorruptMode::parse("zero").is_err());
    }

    #[test]
    fn a_queued_signal_turns_corruption_on_for_its_length() {
        install_corrupt_handler();
        let now = crate::clock::now_ns();
        assert_eq!(active_corruption(now), None);
        request_corruption(std::process::id() as i32, CorruptMode::SeqJump, 200).unwrap();
        // Delivered to this process (some thread) at once; allow a moment.
        let t0 = std::time::Instant::now();
        while active_corruption(crate::clock::now_ns()).is_none()
            && t0.elapsed() < std::time::Duration::from_secs(2)
        {
            std::thread::yield_now();
        }
        let now = crate::clock::now_ns();
        assert_eq!(active_corruption(now), Some(CorruptMode::SeqJump));
        assert_eq!(
            active_corruption(now + 300_000_000),
            None,
            "ends after 200 ms"
        );
    }
}
