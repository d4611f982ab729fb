//! A deadline that wakes a WaitSet on time. iceoryx2's WaitSet timeouts go through
//! `epoll_wait`, whose timeout is whole milliseconds (rounded *up*): a stage that must act
//! 1 ms after its input stops would act at 2 ms. A Linux `timerfd` armed at an absolute
//! CLOCK_MONOTONIC time is one more file descriptor in the same WaitSet and fires to the
//! nanosecond the scheduler allows (timer slack is 1 ns, `rt::setup`).

use crate::{signals, Input, RuntimeError, Wake};
use iceoryx2::prelude::*;
use iceoryx2_bb_posix::file_descriptor::{FileDescriptor, FileDescriptorBased};
use iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing;
use std::time::Duration;
use steadytip_contract::Payload;

/// A one-shot (or periodic) CLOCK_MONOTONIC timer that a WaitSet can wait on.
#[derive(Debug)]
pub struct DeadlineTimer {
    fd: FileDescriptor,
    /// The absolute expiry it is armed at, ns (0 = disarmed): re-arming at the same time is
    /// skipped, so the syscall is made only when the deadline moves.
    armed_at_ns: std::cell::Cell<u64>,
    interval_ns: std::cell::Cell<u64>,
}

fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

impl DeadlineTimer {
    pub fn new() -> Result<DeadlineTimer, RuntimeError> {
        // SAFETY: timerfd_create takes flags only and returns a new descriptor or -1.
        let raw = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        if raw < 0 {
            return Err(RuntimeError::Bus(format!(
                "timerfd_create: {}",
                std::io::Error::last_os_error()
            )));
        }
        let fd = FileDescriptor::new(raw)
            .ok_or_else(|| RuntimeError::Bus("timerfd: not a valid descriptor".into()))?;
        Ok(DeadlineTimer {
            fd,
            armed_at_ns: std::cell::Cell::new(0),
            interval_ns: std::cell::Cell::new(0),
        })
    }

    /// Fire at `deadline_ns` (CLOCK_MONOTONIC, absolute; a time in the past fires at once),
    /// then every `interval_ns` (0 = once).
    pub fn arm_at(&self, deadline_ns: u64, interval_ns: u64) -> Result<(), RuntimeError> {
        if deadline_ns == 0 {
            return self.disarm();
        }
        if self.armed_at_ns.get() == deadline_ns && self.interval_ns.get() == interval_ns {
            return Ok(());
        }
        self.set(deadline_ns, interval_ns)?;
        self.armed_at_ns.set(deadline_ns);
        self.interval_ns.set(interval_ns);
        Ok(())
    }

    pub fn disarm(&self) -> Result<(), RuntimeError> {
        if self.armed_at_ns.get() == 0 {
            return Ok(());
        }
        self.set(0, 0)?;
        self.armed_at_ns.set(0);
        Ok(())
    }

