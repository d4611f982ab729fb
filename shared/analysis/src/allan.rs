//! Overlapping Allan deviation of a rate-like series ("fractional frequency" in the time and
//! frequency literature: a gyro's rad/s, an accelerometer's m/s²) and the noise terms of
//! IEEE Std 952 read off its log-log curve.
//!
//! The estimator is the one of NIST SP 1065 §5.2.4 and of `allantools.oadev(data_type='freq')`:
//! the series is integrated to "phase" `x[0] = 0, x[i+1] = x[i] + y[i]·τ0`, and for
//! `τ = m·τ0`
//!
//! `σ²(τ) = Σ_{i=0}^{N−2m−1} (x[i+2m] − 2x[i+m] + x[i])² / (2 (N−2m) τ²)`, N = len(x).
//!
//! Time base: the estimator needs uniformly spaced samples. [`resample_binned`] puts an
//! unevenly stamped series onto a uniform grid; for burst read-out stamps of a steadily
//! sampled sensor, index order at the mean rate is the right time base (no resampling).

use crate::AnalysisError;
use serde::Serialize;

/// √(2 ln 2 / π): the flat floor of bias instability, σ_min = 0.664·B (IEEE 952, Table C.1).
pub const BIAS_INSTABILITY_FACTOR: f64 = 0.664_282_4;

/// One point of an Allan deviation curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AllanPoint {
    /// Averaging time τ = m·τ0, s.
    pub tau_s: f64,
    /// Averaging factor m.
    pub m: usize,
    /// Allan deviation, in the units of the series.
    pub adev: f64,
    /// Number of second differences averaged (N − 2m).
    pub n_terms: usize,
    /// `adev / √n_terms`: the simple error bar `allantools` reports.
    pub adev_err_simple: f64,
    /// Equivalent degrees of freedom for white noise (NIST SP 1065, Table 12): the χ²
    /// confidence of this point, relative 1σ ≈ 1/√(2·edf).
    pub edf_white: f64,
}

/// Octave-spaced averaging factors m = 1, 2, 4, … up to the longest τ with at least one term.
pub fn octave_factors(n_samples: usize) -> Vec<usize> {
    let n_phase = n_samples + 1;
    let mut out = Vec::new();
    let mut m = 1usize;
    while n_phase > 2 * m {
        out.push(m);
        m *= 2;
    }
    out
}

/// Averaging factors for requested τ values, the way `allantools` picks them: `m = round(τ/τ0)`,
/// duplicates and m < 1 dropped, and m kept only while at least one term remains.
pub fn factors_for_taus(taus_s: &[f64], rate_hz: f64, n_samples: usize) -> Vec<usize> {
    let n_phase = n_samples + 1;
    let mut ms: Vec<usize> = taus_s
        .iter()
        .filter(|t| t.is_finite() && **t > 0.0)
        .map(|t| (t * rate_hz).round())
        .filter(|m| *m >= 1.0 && *m < n_phase as f64 / 2.0)
        .map(|m| m as usize)
        .collect();
    ms.sort_unstable();
    ms.dedup();
    ms
}

fn check_series(y: &[f64], rate_hz: f64) -> Result<(), AnalysisError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(AnalysisError::input(
            "rate",
            format!("must be finite and > 0 Hz (got {rate_hz})"),
        ));
    }
    if y.len() < 3 {
        return Err(AnalysisError::input(
            "series",
            format!(
                "{} samples: at least 3 are needed for one Allan deviation point",
                y.len()
            ),
        ));
    }
    if let Some(i) = y.iter().position(|v| !v.is_finite()) {
        return Err(AnalysisError::input(
            "series",
            format!("sample {i} is {} (remove or fill bad rows first)", y[i]),
        ));
    }
    Ok(())
}

