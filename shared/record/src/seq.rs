use std::collections::BTreeMap;

/// Continuity of one topic, as reported by [`SeqTracker::summary`].
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TopicStats {
    /// Distinct seqs seen.
    pub samples: u64,
    /// Lowest seq seen.
    pub first_seq: u64,
    /// Highest seq seen.
    pub last_seq: u64,
    /// Number of seqs between `first_seq` and `last_seq` never seen.
    pub gaps: u64,
    /// The missing seqs as inclusive ranges `(from_seq, to_seq)`, ascending.
    pub gap_ranges: Vec<(u64, u64)>,
    /// Seqs seen again (ignored): overlapping log segments, or a repeated delivery.
    pub duplicates: u64,
    /// Seqs that arrived after a higher one, filling a gap (or extending the start).
    pub reordered: u64,
    /// Of those, seqs that arrived more than the tracker's window behind the highest seq: not
    /// transport jitter but e.g. segments read out of order.
    pub late: u64,
}

#[derive(Debug, Clone)]
struct Topic {
    first: u64,
    last: u64,
    samples: u64,
    duplicates: u64,
    reordered: u64,
    late: u64,
    /// Missing ranges inside `first..=last`: start -> end (inclusive), disjoint, not adjacent.
    missing: BTreeMap<u64, u64>,
}

impl Topic {
    fn new(seq: u64) -> Self {
        Topic {
            first: seq,
            last: seq,
            samples: 1,
            duplicates: 0,
            reordered: 0,
            late: 0,
            missing: BTreeMap::new(),
        }
    }

    fn missing_count(&self) -> u64 {
        self.missing
            .values()
            .zip(self.missing.keys())
            .map(|(e, s)| e - s + 1)
            .sum()
    }

    fn observe(&mut self, seq: u64, window: u64) {
        if seq > self.last {
            if seq > self.last + 1 {
                self.missing.insert(self.last + 1, seq - 1);
            }
            self.last = seq;
            self.samples += 1;
            return;
        }
        let behind = self.last - seq;
        if seq < self.first {
            if seq + 1 < self.first {
                self.missing.insert(seq + 1, self.first - 1);
            }
            self.first = seq;
            self.samples += 1;
            self.reordered += 1;
            if behind > window {
                self.late += 1;
            }
            return;
        }
        // first <= seq <= last: a fill of a missing range, or a duplicate.
        let Some((&start, &end)) = self.missing.range(..=seq).next_back() else {
            self.duplicates += 1;
            return;
        };
        if seq > end {
            self.duplicates += 1;
            return;
        }
        self.missing.remove(&start);
        if start < seq {
            self.missing.insert(start, seq - 1);
        }
        if seq < end {
            self.missing.insert(seq + 1, end);
        }
        self.samples += 1;
        self.reordered += 1;
        if behind > window {
            self.late += 1;
        }
    }

    fn stats(&self) -> TopicStats {
        TopicStats {
            samples: self.samples,
            first_seq: self.first,
            last_seq: self.last,
            gaps: self.missing_count(),
            gap_ranges: self.missing.iter().map(|(&s, &e)| (s, e)).collect(),
            duplicates: self.duplicates,
            reordered: self.reordered,
            late: self.late,
        }
    }
}

/// Per-topic sequence continuity checker, for the logger (live) and for offline checks of one
/// or several log segments.
///
/// Exact rather than windowed: it keeps the set of missing ranges, so a seq that arrives late
/// (transport reordering, or segments fed out of order) always fills its gap, and a seq seen
/// before (overlapping segments) is always recognised as a duplicate and ignored. Memory grows
/// with the number of gaps, not of samples. The window (default 64) only classifies reordered
/// arrivals as [`TopicStats::late`].
///
/// Seqs are the full `header.seq` (u64), not the MCAP sequence (u32, wraps).
#[derive(Debug, Clone)]
pub struct SeqTracker {
    topics: BTreeMap<String, Topic>,
    window: u64,
}

impl Default for SeqTracker {
    fn default() -> Self {
        Self::new()
    }
}

impl SeqTracker {
    /// Default reorder window, in samples (32 ms at 2 kHz).
    pub const DEFAULT_WINDOW: u64 = 64;

    pub fn new() -> Self {
        Self::with_window(Self::DEFAULT_WINDOW)
    }

    /// A tracker counting arrivals more than `window` samples behind the newest as late.
    pub fn with_window(window: u64) -> Self {
        SeqTracker {
            topics: BTreeMap::new(),
            window,
        }
    }

    /// Records that `seq` was seen on `topic`.
    pub fn observe(&mut self, topic: &str, seq: u64) {
        match self.topics.get_mut(topic) {
            Some(t) => t.observe(seq, self.window),
            None => {
                self.topics.insert(topic.to_string(), Topic::new(seq));
            }
        }
    }

    /// Statistics of one topic, if it was seen.
    pub fn topic(&self, topic: &str) -> Option<TopicStats> {
        self.topics.get(topic).map(Topic::stats)
    }

    /// Statistics of every topic seen.
    pub fn summary(&self) -> BTreeMap<String, TopicStats> {
        self.topics
            .iter()
            .map(|(name, t)| (name.clone(), t.stats()))
            .collect()
    }

    /// All missing ranges as `(topic, from_seq, to_seq)` (inclusive), by topic then seq.
    pub fn gaps(&self) -> Vec<(String, u64, u64)> {
        self.topics
            .iter()
            .flat_map(|(name, t)| t.missing.iter().map(move |(&s, &e)| (name.clone(), s, e)))
            .collect()
    }

    /// Total missing seqs over all topics.
    pub fn total_gaps(&self) -> u64 {
        self.topics.values().map(Topic::missing_count).sum()
    }
}
