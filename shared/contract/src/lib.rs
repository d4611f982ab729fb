//! The wire contract of steadytip: the only thing processes share (docs/architecture.md, principle 2).
//!
//! Every payload is fixed-size `#[repr(C)]`, carries a [`Header`] first, names its units in its
//! field names and has a stable iceoryx2 type name so that programs in other languages (the
//! iceoryx2 Python binding) can subscribe. Byte layouts are in `docs/contract.md`; the test
//! `layout_doc_matches_code` keeps that table and this file in step.

use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub mod layout;

/// Nominal sample period of the instrument: 2 kHz.
pub const PERIOD_NS: u64 = 500_000;
/// Nominal sample rate of the instrument.
pub const RATE_HZ: f64 = 1e9 / PERIOD_NS as f64;

/// Position of a stage's publish time in [`Header::t_pub_ns`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(usize)]
pub enum Stage {
    Instrument = 0,
    Sensing = 1,
    Estimation = 2,
    Tremor = 3,
    Actuation = 4,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Instrument,
        Stage::Sensing,
        Stage::Estimation,
        Stage::Tremor,
        Stage::Actuation,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Stage::Instrument => "instrument",
            Stage::Sensing => "sensing",
            Stage::Estimation => "estimation",
            Stage::Tremor => "tremor",
            Stage::Actuation => "actuation",
        }
    }
}

/// Number of stage publish stamps in every header.
pub const STAGES: usize = 5;
/// A `seq` that names no sample (`StateSample::imu_seq` before the inertial chain ran).
pub const NO_SEQ: u64 = u64::MAX;

/// Header bits. A stage ORs in what it saw; nothing clears a bit downstream.
pub mod flags {
    /// The instrument delivered this sample after its deadline (host stall): the physics is
    /// intact, the delivery was late.
    pub const LATE: u32 = 1 << 0;
    /// An input of the publishing stage was older than its deadline when this was produced.
    pub const STALE_INPUT: u32 = 1 << 1;
    /// An input value was non-finite, saturated or out of range; the output holds the last
    /// good value for the affected quantity.
    pub const INVALID_INPUT: u32 = 1 << 2;
    /// The optical tracker had no valid pose for this sample.
    pub const TRACKER_LOST: u32 = 1 << 3;
    /// Actuation is not tracking: holding the last command.
    pub const HOLD: u32 = 1 << 4;
    /// Actuation is ramping the tip to neutral.
    pub const RAMP_TO_NEUTRAL: u32 = 1 << 5;
    /// A command was clipped by the workspace, voltage or slew limit.
    pub const SATURATED: u32 = 1 << 6;
    /// The filter has not converged yet (start-up).
    pub const WARMING_UP: u32 = 1 << 7;
    /// An accelerometer channel was at its rail.
    pub const ACCEL_SATURATED: u32 = 1 << 8;
    /// The instrument's last sample of the run: downstream, silence after it is the end of
    /// the stream, not a fault (actuation does not go to its safe state).
    pub const END_OF_RUN: u32 = 1 << 9;
    /// An input failed its stage shell's guard (non-finite or physically impossible value,
    /// `seq` or sample time breaking the instrument's clock): the stage was not stepped with
    /// it, the output repeats the last good one, and actuation goes to its safe state.
    pub const CORRUPT_INPUT: u32 = 1 << 10;
    /// This sample was corrupted on purpose by fault injection (`steadytip inject --corrupt`,
    /// `[chaos] corrupts`). No stage reads it — the guards must catch the corruption from the
    /// values and the clock — it tells the log's readers which samples are not evidence (a
    /// jumped `seq` proves no input with that number was published).
    pub const INJECTED_FAULT: u32 = 1 << 11;
}

