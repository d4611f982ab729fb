//! `steadytip device-emulator`: an instrument front end on the wire protocol, from the
//! simulator's physics (steadytip_bridge::emulator), as its own process.

use super::{Execute, Outcome};
use crate::CliError;
use std::io::Write;
use steadytip_bridge::emulator::{self, EmulatorArgs};
use steadytip_bridge::BridgeError;

/// Run the device; prints `pty PATH` or `udp ADDR` on stdout when the link is open (a test
/// or the user points the bridge at it), and a summary on stderr at the end.
pub fn run(a: &EmulatorArgs) -> Result<Outcome, CliError> {
    let report = emulator::run(a, |where_| {
        let kind = if a.pty { "pty" } else { "udp" };
        println!("{kind} {where_}");
        let _ = std::io::stdout().flush();
    })
    .map_err(|e| match e {
        BridgeError::Config(m) => CliError::Usage(m),
        BridgeError::Input(m) => CliError::Input(m),
        BridgeError::Io(m) => CliError::Io(m),
    })?;
    eprintln!(
        "steadytip device-emulator: {} samples, {} frames sent ({} dropped on purpose, {} \
         corrupted, {} truncated, {} wrong version, {} reordered, {} flood); {} commands \
         received ({} safe, {} keep-alive); round trip sample → command p50 {:.1} µs, p99 \
         {:.1} µs; tip error {:.2} µm RMS (hand {:.2} µm)",
        report.samples,
        report.frames_sent,
        report.dropped.len(),
        report.corrupted.len(),
        report.truncated.len(),
        report.wrong_version.len(),
        report.reordered.len(),
        report.flood_frames,
        report.commands,
        report.safe_commands,
        report.keepalives,
        report.round_trip_us.p50,
        report.round_trip_us.p99,
        report.tip_error_rms_um,
        report.hand_error_rms_um
    );
    Ok(Outcome::report(&report, String::new()))
}

impl Execute for EmulatorArgs {
    fn run(self) -> Result<Outcome, CliError> {
        run(&self)
    }
}
