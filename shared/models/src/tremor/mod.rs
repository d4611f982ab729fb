//! Tremor stage: split the null-tip motion into intent (set point) and tremor, and predict the
//! tremor over the actuation latency.
//!
//! One filter per axis, chosen by `[tremor] filter = "…"`; each is a pure scalar state machine
//! in its own module (seed `000_ca09d11054bbfd15.txt`, "Zero Phase Filtering" onwards):
//!
//! | `filter`   | module       | what                                                         |
//! |------------|--------------|--------------------------------------------------------------|
//! | `flc`      | [`flc`]      | Fourier linear combiner at a known frequency, M harmonics     |
//! | `wflc`     | [`flc`]      | weighted-frequency FLC (adaptive frequency, kept in band)     |
//! | `wflc_flc` | [`flc`]      | two-stage WFLC + FLC                                          |
//! | `bmflc`    | [`flc`]      | band-limited multiple FLC over a fixed grid                   |
//! | `kf`       | [`kf`]       | Kalman resonator bank + integrated-random-walk voluntary motion |
//! | `bandpass` | [`bandpass`] | classical causal Butterworth band-pass (the lagging baseline) |
//! | `apcbp`    | [`bandpass`] | adaptive phase-compensating band-pass, frequency from a WFLC  |
//! | `awf`      | [`awf`]      | adaptive Wiener FIR trained online on the zero-phase reference (default: best measured) |
//!
//! The intent is the position minus the tremor estimate. Every filter works at any sample rate:
//! their parameters are times, frequencies and continuous-time noise intensities.

pub mod awf;
pub mod bandpass;
pub mod common;
pub mod flc;
pub mod kf;
pub mod zerophase;

pub use awf::{Awf, AwfConfig};
pub use bandpass::{Apcbp, ApcbpConfig, BandPass, BandPassConfig};
pub use common::AxisEstimate;
pub use flc::{Bmflc, BmflcConfig, Flc, FlcConfig, Wflc, WflcConfig};
pub use kf::{KfConfig, ResonatorKf};

use crate::error::{below_nyquist, non_negative, path, positive, ModelError};
use serde::{Deserialize, Serialize};
use steadytip_contract::{flags, IntentSample, StateSample};

/// Which tremor filter the stage runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FilterKind {
    Flc,
    Wflc,
    WflcFlc,
    Bmflc,
    Kf,
    Bandpass,
    Apcbp,
    #[default]
    Awf,
}

impl FilterKind {
    pub const ALL: [FilterKind; 8] = [
        FilterKind::Flc,
        FilterKind::Wflc,
        FilterKind::WflcFlc,
        FilterKind::Bmflc,
        FilterKind::Kf,
        FilterKind::Bandpass,
        FilterKind::Apcbp,
        FilterKind::Awf,
    ];

    /// The config name (`filter = "…"`).
    pub fn name(self) -> &'static str {
        match self {
            FilterKind::Flc => "flc",
            FilterKind::Wflc => "wflc",
            FilterKind::WflcFlc => "wflc_flc",
            FilterKind::Bmflc => "bmflc",
            FilterKind::Kf => "kf",
            FilterKind::Bandpass => "bandpass",
            FilterKind::Apcbp => "apcbp",
            FilterKind::Awf => "awf",
        }
    }

    pub fn from_name(s: &str) -> Option<FilterKind> {
        Self::ALL.into_iter().find(|k| k.name() == s)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TremorConfig {
    pub rate_hz: f64,
    pub filter: FilterKind,
    /// Actuation latency the tremor is predicted over, ms (`tremor_pred_m`).
    pub latency_ms: f64,
    /// Corner of the causal high-pass that removes voluntary motion (≤ 1–2 Hz) before the
    /// FLC family and the adaptive band-pass, Hz.
    pub cutoff_hz: f64,
    /// Time constant of the tremor amplitude and frequency estimates, s: a few tremor
    /// periods, so that they follow bursts but do not ripple at the tremor frequency.
    pub amp_window_s: f64,
    /// An axis is flagged WARMING_UP for this long after its start or a reset, s.
    pub warmup_s: f64,
    /// A tremor estimate larger than this is not tremor (≤ 50 µm RMS): the axis filter is
    /// reset and warms up again, m.
    pub max_tremor_m: f64,
    pub flc: FlcConfig,
    pub wflc: WflcConfig,
    /// The two-stage WFLC + FLC (`flc_adapt_s` > 0).
    pub wflc_flc: WflcConfig,
    pub bmflc: BmflcConfig,
    pub kf: KfConfig,
    pub bandpass: BandPassConfig,
    pub apcbp: ApcbpConfig,
    pub awf: AwfConfig,
}

impl Default for TremorConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2000.0,
            filter: FilterKind::default(),
            latency_ms: 2.0,
            cutoff_hz: 2.0,
            amp_window_s: 0.5,
            warmup_s: 2.0,
            max_tremor_m: 1e-3,
            flc: FlcConfig::default(),
            wflc: WflcConfig::default(),
            wflc_flc: WflcConfig {
                adapt_s: 0.3,
                flc_adapt_s: 0.05,
                ..WflcConfig::default()
            },
            bmflc: BmflcConfig::default(),
            kf: KfConfig::default(),
            bandpass: BandPassConfig::default(),
            apcbp: ApcbpConfig::default(),
            awf: AwfConfig::default(),
        }
    }
}

