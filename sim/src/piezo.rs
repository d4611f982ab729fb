//! One piezo stack and its amplifier, integrated at the sub-step rate.
//!
//! Signal chain of a stack ([NTU], "Piezoelectric Actuator Hysteresis" … "Rate Dependent PI
//! Hysteresis Model"; creep and vibration as in the usual hysteresis → creep → vibration cascade):
//!
//! ```text
//! drive V ─▶ amplifier (range clamp, first-order lag, slew limit) ─▶ stack voltage x(t)
//!   ─▶ rate-dependent modified Prandtl–Ishlinskii Γ[x, ẋ] ─▶ creep (slow first-order modes)
//!   ─▶ mechanical resonance (2nd order) ─▶ hard stops [0, stroke] ─▶ extension
//! ```
//! (The pure delay acts on the drive before the amplifier; it is applied by the manipulator
//! when it schedules a command, see [`crate::manipulator`].)
//!
//! **Hysteresis**, exactly [NTU]'s form: with `x = V − min_v` the amplifier output above its
//! lower rail, play (backlash) operators `H_r[x](t) = max{x − r, min{x + r, y(t⁻)}}`, the
//! rate-dependent weighted sum `y = Σ_i (w_i + c_i·|ẋ|)·H_{r_i}[x]` and the weighted dead-zone
//! operators `S_d[y] = max{y − d, 0}` (`d > 0`), `S_0[y] = y`, giving
//! `z = Σ_j ws_j·S_{d_j}[y]`. The extension is `z` scaled so that the rate-independent major
//! loop between `min_v` and `max_v` spans exactly `0..stroke`:
//! `ext = stroke·(z − z_bot)/(z_top − z_bot)` with `z_bot = S[Σ w_i r_i]` and
//! `z_top = S[Σ w_i (span − r_i)]`. So the configured weights are relative (shape only).
//!
//! [NTU] writes the rate dependence on the cumulative weights `W_i = Σ_{j≤i} w_j` (the slope
//! of the loading curve in interval i): `W_i(ẋ) = W_i(ẋ₀) + C_i·ẋ`. Per-operator coefficients
//! `c_i` are the same model with `C_i = Σ_{j≤i} c_j`. We use the magnitude `|ẋ|`: the loop of a
//! periodic input widens on both branches as the rate grows, which a signed rate cannot give
//! (it would steepen loading and flatten unloading). `ẋ` is the mean rate of the stack voltage
//! over the last `rate_window_s` (`(x(t) − x(t − T_w))/T_w`, a boxcar of the derivative),
//! because the 2 kHz zero-order-hold drive makes the raw derivative a train of spikes; with the
//! default window of one sample period the rate of a held staircase is its slope, ripple-free.
//! `|ẋ|` is clamped at `max_rate_v_per_s` so that no weight can turn negative.
//!
//! The defaults make `Σ c_i = 0`: the final loading slope, the loop's extremes (where ẋ = 0) and
//! its centre are rate independent while its width grows linearly with the rate.

use std::f64::consts::TAU;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::validate::{bad, in_range, positive, SimError};

/// Largest number of play operators, dead-zone operators and creep modes accepted (bounds the
/// cost of a sub-step; [NTU]'s fits use ~10 play operators).
pub const MAX_OPERATORS: usize = 64;

/// The piezo amplifier. Its output range is always enforced (the hardware cannot leave it);
/// `enabled` switches its dynamics (lag and slew limit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AmplifierConfig {
    /// Whether the output lag and the slew-rate limit act (false: the output follows the drive
    /// at once, still clamped to `min_v..=max_v`).
    pub enabled: bool,
    /// Lowest output voltage, V (0 V: the stack's zero-extension end of the major loop).
    pub min_v: f64,
    /// Highest output voltage, V (100 V: full stroke, [NTU]'s 0–100 V class amplifier).
    pub max_v: f64,
    /// Neutral drive, V: what a non-finite command is replaced by, and where the stacks rest
    /// at start (50 V, mid range).
    pub neutral_v: f64,
    /// Time constant of the output's first-order lag, s (the stack capacitance charged through
    /// the amplifier's output impedance; 100 µs ≈ 1.6 kHz small-signal bandwidth).
    pub time_constant_s: f64,
    /// Largest output slew rate, V/s (current limit into the capacitive stack); 0 = unlimited.
    pub slew_rate_v_per_s: f64,
}