/// Overlapping Allan deviation at averaging factors `factors` (see [`octave_factors`],
/// [`factors_for_taus`]); factors that leave no term are skipped.
pub fn overlapping_adev(
    y: &[f64],
    rate_hz: f64,
    factors: &[usize],
) -> Result<Vec<AllanPoint>, AnalysisError> {
    check_series(y, rate_hz)?;
    let tau0_s = 1.0 / rate_hz;
    // Phase by a compensated (Kahan) running sum: over 10⁵ samples a plain sum loses digits
    // that the second differences at small m need.
    let mut x = Vec::with_capacity(y.len() + 1);
    x.push(0.0);
    let (mut sum, mut comp) = (0.0f64, 0.0f64);
    for v in y {
        let t = v * tau0_s - comp;
        let s = sum + t;
        comp = (s - sum) - t;
        sum = s;
        x.push(sum);
    }
    let n = x.len();
    let mut out = Vec::with_capacity(factors.len());
    for &m in factors {
        if m == 0 || n <= 2 * m {
            continue;
        }
        let terms = n - 2 * m;
        let mut acc = 0.0;
        for i in 0..terms {
            let d = x[i + 2 * m] - 2.0 * x[i + m] + x[i];
            acc += d * d;
        }
        let tau_s = m as f64 * tau0_s;
        let adev = (acc / (2.0 * terms as f64 * tau_s * tau_s)).sqrt();
        out.push(AllanPoint {
            tau_s,
            m,
            adev,
            n_terms: terms,
            adev_err_simple: adev / (terms as f64).sqrt(),
            edf_white: edf_white_fm(n, m),
        });
    }
    if out.is_empty() {
        return Err(AnalysisError::input(
            "taus",
            "no averaging time leaves a term: series too short for the requested τ",
        ));
    }
    Ok(out)
}

/// Equivalent degrees of freedom of the overlapping Allan variance for white FM noise, N phase
/// points, factor m (NIST SP 1065 Table 12): `[3(N−1)/(2m) − 2(N−2)/N]·4m²/(4m²+5)`.
pub fn edf_white_fm(n_phase: usize, m: usize) -> f64 {
    let n = n_phase as f64;
    let m = m as f64;
    ((3.0 * (n - 1.0) / (2.0 * m) - 2.0 * (n - 2.0) / n) * 4.0 * m * m / (4.0 * m * m + 5.0))
        .max(1.0)
}

/// Equivalent degrees of freedom for random-walk FM noise (NIST SP 1065 Table 12):
/// `(N−2)/m · [(N−1)² − 3m(N−1) + 4m²]/(N−3)²`.
pub fn edf_random_walk_fm(n_phase: usize, m: usize) -> f64 {
    let n = n_phase as f64;
    let m = m as f64;
    ((n - 2.0) / m * ((n - 1.0).powi(2) - 3.0 * m * (n - 1.0) + 4.0 * m * m) / (n - 3.0).powi(2))
        .max(1.0)
}

/// Noise terms of IEEE Std 952 read off the curve by the slope method.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct NoiseTerms {
    /// White noise of the series (angle / velocity random walk), units·/√Hz = units·√s:
    /// σ(τ) = N/√τ, read at τ = 1 s on the fitted slope −½ line.
    pub white_n: Option<f64>,
    /// Bias instability B, units: σ_min / 0.664.
    pub bias_instability_b: Option<f64>,
    /// τ at which the curve is flattest (its minimum), s.
    pub bias_instability_tau_s: Option<f64>,
    /// Rate random walk K, units/√s: σ(τ) = K·√(τ/3), read at τ = 3 s on the slope +½ line.
    pub rate_random_walk_k: Option<f64>,
}

/// Local log-log slope between neighbouring points.
fn slopes(points: &[AllanPoint]) -> Vec<f64> {
    points
        .windows(2)
        .map(|w| (w[1].adev / w[0].adev).ln() / (w[1].tau_s / w[0].tau_s).ln())
        .collect()
}

/// Slope method: N from the points on a slope of about −½, B and its τ from the minimum (only
/// if the curve turns up after it, i.e. it is a floor and not the end of the data), K from the
/// points on a slope of about +½. Each fit is a weighted mean of `σ·τ^(∓½)` over the points
/// of its region (weights = edf, so the well-averaged short-τ points count most); a term whose
/// region the curve does not show is `None`.
pub fn noise_terms(points: &[AllanPoint]) -> NoiseTerms {
    let s = slopes(points);
    // Point i belongs to a slope region if a segment touching it has that slope (±0.2: the
    // estimator's scatter at long τ and the crossover between terms).
    let in_region = |i: usize, target: f64| {
        let left = i.checked_sub(1).and_then(|j| s.get(j));
        let right = s.get(i);
        [left, right]
            .into_iter()
            .flatten()
            .any(|v| (v - target).abs() <= 0.2)
    };
    let weighted = |target: f64, f: &dyn Fn(&AllanPoint) -> f64| {
        let (mut num, mut den) = (0.0, 0.0);
        for (i, p) in points.iter().enumerate() {
            if in_region(i, target) {
                num += p.edf_white * f(p);
                den += p.edf_white;
            }
        }
        (den > 0.0).then(|| num / den)
    };
    let white_n = weighted(-0.5, &|p| p.adev * p.tau_s.sqrt());
    let rate_random_walk_k = weighted(0.5, &|p| p.adev * (3.0 / p.tau_s).sqrt());
    let (mut bias_instability_b, mut bias_instability_tau_s) = (None, None);
    if let Some((i, p)) = points
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.adev.total_cmp(&b.1.adev))
    {
        // A minimum at either end is not a floor: the curve was still falling (or rising).
        if i > 0 && i + 1 < points.len() {
            bias_instability_b = Some(p.adev / BIAS_INSTABILITY_FACTOR);
            bias_instability_tau_s = Some(p.tau_s);
        }
    }
    NoiseTerms {
        white_n,
        bias_instability_b,
        bias_instability_tau_s,
        rate_random_walk_k,
    }
}

