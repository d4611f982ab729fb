//! The `[bridge]` and `[replay]` sections of the run config.

use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Bad configuration: the message names the field.
    #[error("{0}")]
    Config(String),
    /// Bad input data (a recording that cannot be replayed): names the file.
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Io(String),
}

impl From<steadytip_wire::WireError> for BridgeError {
    fn from(e: steadytip_wire::WireError) -> Self {
        match e {
            steadytip_wire::WireError::Config(m) => BridgeError::Config(m),
            steadytip_wire::WireError::Io(m) => BridgeError::Io(m),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    #[default]
    Udp,
    /// A tty: UART, USB-CDC, or a pseudo-terminal.
    Serial,
}

/// `[bridge]`: the link to a hardware instrument front end (docs/wire-protocol.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    pub transport: Transport,
    /// UDP: the host address the device sends sensor frames to.
    pub udp_listen: String,
    /// UDP: the device address command frames go to.
    pub udp_device: String,
    /// Serial: the tty (`/dev/ttyACM0`, `/dev/ttyUSB0`, a pty slave `/dev/pts/N`).
    pub device: String,
    /// Serial: line rate, 8N1 (ignored by USB-CDC and ptys).
    pub baud: u32,
    /// The link's fixed one-way delay, subtracted when mapping device time to host time: for a
    /// UART the frame's wire time (108 bytes × 10 bits / baud = 360 µs at 3 Mbaud), µs.
    pub link_delay_us: f64,
    /// Drive sent while the host side is not commanding (safe output), V per stack.
    pub safe_piezo_v: [f64; 3],
    /// How fast the safe output moves the drive from the last command to `safe_piezo_v`, V/s
    /// (one step per sample period). Default: neutral (50 V) to zero in 50 ms, actuation's
    /// own `ramp_s` to neutral.
    pub safe_slew_v_per_s: f64,
    /// Safe output once a published sample has gone unanswered this long, ms. Actuation
    /// handles stale input itself within two periods; this is the last resort for a host
    /// side that is gone (stopped, killed, hung), so it sits above the host's stalls: on the
    /// loaded development VM a 1 ms limit sent a safe frame for ~1 % of samples during
    /// ordinary scheduling stalls, each a jolt to the safe drive.
    pub host_timeout_ms: f64,
    /// Window of the clock fit: frames per window, windows kept.
    pub clock_window_frames: usize,
    pub clock_windows: usize,
    /// Counters, clock estimate and latency as JSON, rewritten every second and at exit
    /// (empty: none).
    pub report_file: String,
    /// `[bridge.motion_limit]`: the tip speed and acceleration limit every drive passes on
    /// its way to the device, on the bridge's clock (the simulator process applies the same
    /// to its stacks). The manipulator's geometry and drive range are `[sim.manipulator]`'s:
    /// the model actuation and the device emulator drive too.
    pub motion_limit: steadytip_sim::MotionLimitConfig,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        let c = steadytip_wire::ClockSyncConfig::default();
        BridgeConfig {
            transport: Transport::Udp,
            udp_listen: "127.0.0.1:47100".into(),
            udp_device: "127.0.0.1:47101".into(),
            device: String::new(),
            baud: 3_000_000,
            link_delay_us: 0.0,
            safe_piezo_v: [0.0; 3],
            safe_slew_v_per_s: 1000.0,
            host_timeout_ms: 20.0,
            clock_window_frames: c.window_frames,
            clock_windows: c.windows,
            report_file: String::new(),
            motion_limit: Default::default(),
        }
    }
}

fn bad(field: &str, why: String) -> BridgeError {
    BridgeError::Config(format!("{field}: {why}"))
}

