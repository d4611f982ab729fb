//! The run's owner table: which process id may publish each channel. The launcher writes it
//! (`<run folder>/owners`, replaced atomically at every start and restart of a process) and
//! hands its path to every process (`--owners`); a subscriber given it drops every sample
//! whose iceoryx2 publisher node belongs to another process, and counts it
//! ([`foreign_rejected`]).
//!
//! The threat this covers (docs/architecture.md, "Who may publish"): a stray local process of
//! the same user on our channels — a tool left running, another run's process, a test client —
//! that takes a channel's publisher slot, for example in the window a killed actuation leaves.
//! It does not cover a hostile process of the same user: that one can ptrace the pipeline's processes or write the
//! shared memory directly. Other users cannot open the channels at all (owner-only modes).
//!
//! Format: one `<process> <pid>` per line. The file is small and read only when a sample
//! comes from a pid the table does not list for its channel, and then only if the file was
//! replaced since the last read, so a foreign publisher's flood costs one
//! `stat` per sample and the owner's samples cost nothing.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static FOREIGN_REJECTED: AtomicU64 = AtomicU64::new(0);

/// Samples this process dropped because a foreign process published them.
pub fn foreign_rejected() -> u64 {
    FOREIGN_REJECTED.load(Ordering::Relaxed)
}

/// Count one sample dropped as foreign: for a process that reads with
/// [`Input::recv_any`](crate::Input::recv_any) (to learn the publisher's pid) and drops the
/// foreign ones itself, so they count as `recv` would have counted them.
pub fn count_foreign() {
    FOREIGN_REJECTED.fetch_add(1, Ordering::Relaxed);
}

#[derive(Debug)]
pub struct Owners {
    path: PathBuf,
    table: RefCell<Table>,
}

#[derive(Debug, Default)]
struct Table {
    /// Identity of the file last read: inode, change time (ns) and size. An inode alone can
    /// come back (the replaced file's number is free for the next one).
    id: (u64, i64, i64, u64),
    pids: BTreeMap<String, u32>,
}

impl Owners {
    /// The table at `path`; read now, and again whenever it is replaced. A missing or
    /// unreadable file is an empty table: every sample is foreign until the launcher writes it.
    pub fn open(path: &Path) -> Owners {
        let o = Owners {
            path: path.to_path_buf(),
            table: RefCell::new(Table::default()),
        };
        o.reload();
        o
    }

    /// Write the table atomically (a new file renamed over the old one, so a reader sees the
    /// old table or the new one, never a partial one).
    pub fn write(path: &Path, owners: &[(&str, u32)]) -> std::io::Result<()> {
        let text: String = owners
            .iter()
            .map(|(p, pid)| format!("{p} {pid}\n"))
            .collect();
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, path)
    }

    fn reload(&self) {
        let Ok(meta) = std::fs::metadata(&self.path) else {
            return;
        };
        let id = (meta.ino(), meta.ctime(), meta.ctime_nsec(), meta.size());
        let mut t = self.table.borrow_mut();
        if id == t.id {
            return;
        }
        let Ok(text) = std::fs::read_to_string(&self.path) else {
            return;
        };
        t.id = id;
        t.pids = parse(&text);
    }

    /// Whether `pid` is the process that owns `process`'s channels now.
    pub fn accepts(&self, process: &str, pid: u32) -> bool {
        if self.table.borrow().pids.get(process) == Some(&pid) {
            return true;
        }
        self.reload();
        self.table.borrow().pids.get(process) == Some(&pid)
    }
}

fn parse(text: &str) -> BTreeMap<String, u32> {
    text.lines()
        .filter_map(|l| {
            let (name, pid) = l.split_once(' ')?;
            Some((name.to_string(), pid.trim().parse().ok()?))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replaced_table_is_read_again_and_a_stranger_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("owners");
        let o = Owners::open(&path);
        assert!(
            !o.accepts("actuation", 10),
            "no table yet: nobody owns anything"
        );
        Owners::write(&path, &[("actuation", 10), ("instrument", 11)]).unwrap();
        assert!(o.accepts("actuation", 10));
        assert!(
            !o.accepts("actuation", 11),
            "the instrument does not own actuation's channel"
        );
        assert!(!o.accepts("actuation", 12));
        // A restart: the new pid owns the channel, the old one no longer does.
        Owners::write(&path, &[("actuation", 12), ("instrument", 11)]).unwrap();
        assert!(o.accepts("actuation", 12));
        assert!(!o.accepts("actuation", 10));
    }

    #[test]
    fn garbage_lines_are_ignored() {
        let t = parse("actuation 5\nnonsense\nsensing x\n\ntremor 7\n");
        assert_eq!(t.len(), 2);
        assert_eq!(t["actuation"], 5);
        assert_eq!(t["tremor"], 7);
    }
}