/// Least-squares slope of log σ against log τ over the points with τ in `[tau_lo_s, tau_hi_s]`:
/// −½ for white noise, +½ for a random walk.
pub fn loglog_slope(points: &[AllanPoint], tau_lo_s: f64, tau_hi_s: f64) -> Option<f64> {
    let sel: Vec<(f64, f64)> = points
        .iter()
        .filter(|p| p.tau_s >= tau_lo_s && p.tau_s <= tau_hi_s && p.adev > 0.0)
        .map(|p| (p.tau_s.ln(), p.adev.ln()))
        .collect();
    if sel.len() < 2 {
        return None;
    }
    let n = sel.len() as f64;
    let mx = sel.iter().map(|p| p.0).sum::<f64>() / n;
    let my = sel.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = sel.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = sel.iter().map(|p| (p.0 - mx).powi(2)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// How an unevenly stamped series was put on a uniform grid.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Resampled {
    pub rate_hz: f64,
    pub values: Vec<f64>,
    /// Bins that held no sample and were filled by linear interpolation between neighbours.
    pub empty_bins: usize,
}

/// Averages samples into bins of `1/rate_hz` on their time stamps and fills empty bins by
/// linear interpolation. For streams that really were sampled at those stamps (with lost
/// samples or jitter); averaging within a bin is what an integrating sensor would have
/// reported over that interval. Stamps must be finite and non-decreasing.
pub fn resample_binned(t_s: &[f64], y: &[f64], rate_hz: f64) -> Result<Resampled, AnalysisError> {
    if t_s.len() != y.len() {
        return Err(AnalysisError::input(
            "series",
            format!("{} stamps for {} values", t_s.len(), y.len()),
        ));
    }
    check_series(y, rate_hz)?;
    if let Some(i) = t_s.iter().position(|v| !v.is_finite()) {
        return Err(AnalysisError::input(
            "time",
            format!("stamp {i} is {}", t_s[i]),
        ));
    }
    if let Some(i) = t_s.windows(2).position(|w| w[1] < w[0]) {
        return Err(AnalysisError::input(
            "time",
            format!("stamps decrease at sample {}", i + 1),
        ));
    }
    let t0 = t_s[0];
    let span = t_s[t_s.len() - 1] - t0;
    let bins = (span * rate_hz).floor() as usize + 1;
    if !(3..=1 << 30).contains(&bins) {
        return Err(AnalysisError::input(
            "time",
            format!("{span} s at {rate_hz} Hz gives {bins} bins"),
        ));
    }
    let mut sum = vec![0.0; bins];
    let mut cnt = vec![0usize; bins];
    for (t, v) in t_s.iter().zip(y) {
        let b = (((t - t0) * rate_hz).floor() as usize).min(bins - 1);
        sum[b] += v;
        cnt[b] += 1;
    }
    let mut values: Vec<f64> = sum
        .iter()
        .zip(&cnt)
        .map(|(s, c)| if *c > 0 { s / *c as f64 } else { f64::NAN })
        .collect();
    let mut empty_bins = 0;
    let mut last: Option<usize> = None;
    for i in 0..bins {
        if cnt[i] == 0 {
            empty_bins += 1;
            continue;
        }
        if let Some(l) = last {
            for j in l + 1..i {
                let a = (j - l) as f64 / (i - l) as f64;
                values[j] = values[l] * (1.0 - a) + values[i] * a;
            }
        }
        last = Some(i);
    }
    // The first and last bins always hold a sample (t0 and the last stamp), so no NaN is left.
    Ok(Resampled {
        rate_hz,
        values,
        empty_bins,
    })
}
