//! Replay of real recorded hand motion (`[sim.replay]`): the null tip follows an M2S2 recording
//! (`../shared/data/tremor-m2s2/*.csv`, 250 Hz, mm, or any CSV of that layout) instead of the
//! synthetic voluntary motion, tremor, drift and jerks.
//!
//! **Loading** (once, in [`Instrument::new`](crate::Instrument::new)): the file is read with
//! `steadytip_datasets::m2s2` and trimmed at its first step > 1 mm (every shared file ends with a
//! tracking artefact, data README); mm → m, the signed axis permutation `axis_map` and the factor
//! `scale` are applied, and the value at `start_s` is subtracted, so the null tip starts exactly
//! at `tip_home_m`. Errors ([`SimError::Replay`]) name the file.
//!
//! **Resampling 250 Hz → 2 kHz: Kaiser-windowed sinc**, evaluated as a continuous function of
//! time, `x(t) = Σₙ xₙ·k(u − n) / Σₙ k(u − n)` with `u = 250 Hz·(start_s + t)`,
//! `k(d) = sinc(d)·I₀(β√(1 − (d/M)²))/I₀(β)` for `|d| < M`, [`HALF_WIDTH`] `M` = 24 input samples
//! (±96 ms) and [`KAISER_BETA`] β = 12. Why not a cubic spline: a C² interpolating spline droops
//! by −0.10 dB at 60 Hz and −1.66 dB at 100 Hz (its cardinal response is
//! `sinc⁴(f/250)·3/(2 + cos 2πf/250)`), so it would not keep the recorded spectrum below 100 Hz.
//! The windowed sinc has its cut-off at the recording's Nyquist frequency (125 Hz), so:
//! - it interpolates: the 2 kHz series passes through every recorded sample (sinc is zero at
//!   the other knots, the window does not change that);
//! - it is flat to ±1·10⁻⁵ dB from 0 to 100 Hz (design figure; `sim/tests/replay.rs` measures
//!   the replayed series against the file), −6 dB at 125 Hz, and every image of the recording's
//!   spectrum (250·k ± f) is ≥ 120 dB down above 150 Hz: the replayed motion is band-limited to
//!   < 150 Hz, its second derivative — what the accelerometers see — is the recording's own
//!   acceleration (0.05–0.16 m/s² RMS on the shared files), not interpolation corners;
//! - dividing by `Σ k(u − n)` (which deviates from 1 by ≤ 3·10⁻⁷, periodically with the input
//!   rate) makes a constant reproduce exactly, so a millimetre offset cannot leak a 250 Hz
//!   ripple into the accelerometers.
//!
//! The kernel's second derivative jumps by ~3·10⁻⁴·(250 Hz)² per unit sample where a sample
//! enters or leaves the ±M window; for a constant the two edges cancel, for real motion the
//! residue is ~1 mm/s² per 0.1 mm change across the window — far below the ADXL-203 noise
//! (22 mm/s²). The pose stays a pure function of `t` (so [`Instrument::fast_forward`](
//! crate::Instrument::fast_forward) stays exact and the accelerometers can difference it at any
//! instant); ~50 taps per axis per evaluation.
//!
//! **End of the recording** (`end`): `mirror` (default) plays it forwards, then backwards, and
//! so on — the extension `x₋ₙ = xₙ`, `x_{N−1+n} = x_{N−1−n}` is symmetric about each end sample,
//! so the band-limited interpolant is smooth through the turn (its velocity passes through zero
//! there), and time reversal keeps the power spectrum, tremor included. `hold` freezes the tip at
//! the last sample (the hand stops: no tremor). There is no wrap-around loop: the last and first
//! samples of a recording are millimetres apart, and a jump of that size in one sample is
//! exactly the tracker artefact the trimming removes.
//!
//! **Truth decomposition**: the tremor is what the tremor scoring set-up calls tremor,
//! `tremor_m = filtfilt(BP 6–16 Hz, x − filtfilt(LP 2 Hz, x))` with 2nd-order Butterworth
//! prototypes (`steadytip_models::tremor::zerophase::Reference`, SciPy-exact), computed once on
//! the whole trimmed, mapped recording at 250 Hz and resampled with the same kernel;
//! `intent_pos_m = null_tip − tremor_m`. So the intended position holds the voluntary motion
//! and every recorded component outside the tremor band (the 2–6 Hz content, the tracker noise
//! above 16 Hz, any drift or jerk); `jerk_m` and `drift_m` are zero. Because the kernel is
//! linear, `intent + tremor = null_tip` holds at every instant.
//!
//! **Orientation** (`orientation`): the recording has the tip position only. The default
//! `wander` takes the synthetic model's constant tilt (`tilt_deg`) plus its slow (≤ 0.2 Hz)
//! wander (`orientation_wander_rad`), but no angular tremor: a synthetic 8–12 Hz rotation,
//! uncorrelated with the recorded tremor, would move the handle and the accelerometers with a
//! tremor that is not in the recording (the tip being pinned to it), so the IMU would see a
//! mixture of a real and a fake tremor. The slow wander keeps gravity's projection and the
//! magnetometer moving as in a real hand. `constant` (tilt only: every body point moves exactly
//! as the recorded tip) and `synthetic` (tilt + wander + the synthetic angular tremor
//! `angular_tremor_rad`) are there for experiments.

