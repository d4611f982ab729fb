//! The fitted model as a TOML file, written by `steadytip fit-hysteresis` (real data) or
//! `steadytip bench hysteresis --out` (the simulated stack) and loaded by the actuation stage.
//!
//! ```toml
//! format = 1                      # bump on any incompatible change
//! model = "mpi"                   # "linear" | "pi" | "mpi" | "rdpi"
//! sample_rate_hz = 200.0          # rate of the data the model was fitted on (informative)
//! input_offset_v = 1.8            # u = drive_v − input_offset_v feeds the play operators
//! output_offset_um = -96.2        # added to the dead-zone output
//! delay_s = 0.0                   # displacement lags the drive by this much
//!
//! [play]                          # y = Σ (w_i + c_i ρ) H_{r_i}[u]
//! thresholds_v = [0.0, 0.09, …]    # r_i: ascending, r_0 = 0 (the linear term)
//! weights_um_per_v = [10.1, …]     # w_i ≥ 0, w_0 > 0
//! rate_coeffs_um_s_per_v2 = […]    # c_i (rdpi only; may be empty otherwise)
//! max_rate_v_per_s = 11.3          # ρ = |u̇| is clamped here; w_i + c_i·max ≥ 0
//!
//! [deadzone]                      # z = s_0 (y − d_0) + Σ_{j≥1} s_j max(y − d_j, 0) (mpi, rdpi)
//! origin_um = 0.0                  # d_0
//! thresholds_um = [-15.0, …]       # d_1 < d_2 < …
//! weights = [1.02, -0.03, …]       # s_j; every s_0+…+s_j > 0
//!
//! [creep]                         # optional: z += Σ g_j c_j[k−1], c_j = lag_τj[u]
//! time_constants_s = [0.5, 2.0, 8.0, 32.0]
//! gains_um_per_v = [0.01, …]
//!
//! [fit]                           # provenance only, never read back into the model
//! data = "Model_Vi_Do.dat"
//! …
//! ```
//!
//! [`HysteresisModelFile::from_toml_str`] refuses unknown keys and any value that would make
//! the model non-physical or non-invertible, naming the field.

use crate::error::{finite, non_negative, positive};
use crate::ModelError;
use serde::{Deserialize, Serialize};

/// Which member of the PI family a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// `z = w_0 u + offset`: no hysteresis (the baseline).
    Linear,
    /// Classic Prandtl–Ishlinskii.
    Pi,
    /// Modified PI: classic PI followed by dead-zone operators.
    Mpi,
    /// Rate-dependent modified PI.
    Rdpi,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Linear => "linear",
            ModelKind::Pi => "pi",
            ModelKind::Mpi => "mpi",
            ModelKind::Rdpi => "rdpi",
        }
    }
}

pub const FORMAT_VERSION: u32 = 1;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaySection {
    pub thresholds_v: Vec<f64>,
    pub weights_um_per_v: Vec<f64>,
    #[serde(default)]
    pub rate_coeffs_um_s_per_v2: Vec<f64>,
    #[serde(default)]
    pub max_rate_v_per_s: f64,
    /// Time constant of the first-order filter on `|u̇|` (rdpi). Why: with the raw
    /// backward difference a drive error δ at one sample changes the next sample's weights by
    /// `c·δ/dt`, and the inverse answers with a drive change of gain
    /// `G ≈ Σ|c_i H_i| / (dt · slope)` per sample; at 2 kHz that exceeds 1 and the drive rings.
    /// Filtering divides the gain by `(τ + dt)/dt`.
    #[serde(default = "default_rate_filter_s")]
    pub rate_filter_s: f64,
}

pub fn default_rate_filter_s() -> f64 {
    0.01
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeadZoneSection {
    pub origin_um: f64,
    pub thresholds_um: Vec<f64>,
    pub weights: Vec<f64>,
}

impl Default for DeadZoneSection {
    /// The identity.
    fn default() -> Self {
        Self {
            origin_um: 0.0,
            thresholds_um: vec![],
            weights: vec![1.0],
        }
    }
}

/// Creep: first-order lags of the centred drive, `c_j[k] = a_j c_j[k−1] + (1 − a_j) u[k]`,
/// `a_j = exp(−dt/τ_j)`, adding `Σ g_j c_j[k−1]` to the displacement. Log-like piezo creep
/// is a superposition of such lags with log-spaced time constants. The one-sample lag costs
/// nothing at τ ≥ 0.5 s and keeps the inverse exact (the creep term is known before the
/// drive is chosen). Empty = no creep.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CreepSection {
    pub time_constants_s: Vec<f64>,
    pub gains_um_per_v: Vec<f64>,
}

/// How the model was obtained and how well it did (informative).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSection {
    pub data: String,
    pub fit_samples: usize,
    pub validation_samples: usize,
    pub operators: usize,
    pub deadzones: usize,
    pub delay_samples: usize,
    /// The drive the stack rested at before the record (initial condition of the fit).
    pub pre_drive_v: Option<f64>,
    pub fit_rmse_um: f64,
    pub validation_rmse_um: f64,
    pub validation_max_um: f64,
    pub validation_pp_um: f64,
}

