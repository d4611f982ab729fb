//! Device sequence numbers: unwrapping the 32-bit counter, and counting lost, reordered and
//! duplicate frames exactly.

use serde::{Deserialize, Serialize};

/// Seqs remembered behind the newest (a reordered frame older than this counts as `too_old`).
pub const WINDOW: u64 = 1024;
/// A jump back by more than this is a device restart, not reordering.
pub const RESET_BACK: i64 = 1 << 16;

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeqCounters {
    /// Seqs between the first and the newest frame that never arrived (a frame counted lost
    /// that arrives late moves to `reordered`).
    pub lost: u64,
    /// Frames that arrived after a later one: stale, dropped.
    pub reordered: u64,
    /// Frames whose seq was already received.
    pub duplicates: u64,
    /// Frames from further back than [`WINDOW`]: cannot be told apart, dropped.
    pub too_old: u64,
    /// Jumps back by more than [`RESET_BACK`]: the device restarted; counting starts over.
    pub resets: u64,
}

/// What to do with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqVerdict {
    /// Newer than every frame so far: publish. `gap` frames before it are missing.
    New {
        seq: u64,
        gap: u64,
    },
    Reordered(u64),
    Duplicate(u64),
    TooOld,
    /// The device restarted; this frame starts a new count (publish it).
    Reset(u64),
}

#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    newest: Option<u64>,
    first: Option<u64>,
    /// Bit `s % WINDOW` set: seq `s` (within WINDOW of `newest`) was received.
    seen: Vec<u64>,
    pub counters: SeqCounters,
}

impl SeqTracker {
    pub fn new() -> Self {
        SeqTracker {
            seen: vec![0; (WINDOW / 64) as usize],
            ..Default::default()
        }
    }

    fn bit(&mut self, s: u64) -> (usize, u64) {
        let i = s % WINDOW;
        ((i / 64) as usize, 1u64 << (i % 64))
    }

    fn mark(&mut self, s: u64) {
        let (w, m) = self.bit(s);
        self.seen[w] |= m;
    }

    fn clear(&mut self, s: u64) {
        let (w, m) = self.bit(s);
        self.seen[w] &= !m;
    }

    fn is_seen(&mut self, s: u64) -> bool {
        let (w, m) = self.bit(s);
        self.seen[w] & m != 0
    }

    /// First and newest unwrapped seq received.
    pub fn range(&self) -> Option<(u64, u64)> {
        Some((self.first?, self.newest?))
    }

    /// Classify a frame's 32-bit seq. Unwrapped seqs start at the first frame's value.
    pub fn observe(&mut self, seq32: u32) -> SeqVerdict {
        let Some(newest) = self.newest else {
            let s = u64::from(seq32);
            self.newest = Some(s);
            self.first = Some(s);
            self.mark(s);
            return SeqVerdict::New { seq: s, gap: 0 };
        };
        // Distance on the 32-bit circle: the counter wraps every 24.8 days at 2 kHz.
        let diff = i64::from(seq32.wrapping_sub(newest as u32) as i32);
        if diff > 0 {
            let s = newest + diff as u64;
            for k in (newest + 1)..s.min(newest + WINDOW + 1) {
                self.clear(k);
            }
            if diff as u64 > WINDOW {
                self.seen.iter_mut().for_each(|w| *w = 0);
            }
            self.mark(s);
            self.newest = Some(s);
            let gap = diff as u64 - 1;
            self.counters.lost += gap;
            return SeqVerdict::New { seq: s, gap };
        }
        if diff == 0 {
            self.counters.duplicates += 1;
            return SeqVerdict::Duplicate(newest);
        }
        if -diff > RESET_BACK || (newest as i64 + diff) < 0 {
            // A restarted device: start counting again from here.
            self.counters.resets += 1;
            let s = u64::from(seq32);
            self.seen.iter_mut().for_each(|w| *w = 0);
            self.newest = Some(s);
            self.first = Some(s);
            self.mark(s);
            return SeqVerdict::Reset(s);
        }
        let s = (newest as i64 + diff) as u64;
        if newest - s >= WINDOW || self.first.is_some_and(|f| s < f) {
            self.counters.too_old += 1;
            return SeqVerdict::TooOld;
        }
        if self.is_seen(s) {
            self.counters.duplicates += 1;
            SeqVerdict::Duplicate(s)
        } else {
            self.mark(s);
            self.counters.lost -= 1;
            self.counters.reordered += 1;
            SeqVerdict::Reordered(s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_gaps_reorders_duplicates_and_wraps() {
        let mut t = SeqTracker::new();
        let start = u32::MAX - 2;
        assert_eq!(
            t.observe(start),
            SeqVerdict::New {
                seq: start as u64,
                gap: 0
            }
        );
        // start+1 lost, start+2 arrives, then wraps to 0 (= start+3), 1 lost, 2 arrives.
        t.observe(start.wrapping_add(2));
        assert_eq!(
            t.observe(0),
            SeqVerdict::New {
                seq: start as u64 + 3,
                gap: 0
            }
        );
        assert_eq!(
            t.observe(2),
            SeqVerdict::New {
                seq: start as u64 + 5,
                gap: 1
            }
        );
        assert_eq!(t.counters.lost, 2);
        // The lost start+1 arrives late: reordered, no longer lost.
        assert_eq!(
            t.observe(start.wrapping_add(1)),
            SeqVerdict::Reordered(start as u64 + 1)
        );
        assert_eq!(t.observe(2), SeqVerdict::Duplicate(start as u64 + 5));
        assert_eq!(
            t.observe(start.wrapping_add(1)),
            SeqVerdict::Duplicate(start as u64 + 1)
        );
        assert_eq!(
            t.counters,
            SeqCounters {
                lost: 1,
                reordered: 1,
                duplicates: 2,
                too_old: 0,
                resets: 0
            }
        );
        // A forward jump is a gap, however long.
        assert_eq!(
            t.observe(5_000_000),
            SeqVerdict::New {
                seq: start as u64 + 5_000_003,
                gap: 4_999_997
            }
        );
    }

    #[test]
    fn a_jump_back_beyond_the_reset_distance_is_a_restart() {
        let mut t = SeqTracker::new();
        t.observe(1_000_000);
        assert_eq!(t.observe(3), SeqVerdict::Reset(3));
        assert_eq!(t.counters.resets, 1);
        assert_eq!(t.observe(4), SeqVerdict::New { seq: 4, gap: 0 });
        assert_eq!(t.counters.lost, 0);
    }
}