impl Default for AmplifierConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            min_v: 0.0,
            max_v: 100.0,
            neutral_v: 50.0,
            time_constant_s: 1e-4,
            slew_rate_v_per_s: 5e4,
        }
    }
}

/// Rate-dependent modified Prandtl–Ishlinskii hysteresis ([NTU]). Disabled: the extension is
/// linear in the voltage, `stroke·(V − min_v)/(max_v − min_v)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct HysteresisConfig {
    /// Whether the hysteresis acts.
    pub enabled: bool,
    /// Play-operator thresholds `r_i`, V of stack voltage, ascending, the first 0 (the linear
    /// term), each ≤ half the amplifier range.
    pub thresholds_v: Vec<f64>,
    /// Play-operator weights `w_i` at zero rate, relative (the model is scaled to the stroke);
    /// the first must be > 0, the others ≥ 0.
    pub weights: Vec<f64>,
    /// Rate coefficients `c_i`: weight `i` is `w_i + c_i·|ẋ|`, s/V (one per play operator).
    pub rate_coefficients_s_per_v: Vec<f64>,
    /// Dead-zone thresholds `d_j`, in units of the play sum `y` (V), ascending, the first 0.
    pub deadzone_thresholds_v: Vec<f64>,
    /// Dead-zone weights `ws_j`, relative; every partial sum `Σ_{k≤j} ws_k` must be > 0
    /// (a monotone, invertible curve). Negative weights bend the top of the curve over: the
    /// asymmetric saturation.
    pub deadzone_weights: Vec<f64>,
    /// Window over which the voltage rate `ẋ` is averaged, s (rounded to whole sub-steps, at
    /// least one).
    pub rate_window_s: f64,
    /// `|ẋ|` is clamped here, V/s; every weight must stay ≥ 0 (the first > 0) up to it.
    pub max_rate_v_per_s: f64,
}

/// Default play weights: a linear term plus nine operators decaying by ¾ — a 15.0 % loop
/// (max width / stroke) with the default dead zones, [NTU]'s "~15 % of max. displacement".
const DEFAULT_WEIGHTS: [f64; 10] = [
    1.0, 0.22, 0.165, 0.124, 0.093, 0.07, 0.052, 0.039, 0.029, 0.022,
];
/// Loop-forming operators get `c_i = RATE_GAIN·w_i` and `c_0` balances them (Σ c_i = 0): the
/// loop widens from 15.0 % (quasi-static) to 18.5 % of stroke for a full-range 10 Hz triangle
/// (|ẋ| = 2 kV/s; `examples/piezo_loops.rs`), a rate dependence of the order [NTU]'s
/// rate-independent vs rate-dependent tracking errors (2.8 % vs 1.4 % of p-p) imply.
const RATE_GAIN_S_PER_V: f64 = 1.2e-4;

impl Default for HysteresisConfig {
    fn default() -> Self {
        let weights = DEFAULT_WEIGHTS.to_vec();
        let mut c: Vec<f64> = weights.iter().map(|w| RATE_GAIN_S_PER_V * w).collect();
        c[0] = -c[1..].iter().sum::<f64>();
        Self {
            enabled: true,
            thresholds_v: (0..10).map(|i| 5.0 * f64::from(i)).collect(),
            weights,
            rate_coefficients_s_per_v: c,
            // The play sum spans 13.3..168.1 V with these weights: the slope drops by 20 % above
            // ~52 % of that range and by 40 % above ~81 %.
            deadzone_thresholds_v: vec![0.0, 95.0, 140.0],
            deadzone_weights: vec![1.0, -0.2, -0.2],
            rate_window_s: 5e-4,
            max_rate_v_per_s: 8e3,
        }
    }
}

/// Creep: after a step the extension jumps by `(1 − Σg_k)` of the step and creeps the rest with
/// time constants `τ_k` (DC gain 1, so the slow loop is the hysteresis model's). Modes one per
/// decade with equal fractions approximate the logarithmic creep law `γ·log₁₀(t/t₀)` over the
/// decades they span (≈ 1 % per decade by default, typical of PZT stacks).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CreepConfig {
    /// Whether creep acts.
    pub enabled: bool,
    /// Time constant of each creep mode, s.
    pub time_constants_s: Vec<f64>,
    /// Fraction `g_k` of a step that creeps with each time constant (dimensionless, Σ < 1).
    pub fractions: Vec<f64>,
}

