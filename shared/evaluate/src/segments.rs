//! The segments a run's logger wrote (a restarted logger starts a new one): finding them,
//! reading each message once across their overlap, and merging them into one log.

use crate::EvalError;
use std::collections::{HashMap, HashSet, VecDeque};
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use steadytip_record::{read_messages, LogOptions, LogWriter};

/// Duplicates between segments are the publisher history a restarted logger takes back: at
/// most this many samples per publisher, and a channel admits at most four publishers.
const DEDUP_WINDOW: usize =
    steadytip_runtime::bus::HISTORY_SAMPLES * steadytip_runtime::bus::MAX_PUBLISHERS;

/// Messages already read, by topic and full content, within the last [`DEDUP_WINDOW`] of each
/// topic. Content, not `(seq, sample time)`: a safe-state command repeats the last normal
/// command's header but is a message of its own (its publish time and count differ).
#[derive(Default)]
pub struct Dedup {
    topics: HashMap<String, (VecDeque<u64>, HashSet<u64>)>,
}

impl Dedup {
    /// True the first time this message (topic and bytes) is seen.
    pub fn first_time(&mut self, topic: &str, data: &[u8]) -> bool {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        data.hash(&mut h);
        let key = h.finish();
        let (order, set) = self.topics.entry(topic.to_string()).or_default();
        if !set.insert(key) {
            return false;
        }
        order.push_back(key);
        if order.len() > DEDUP_WINDOW {
            if let Some(old) = order.pop_front() {
                set.remove(&old);
            }
        }
        true
    }
}

/// Write the segments of a run as one log at `out`: one segment is moved, several are merged
/// with their overlap (a restarted logger's history) written once.
pub fn merge_segments(segments: &[PathBuf], out: &Path) -> Result<(), EvalError> {
    // The user named this file for this run's log: an older file there is replaced.
    if out.exists() {
        std::fs::remove_file(out)
            .map_err(|e| EvalError::Io(format!("replace {}: {e}", out.display())))?;
    }
    if let [one] = segments {
        if std::fs::rename(one, out).is_ok() {
            return Ok(());
        }
    }
    let mut writer = LogWriter::create(out, LogOptions::default())?;
    let mut dedup = Dedup::default();
    for path in segments {
        let mut reader = read_messages(path)?;
        while let Some(m) = reader.next() {
            let m = m?;
            if !dedup.first_time(&m.topic, &m.data) {
                continue;
            }
            let schema = reader
                .channel(m.channel_id)
                .and_then(|c| reader.schema(c.schema_id))
                .map(|s| s.data.clone())
                .unwrap_or_default();
            writer.write_json(
                &m.topic,
                &m.schema_name,
                &schema,
                &m.data,
                m.seq,
                m.log_time_ns,
                m.publish_time_ns,
            )?;
        }
    }
    writer.finish()?;
    Ok(())
}

/// The segment files of a run folder, in the order the logger wrote them.
pub fn segments_in(dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| EvalError::Io(format!("read {}: {e}", dir.display())))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("segment-") && n.ends_with(".mcap"))
        })
        .collect();
    v.sort();
    Ok(v)
}
