//! The stale-input watchdog of a realtime stage: a thread, kept off the chain's CPU, that wakes
//! the stage's WaitSet when its input has been silent for too long.
//!
//! Why not a WaitSet timeout: on these VMs, arming and cancelling the earliest timer of a CPU
//! costs several µs (the timer hardware is reprogrammed through the hypervisor), and a stage
//! that waits with a timeout of ~1 ms holds the earliest timer of the chain's CPU exactly while
//! the chain runs. Measured side by side (`steadytip run`, 5 s each, loaded machine): the hop
//! into actuation took p50 21.6 µs with a 1.125 ms timeout, 18 µs with 3 ms and 15 µs with
//! 10–50 ms. So the stage waits with a long timeout, and this thread, whose timers live on
//! another CPU, pokes it through a socket pair attached to the same WaitSet.

use crate::clock::{now_ns, sleep_until_before};
use crate::RuntimeError;
use iceoryx2_bb_posix::socket_pair::StreamingSocket;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

struct Shared {
    /// When the stage last had fresh input (CLOCK_MONOTONIC ns); 0 = disarmed.
    last_input_ns: AtomicU64,
    stop: AtomicBool,
}

/// Pokes the stage `stale_ns` after its last fresh input, then once per `period_ns` while the
/// silence lasts: at the instants at which [`steps_owed`] counts a new safe-state step.
pub struct Watchdog {
    shared: Arc<Shared>,
    wake_rx: StreamingSocket,
    thread: Option<JoinHandle<()>>,
}

/// Safe-state steps owed at `now_ns` after fresh input at `last_input_ns`: one as soon as the
/// input is `stale_ns` old, then one more per period.
pub fn steps_owed(last_input_ns: u64, now_ns: u64, stale_ns: u64, period_ns: u64) -> u64 {
    let stale_at = last_input_ns.saturating_add(stale_ns);
    if now_ns < stale_at {
        0
    } else {
        (now_ns - stale_at) / period_ns.max(1) + 1
    }
}

impl Watchdog {
    /// Start the thread. `avoid_cpu`: the chain's CPU, which the thread keeps off when the
    /// machine has another one.
    pub fn start(
        stale_ns: u64,
        period_ns: u64,
        avoid_cpu: Option<usize>,
    ) -> Result<Watchdog, RuntimeError> {
        let (tx, rx) = StreamingSocket::create_pair()
            .map_err(|e| RuntimeError::Bus(format!("watchdog socket pair: {e:?}")))?;
        let shared = Arc::new(Shared {
            last_input_ns: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let s = shared.clone();
        let period_ns = period_ns.max(1);
        let thread = std::thread::Builder::new()
            .name("watchdog".into())
            .spawn(move || {
                if let Some(cpu) = avoid_cpu {
                    // Best effort: on a one-CPU machine the thread shares the chain's CPU.
                    let _ = crate::rt::avoid_cpu(cpu);
                }
                let mut seen_ns = 0;
                // Steps owed for the input at `seen_ns` that were already poked for.
                let mut poked = 0u64;
                while !s.stop.load(Ordering::Relaxed) {
                    let last = s.last_input_ns.load(Ordering::Acquire);
                    let now = now_ns();
                    if last == 0 {
                        sleep_until_before(now + period_ns, 0);
                        continue;
                    }
                    if last != seen_ns {
                        seen_ns = last;
                        poked = 0;
                    }
                    // One poke however many steps a late wake-up owes: the stage counts them.
                    let owed = steps_owed(last, now, stale_ns, period_ns);
                    if owed > poked {
                        // A full socket means pokes the stage has not read yet: as good.
                        let _ = tx.try_send(&[1]);
                        poked = owed;
                    }
                    // Never sleep longer than a period, so that stop is seen and fresh input
                    // re-times the next poke.
                    let next_ns = last + stale_ns + poked * period_ns;
                    sleep_until_before(next_ns.min(now + period_ns), 0);
                }
            })
            .map_err(|e| RuntimeError::Bus(format!("start watchdog thread: {e}")))?;
        Ok(Watchdog {
            shared,
            wake_rx: rx,
            thread: Some(thread),
        })
    }

    /// The stage had fresh input at `t_ns`: the next poke is `stale_ns` from now.
    pub fn fed(&self, t_ns: u64) {
        self.shared
            .last_input_ns
            .store(t_ns.max(1), Ordering::Release);
    }

    /// No pokes until the next [`Self::fed`] (after the end of the run, silence is no fault).
    pub fn disarm(&self) {
        self.shared.last_input_ns.store(0, Ordering::Release);
    }

    pub(crate) fn socket(&self) -> &StreamingSocket {
        &self.wake_rx
    }

    /// Read the pokes that woke the WaitSet, or it keeps firing.
    pub(crate) fn clear(&self) {
        let mut buf = [0u8; 64];
        while matches!(self.wake_rx.try_receive(&mut buf), Ok(n) if n > 0) {}
    }
}

impl Drop for Watchdog {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_owed_counts_one_at_the_stale_limit_then_one_per_period() {
        let (last, stale, period) = (1_000_000, 1_000_000, 500_000);
        assert_eq!(steps_owed(last, last, stale, period), 0);
        assert_eq!(steps_owed(last, last + stale - 1, stale, period), 0);
        assert_eq!(steps_owed(last, last + stale, stale, period), 1);
        assert_eq!(
            steps_owed(last, last + stale + period - 1, stale, period),
            1
        );
        assert_eq!(steps_owed(last, last + stale + period, stale, period), 2);
        // A clock that reads earlier than the input stamp owes nothing.
        assert_eq!(steps_owed(last, 0, stale, period), 0);
    }

    #[test]
    fn pokes_start_at_the_stale_limit_and_repeat_each_period_until_fed() {
        // Long enough times that a loaded test machine's scheduling delays (ms) do not matter.
        let ms = 1_000_000u64;
        let (stale, period) = (20 * ms, 10 * ms);
        let sleep = |ns: u64| std::thread::sleep(std::time::Duration::from_nanos(ns));
        let pokes = |w: &Watchdog| {
            let mut buf = [0u8; 64];
            let mut n = 0;
            while let Ok(k) = w.socket().try_receive(&mut buf) {
                if k == 0 {
                    break;
                }
                n += k;
            }
            n
        };
        let w = Watchdog::start(stale, period, None).unwrap();
        sleep(2 * period);
        assert_eq!(pokes(&w), 0, "disarmed: no pokes");
        w.fed(now_ns());
        sleep(stale / 2);
        assert_eq!(pokes(&w), 0, "before the stale limit");
        // 70 ms after the input: pokes due at 20, 30, …, 70 ms (fewer if a late wake-up
        // merged some: the stage counts steps by the clock, not by pokes).
        sleep(stale / 2 + 5 * period);
        let n = pokes(&w);
        assert!((2..=6).contains(&n), "pokes: {n}");
        // Fed again: quiet until the new stale limit.
        w.fed(now_ns());
        sleep(period / 2);
        pokes(&w);
        sleep(period / 2);
        assert_eq!(pokes(&w), 0, "fed again: quiet");
        w.disarm();
        sleep(stale + period);
        assert!(pokes(&w) <= 1, "disarmed again");
    }
}