impl Default for CreepConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            time_constants_s: vec![0.1, 1.0, 10.0],
            fractions: vec![0.01, 0.01, 0.01],
        }
    }
}

/// Mechanical dynamics of stack + flexure + tip as one 2nd-order mode per stack:
/// `ẍ = ω_n²(u − x) − 2ζω_n·ẋ` ([Micron]: "manipulator resonances begin around 100 Hz").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    /// Whether the resonance acts (false: the extension follows the creep output at once).
    pub enabled: bool,
    /// Undamped natural frequency, Hz.
    pub natural_freq_hz: f64,
    /// Damping ratio ζ (dimensionless; < 1 rings).
    pub damping_ratio: f64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            natural_freq_hz: 120.0,
            damping_ratio: 0.2,
        }
    }
}

/// Pure transport delay of the drive (DAC, amplifier input stage), quantised to the sub-step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct DelayConfig {
    /// Whether the delay acts.
    pub enabled: bool,
    /// Delay, s (rounded to a whole number of sub-steps).
    pub delay_s: f64,
}

impl Default for DelayConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            delay_s: 1e-4,
        }
    }
}

fn len_ok(field: &str, n: usize, want: usize) -> Result<(), SimError> {
    if n == want {
        Ok(())
    } else {
        Err(bad(field, &format!("must have {want} entries"), n))
    }
}

fn count_ok(field: &str, v: &[f64]) -> Result<(), SimError> {
    if (1..=MAX_OPERATORS).contains(&v.len()) {
        Ok(())
    } else {
        Err(bad(
            field,
            &format!("must have 1..={MAX_OPERATORS} entries"),
            v.len(),
        ))
    }
}

fn ascending_from_zero(field: &str, v: &[f64], hi: f64) -> Result<(), SimError> {
    let ok = v.first() == Some(&0.0)
        && v.windows(2).all(|w| w[1] > w[0])
        && v.iter().all(|x| x.is_finite() && *x <= hi);
    if ok {
        Ok(())
    } else {
        Err(bad(
            field,
            &format!("must be finite, start at 0, strictly ascend and stay <= {hi:e}"),
            v,
        ))
    }
}

impl AmplifierConfig {
    pub(crate) fn validate(&self, s: &str) -> Result<(), SimError> {
        in_range(&format!("{s}.min_v"), self.min_v, -1e4, 1e4)?;
        if !(self.max_v.is_finite() && self.max_v > self.min_v && self.max_v <= 1e4) {
            return Err(bad(
                &format!("{s}.max_v"),
                &format!("must be finite, > min_v ({}) and <= 1e4", self.min_v),
                self.max_v,
            ));
        }
        in_range(
            &format!("{s}.neutral_v"),
            self.neutral_v,
            self.min_v,
            self.max_v,
        )?;
        in_range(
            &format!("{s}.time_constant_s"),
            self.time_constant_s,
            0.0,
            1.0,
        )?;
        in_range(
            &format!("{s}.slew_rate_v_per_s"),
            self.slew_rate_v_per_s,
            0.0,
            1e12,
        )
    }
}