impl BridgeConfig {
    pub fn validate(&self) -> Result<(), BridgeError> {
        match self.transport {
            Transport::Udp => {
                for (f, v) in [
                    ("bridge.udp_listen", &self.udp_listen),
                    ("bridge.udp_device", &self.udp_device),
                ] {
                    v.parse::<SocketAddr>()
                        .map_err(|e| bad(f, format!("{v:?} is not HOST:PORT ({e})")))?;
                }
            }
            Transport::Serial => {
                if self.device.is_empty() {
                    return Err(bad(
                        "bridge.device",
                        "the tty path is required with transport = \"serial\"".into(),
                    ));
                }
            }
        }
        if !(9600..=4_000_000).contains(&self.baud) {
            return Err(bad(
                "bridge.baud",
                format!("must be 9600 … 4000000; got {}", self.baud),
            ));
        }
        if !(self.link_delay_us.is_finite() && (0.0..=1e6).contains(&self.link_delay_us)) {
            return Err(bad(
                "bridge.link_delay_us",
                format!("must be 0 … 1e6 µs; got {}", self.link_delay_us),
            ));
        }
        if let Some(v) = self.safe_piezo_v.iter().find(|v| !v.is_finite()) {
            return Err(bad(
                "bridge.safe_piezo_v",
                format!("must be finite; got {v}"),
            ));
        }
        if !(self.safe_slew_v_per_s.is_finite() && self.safe_slew_v_per_s > 0.0) {
            return Err(bad(
                "bridge.safe_slew_v_per_s",
                format!("must be > 0; got {}", self.safe_slew_v_per_s),
            ));
        }
        if !(self.host_timeout_ms.is_finite() && self.host_timeout_ms > 0.0) {
            return Err(bad(
                "bridge.host_timeout_ms",
                format!("must be > 0; got {}", self.host_timeout_ms),
            ));
        }
        self.motion_limit.validate().map_err(|e| {
            BridgeError::Config(e.to_string().replacen(
                "sim.motion_limit",
                "bridge.motion_limit",
                1,
            ))
        })?;
        if self.clock_window_frames == 0 || self.clock_windows < 2 {
            return Err(bad(
                "bridge.clock_window_frames",
                "window_frames ≥ 1 and clock_windows ≥ 2 needed for a fit".into(),
            ));
        }
        Ok(())
    }

    pub fn clock(&self) -> steadytip_wire::ClockSyncConfig {
        steadytip_wire::ClockSyncConfig {
            window_frames: self.clock_window_frames,
            windows: self.clock_windows,
            link_delay_ns: (self.link_delay_us * 1e3).round() as u64,
            ..Default::default()
        }
    }
}

/// `[replay]`: a recorded `raw` stream played back as the instrument.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// An MCAP log (its `raw` channel) or a CSV as `steadytip export --channel raw` writes it.
    pub file: String,
    /// Play again from the start at the end (else the run ends with the recording).
    pub looped: bool,
}

impl ReplayConfig {
    pub fn validate(&self) -> Result<(), BridgeError> {
        if self.file.is_empty() {
            return Err(bad(
                "replay.file",
                "a recording (.mcap or .csv) is required with instrument = \"replay\"".into(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_fields_are_named() {
        assert!(BridgeConfig::default().validate().is_ok());
        let e = |c: BridgeConfig| c.validate().unwrap_err().to_string();
        let msg = e(BridgeConfig {
            udp_listen: "localhost".into(),
            ..Default::default()
        });
        assert!(msg.contains("bridge.udp_listen"), "{msg}");
        let msg = e(BridgeConfig {
            transport: Transport::Serial,
            ..Default::default()
        });
        assert!(msg.contains("bridge.device"), "{msg}");
        let msg = e(BridgeConfig {
            baud: 12,
            ..Default::default()
        });
        assert!(msg.contains("bridge.baud"), "{msg}");
        let msg = e(BridgeConfig {
            safe_piezo_v: [0.0, f64::NAN, 0.0],
            ..Default::default()
        });
        assert!(msg.contains("bridge.safe_piezo_v"), "{msg}");
        let msg = e(BridgeConfig {
            motion_limit: steadytip_sim::MotionLimitConfig {
                max_tip_speed_m_per_s: -1.0,
                ..Default::default()
            },
            ..Default::default()
        });
        assert!(
            msg.contains("bridge.motion_limit.max_tip_speed_m_per_s"),
            "{msg}"
        );
        let msg = ReplayConfig::default().validate().unwrap_err().to_string();
        assert!(msg.contains("replay.file"), "{msg}");
    }

    #[test]
    fn a_recording_that_is_no_raw_stream_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.csv");
        std::fs::write(&p, "t,seq\n0,1\n").unwrap();
        let msg = crate::replay::load(&p).unwrap_err().to_string();
        assert!(
            msg.contains("x.csv") && msg.contains("t_sample_ns"),
            "{msg}"
        );
        std::fs::write(&p, "").unwrap();
        assert!(crate::replay::load(&p).is_err());
        let msg = crate::replay::load(&dir.path().join("missing.mcap"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("missing.mcap"), "{msg}");
    }
}
