//! Instruments other than the simulator process, all speaking the `raw` / `command`
//! contract like it does (docs/architecture.md: nothing downstream knows which one runs):
//!
//! - `steadytip-bridge` (`instrument = "bridge"`): a hardware front end over the wire
//!   protocol (`steadytip-wire`, docs/wire-protocol.md) on UDP or a serial line;
//! - `steadytip-replay` (`instrument = "replay"`): a recorded `raw` stream, open loop;
//! - [`emulator`]: a device that speaks the protocol from the simulator's physics, for tests
//!   and benches without hardware (`steadytip device-emulator`).

pub mod config;
pub mod emulator;
pub mod replay;

pub use config::{BridgeConfig, BridgeError, ReplayConfig, Transport};

use serde::{Deserialize, Serialize};
use steadytip_contract::{Header, RawSample};
use steadytip_runtime::hist::Percentiles;
use steadytip_wire::frame::sensor_status;
use steadytip_wire::{ClockEstimate, RxCounters, SensorFrame, SeqCounters};

/// The drive the device was last sent, moved toward a target by at most `max_step_v` per
/// frame: the safe output ramps from wherever actuation left the stacks instead of stepping
/// (from neutral, half the stroke, to zero drive at once would jolt the tip by ~60 µm).
#[derive(Debug, Clone, PartialEq)]
pub struct DriveRamp {
    last_v: [f64; 3],
    max_step_v: f64,
}

impl DriveRamp {
    /// Starts at `start_v` (what the device holds before the first command: the safe drive).
    pub fn new(start_v: [f64; 3], max_step_v: f64) -> Self {
        DriveRamp {
            last_v: start_v,
            max_step_v,
        }
    }

    /// A frame with this drive went out (a command from actuation).
    pub fn sent(&mut self, v: [f64; 3]) {
        self.last_v = v;
    }

    /// The next drive on the way to `target_v`, which is then taken as sent.
    pub fn toward(&mut self, target_v: [f64; 3]) -> [f64; 3] {
        for (v, t) in self.last_v.iter_mut().zip(target_v) {
            *v += (t - *v).clamp(-self.max_step_v, self.max_step_v);
        }
        self.last_v
    }
}

/// A sensor frame as the `raw` sample the pipeline expects (header seq and time supplied by
/// the caller: the unwrapped device seq and the device time mapped to CLOCK_MONOTONIC).
pub fn raw_from_frame(f: &SensorFrame, seq: u64, t_sample_ns: u64) -> RawSample {
    let d = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| f64::from(x)).collect() };
    let a3 = |v: &[f32; 3]| -> [f64; 3] { v.map(f64::from) };
    let mut accel_v = [0.0; 6];
    accel_v.copy_from_slice(&d(&f.accel_v));
    RawSample {
        header: Header {
            seq,
            t_sample_ns,
            ..Header::default()
        },
        accel_v,
        mag_v: a3(&f.mag_v),
        temp_v: f64::from(f.temp_v),
        tracker_tip_pos_m: a3(&f.tracker_tip_pos_m),
        tracker_handle_pos_m: a3(&f.tracker_handle_pos_m),
        tracker_handle_quat: f.tracker_handle_quat.map(f64::from),
        tracker_valid: u32::from(f.status & sensor_status::TRACKER_VALID != 0),
        // Wire protocol v1 has no gyroscope field (docs/wire-protocol.md).
        gyro_valid: 0,
        gyro_rad_s: [0.0; 3],
    }
}

/// What a device sends for a raw sample (binary32: the wire's precision).
pub fn frame_from_raw(r: &RawSample, seq: u32, device_time_ns: u64) -> SensorFrame {
    let f = |v: f64| v as f32;
    SensorFrame {
        seq,
        status: if r.tracker_valid != 0 {
            sensor_status::TRACKER_VALID
        } else {
            0
        },
        device_time_ns,
        accel_v: r.accel_v.map(f),
        mag_v: r.mag_v.map(f),
        temp_v: f(r.temp_v),
        tracker_tip_pos_m: r.tracker_tip_pos_m.map(f),
        tracker_handle_pos_m: r.tracker_handle_pos_m.map(f),
        tracker_handle_quat: r.tracker_handle_quat.map(f),
    }
}

/// The bridge's counters (`[bridge] report_file`, and its last line on stderr).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct BridgeReport {
    pub transport: String,
    /// Frames and rejects by kind, as the decoder counted them.
    pub rx: RxCounters,
    /// Lost / reordered / duplicate sensor frames, from the device seq.
    pub seq: SeqCounters,
    /// Of the lost frames, those this host dropped itself: a UDP receive buffer that filled
    /// while the bridge was stalled (kernel count, SO_RXQ_OVFL). `seq.lost − host_drops` were
    /// lost on the link or by the device.
    pub host_drops: u64,
    /// First and newest device seq received (unwrapped).
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
    /// `raw` samples published.
    pub published: u64,
    /// Sensor frames that arrived later than one period after their (mapped) sample time.
    pub late_samples: u64,
    /// Command frames sent: answering a `command`, safe output, keep-alive, the ramp at exit.
    pub commands_sent: u64,
    /// Safe output while running: a published sample went unanswered past the host timeout.
    pub safe_commands: u64,
    pub keepalives: u64,
    /// Tracking commands sent after the next sample was due (actuation's safe state repeats
    /// an old sample's header on purpose and is not counted).
    pub late_commands: u64,
    /// Tracking commands not sent: their sample was older than two periods on arrival.
    pub stale_refused: u64,
    /// Commands the motion limit cut: they asked the tip to move faster than the limit from
    /// a drive the commands themselves had set.
    pub motion_limited: u64,
    /// Commands the limit cut while the drive ramped from the bridge's own (the safe drive
    /// the device starts in, a safe output) back to the commands: the limit pacing a return,
    /// not a violation.
    pub rejoin_cuts: u64,
    /// `command` samples from a process other than the run's actuation, dropped (the owner
    /// table; process-wide count).
    pub foreign_rejected: u64,
    /// Frames of the ramp to the safe drive sent on the way out (a stop, SIGTERM, the end).
    pub shutdown_frames: u64,
    /// Command frames the link could not take (transmit buffer full).
    pub commands_dropped: u64,
    /// Frames of a type a device does not send (a command frame from the device).
    pub unexpected_frames: u64,
    /// The link failed (tty hung up, I/O error) and was reopened.
    pub link_down: u64,
    pub clock: ClockEstimate,
    /// Device sample time (mapped) → its command frame written to the link, µs.
    pub latency_us: Percentiles,
}