/// Common first field of every payload: 64 bytes.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[repr(C)]
pub struct Header {
    /// Instrument sample number k; every stage's output for sample k carries k.
    pub seq: u64,
    /// Instrument sample time of sample k, CLOCK_MONOTONIC, ns.
    pub t_sample_ns: u64,
    /// Publish time of each stage for this sample (index: [`Stage`]), CLOCK_MONOTONIC ns; 0 if
    /// the stage has not handled it.
    pub t_pub_ns: [u64; STAGES],
    /// [`flags`] bits.
    pub flags: u32,
    /// The publisher's count of its own sends on this channel since it started (wraps). Set
    /// by the bus at send: consecutive within one process life, so a log shows exactly which
    /// published samples it lacks, whatever the stages skipped by design.
    pub pub_count: u32,
}

impl Header {
    /// Record `stage`'s publish time of this sample, CLOCK_MONOTONIC ns: the one way a shell
    /// stamps its output.
    pub fn stamp(&mut self, stage: Stage, t_ns: u64) {
        self.t_pub_ns[stage as usize] = t_ns;
    }
}

/// Implemented by every payload, so generic code (bus, logger, replay) can handle any channel.
pub trait Payload:
    Copy + Default + core::fmt::Debug + ZeroCopySend + Serialize + JsonSchema + 'static
{
    /// The channel name relative to the instance, e.g. `raw`.
    const CHANNEL: &'static str;
    /// The iceoryx2 type name; also the MCAP schema name.
    const TYPE_NAME: &'static str;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

macro_rules! payload {
    ($ty:ident, $chan:literal, $tn:literal) => {
        impl Payload for $ty {
            const CHANNEL: &'static str = $chan;
            const TYPE_NAME: &'static str = $tn;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
}

/// Instrument → sensing: what the hardware measures, in the hardware's units.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.RawSample")]
#[repr(C)]
pub struct RawSample {
    pub header: Header,
    /// Three dual-axis accelerometers, output voltage: `[s1a, s1b, s2a, s2b, s3a, s3b]`.
    /// Sensor 1 senses body x and z, sensor 2 y and z, sensor 3 x and y (see [`ACCEL_AXES`]).
    pub accel_v: [f64; 6],
    /// Three-axis magnetometer output voltage, body x, y, z.
    pub mag_v: [f64; 3],
    /// Temperature sensor output voltage.
    pub temp_v: f64,
    /// Optical tracker: tip position, world frame, m.
    pub tracker_tip_pos_m: [f64; 3],
    /// Optical tracker: handle position (handle marker), world frame, m.
    pub tracker_handle_pos_m: [f64; 3],
    /// Optical tracker: handle orientation, world-from-body unit quaternion `[w, x, y, z]`.
    pub tracker_handle_quat: [f64; 4],
    /// 1 when the tracker saw all markers for this sample, else 0.
    pub tracker_valid: u32,
    /// 1 when the instrument has a rate gyroscope and `gyro_rad_s` holds its reading for this
    /// sample, else 0 ([NTU]'s all-accelerometer instrument has none).
    pub gyro_valid: u32,
    /// Three-axis rate gyroscope, body x, y, z, rad/s (appended last: the fields before it keep
    /// their offsets from the gyro-less layout).
    pub gyro_rad_s: [f64; 3],
}
payload!(RawSample, "raw", "steadytip.RawSample");

/// Body axis (0 = x, 1 = y, 2 = z) sensed by each entry of [`RawSample::accel_v`].
pub const ACCEL_AXES: [usize; 6] = [0, 2, 1, 2, 0, 1];

/// Sensing → estimation: calibrated SI measurements with validity.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.CalibratedSample")]
#[repr(C)]
pub struct CalibratedSample {
    pub header: Header,
    /// Specific force along each accelerometer axis (same order as `RawSample::accel_v`), m/s².
    pub accel_mps2: [f64; 6],
    /// Magnetic field, body frame, µT.
    pub mag_ut: [f64; 3],
    /// Sensor temperature, °C.
    pub temp_c: f64,
    pub tip_pos_m: [f64; 3],
    pub handle_pos_m: [f64; 3],
    pub handle_quat: [f64; 4],
    /// Bit i set: `accel_mps2[i]` is valid. Bit 8: magnetometer valid. Bit 9: tracker valid.
    /// Bit 10: gyroscope valid.
    pub valid_mask: u32,
    pub reserved: u32,
    /// Body angular rate from the instrument's gyroscope, rad/s (valid with [`VALID_GYRO`]).
    pub gyro_rad_s: [f64; 3],
}
payload!(CalibratedSample, "calibrated", "steadytip.CalibratedSample");

/// [`CalibratedSample::valid_mask`] bits beyond the six accelerometer axes.
pub const VALID_MAG: u32 = 1 << 8;
pub const VALID_TRACKER: u32 = 1 << 9;
/// Every channel of [NTU]'s instrument (which has no gyroscope).
pub const VALID_ALL: u32 = 0x3f | VALID_MAG | VALID_TRACKER;
/// The gyroscope's reading is valid (instruments that have one).
pub const VALID_GYRO: u32 = 1 << 10;

/// Estimation → tremor and actuation: the estimated motion of tip and handle.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.StateSample")]
#[repr(C)]
pub struct StateSample {
    pub header: Header,
    /// Tip, world frame.
    pub tip_pos_m: [f64; 3],
    pub tip_vel_mps: [f64; 3],
    pub tip_acc_mps2: [f64; 3],
    /// Where the tip would be with the manipulator at neutral: the hand's motion carried to the
    /// tip through the handle pose. World frame.
    pub null_tip_pos_m: [f64; 3],
    pub null_tip_vel_mps: [f64; 3],
    pub null_tip_acc_mps2: [f64; 3],
    /// Handle marker, world frame.
    pub handle_pos_m: [f64; 3],
    /// World-from-body unit quaternion `[w, x, y, z]`.
    pub handle_quat: [f64; 4],
    /// Body angular rate, rad/s.
    pub handle_rate_rad_s: [f64; 3],
    /// Inertial attitude (all-accelerometer IMU + magnetometer, quaternion Kalman filter),
    /// world-from-body `[w, x, y, z]`, world = North-West-Up with magnetic north.
    pub imu_quat: [f64; 4],
    /// Body angular rate from the estimation's rate source, drift-corrected, rad/s.
    pub imu_rate_rad_s: [f64; 3],
    /// Tip displacement in the tremor band (inertial, high-passed), world frame, m.
    pub imu_tip_disp_m: [f64; 3],
    /// The `seq` of the calibrated sample the `imu_*` fields were computed from: the previous
    /// one (`header.seq − 1`), because the inertial chain runs after `state` is published — it
    /// feeds no controller, and off the control path it costs the command no latency.
    /// [`NO_SEQ`] before the chain's first sample.
    pub imu_seq: u64,
}
payload!(StateSample, "state", "steadytip.StateSample");

/// Tremor → actuation: the intended tip position (set point) and the tremor.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.IntentSample")]
#[repr(C)]
pub struct IntentSample {
    pub header: Header,
    /// Intended (voluntary) tip position, world frame: the set point.
    pub intent_pos_m: [f64; 3],
    /// Tremor estimate at this sample, world frame.
    pub tremor_m: [f64; 3],
    /// Tremor predicted `prediction_horizon_ns` ahead.
    pub tremor_pred_m: [f64; 3],
    /// Dominant tremor frequency per axis, Hz (0 when unknown).
    pub freq_hz: [f64; 3],
    /// Tremor amplitude per axis, m.
    pub amp_m: [f64; 3],
    pub prediction_horizon_ns: u64,
}
payload!(IntentSample, "intent", "steadytip.IntentSample");

/// Actuation → instrument: piezo drive.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.CommandSample")]
#[repr(C)]
pub struct CommandSample {
    pub header: Header,
    /// Drive voltage of each of the three piezo stacks.
    pub piezo_v: [f64; 3],
    /// Commanded tip displacement from neutral, handle (body) frame, m.
    pub tip_offset_m: [f64; 3],
}
payload!(CommandSample, "command", "steadytip.CommandSample");

/// Simulator → logger and evaluation only: what really happened. No pipeline stage reads it.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.TruthSample")]
#[repr(C)]
pub struct TruthSample {
    pub header: Header,
    /// True tip position (with the manipulator's displacement), world frame.
    pub tip_pos_m: [f64; 3],
    /// Where the tip would be with the manipulator at neutral.
    pub null_tip_pos_m: [f64; 3],
    /// Where the surgeon means the tip to be (voluntary motion only).
    pub intent_pos_m: [f64; 3],
    /// Tremor (and other involuntary motion) at the tip.
    pub tremor_m: [f64; 3],
    pub handle_pos_m: [f64; 3],
    pub handle_quat: [f64; 4],
    /// Extension of each piezo stack, m.
    pub piezo_ext_m: [f64; 3],
    /// Process id of the publisher of the last command the instrument applied (0: none yet).
    /// The instrument takes commands only from the actuation process its launcher started;
    /// this field lets a log reader check that against the launcher's own record.
    pub command_pid: u32,
    /// Commands whose motion the instrument's own limit (tip speed and acceleration on its
    /// clock) cut since it started.
    pub motion_limited: u32,
}
payload!(TruthSample, "truth", "steadytip.TruthSample");

impl TruthSample {
    /// Where the tip should be: the null tip without its tremor — the intent plus the hand's
    /// slow drift, which the surgeon corrects by eye and a tremor canceller must not fight.
    /// Every tip-error figure is measured against it.
    pub fn intended_pos_m(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.null_tip_pos_m[a] - self.tremor_m[a])
    }
}

/// Each process → `health/<process>`: liveness and counters, 10 Hz.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, JsonSchema,
)]
#[type_name("steadytip.HealthSample")]
#[repr(C)]
pub struct HealthSample {
    /// `seq` counts health messages; `t_sample_ns` is the send time.
    pub header: Header,
    pub pid: u32,
    /// 0 = running, 1 = degraded (stale or invalid input seen in the last interval).
    pub state: u32,
    /// Samples handled since start.
    pub processed: u64,
    /// Outputs flagged STALE_INPUT or INVALID_INPUT since start.
    pub flagged: u64,
    /// `seq` of the newest input handled.
    pub last_seq: u64,
    /// Samples dropped on arrival since start because their publisher is not the process
    /// that owns the channel (an outside process on our channels).
    pub foreign_rejected: u64,
    /// Inputs not acted on since start because they were older than their deadline.
    pub stale_refused: u64,
    /// Commands cut by the instrument's own motion limit since start (instruments only).
    pub motion_limited: u64,
}
payload!(HealthSample, "health", "steadytip.HealthSample");

/// The processes of a pipeline, in start order (the instrument last: it sets the pace).
pub const PROCESSES: [&str; 6] = [
    "logger",
    "sensing",
    "estimation",
    "tremor",
    "actuation",
    "instrument",
];

/// The channels of the control path and the simulator, in process-graph order.
pub const CHANNELS: [&str; 6] = ["raw", "calibrated", "state", "intent", "command", "truth"];

/// The process that publishes `channel` (`health/<process>`: that process). Every other
/// publisher on a channel is foreign: subscribers given the run's owner table drop its samples.
pub fn publisher_of(channel: &str) -> Option<&str> {
    match channel {
        "raw" | "truth" => Some("instrument"),
        "calibrated" => Some("sensing"),
        "state" => Some("estimation"),
        "intent" => Some("tremor"),
        "command" => Some("actuation"),
        c => c.strip_prefix("health/"),
    }
}

/// Full iceoryx2 service name of a channel: `<instance>/<channel>`.
pub fn service_name(instance: &str, channel: &str) -> String {
    format!("{instance}/{channel}")
}

/// Health channel of one process.
pub fn health_channel(process: &str) -> String {
    format!("health/{process}")
}
