//! The `steadytip` command line: the commands (one file per verb in [`command`]), and the
//! latency baselines whose hops run as their own binary (`steadytip-hop`).

/// `println!` into a `String`: a command builds its text and `main` prints it.
macro_rules! outln {
    ($o:expr) => {
        $o.push('\n')
    };
    ($o:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($o, $($arg)*);
    }};
}

pub mod baseline;
pub mod command;
mod error;

pub use error::CliError;