/// The emulated device's clock: `device_ns = device_start_ns + (mono − mono0_ns)·(1 + drift)`.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct DeviceClock {
    pub mono0_ns: u64,
    pub device_start_ns: u64,
    pub drift_ppm: f64,
}

impl DeviceClock {
    pub fn device_ns(&self, mono_ns: u64) -> u64 {
        let dt = mono_ns as f64 - self.mono0_ns as f64;
        (self.device_start_ns as f64 + dt * (1.0 + self.drift_ppm * 1e-6)).max(0.0) as u64
    }
    /// Host time of device sample `k` (device time `device_start + k·period`).
    pub fn mono_of_sample_ns(&self, k: u64) -> u64 {
        let dt = (k * steadytip_contract::PERIOD_NS) as f64 / (1.0 + self.drift_ppm * 1e-6);
        self.mono0_ns + dt.round() as u64
    }
}

/// What the device emulator did (`--report FILE`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct EmulatorReport {
    pub transport: String,
    /// Device seq of sample 0 (32-bit, as on the wire).
    pub first_seq: u32,
    /// Samples taken.
    pub samples: u64,
    /// Frames written to the link (faulty ones and flood included).
    pub frames_sent: u64,
    /// Samples not sent on purpose (`--loss`), by sample index k (seq = first_seq + k).
    pub dropped: Vec<u64>,
    /// Sent with a payload bit flipped (`--corrupt`), cut after the header (`--truncate`),
    /// labelled version 2 (`--wrong-version`): the host must drop each of them.
    pub corrupted: Vec<u64>,
    pub truncated: Vec<u64>,
    pub wrong_version: Vec<u64>,
    /// Sent after the good frame of the sample that followed them (`--reorder`).
    pub reordered: Vec<u64>,
    /// Duplicate frames of the flood sent (`--flood-frames` at `--flood-at-s`), and those
    /// the link could not take.
    pub flood_frames: u64,
    pub flood_dropped: u64,
    /// Samples whose frame the link could not take (transmit buffer full): lost too.
    pub send_failed: Vec<u64>,
    /// Samples whose frame a stream took only in part (its buffer stayed full 50 ms): lost,
    /// and a truncated frame for the host; `flood_cut` the same for flood duplicates.
    pub send_cut: Vec<u64>,
    pub flood_cut: u64,
    pub clock: DeviceClock,
    /// Command frames received (safe and keep-alives included), by kind.
    pub commands: u64,
    pub safe_commands: u64,
    pub keepalives: u64,
    /// Largest change of any stack's drive made by a safe frame, V: the host ramps to the
    /// safe drive, so at most `safe_slew_v_per_s` × one period.
    pub max_safe_step_v: f64,
    pub host_rx: RxCounters,
    /// Sample instant → its command frame received, on the host clock, µs.
    pub round_trip_us: Percentiles,
    /// True tip − intended position (`TruthSample::intended_pos_m`, simulator truth), µm RMS,
    /// over the samples the host commanded: from the run summary's warm-up after the first
    /// sample a tracking command answered, to the last one answered (`commanded_samples` of
    /// them); and the same with the manipulator at neutral (the hand's tremor). 0 for a run
    /// shorter than the warm-up.
    pub tip_error_rms_um: f64,
    pub hand_error_rms_um: f64,
    pub commanded_samples: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_safe_drive_is_reached_by_bounded_steps_and_kept() {
        let mut r = DriveRamp::new([0.0; 3], 0.5);
        r.sent([50.0, 80.0, 0.25]);
        let mut prev = [50.0, 80.0, 0.25];
        let mut frames = 0;
        loop {
            let v = r.toward([0.0; 3]);
            for i in 0..3 {
                assert!((v[i] - prev[i]).abs() <= 0.5 + 1e-12, "{prev:?} → {v:?}");
            }
            frames += 1;
            if v == [0.0; 3] {
                break;
            }
            prev = v;
            assert!(frames < 1000);
        }
        // The farthest stack (80 V at 0.5 V per frame) sets the length.
        assert_eq!(frames, 160);
        assert_eq!(r.toward([0.0; 3]), [0.0; 3]);
        // A command in between: the ramp starts from it.
        r.sent([10.0; 3]);
        assert_eq!(r.toward([0.0; 3]), [9.5; 3]);
    }
}
