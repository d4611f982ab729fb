//! Tremor stage: split the null-tip motion into intent (set point) and tremor, and predict the
//! tremor over the actuation latency.
//!
//! One filter per axis, chosen by `[tremor] filter = "…"`; each is a pure scalar state machine
//! in its own module ([NTU], "Zero Phase Filtering" onwards):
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
//! | `awf3`     | [`awf`]      | the same with all three axes in every axis's regressor        |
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
    Awf3,
}

impl FilterKind {
    pub const ALL: [FilterKind; 9] = [
        FilterKind::Flc,
        FilterKind::Wflc,
        FilterKind::WflcFlc,
        FilterKind::Bmflc,
        FilterKind::Kf,
        FilterKind::Bandpass,
        FilterKind::Apcbp,
        FilterKind::Awf,
        FilterKind::Awf3,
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
            FilterKind::Awf3 => "awf3",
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
    /// Band of the causal band-pass that follows that high-pass for the FLC family and the
    /// adaptive band-pass, Hz; `[]` = none (high-pass only).
    pub prefilter_band_hz: Vec<f64>,
    /// Time constant of the tremor amplitude and frequency estimates, s: a few tremor
    /// periods, so that they follow bursts but do not ripple at the tremor frequency.
    pub amp_window_s: f64,
    /// An axis is flagged WARMING_UP for this long after its start or a reset, s.
    pub warmup_s: f64,
    /// A tremor estimate larger than this is not tremor (≤ 50 µm RMS): the axis filter is
    /// reset and warms up again, m.
    pub max_tremor_m: f64,
    /// A sample-to-sample step larger than this is a tracker jump, not motion (the M2S2
    /// artefact rule: 1 mm in one sample): the axis filter is reset, m.
    pub max_step_m: f64,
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
            prefilter_band_hz: vec![6.0, 16.0],
            amp_window_s: 0.5,
            warmup_s: 2.0,
            max_tremor_m: 1e-3,
            max_step_m: 1e-3,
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
                format!(
                    "must be <= 50 ms: beyond that tremor is not predictable (got {})",
                    self.latency_ms
                ),
            ));
        }
        positive(&path(s, "amp_window_s"), self.amp_window_s)?;
        non_negative(&path(s, "warmup_s"), self.warmup_s)?;
        positive(&path(s, "max_tremor_m"), self.max_tremor_m)?;
        positive(&path(s, "max_step_m"), self.max_step_m)?;
        TremorBank::new(self).map(|_| ()).map_err(|e| match e {
            ModelError::InvalidConfig { field, reason } => ModelError::InvalidConfig {
                field: path(s, &field),
                reason,
            },
            other => other,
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
        let (r, h, aw) = (cfg.rate_hz, cfg.horizon_s(), cfg.amp_window_s);
        positive("rate_hz", r)?;
        below_nyquist("cutoff_hz", cfg.cutoff_hz, r)?;
        let band = match cfg.prefilter_band_hz[..] {
            [] => None,
            [lo, hi] if lo > 0.0 && lo < hi && hi < r / 2.0 => Some([lo, hi]),
            _ => {
                return Err(ModelError::invalid(
                    "prefilter_band_hz",
                    format!(
                        "must be [] or [low, high] with 0 < low < high < rate/2 (got {:?})",
                        cfg.prefilter_band_hz
                    ),
                ))
            }
        };
        let hp = &common::Prefilter {
            cutoff_hz: cfg.cutoff_hz,
            band_hz: band,
        };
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
                    Wflc::new(&cfg.wflc_flc, r, hp, h, aw)
                        .map_err(|e| rename(e, "wflc", "wflc_flc"))?,
                )
            }
            FilterKind::Bmflc => AxisFilter::Bmflc(Bmflc::new(&cfg.bmflc, r, hp, h, aw)?),
            FilterKind::Kf => AxisFilter::Kf(ResonatorKf::new(&cfg.kf, r, aw)?),
            FilterKind::Bandpass => AxisFilter::Bandpass(BandPass::new(&cfg.bandpass, r, h, aw)?),
            FilterKind::Apcbp => AxisFilter::Apcbp(Box::new(Apcbp::new(&cfg.apcbp, r, hp, h, aw)?)),
            FilterKind::Awf => AxisFilter::Awf(Awf::new(&cfg.awf, 1, r, h, aw)?),
            FilterKind::Awf3 => {
                return Err(ModelError::invalid(
                    "filter",
                    "awf3 filters the three axes jointly: use TremorBank",
                ))
            }
        })
    }

    /// For filters with periodic heavy updates (the AWF at high rates): which samples they
    /// fall on, so that the stage can spread its three axes' updates over different samples.
    pub fn set_update_phase(&mut self, phase: usize) {
        if let AxisFilter::Awf(f) = self {
            f.set_update_phase(phase);
        }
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
        other => other,
    }
}