impl TremorConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("tremor")
    }

    /// Validates with field names under `section`; builds the chosen filter once, so that
    /// everything its constructor refuses is refused here too.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "rate_hz"), self.rate_hz)?;
        below_nyquist(&path(s, "cutoff_hz"), self.cutoff_hz, self.rate_hz)?;
        non_negative(&path(s, "latency_ms"), self.latency_ms)?;
        if self.latency_ms > 50.0 {
            return Err(ModelError::invalid(
                path(s, "latency_ms"),
                format!("must be <= 50 ms: beyond that tremor is not predictable (got {})", self.latency_ms),
            ));
        }
        positive(&path(s, "amp_window_s"), self.amp_window_s)?;
        non_negative(&path(s, "warmup_s"), self.warmup_s)?;
        positive(&path(s, "max_tremor_m"), self.max_tremor_m)?;
        AxisFilter::new(self).map(|_| ()).map_err(|e| match e {
            ModelError::InvalidConfig { field, reason } => ModelError::InvalidConfig {
                field: path(s, &field),
                reason,
            },
        })
    }

    /// The prediction horizon, s.
    pub fn horizon_s(&self) -> f64 {
        self.latency_ms * 1e-3
    }
}

/// One axis of the chosen filter (enum dispatch: no allocation, `Clone` + `PartialEq` for the
/// deterministic pipeline).
#[derive(Debug, Clone, PartialEq)]
pub enum AxisFilter {
    Flc(Flc),
    Wflc(Wflc),
    Bmflc(Bmflc),
    Kf(ResonatorKf),
    Bandpass(BandPass),
    Apcbp(Box<Apcbp>),
    Awf(Awf),
}

impl AxisFilter {
    /// Builds the filter `cfg.filter` with `cfg`'s rate, latency and parameters (no check of
    /// the stage-level fields; [`TremorConfig::validate`] does those). Errors name the field
    /// relative to the `[tremor]` section.
    pub fn new(cfg: &TremorConfig) -> Result<Self, ModelError> {
        let (r, h, aw, hp) = (cfg.rate_hz, cfg.horizon_s(), cfg.amp_window_s, cfg.cutoff_hz);
        positive("rate_hz", r)?;
        below_nyquist("cutoff_hz", hp, r)?;
        positive("amp_window_s", aw)?;
        Ok(match cfg.filter {
            FilterKind::Flc => AxisFilter::Flc(Flc::new(&cfg.flc, r, hp, h, aw)?),
            FilterKind::Wflc => AxisFilter::Wflc(Wflc::new(&cfg.wflc, r, hp, h, aw)?),
            FilterKind::WflcFlc => {
                if cfg.wflc_flc.flc_adapt_s <= 0.0 {
                    return Err(ModelError::invalid(
                        "wflc_flc.flc_adapt_s",
                        "must be > 0: it is the second stage",
                    ));
                }
                AxisFilter::Wflc(
                    Wflc::new(&cfg.wflc_flc, r, hp, h, aw).map_err(|e| rename(e, "wflc", "wflc_flc"))?,
                )
            }
            FilterKind::Bmflc => AxisFilter::Bmflc(Bmflc::new(&cfg.bmflc, r, hp, h, aw)?),
            FilterKind::Kf => AxisFilter::Kf(ResonatorKf::new(&cfg.kf, r, h, aw)?),
            FilterKind::Bandpass => AxisFilter::Bandpass(BandPass::new(&cfg.bandpass, r, h, aw)?),
            FilterKind::Apcbp => AxisFilter::Apcbp(Box::new(Apcbp::new(&cfg.apcbp, r, hp, h, aw)?)),
            FilterKind::Awf => AxisFilter::Awf(Awf::new(&cfg.awf, r, h, aw)?),
        })
    }