use std::path::{Component, Path, PathBuf};

use nalgebra::Vector3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use steadytip_datasets::m2s2;
use steadytip_models::tremor::zerophase::Reference;

use crate::validate::{bad, in_range, positive, SimError};

/// Sample rate of the recordings, Hz.
pub const RATE_HZ: f64 = m2s2::RATE_HZ;
/// Half-width `M` of the windowed-sinc kernel, in recorded samples (the kernel spans ±M).
pub const HALF_WIDTH: usize = 24;
/// Kaiser window shape β: with `M` = 24, ±1·10⁻⁵ dB to 100 Hz and ≥ 120 dB image rejection from
/// 150 Hz (Kaiser's estimate `A ≈ 8.7 + β/0.1102` dB).
pub const KAISER_BETA: f64 = 12.0;
/// Shortest usable recording after trimming, samples (1 s).
pub const MIN_SAMPLES: usize = 250;

/// What happens after the recording's last sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ReplayEnd {
    /// Play forwards, then backwards, and so on (smooth turn, same spectrum).
    #[default]
    Mirror,
    /// Freeze at the last sample (the hand stops).
    Hold,
}

/// How the handle's orientation is made (the recording has none).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum ReplayOrientation {
    /// `tilt_deg` only: every body point moves as the recorded tip.
    Constant,
    /// `tilt_deg` plus the slow synthetic wander (`orientation_wander_rad`), no angular tremor.
    #[default]
    Wander,
    /// The full synthetic model: tilt, wander and angular tremor (`angular_tremor_rad`).
    Synthetic,
}

/// Replay of a recorded tool-tip trajectory as the hand (`[sim.replay]`); see [`crate::replay`].
///
/// When enabled, the null-tip position is the recording's (mm → m, offset so that it starts at
/// `tip_home_m`), replacing the synthetic voluntary motion, tremor, drift and jerks of the
/// scenario; `scenario` must still be a hand-held one (hold, pointing, circle).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Replay the recording instead of the synthetic hand motion.
    pub enabled: bool,
    /// CSV of the M2S2 layout (no header; index, x_mm, y_mm, z_mm[, force]) at 250 Hz. A
    /// relative path is resolved against the current directory; if nothing is there and it
    /// starts with `../shared/data/` (or `shared/data/`), the rest is looked up in the shared
    /// data folder as the datasets crate finds it (`$STEADYTIP_DATA`, else the nearest ancestor
    /// holding `shared/data/tremor-m2s2`).
    pub file: PathBuf,
    /// World axis x, y, z takes recording column `|axis_map[i]|` (1 = x_mm, 2 = y_mm,
    /// 3 = z_mm), negated where negative; a signed permutation of 1, 2, 3.
    pub axis_map: [i8; 3],
    /// Factor on the recorded displacement, dimensionless (1 = as recorded).
    pub scale: f64,
    /// Time into the (trimmed) recording at which the simulation's t = 0 falls, s.
    pub start_s: f64,
    /// After the last sample: mirror (play backwards, and so on) or hold (freeze).
    pub end: ReplayEnd,
    /// Handle orientation: constant (tilt), wander (tilt + slow wander) or synthetic (tilt +
    /// wander + angular tremor).
    pub orientation: ReplayOrientation,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            file: PathBuf::new(),
            axis_map: [1, 2, 3],
            scale: 1.0,
            start_s: 0.0,
            end: ReplayEnd::Mirror,
            orientation: ReplayOrientation::Wander,
        }
    }
}

