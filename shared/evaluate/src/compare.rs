//! Compare the stage outputs of two logs sample by sample, ignoring only the wall-clock
//! fields (`header.t_sample_ns`, `header.t_pub_ns`), which no two runs share, and the
//! transport's `header.pub_count` (an in-process run has no bus).

use crate::EvalError;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use steadytip_contract::CHANNELS;
use steadytip_record::read_messages;

#[derive(Debug, Clone, Serialize, Default)]
pub struct ChannelDiff {
    pub left: usize,
    pub right: usize,
    pub identical: usize,
    /// First differing sample: (seq, left JSON, right JSON).
    pub first_difference: Option<(u64, String, String)>,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct Comparison {
    pub identical: bool,
    pub channels: BTreeMap<String, ChannelDiff>,
}

fn load(path: &Path) -> Result<BTreeMap<String, BTreeMap<u64, Value>>, EvalError> {
    let mut out: BTreeMap<String, BTreeMap<u64, Value>> = BTreeMap::new();
    for m in read_messages(path)? {
        let m = m?;
        if !CHANNELS.contains(&m.topic.as_str()) {
            continue;
        }
        let mut v = m.json()?;
        let seq = v["header"]["seq"].as_u64().unwrap_or(m.seq as u64);
        if let Some(h) = v.get_mut("header").and_then(Value::as_object_mut) {
            h.remove("t_sample_ns");
            h.remove("t_pub_ns");
            h.remove("pub_count");
        }
        // The first occurrence of a seq is the tracking output; repeats are safe-state commands.
        out.entry(m.topic.clone())
            .or_default()
            .entry(seq)
            .or_insert(v);
    }
    Ok(out)
}

/// Compare two logs channel by channel. JSON numbers round-trip f64 exactly (serde_json's
/// shortest representation), so equal JSON means bit-identical values.
pub fn compare(left: &Path, right: &Path) -> Result<Comparison, EvalError> {
    let (a, b) = (load(left)?, load(right)?);
    let mut c = Comparison {
        identical: true,
        ..Comparison::default()
    };
    for ch in CHANNELS {
        let empty = BTreeMap::new();
        let (la, lb) = (a.get(ch).unwrap_or(&empty), b.get(ch).unwrap_or(&empty));
        let mut d = ChannelDiff {
            left: la.len(),
            right: lb.len(),
            ..ChannelDiff::default()
        };
        for (seq, va) in la {
            match lb.get(seq) {
                Some(vb) if vb == va => d.identical += 1,
                other => {
                    if d.first_difference.is_none() {
                        d.first_difference = Some((
                            *seq,
                            va.to_string(),
                            other
                                .map(|v| v.to_string())
                                .unwrap_or_else(|| "(missing)".into()),
                        ));
                    }
                }
            }
        }
        if d.identical != d.left || d.left != d.right {
            c.identical = false;
        }
        c.channels.insert(ch.to_string(), d);
    }
    Ok(c)
}
