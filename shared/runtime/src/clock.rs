//! CLOCK_MONOTONIC time and the absolute-deadline 2 kHz ticker.

/// CLOCK_MONOTONIC in ns: the time base of every header in the system.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Spin until an absolute time (the precise last part of a deadline wait).
pub fn spin_until(deadline_ns: u64) {
    while now_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// Sleep in the kernel until `spin_ns` before the deadline (the coarse part of a wait): the
/// kernel wakes us up to ~150 µs late on this VM even with 1 ns timer slack, so the rest is
/// spun ([`spin_until`]).
pub fn sleep_until_before(deadline_ns: u64, spin_ns: u64) {
    let wake = deadline_ns.saturating_sub(spin_ns);
    if now_ns() < wake {
        let ts = libc::timespec {
            tv_sec: (wake / 1_000_000_000) as libc::time_t,
            tv_nsec: (wake % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: a plain absolute sleep on a timespec we own. EINTR (a signal) just returns
        // early; the spin below and the caller's shutdown check handle it.
        unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
    }
}

/// How long before each deadline the ticker stops sleeping and spins. Measured here (10 s
/// realtime runs, side by side): 50 µs gave an on-time p99 latency of 150–270 µs, 150 µs gave
/// 115 µs, because clock_nanosleep wakes up to ~150 µs late on this VM.
pub const DEFAULT_SPIN_NS: u64 = 150_000;

/// Absolute-deadline periodic clock: tick k is due at `epoch_ns + k * period_ns`, so jitter
/// never accumulates into drift.
#[derive(Debug, Clone)]
pub struct Ticker {
    pub epoch_ns: u64,
    pub period_ns: u64,
    pub spin_ns: u64,
}

impl Ticker {
    pub fn new(epoch_ns: u64, period_ns: u64) -> Self {
        Ticker {
            epoch_ns,
            period_ns,
            spin_ns: DEFAULT_SPIN_NS,
        }
    }
    pub fn due_ns(&self, k: u64) -> u64 {
        self.epoch_ns + k * self.period_ns
    }
    /// Wait for tick k in two parts, running `early` in between (in the window that would
    /// otherwise be spun away); returns how late the tick was met, and what `early` returned.
    pub fn wait_with<R>(&self, k: u64, early: impl FnOnce() -> R) -> (u64, R) {
        let due = self.due_ns(k);
        sleep_until_before(due, self.spin_ns);
        let r = early();
        spin_until(due);
        (now_ns().saturating_sub(due), r)
    }
    /// The first tick not yet due at time `t_ns` (used to resume after a restart).
    pub fn next_tick_at(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.epoch_ns).div_ceil(self.period_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticker_never_wakes_early_and_does_not_drift() {
        let t = Ticker::new(now_ns() + 1_000_000, 500_000);
        for k in 0..20 {
            t.wait_with(k, || {});
            assert!(now_ns() >= t.due_ns(k));
        }
        assert_eq!(t.next_tick_at(t.epoch_ns), 0);
        assert_eq!(t.next_tick_at(t.epoch_ns + 1), 1);
        assert_eq!(t.next_tick_at(t.epoch_ns + 500_000), 1);
        assert_eq!(t.next_tick_at(0), 0);
    }
}