impl HysteresisConfig {
    pub(crate) fn validate(&self, s: &str, span_v: f64) -> Result<(), SimError> {
        let f = |n: &str| format!("{s}.{n}");
        let n = self.thresholds_v.len();
        count_ok(&f("thresholds_v"), &self.thresholds_v)?;
        ascending_from_zero(&f("thresholds_v"), &self.thresholds_v, 0.5 * span_v)?;
        len_ok(&f("weights"), self.weights.len(), n)?;
        len_ok(
            &f("rate_coefficients_s_per_v"),
            self.rate_coefficients_s_per_v.len(),
            n,
        )?;
        in_range(&f("rate_window_s"), self.rate_window_s, 0.0, 0.1)?;
        in_range(&f("max_rate_v_per_s"), self.max_rate_v_per_s, 0.0, 1e9)?;
        let w_ok = self.weights.iter().all(|w| w.is_finite() && *w >= 0.0) && self.weights[0] > 0.0;
        if !w_ok {
            return Err(bad(
                &f("weights"),
                "must be finite and >= 0, the first > 0",
                &self.weights,
            ));
        }
        let r_max = self.max_rate_v_per_s;
        for (i, (w, c)) in self
            .weights
            .iter()
            .zip(&self.rate_coefficients_s_per_v)
            .enumerate()
        {
            let at_max = w + c * r_max;
            if !(c.is_finite() && at_max >= 0.0 && (i > 0 || at_max > 0.0)) {
                return Err(bad(
                    &f("rate_coefficients_s_per_v"),
                    &format!("weight {i} + c·max_rate_v_per_s must stay >= 0 (> 0 for the first)"),
                    &self.rate_coefficients_s_per_v,
                ));
            }
        }
        count_ok(&f("deadzone_thresholds_v"), &self.deadzone_thresholds_v)?;
        ascending_from_zero(
            &f("deadzone_thresholds_v"),
            &self.deadzone_thresholds_v,
            1e9,
        )?;
        len_ok(
            &f("deadzone_weights"),
            self.deadzone_weights.len(),
            self.deadzone_thresholds_v.len(),
        )?;
        let mut partial = 0.0;
        for ws in &self.deadzone_weights {
            partial += ws;
            if !(ws.is_finite() && partial > 0.0) {
                return Err(bad(
                    &f("deadzone_weights"),
                    "must be finite with every partial sum > 0",
                    &self.deadzone_weights,
                ));
            }
        }
        Ok(())
    }

    /// The play sum `y` at the bottom (`x = 0`) and top (`x = span`) of the major loop.
    fn play_sum_extremes(&self, span_v: f64) -> (f64, f64) {
        let ws = self.weights.iter().zip(&self.thresholds_v);
        let bot = ws.clone().map(|(w, r)| w * r).sum();
        let top = ws.map(|(w, r)| w * (span_v - r)).sum();
        (bot, top)
    }

    /// The weighted dead-zone sum `z = Σ ws_j·S_{d_j}[y]`.
    pub fn deadzone_sum(&self, y: f64) -> f64 {
        self.deadzone_thresholds_v
            .iter()
            .zip(&self.deadzone_weights)
            .map(|(d, ws)| ws * if *d > 0.0 { (y - d).max(0.0) } else { y })
            .sum()
    }
}

impl CreepConfig {
    pub(crate) fn validate(&self, s: &str) -> Result<(), SimError> {
        let f = |n: &str| format!("{s}.{n}");
        count_ok(&f("time_constants_s"), &self.time_constants_s)?;
        len_ok(
            &f("fractions"),
            self.fractions.len(),
            self.time_constants_s.len(),
        )?;
        for t in &self.time_constants_s {
            positive(&f("time_constants_s"), *t, 1e4)?;
        }
        let sum: f64 = self.fractions.iter().sum();
        if !(self.fractions.iter().all(|g| g.is_finite() && *g >= 0.0) && sum < 1.0) {
            return Err(bad(
                &f("fractions"),
                "must be finite, >= 0 and sum to < 1",
                &self.fractions,
            ));
        }
        Ok(())
    }
}

impl DynamicsConfig {
    pub(crate) fn validate(&self, s: &str) -> Result<(), SimError> {
        positive(&format!("{s}.natural_freq_hz"), self.natural_freq_hz, 1e6)?;
        positive(&format!("{s}.damping_ratio"), self.damping_ratio, 100.0)
    }
}

impl DelayConfig {
    pub(crate) fn validate(&self, s: &str) -> Result<(), SimError> {
        in_range(&format!("{s}.delay_s"), self.delay_s, 0.0, 0.05)
    }
}

/// Parameters of the hysteresis shared by the three stacks, in the units the sub-step uses.
#[derive(Debug, Clone)]
struct Hysteresis {
    r_v: Vec<f64>,
    w: Vec<f64>,
    c_s_per_v: Vec<f64>,
    cfg: HysteresisConfig,
    /// `stroke / (z_top − z_bot)`, m per unit of `z`.
    gain_m: f64,
    z_bot: f64,
    /// Rate window, sub-steps, and `1 / window` in 1/s.
    rate_window: usize,
    inv_window_per_s: f64,
    max_rate_v_per_s: f64,
}

