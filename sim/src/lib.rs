//! `steadytip-sim`: a simple but physically consistent simulated Micron-class instrument.
//!
//! The simulator stands in for the hardware at the `raw` / `command` boundary of the pipeline
//! (ARCHITECTURE.md): [`Instrument::sample`] returns what the sensors measure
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
//! - Determinism: everything random comes from a ChaCha8 generator seeded with
//!   [`SimConfig::seed`]. Motion parameters are drawn once in [`Instrument::new`]; the noise of
//!   sample `seq` comes from its own ChaCha stream in a fixed order (6 accelerometer channels,
//!   3 magnetometer axes, tracker tip xyz, tracker handle xyz, tracker rotation xyz), so the same
//!   config and the same interleaving of `apply` give bit-identical outputs.
//!
//! Piezo manipulator: rate-dependent modified Prandtl–Ishlinskii hysteresis, creep, a 2nd-order
//! resonance, a pure delay and amplifier limits, integrated on a sub-step grid
//! ([`piezo`], [`manipulator`]); an open-loop drive generator for identification ([`drive`]).
//!
//! Simplifications: no accelerometer cross-axis coupling, bias
//! drift or temperature dependence, a constant temperature, linearised manipulator kinematics,
//! an always-valid tracker with white noise and no latency.

pub mod config;
pub mod drive;
pub mod instrument;
pub mod manipulator;
pub mod motion;
pub mod piezo;

pub use config::{Scenario, SimConfig, SimError};
pub use drive::{Drive, DriveConfig, Waveform};
pub use instrument::{period_s, sample_time_s, Instrument, ACCEL_FD_STEP_S, G_MPS2};
pub use manipulator::{Manipulator, ManipulatorConfig};
pub use motion::{second_difference, second_difference_of, HandMotion, HandPose};
pub use piezo::{
    AmplifierConfig, CreepConfig, DelayConfig, DynamicsConfig, HysteresisConfig, PiezoModel,
    StackState,
};