impl ReplayConfig {
    /// Check the fields that need no file (the file itself is checked when it is loaded).
    pub fn validate(&self) -> Result<(), SimError> {
        let mut cols: Vec<i8> = self.axis_map.iter().map(|a| a.abs()).collect();
        cols.sort_unstable();
        if cols != [1, 2, 3] {
            return Err(bad(
                "replay.axis_map",
                "must be a signed permutation of 1, 2, 3 (e.g. [2, -1, 3])",
                self.axis_map,
            ));
        }
        positive("replay.scale", self.scale, 1e3)?;
        in_range("replay.start_s", self.start_s, 0.0, 86_400.0)?;
        if self.enabled && self.file.as_os_str().is_empty() {
            return Err(bad(
                "replay.file",
                "must name a recording when replay.enabled",
                &self.file,
            ));
        }
        Ok(())
    }
}

/// Where `file` is read from: itself when it exists (relative paths against the current
/// directory), else — for `../shared/data/REST` or `shared/data/REST` — `REST` in the shared
/// data folder ([`steadytip_datasets::find_data_dir`]), else itself (and the read will fail
/// naming it).
pub fn resolve_file(file: &Path) -> PathBuf {
    if file.is_absolute() || file.exists() {
        return file.to_path_buf();
    }
    let comps: Vec<Component> = file.components().collect();
    let lead = comps
        .iter()
        .take_while(|c| matches!(c, Component::ParentDir | Component::CurDir))
        .count();
    let is = |i: usize, s: &str| comps.get(i).is_some_and(|c| c.as_os_str() == s);
    if is(lead, "shared") && is(lead + 1, "data") {
        let rest: PathBuf = comps[lead + 2..].iter().collect();
        let cwd = std::env::current_dir().unwrap_or_default();
        if let Some(root) = steadytip_datasets::find_data_dir(&cwd, "") {
            let candidate = root.join(rest);
            if candidate.exists() {
                return candidate;
            }
        }
    }
    file.to_path_buf()
}

/// Zeroth-order modified Bessel function of the first kind (power series; all terms positive,
/// converges to the last bit for the arguments ≤ β used here in < 40 terms).
fn bessel_i0(x: f64) -> f64 {
    let q = 0.25 * x * x;
    let (mut term, mut sum) = (1.0, 1.0);
    let mut k = 1.0;
    while term > 1e-17 * sum {
        term *= q / (k * k);
        sum += term;
        k += 1.0;
    }
    sum
}

/// The interpolation kernel `k(d)` (d in recorded samples); zero for `|d| ≥ M`.
pub fn kernel(d: f64) -> f64 {
    let m = HALF_WIDTH as f64;
    if d.abs() >= m {
        return 0.0;
    }
    let sinc = if d == 0.0 {
        1.0
    } else {
        let a = std::f64::consts::PI * d;
        a.sin() / a
    };
    let x = d / m;
    sinc * bessel_i0(KAISER_BETA * (1.0 - x * x).sqrt()) / bessel_i0(KAISER_BETA)
}

/// A loaded recording, ready to be evaluated at any time.
#[derive(Clone)]
pub struct Replay {
    path: PathBuf,
    /// Null-tip displacement from home per recorded sample, world axes, m.
    pos_m: Vec<[f64; 3]>,
    /// Reference tremor per recorded sample, world axes, m.
    tremor_m: Vec<[f64; 3]>,
    /// Recorded-sample index of t = 0.
    start_u: f64,
    end: ReplayEnd,
    /// `1/I₀(β)`.
    inv_i0_beta: f64,
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Not the thousands of samples.
        f.debug_struct("Replay")
            .field("path", &self.path)
            .field("samples", &self.pos_m.len())
            .field("start_u", &self.start_u)
            .field("end", &self.end)
            .finish_non_exhaustive()
    }
}