impl Hysteresis {
    fn extension_m(&self, play: &[f64], rate_abs: f64) -> f64 {
        let y: f64 = self
            .w
            .iter()
            .zip(&self.c_s_per_v)
            .zip(play)
            .map(|((w, c), p)| (w + c * rate_abs) * p)
            .sum();
        self.gain_m * (self.cfg.deadzone_sum(y) - self.z_bot)
    }
}

#[derive(Debug, Clone)]
struct Creep {
    /// `exp(−h/τ_k)`.
    keep: Vec<f64>,
    g: Vec<f64>,
    /// `1 − Σ g_k`: the part of a step that appears at once.
    fast: f64,
}

/// Exact zero-order-hold transition of `(x − u, ẋ)` over one sub-step.
#[derive(Debug, Clone, Copy)]
struct Resonance {
    phi: [[f64; 2]; 2],
    omega_rad_s: f64,
}

/// `exp(M·h)` for a 2×2 matrix by scaling and squaring of a Taylor series (any damping).
fn expm2(m: [[f64; 2]; 2], h: f64) -> [[f64; 2]; 2] {
    let mul = |a: [[f64; 2]; 2], b: [[f64; 2]; 2]| {
        let mut c = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
            }
        }
        c
    };
    let norm = m.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs())) * h * 2.0;
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let hs = h / 2f64.powi(squarings);
    let a = m.map(|row| row.map(|v| v * hs));
    let mut sum = [[1.0, 0.0], [0.0, 1.0]];
    let mut term = sum;
    for k in 1..=20 {
        term = mul(term, a).map(|row| row.map(|v| v / f64::from(k)));
        for i in 0..2 {
            for j in 0..2 {
                sum[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        sum = mul(sum, sum);
    }
    sum
}

/// Below this the ringing of a resonance is set to exactly zero, m: physically nothing
/// (10⁻²⁰ m), and it guarantees the state reaches a fixed point, which `fast_forward` relies on
/// (a damped rotation can otherwise limit-cycle in subnormal arithmetic).
const REST_M: f64 = 1e-20;

/// The model of a stack with its amplifier: parameters only; [`StackState`] holds the memory.
#[derive(Debug, Clone)]
pub struct PiezoModel {
    h_s: f64,
    stroke_m: f64,
    min_v: f64,
    max_v: f64,
    neutral_v: f64,
    /// `exp(−h/τ_amp)` (0 when the lag is off).
    amp_keep: f64,
    /// Largest change of the amplifier output per sub-step, V.
    amp_max_step_v: f64,
    hysteresis: Option<Hysteresis>,
    creep: Option<Creep>,
    resonance: Option<Resonance>,
}

/// The memory of one stack.
#[derive(Debug, Clone, PartialEq)]
pub struct StackState {
    /// Amplifier input (the held drive), V.
    pub drive_v: f64,
    /// Amplifier output = stack voltage, V.
    pub stack_v: f64,
    /// Mean stack-voltage rate over the rate window, V/s.
    pub rate_v_per_s: f64,
    /// Stack voltages of the last `rate window` sub-steps (ring buffer), V.
    pub history_v: Vec<f64>,
    /// Next slot of `history_v` (its oldest entry).
    pub history_pos: usize,
    /// Sub-steps since the stack voltage last changed (saturates at the window).
    pub steady_substeps: usize,
    /// Play-operator outputs, V.
    pub play_v: Vec<f64>,
    /// Creep-mode states, m.
    pub creep_m: Vec<f64>,
    /// Extension, m.
    pub ext_m: f64,
    /// Extension rate, m/s.
    pub vel_mps: f64,
}

/// What a drive voltage means to the amplifier: out-of-range voltages are clamped, and a
/// non-finite one (a corrupted command) is replaced by the neutral drive, which is what a
/// safe amplifier falls back to.
pub fn sanitize_drive_v(v: f64, min_v: f64, max_v: f64, neutral_v: f64) -> f64 {
    if v.is_finite() {
        v.clamp(min_v, max_v)
    } else {
        neutral_v
    }
}

impl PiezoModel {
    /// The model for sub-step `h_s` and stack stroke `stroke_m`. The configs must be valid.
    pub fn new(
        stroke_m: f64,
        h_s: f64,
        amp: &AmplifierConfig,
        hyst: &HysteresisConfig,
        creep: &CreepConfig,
        dynamics: &DynamicsConfig,
    ) -> Self {
        let span = amp.max_v - amp.min_v;
        let decay = |tau: f64| if tau > 0.0 { (-h_s / tau).exp() } else { 0.0 };
        let rate_window = ((hyst.rate_window_s / h_s).round() as usize).max(1);
        let hysteresis = hyst.enabled.then(|| {
            let (y_bot, y_top) = hyst.play_sum_extremes(span);
            let (z_bot, z_top) = (hyst.deadzone_sum(y_bot), hyst.deadzone_sum(y_top));
            Hysteresis {
                r_v: hyst.thresholds_v.clone(),
                w: hyst.weights.clone(),
                c_s_per_v: hyst.rate_coefficients_s_per_v.clone(),
                cfg: hyst.clone(),
                gain_m: stroke_m / (z_top - z_bot),
                z_bot,
                rate_window,
                inv_window_per_s: 1.0 / (rate_window as f64 * h_s),
                max_rate_v_per_s: hyst.max_rate_v_per_s,
            }
        });
        let creep = creep.enabled.then(|| Creep {
            keep: creep.time_constants_s.iter().map(|t| decay(*t)).collect(),
            g: creep.fractions.clone(),
            fast: 1.0 - creep.fractions.iter().sum::<f64>(),
        });
        let resonance = dynamics.enabled.then(|| {
            let w = TAU * dynamics.natural_freq_hz;
            let m = [[0.0, 1.0], [-w * w, -2.0 * dynamics.damping_ratio * w]];
            Resonance {
                phi: expm2(m, h_s),
                omega_rad_s: w,
            }
        });
        let (amp_keep, amp_max_step_v) = if amp.enabled {
            let step = if amp.slew_rate_v_per_s > 0.0 {
                amp.slew_rate_v_per_s * h_s
            } else {
                f64::INFINITY
            };
            (decay(amp.time_constant_s), step)
        } else {
            (0.0, f64::INFINITY)
        };
        Self {
            h_s,
            stroke_m,
            min_v: amp.min_v,
            max_v: amp.max_v,
            neutral_v: amp.neutral_v,
            amp_keep,
            amp_max_step_v,
            hysteresis,
            creep,
            resonance,
        }
    }

    /// Sub-step, s.
    pub fn substep_s(&self) -> f64 {
        self.h_s
    }

    /// Amplifier input for a commanded voltage (see [`sanitize_drive_v`]).
    pub fn sanitize(&self, v: f64) -> f64 {
        sanitize_drive_v(v, self.min_v, self.max_v, self.neutral_v)
    }

    /// Neutral drive, V.
    pub fn neutral_v(&self) -> f64 {
        self.neutral_v
    }

    /// A stack settled at the neutral drive. The play operators start centred on the neutral
    /// voltage (`y_i = x`: the symmetric, demagnetised state, as after power-up with a decaying
    /// dither), creep has settled, the mass is at rest.
    pub fn rest_state(&self) -> StackState {
        let x = self.neutral_v - self.min_v;
        let play_v = match &self.hysteresis {
            Some(h) => vec![x; h.r_v.len()],
            None => Vec::new(),
        };
        let ext_h = self.hysteresis_ext_m(x, &play_v, 0.0);
        let creep_m = match &self.creep {
            Some(c) => c.g.iter().map(|g| g * ext_h).collect(),
            None => Vec::new(),
        };
        let ext_c = self.creep_out_m(ext_h, &creep_m);
        let window = self.hysteresis.as_ref().map_or(0, |h| h.rate_window);
        StackState {
            drive_v: self.neutral_v,
            stack_v: self.neutral_v,
            rate_v_per_s: 0.0,
            history_v: vec![self.neutral_v; window],
            history_pos: 0,
            steady_substeps: window,
            play_v,
            creep_m,
            ext_m: ext_c.clamp(0.0, self.stroke_m),
            vel_mps: 0.0,
        }
    }

    fn hysteresis_ext_m(&self, x_v: f64, play: &[f64], rate_abs: f64) -> f64 {
        match &self.hysteresis {
            Some(h) => h.extension_m(play, rate_abs),
            None => self.stroke_m * x_v / (self.max_v - self.min_v),
        }
    }

    fn creep_out_m(&self, ext_h: f64, creep: &[f64]) -> f64 {
        match &self.creep {
            Some(c) => c.fast * ext_h + creep.iter().sum::<f64>(),
            None => ext_h,
        }
    }

    /// Advance one stack by one sub-step with its held drive. Returns whether any state
    /// variable changed (false at a fixed point).
    pub fn step(&self, s: &mut StackState) -> bool {
        let before_v = s.stack_v;
        let before_rate = s.rate_v_per_s;
        let before_ext = (s.ext_m, s.vel_mps);
        let mut changed = false;

        // Amplifier: lag toward the drive, then the slew limit.
        let target = s.drive_v;
        let lagged = target + (s.stack_v - target) * self.amp_keep;
        let dv = (lagged - s.stack_v).clamp(-self.amp_max_step_v, self.amp_max_step_v);
        s.stack_v = if dv.abs() < self.amp_max_step_v {
            lagged
        } else {
            s.stack_v + dv
        };
        let x = s.stack_v - self.min_v;

        let ext_h = match &self.hysteresis {
            Some(h) => {
                // The oldest entry is x(t − T_w); this sub-step's voltage replaces it.
                let oldest = std::mem::replace(&mut s.history_v[s.history_pos], s.stack_v);
                s.history_pos = (s.history_pos + 1) % h.rate_window;
                s.rate_v_per_s = (s.stack_v - oldest) * h.inv_window_per_s;
                s.steady_substeps = if s.stack_v == before_v {
                    (s.steady_substeps + 1).min(h.rate_window)
                } else {
                    0
                };
                // Until the window holds one voltage only, the state is not at a fixed point
                // even if the rate happens to repeat.
                changed |= s.steady_substeps < h.rate_window;
                let rate_abs = s.rate_v_per_s.abs().min(h.max_rate_v_per_s);
                // Play operators and their rate-weighted sum in one pass (the hot loop).
                let mut y = 0.0;
                for (((p, r), w), c) in s.play_v.iter_mut().zip(&h.r_v).zip(&h.w).zip(&h.c_s_per_v)
                {
                    let next = (x - r).max((x + r).min(*p));
                    changed |= next != *p;
                    *p = next;
                    y += (w + c * rate_abs) * next;
                }
                h.gain_m * (h.cfg.deadzone_sum(y) - h.z_bot)
            }
            None => self.stroke_m * x / (self.max_v - self.min_v),
        };

        if let Some(c) = &self.creep {
            for ((state, keep), g) in s.creep_m.iter_mut().zip(&c.keep).zip(&c.g) {
                let goal = g * ext_h;
                let next = goal + (*state - goal) * keep;
                changed |= next != *state;
                *state = next;
            }
        }
        let u = self.creep_out_m(ext_h, &s.creep_m);

        match self.resonance {
            Some(res) => {
                let e = s.ext_m - u;
                let (v, phi) = (s.vel_mps, res.phi);
                let mut e1 = phi[0][0] * e + phi[0][1] * v;
                let mut v1 = phi[1][0] * e + phi[1][1] * v;
                if e1.abs() < REST_M && v1.abs() < REST_M * res.omega_rad_s {
                    (e1, v1) = (0.0, 0.0);
                }
                s.ext_m = u + e1;
                s.vel_mps = v1;
                // Hard stops: the flexure cannot travel beyond them (an inelastic stop).
                if s.ext_m < 0.0 {
                    s.ext_m = 0.0;
                    s.vel_mps = s.vel_mps.max(0.0);
                } else if s.ext_m > self.stroke_m {
                    s.ext_m = self.stroke_m;
                    s.vel_mps = s.vel_mps.min(0.0);
                }
            }
            None => s.ext_m = u.clamp(0.0, self.stroke_m),
        }
        changed |= s.stack_v != before_v
            || s.rate_v_per_s != before_rate
            || (s.ext_m, s.vel_mps) != before_ext;
        changed
    }
}