/// The filter of all three axes: three independent axis filters, or one joint filter.
#[derive(Debug, Clone, PartialEq)]
pub enum TremorBank {
    PerAxis(Box<[AxisFilter; 3]>),
    Joint(Box<Awf>),
}

impl TremorBank {
    pub fn new(cfg: &TremorConfig) -> Result<Self, ModelError> {
        if cfg.filter == FilterKind::Awf3 {
            positive("rate_hz", cfg.rate_hz)?;
            positive("amp_window_s", cfg.amp_window_s)?;
            let f = Awf::new(&cfg.awf, 3, cfg.rate_hz, cfg.horizon_s(), cfg.amp_window_s)?;
            return Ok(TremorBank::Joint(Box::new(f)));
        }
        let f = AxisFilter::new(cfg)?;
        Ok(TremorBank::PerAxis(Box::new(std::array::from_fn(|i| {
            let mut a = f.clone();
            // Axis i's periodic updates run 3·i samples after axis 0's (stride 8 at 2 kHz):
            // never on the same sample.
            a.set_update_phase(3 * i);
            a
        }))))
    }

    /// One sample of the three axes.
    #[inline]
    pub fn step(&mut self, x: [f64; 3]) -> [AxisEstimate; 3] {
        match self {
            TremorBank::PerAxis(a) => [a[0].step(x[0]), a[1].step(x[1]), a[2].step(x[2])],
            TremorBank::Joint(f) => {
                let mut out = [AxisEstimate::default(); 3];
                f.step_all(&x, &mut out);
                out
            }
        }
    }

    /// Puts axis `i` back to the state of `fresh` (a joint filter restarts every axis).
    /// Returns the axes that were reset.
    fn reset(&mut self, i: usize, fresh: &TremorBank) -> [bool; 3] {
        match (self, fresh) {
            (TremorBank::PerAxis(a), TremorBank::PerAxis(f)) => {
                a[i] = f[i].clone();
                std::array::from_fn(|j| j == i)
            }
            (me, f) => {
                *me = f.clone();
                [true; 3]
            }
        }
    }
}

/// The tremor stage: per axis intended position, tremor, predicted tremor, frequency and
/// amplitude; WARMING_UP while an axis has not run `warmup_s` since its start or reset.
#[derive(Debug, Clone, PartialEq)]
pub struct TremorFilter {
    /// The filters in their initial state, to reset from.
    fresh: TremorBank,
    bank: TremorBank,
    /// Samples each axis has run since its start or reset.
    age: [u64; 3],
    warmup_samples: u64,
    max_tremor_m: f64,
    max_step_m: f64,
    /// Last finite input, for the jump test.
    prev_x: Option<[f64; 3]>,
    horizon_ns: u64,
    last: IntentSample,
}

impl TremorFilter {
    pub fn new(cfg: &TremorConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let fresh = TremorBank::new(cfg)?;
        Ok(Self {
            bank: fresh.clone(),
            fresh,
            age: [0; 3],
            warmup_samples: (cfg.warmup_s * cfg.rate_hz).ceil() as u64,
            max_tremor_m: cfg.max_tremor_m,
            max_step_m: cfg.max_step_m,
            prev_x: None,
            horizon_ns: (cfg.latency_ms * 1e6).round() as u64,
            last: IntentSample::default(),
        })
    }

    fn reset(&mut self, i: usize) {
        let hit = self.bank.reset(i, &self.fresh);
        for (a, h) in self.age.iter_mut().zip(hit) {
            if h {
                *a = 0;
            }
        }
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
        // A jump the tracker made is not motion: restart the axis before it sees it.
        if let Some(p) = self.prev_x.replace(x) {
            for i in 0..3 {
                if (x[i] - p[i]).abs() > self.max_step_m {
                    self.reset(i);
                }
            }
        }
        let mut est = self.bank.step(x);
        let sane = |e: &AxisEstimate, lim: f64| {
            [e.tremor, e.pred, e.freq_hz, e.amp]
                .iter()
                .all(|v| v.is_finite())
                && e.tremor.abs() <= lim
                && e.pred.abs() <= lim
        };
        for i in 0..3 {
            if !sane(&est[i], self.max_tremor_m) {
                // A filter thrown off: start that axis afresh and call this sample tremor-free
                // rather than command a millimetre of "tremor".
                let hit = self.bank.reset(i, &self.fresh);
                for j in 0..3 {
                    if hit[j] {
                        self.age[j] = 0;
                        est[j] = AxisEstimate::default();
                    }
                }
            }
        }
        for i in 0..3 {
            let e = est[i];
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
