//! `steadytip-sim`: a simple but physically consistent simulated Micron-class instrument.
//!
//! The simulator stands in for the hardware at the `raw` / `command` boundary of the pipeline
//! (docs/architecture.md): [`Instrument::sample`] returns what the sensors measure
//! ([`RawSample`](steadytip_contract::RawSample), in volts and tracker units) together with what
//! really happened ([`TruthSample`](steadytip_contract::TruthSample)), and
//! [`Instrument::apply`] takes the piezo drive voltages of a
//! [`CommandSample`](steadytip_contract::CommandSample).
//!
//! Conventions:
//! - World frame: z up (gravity `[0, 0, −9.80665]` m/s²), x toward magnetic north. Body frame:
//!   z along the tool from the handle marker toward the tip. Quaternions are world-from-body
//!   `[w, x, y, z]`.
//! - Truth decomposition: `null_tip = intent + tremor + drift`. `intent_pos_m` is home plus the
//!   scenario's voluntary motion; `tremor_m` is `null_tip − intent − drift`, the physiological
//!   tremor alone. The slow drift (≤ 0.2 Hz) is in neither: it is involuntary, but not something
//!   the tremor filter should cancel, and it can be recovered as `null_tip − intent − tremor`.
//! - Replay (`[sim.replay]`, [`replay`]): the null tip follows a real recording instead;
//!   `tremor_m` is then its zero-phase 6–16 Hz band-pass (the tremor scoring reference), `intent_pos_m`
//!   the recording minus that, and drift and jerks are zero.
//! - Truth: `tremor_m` carries the physiological tremor plus the myoclonic jerks (the
//!   involuntary motion the pipeline should cancel); the slow drift is in neither intent nor
//!   tremor.
//! - Determinism: everything random comes from ChaCha8 generators seeded with
//!   [`SimConfig::seed`]. Motion parameters are drawn once in [`Instrument::new`]; jerks and
//!   tracker dropouts are Poisson events hashed per one-second slot (pure functions of time);
//!   the white noise of sample `seq` comes from its own ChaCha stream in a fixed order
//!   (6 accelerometer channels, 3 magnetometer axes, temperature, tracker tip xyz, tracker
//!   handle xyz, tracker rotation xyz); the IMU's random walk and bias instability come from one
//!   sequential stream advanced in 10 ms blocks. So the same config and the same interleaving
//!   of `apply` give bit-identical outputs, and [`Instrument::fast_forward`] gives exactly what
//!   sampling every skipped seq would have.
//! - Sensor errors (`[sim.imu.*]`, `[sim.tracker.*]`) are silent: the pipeline's sensing stage
//!   keeps its nominal calibration and sees a mis-calibrated, noisy, drifting sensor, as with
//!   hardware.
//!
//! Piezo manipulator: rate-dependent modified Prandtl–Ishlinskii hysteresis, creep, a 2nd-order
//! resonance, a pure delay and amplifier limits, integrated on a sub-step grid
//! ([`piezo`], [`manipulator`]); an open-loop drive generator for identification ([`drive`]).
//!
//! Simplifications: linearised manipulator kinematics.

pub mod config;
pub mod drive;
pub mod imu;
pub mod instrument;
pub mod manipulator;
pub mod motion;
pub mod motion_limit;
pub mod piezo;
pub mod replay;
pub mod scenarios;
pub mod tracker;
pub mod validate;

pub use config::{CalibrationConfig, JerkConfig, Scenario, SimConfig, SimError};
pub use drive::{Drive, DriveConfig, Waveform};
pub use imu::{ImuConfig, ImuModel, G_MPS2};
pub use instrument::{period_s, sample_time_s, Instrument, ACCEL_FD_STEP_S};
pub use manipulator::{Manipulator, ManipulatorConfig};
pub use motion::{
    calibration_schedule, second_difference, second_difference_of, CalMotion, CalSegment,
    HandMotion, HandPose,
};
pub use motion_limit::{
    CommandGate, Limited, MotionLimit, MotionLimitConfig, Verdict, MAX_COMMAND_AGE_NS,
};
pub use piezo::{
    AmplifierConfig, CreepConfig, DelayConfig, DynamicsConfig, HysteresisConfig, PiezoModel,
    StackState,
};
pub use replay::{Replay, ReplayConfig, ReplayEnd, ReplayOrientation};
pub use tracker::TrackerConfig;