/// The whole file; see the module doc for the format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HysteresisModelFile {
    pub format: u32,
    pub model: ModelKind,
    pub sample_rate_hz: f64,
    pub input_offset_v: f64,
    pub output_offset_um: f64,
    #[serde(default)]
    pub delay_s: f64,
    pub play: PlaySection,
    #[serde(default)]
    pub deadzone: DeadZoneSection,
    #[serde(default)]
    pub creep: CreepSection,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSection>,
}

impl HysteresisModelFile {
    /// Parses and validates; errors name the field.
    pub fn from_toml_str(text: &str) -> Result<Self, ModelError> {
        let m: Self = toml::from_str(text)
            .map_err(|e| ModelError::invalid("hysteresis model file", e.to_string()))?;
        m.validate()?;
        Ok(m)
    }

    /// The file text, with the format summary as a header comment.
    pub fn to_toml_string(&self) -> Result<String, ModelError> {
        let body = toml::to_string(self)
            .map_err(|e| ModelError::invalid("hysteresis model file", e.to_string()))?;
        Ok(format!("{HEADER}{body}"))
    }

    /// Everything the model needs to be physical (non-negative play weights at every rate in
    /// range) and invertible (positive linear weight, increasing dead-zone curve).
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.format != FORMAT_VERSION {
            return Err(ModelError::invalid(
                "format",
                format!(
                    "this build reads format {FORMAT_VERSION} (got {})",
                    self.format
                ),
            ));
        }
        positive("sample_rate_hz", self.sample_rate_hz)?;
        finite("input_offset_v", self.input_offset_v)?;
        finite("output_offset_um", self.output_offset_um)?;
        non_negative("delay_s", self.delay_s)?;
        let p = &self.play;
        super::check_play("play", &p.thresholds_v, &p.weights_um_per_v)?;
        if self.model == ModelKind::Linear && p.thresholds_v.len() != 1 {
            return Err(ModelError::invalid(
                "play.thresholds_v",
                "a linear model has exactly one (zero) threshold",
            ));
        }
        if self.model == ModelKind::Rdpi {
            positive("play.max_rate_v_per_s", p.max_rate_v_per_s)?;
            if p.rate_coeffs_um_s_per_v2.len() != p.thresholds_v.len() {
                return Err(ModelError::invalid(
                    "play.rate_coeffs_um_s_per_v2",
                    format!(
                        "needs one coefficient per threshold (got {}, expected {})",
                        p.rate_coeffs_um_s_per_v2.len(),
                        p.thresholds_v.len()
                    ),
                ));
            }
            for (i, (w, c)) in p
                .weights_um_per_v
                .iter()
                .zip(&p.rate_coeffs_um_s_per_v2)
                .enumerate()
            {
                let at_max = w + c * p.max_rate_v_per_s;
                if !(c.is_finite() && at_max >= 0.0 && (i > 0 || at_max > 0.0)) {
                    return Err(ModelError::invalid(
                        "play.rate_coeffs_um_s_per_v2",
                        format!("weight {i} at the maximum rate must be >= 0 (> 0 for the linear term) (got {at_max})"),
                    ));
                }
            }
        } else {
            non_negative("play.max_rate_v_per_s", p.max_rate_v_per_s)?;
        }
        non_negative("play.rate_filter_s", p.rate_filter_s)?;
        let c = &self.creep;
        if c.time_constants_s.len() != c.gains_um_per_v.len() {
            return Err(ModelError::invalid(
                "creep.gains_um_per_v",
                "needs one gain per time constant",
            ));
        }
        for (t, g) in c.time_constants_s.iter().zip(&c.gains_um_per_v) {
            positive("creep.time_constants_s", *t)?;
            finite("creep.gains_um_per_v", *g)?;
        }
        let d = &self.deadzone;
        super::check_deadzone("deadzone", d.origin_um, &d.thresholds_um, &d.weights)?;
        Ok(())
    }
}

const HEADER: &str = "\
# steadytip piezo hysteresis model (written by `steadytip fit-hysteresis` or `steadytip bench hysteresis --out`).
# u = drive_v - input_offset_v; play operators H_r[u](k) = max(u - r, min(u + r, H_r(k-1)));
# y = sum_i (w_i + c_i * rho) * H_{r_i}[u]; c_i only for model = \"rdpi\"; rho = |du/dt| (V/s)
#     up to the previous sample, filtered: rho += dt/(tau+dt) (|du|/dt - rho), tau =
#     rate_filter_s, then clamped to [0, max_rate_v_per_s];
# z_um = s_0 (y - d_0) + sum_{j>=1} s_j max(y - d_j, 0)   (mpi, rdpi; pi and linear: z = y)
#     + output_offset_um + sum_j g_j c_j[k-1]   (creep, optional),
#     c_j[k] = a_j c_j[k-1] + (1 - a_j) u[k], a_j = exp(-dt / tau_j);
# the displacement lags the drive by delay_s.
# Units: thresholds_v V, weights_um_per_v um/V, rate_coeffs um/V per V/s, deadzone um,
# creep gains um/V. Checked on load: r ascending with r_0 = 0; w_0 > 0, w_i >= 0, also at
# max_rate_v_per_s; d ascending; every s_0 + ... + s_j > 0. [fit] is provenance only.
";