    /// Feeds one position sample; the estimate may use it (it is sample k's own estimate).
    #[inline]
    pub fn step(&mut self, x: f64) -> AxisEstimate {
        match self {
            AxisFilter::Flc(f) => f.step(x),
            AxisFilter::Wflc(f) => f.step(x),
            AxisFilter::Bmflc(f) => f.step(x),
            AxisFilter::Kf(f) => f.step(x),
            AxisFilter::Bandpass(f) => f.step(x),
            AxisFilter::Apcbp(f) => f.step(x),
            AxisFilter::Awf(f) => f.step(x),
        }
    }
}

fn rename(e: ModelError, from: &str, to: &str) -> ModelError {
    match e {
        ModelError::InvalidConfig { field, reason } => ModelError::InvalidConfig {
            field: field.replacen(from, to, 1),
            reason,
        },
    }
}

/// The tremor stage: per axis intended position, tremor, predicted tremor, frequency and
/// amplitude; WARMING_UP while an axis has not run `warmup_s` since its start or reset.
#[derive(Debug, Clone, PartialEq)]
pub struct TremorFilter {
    /// A filter in its initial state, cloned to reset an axis.
    fresh: AxisFilter,
    axes: [AxisFilter; 3],
    /// Samples each axis has run since its start or reset.
    age: [u64; 3],
    warmup_samples: u64,
    max_tremor_m: f64,
    horizon_ns: u64,
    last: IntentSample,
}

impl TremorFilter {
    pub fn new(cfg: &TremorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let fresh = AxisFilter::new(cfg)?;
        Ok(Self {
            axes: [fresh.clone(), fresh.clone(), fresh.clone()],
            fresh,
            age: [0; 3],
            warmup_samples: (cfg.warmup_s * cfg.rate_hz).ceil() as u64,
            max_tremor_m: cfg.max_tremor_m,
            horizon_ns: (cfg.latency_ms * 1e6).round() as u64,
            last: IntentSample::default(),
        })
    }

    pub fn step(&mut self, state: &StateSample) -> IntentSample {
        let x = state.null_tip_pos_m;
        if !x.iter().all(|v| v.is_finite()) {
            let mut out = self.last;
            out.header = state.header;
            out.header.flags |= flags::INVALID_INPUT;
            return out;
        }
        let mut out = IntentSample {
            header: state.header,
            prediction_horizon_ns: self.horizon_ns,
            ..Default::default()
        };
        for i in 0..3 {
            let mut e = self.axes[i].step(x[i]);
            let sane = [e.tremor, e.pred, e.freq_hz, e.amp].iter().all(|v| v.is_finite())
                && e.tremor.abs() <= self.max_tremor_m
                && e.pred.abs() <= self.max_tremor_m;
            if !sane {
                // A jump the tracker made, or a filter thrown off: start this axis afresh
                // rather than command a millimetre of "tremor".
                self.axes[i] = self.fresh.clone();
                self.age[i] = 0;
                e = self.axes[i].step(x[i]);
                if !(e.tremor.is_finite() && e.tremor.abs() <= self.max_tremor_m) {
                    e = AxisEstimate::default();
                }
            }
            self.age[i] = self.age[i].saturating_add(1);
            out.tremor_m[i] = e.tremor;
            out.tremor_pred_m[i] = e.pred;
            out.intent_pos_m[i] = x[i] - e.tremor;
            out.freq_hz[i] = e.freq_hz;
            out.amp_m[i] = e.amp;
        }
        if self.age.iter().any(|a| *a < self.warmup_samples) {
            out.header.flags |= flags::WARMING_UP;
        }
        self.last = out;
        out
    }
}