    fn set(&self, deadline_ns: u64, interval_ns: u64) -> Result<(), RuntimeError> {
        let spec = libc::itimerspec {
            it_interval: timespec(interval_ns),
            it_value: timespec(deadline_ns),
        };
        // SAFETY: `spec` is a valid itimerspec on our stack; the old value is not requested.
        let r = unsafe {
            libc::timerfd_settime(
                self.fd.native_handle(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if r != 0 {
            return Err(RuntimeError::Bus(format!(
                "timerfd_settime: {}",
                std::io::Error::last_os_error()
            )));
        }
        Ok(())
    }

    /// Consume the expirations (the descriptor stays readable until read, and the WaitSet
    /// would keep firing). Returns how many there were since the last call.
    pub fn clear(&self) -> u64 {
        let mut n = 0u64;
        // SAFETY: reads at most 8 bytes into `n`; the descriptor is non-blocking.
        let r = unsafe {
            libc::read(
                self.fd.native_handle(),
                (&mut n as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        if r == 8 {
            // A one-shot timer that fired is disarmed by the kernel.
            if n > 0 && self.interval_ns.get() == 0 {
                self.armed_at_ns.set(0);
            }
            n
        } else {
            0
        }
    }
}

impl FileDescriptorBased for DeadlineTimer {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.fd
    }
}

impl SynchronousMultiplexing for DeadlineTimer {}

/// [`crate::wait_loop`] with a deadline: also wakes when `timer` fires (reported as
/// [`Wake::Timeout`], the input's silence having lasted until the deadline). The callback arms
/// the timer for the next deadline it cares about.
pub fn wait_loop_with_timer<T: Payload>(
    input: &Input<T>,
    timer: &DeadlineTimer,
    timeout: Duration,
    on_wake: impl FnMut(Wake) -> Result<bool, RuntimeError>,
) -> Result<(), RuntimeError> {
    wait_on(input, Some(timer), timeout, on_wake)
}

/// The loop behind [`crate::wait_loop`] and [`wait_loop_with_timer`].
pub(crate) fn wait_on<T: Payload>(
    input: &Input<T>,
    timer: Option<&DeadlineTimer>,
    timeout: Duration,
    mut on_wake: impl FnMut(Wake) -> Result<bool, RuntimeError>,
) -> Result<(), RuntimeError> {
    let listener = input
        .listener()
        .ok_or_else(|| RuntimeError::Bus(format!("{}: not a stage input", input.channel())))?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| RuntimeError::bus("create waitset", e))?;
    let data = waitset
        .attach_notification(listener)
        .map_err(|e| RuntimeError::bus("attach listener", e))?;
    let deadline = timer
        .map(|t| waitset.attach_notification(t))
        .transpose()
        .map_err(|e| RuntimeError::bus("attach timer", e))?;
    // A sample whose wake-up the last `settle` consumed is handled without waiting.
    let mut again = false;
    loop {
        let mut got_data = again;
        if !again {
            waitset
                .wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&data) {
                            got_data = true;
                        } else if let (Some(d), Some(t)) = (&deadline, timer) {
                            if id.has_event_from(d) {
                                t.clear();
                            }
                        }
                        CallbackProgression::Continue
                    },
                    timeout,
                )
                .map_err(|e| RuntimeError::bus("wait", e))?;
        }
        let mut wake = if got_data { Wake::Data } else { Wake::Timeout };
        if signals::requested() {
            wake = Wake::Signal;
        }
        if !on_wake(wake)? {
            return Ok(());
        }
        again = input.settle();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::now_ns;

    #[test]
    fn fires_at_an_absolute_deadline_and_is_cleared() {
        let t = DeadlineTimer::new().unwrap();
        assert_eq!(t.clear(), 0, "a fresh timer has not fired");
        // Far enough ahead that a loaded machine cannot reach it before the check.
        t.arm_at(now_ns() + 500_000_000, 0).unwrap();
        assert_eq!(t.clear(), 0, "not before its deadline");
        t.arm_at(now_ns() + 2_000_000, 0).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(t.clear(), 1);
        assert_eq!(t.clear(), 0, "read once, cleared");
        // Disarmed before its deadline: never fires.
        t.arm_at(now_ns() + 1_000_000, 0).unwrap();
        t.disarm().unwrap();
        std::thread::sleep(Duration::from_millis(3));
        assert_eq!(t.clear(), 0);
        // Periodic, 1 ms, from a deadline in the past: one expiration at once, then one per
        // elapsed millisecond (a stall of this test only adds elapsed time).
        let start = now_ns();
        t.arm_at(start - 1, 1_000_000).unwrap();
        std::thread::sleep(Duration::from_micros(5_500));
        let n = t.clear();
        let elapsed_ms = (now_ns() - start) / 1_000_000;
        assert!(
            n >= 6 && n <= elapsed_ms + 1,
            "{n} expirations in {elapsed_ms} ms"
        );
        t.disarm().unwrap();
        std::thread::sleep(Duration::from_millis(2));
        t.clear();
        std::thread::sleep(Duration::from_millis(2));
        assert_eq!(t.clear(), 0, "a disarmed periodic timer stops");
    }
}
