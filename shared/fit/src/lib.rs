//! Offline identification of the models the pipeline loads: the piezo hysteresis model file
//! the actuation stage inverts ([`hysteresis`]) and the sensing calibration
//! ([`calibration`]), each fitted from a recording by bounded linear least squares
//! ([`nnls`], faer underneath). Only the command-line tools link this crate: the realtime
//! services read the files it writes and never carry the fitting code or its dense linear
//! algebra.

pub mod calibration;
pub mod hysteresis;
pub mod nnls;

pub use hysteresis::{fit, Candidate, FitOptions, FitOutcome};