impl Replay {
    /// Read, trim, map and decompose the recording of `cfg` (see the module documentation).
    pub fn load(cfg: &ReplayConfig) -> Result<Self, SimError> {
        let path = resolve_file(&cfg.file);
        let fail = |reason: String| SimError::Replay {
            path: path.clone(),
            reason,
        };
        let rec = m2s2::read(&path)
            .map_err(|e| {
                // The datasets error starts with the path; keep only the reason.
                let s = e.to_string();
                let prefix = format!("{}: ", path.display());
                fail(s.strip_prefix(&prefix).unwrap_or(&s).to_string())
            })?
            .trimmed();
        let n = rec.len();
        if n < MIN_SAMPLES {
            return Err(fail(format!(
                "needs at least {MIN_SAMPLES} samples (1 s) before its first step > {} mm, has {n}",
                m2s2::TRIM_STEP_MM
            )));
        }
        let duration_s = (n - 1) as f64 / RATE_HZ;
        if cfg.start_s > duration_s {
            return Err(bad(
                "replay.start_s",
                &format!(
                    "must be at most the recording's length, {duration_s} s ({})",
                    path.display()
                ),
                cfg.start_s,
            ));
        }
        let mapped: Vec<[f64; 3]> = rec
            .pos_mm
            .iter()
            .map(|p| {
                std::array::from_fn(|i| {
                    let a = cfg.axis_map[i];
                    let v = p[usize::from(a.unsigned_abs()) - 1] * 1e-3 * cfg.scale;
                    if a < 0 {
                        -v
                    } else {
                        v
                    }
                })
            })
            .collect();
        let reference =
            Reference::new(RATE_HZ).map_err(|e| fail(format!("reference filters: {e}")))?;
        let mut tremor_m = vec![[0.0; 3]; n];
        for axis in 0..3 {
            let x: Vec<f64> = mapped.iter().map(|p| p[axis]).collect();
            let t = reference
                .tremor(&x)
                .ok_or_else(|| fail("too short for the zero-phase tremor filters".into()))?;
            for (dst, v) in tremor_m.iter_mut().zip(t) {
                dst[axis] = v;
            }
        }
        let mut replay = Self {
            path: path.clone(),
            pos_m: mapped,
            tremor_m,
            start_u: cfg.start_s * RATE_HZ,
            end: cfg.end,
            inv_i0_beta: 1.0 / bessel_i0(KAISER_BETA),
        };
        // Home offset: the interpolated position at t = 0 becomes zero (the kernel reproduces
        // constants exactly, so subtracting it from every sample subtracts it from x(t)).
        let p0 = replay.interpolate(replay.start_u).0;
        for p in &mut replay.pos_m {
            for (v, o) in p.iter_mut().zip(p0.iter()) {
                *v -= o;
            }
        }
        Ok(replay)
    }

    /// The file actually read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of recorded samples after trimming.
    pub fn len(&self) -> usize {
        self.pos_m.len()
    }

    /// Never true for a loaded replay (at least [`MIN_SAMPLES`]).
    pub fn is_empty(&self) -> bool {
        self.pos_m.is_empty()
    }

    /// Duration of the trimmed recording, first to last sample, s.
    pub fn duration_s(&self) -> f64 {
        (self.len() - 1) as f64 / RATE_HZ
    }

    /// Recorded sample `n` (any integer) after the end extension.
    fn index(&self, n: i64) -> usize {
        let last = self.len() as i64 - 1;
        match self.end {
            ReplayEnd::Hold => n.clamp(0, last) as usize,
            ReplayEnd::Mirror => {
                let period = 2 * last;
                let m = n.rem_euclid(period);
                (if m > last { period - m } else { m }) as usize
            }
        }
    }

    /// Window value at offset `d` (|d| < M).
    fn window(&self, d: f64) -> f64 {
        let x = d / HALF_WIDTH as f64;
        bessel_i0(KAISER_BETA * (1.0 - x * x).max(0.0).sqrt()) * self.inv_i0_beta
    }

    /// Position and tremor (relative to home, m) at fractional recorded-sample index `u`.
    fn interpolate(&self, u: f64) -> ([f64; 3], [f64; 3]) {
        let n0 = u.floor();
        let frac = u - n0;
        let n0 = n0 as i64;
        let (mut pos, mut trem) = ([0.0; 3], [0.0; 3]);
        if frac == 0.0 {
            // On a knot the sinc vanishes at every other sample: the recorded value, exactly.
            let i = self.index(n0);
            return (self.pos_m[i], self.tremor_m[i]);
        }
        // sin(π(u − n)) = (−1)^(n0 − n)·sin(π·frac): one sine per evaluation.
        let s = (std::f64::consts::PI * frac).sin() / std::f64::consts::PI;
        let m = HALF_WIDTH as i64;
        let mut wsum = 0.0;
        for n in (n0 - m + 1)..=(n0 + m) {
            let d = u - n as f64;
            let sign = if (n0 - n) % 2 == 0 { 1.0 } else { -1.0 };
            let w = sign * s / d * self.window(d);
            wsum += w;
            let i = self.index(n);
            for a in 0..3 {
                pos[a] += w * self.pos_m[i][a];
                trem[a] += w * self.tremor_m[i][a];
            }
        }
        for a in 0..3 {
            pos[a] /= wsum;
            trem[a] /= wsum;
        }
        (pos, trem)
    }

    /// Null-tip displacement from home and its tremor part at simulation time `t_s`, m.
    pub fn at(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (p, t) = self.interpolate(self.start_u + t_s * RATE_HZ);
        (Vector3::from(p), Vector3::from(t))
    }
}
