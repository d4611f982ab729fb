//! What the CLI tests share: the binary under test, running it, and the shared recordings.
// Each test file is its own crate and uses a part of this.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_steadytip");

/// `steadytip ARGS…`, waited for.
pub fn st(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().unwrap()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Exit code, stdout and stderr of `steadytip ARGS…`.
pub fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = st(args);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        stderr(&o),
    )
}

/// The project root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `sub` of the shared recordings beside the project root (see
/// `steadytip_datasets::find_data_dir`).
pub fn data_dir(sub: &str) -> PathBuf {
    steadytip_datasets::find_data_dir(Path::new(env!("CARGO_MANIFEST_DIR")), sub).unwrap_or_else(
        || panic!("../shared/data/{sub} beside the project root (or set STEADYTIP_DATA)"),
    )
}
