//! Numerical helpers of the identification: fast dot products, least squares on a Gram matrix
//! (solved with faer), spectra (rustfft), correlations and the p-values of the tests.

use faer::linalg::solvers::SolveLstsq;
use faer::Mat;
use rustfft::num_complex::Complex;

/// `Σ a_i b_i` with four accumulators (vectorises; the order of summation is fixed, so the
/// result is deterministic).
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `out[i][j] = Σ_k fresh[i][k]·against[j][k]`, in one pass over the rows in blocks that fit
/// in cache (every slice has the same length).
pub fn cross_gram(fresh: &[&[f64]], against: &[&[f64]]) -> Vec<Vec<f64>> {
    const BLOCK: usize = 2048;
    let n = fresh
        .iter()
        .chain(against)
        .map(|c| c.len())
        .min()
        .unwrap_or(0);
    let mut out = vec![vec![0.0; against.len()]; fresh.len()];
    let mut lo = 0;
    while lo < n {
        let hi = (lo + BLOCK).min(n);
        for (row, f) in out.iter_mut().zip(fresh) {
            let f = &f[lo..hi];
            for (o, a) in row.iter_mut().zip(against) {
                *o += dot(f, &a[lo..hi]);
            }
        }
        lo = hi;
    }
    out
}

/// `out[d] = Σ_{i=start}^{n−1} a[i]·b[i − d]` for d in 0..=max_lag (`start ≥ max_lag`,
/// n = min length): every lag per block of rows, so `b`'s block stays in cache.
pub fn lagged_dots(a: &[f64], b: &[f64], start: usize, max_lag: usize) -> Vec<f64> {
    const BLOCK: usize = 4096;
    let n = a.len().min(b.len());
    let mut out = vec![0.0; max_lag + 1];
    let mut lo = start.max(max_lag);
    while lo < n {
        let hi = (lo + BLOCK).min(n);
        for (d, o) in out.iter_mut().enumerate() {
            *o += dot(&a[lo..hi], &b[lo - d..hi - d]);
        }
        lo = hi;
    }
    out
}

pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        0.0
    } else {
        x.iter().sum::<f64>() / x.len() as f64
    }
}

pub fn rms(x: &[f64]) -> f64 {
    if x.is_empty() {
        0.0
    } else {
        (dot(x, x) / x.len() as f64).sqrt()
    }
}

pub fn std(x: &[f64]) -> f64 {
    let m = mean(x);
    if x.len() < 2 {
        return 0.0;
    }
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Solves the normal equations `G b = r` of a least-squares problem. The columns are scaled
/// to unit diagonal and a tiny ridge (1e-10 of the diagonal) keeps collinear banks solvable;
/// faer's QR does the solve.
pub fn solve_gram(g: &[Vec<f64>], r: &[f64]) -> Vec<f64> {
    let n = r.len();
    let s: Vec<f64> = (0..n)
        .map(|i| {
            let d = g[i][i];
            if d > 0.0 && d.is_finite() {
                d.sqrt()
            } else {
                1.0
            }
        })
        .collect();
    let m = Mat::<f64>::from_fn(n, n, |i, j| {
        g[i][j] / (s[i] * s[j]) + if i == j { 1e-10 } else { 0.0 }
    });
    let rhs = Mat::<f64>::from_fn(n, 1, |i, _| r[i] / s[i]);
    let sol = m.qr().solve_lstsq(&rhs);
    (0..n)
        .map(|i| {
            let v = sol[(i, 0)] / s[i];
            if v.is_finite() {
                v
            } else {
                0.0
            }
        })
        .collect()
}

/// Welch amplitude spectrum: Hann segments of `seg` samples (power of two), half overlap.
/// Returns (frequency Hz, RMS amplitude per bin) up to Nyquist.
pub fn spectrum(x: &[f64], rate_hz: f64, seg: usize) -> Vec<(f64, f64)> {
    let mut seg = seg.max(16);
    while seg > x.len() && seg > 16 {
        seg /= 2;
    }
    if x.len() < seg {
        return vec![];
    }
    let win: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / seg as f64).cos())
        .collect();
    let wpow: f64 = win.iter().map(|w| w * w).sum();
    let mut acc = vec![0.0; seg / 2 + 1];
    let mut count = 0;
    let m = mean(x);
    let mut start = 0;
    // At most 64 segments: long records are sampled evenly (speed, same resolution).
    let n_seg = (x.len() - seg) / (seg / 2) + 1;
    let stride = n_seg.div_ceil(64).max(1) * (seg / 2);
    let fft = rustfft::FftPlanner::new().plan_fft_forward(seg);
    let mut buf = vec![Complex::default(); seg];
    while start + seg <= x.len() {
        for (i, c) in buf.iter_mut().enumerate() {
            *c = Complex::new((x[start + i] - m) * win[i], 0.0);
        }
        fft.process(&mut buf);
        for (a, c) in acc.iter_mut().zip(&buf) {
            *a += c.norm_sqr();
        }
        count += 1;
        start += stride;
    }
    acc.iter()
        .enumerate()
        .map(|(k, p)| {
            let one_sided = if k == 0 || k == seg / 2 { 1.0 } else { 2.0 };
            (
                k as f64 * rate_hz / seg as f64,
                (one_sided * p / (count as f64 * wpow)).sqrt(),
            )
        })
        .collect()
}

/// The `n` largest local maxima of a spectrum above `min_hz` (frequency refined by a
/// parabola through the peak bin and its neighbours), largest first.
pub fn peaks(spec: &[(f64, f64)], min_hz: f64, n: usize) -> Vec<(f64, f64)> {
    let mut out = vec![];
    for k in 1..spec.len().saturating_sub(1) {
        let (f, a) = spec[k];
        if f < min_hz || !(a > spec[k - 1].1 && a >= spec[k + 1].1) {
            continue;
        }
        let (l, r) = (spec[k - 1].1.ln(), spec[k + 1].1.ln());
        let c = a.ln();
        let den = l - 2.0 * c + r;
        let off = if den.abs() > 1e-300 {
            (0.5 * (l - r) / den).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let df = spec[1].0 - spec[0].0;
        out.push((f + off * df, a));
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.total_cmp(&b.0)));
    out.truncate(n);
    out
}

/// Normalised autocorrelation at lags 0..=max_lag.
pub fn autocorr(x: &[f64], max_lag: usize) -> Vec<f64> {
    let m = mean(x);
    let c: Vec<f64> = x.iter().map(|v| v - m).collect();
    let c0 = dot(&c, &c);
    (0..=max_lag.min(x.len().saturating_sub(1)))
        .map(|k| {
            if c0 > 0.0 {
                dot(&c[..c.len() - k], &c[k..]) / c0
            } else {
                0.0
            }
        })
        .collect()
}

/// Normalised cross-correlation `corr(e(t), u(t − k))` for k in −max_lag..=max_lag.
pub fn crosscorr(e: &[f64], u: &[f64], max_lag: usize) -> Vec<(i64, f64)> {
    let n = e.len().min(u.len());
    let (me, mu) = (mean(&e[..n]), mean(&u[..n]));
    let ec: Vec<f64> = e[..n].iter().map(|v| v - me).collect();
    let uc: Vec<f64> = u[..n].iter().map(|v| v - mu).collect();
    let norm = (dot(&ec, &ec) * dot(&uc, &uc)).sqrt();
    let l = max_lag.min(n.saturating_sub(1)) as i64;
    (-l..=l)
        .map(|k| {
            let v = if norm > 0.0 {
                if k >= 0 {
                    let k = k as usize;
                    dot(&ec[k..], &uc[..n - k]) / norm
                } else {
                    let k = (-k) as usize;
                    dot(&ec[..n - k], &uc[k..]) / norm
                }
            } else {
                0.0
            };
            (k, v)
        })
        .collect()
}

/// Ljung–Box statistic over lags 1..=L of an autocorrelation and its p-value (χ², L dof).
pub fn ljung_box(acf: &[f64], n: usize) -> (f64, f64) {
    let l = acf.len().saturating_sub(1);
    let nf = n as f64;
    let q: f64 = (1..=l)
        .map(|k| acf[k] * acf[k] / (nf - k as f64))
        .sum::<f64>()
        * nf
        * (nf + 2.0);
    (q, chi2_sf(q, l as f64))
}

fn ln_gamma(x: f64) -> f64 {
    // Lanczos, g = 7.
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised upper incomplete gamma Q(a, x).
fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let gln = ln_gamma(a);
    if x < a + 1.0 {
        let (mut sum, mut del, mut ap) = (1.0 / a, 1.0 / a, a);
        for _ in 0..1000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-15 {
                break;
            }
        }
        1.0 - sum * (-x + a * x.ln() - gln).exp()
    } else {
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / 1e-300;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < 1e-300 {
                d = 1e-300;
            }
            c = b + an / c;
            if c.abs() < 1e-300 {
                c = 1e-300;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-15 {
                break;
            }
        }
        (-x + a * x.ln() - gln).exp() * h
    }
}

/// P(χ²_k > x).
pub fn chi2_sf(x: f64, k: f64) -> f64 {
    gamma_q(k / 2.0, x / 2.0).clamp(0.0, 1.0)
}

fn betacf(a: f64, b: f64, x: f64) -> f64 {
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < 1e-300 {
        d = 1e-300;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..1000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < 1e-300 {
            d = 1e-300;
        }
        c = 1.0 + aa / c;
        if c.abs() < 1e-300 {
            c = 1e-300;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        if d.abs() < 1e-300 {
            d = 1e-300;
        }
        c = 1.0 + aa / c;
        if c.abs() < 1e-300 {
            c = 1e-300;
        }
        d = 1.0 / d;
        let del = d * c;
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// Regularised incomplete beta I_x(a, b).
fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let bt = (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        bt * betacf(a, b, x) / a
    } else {
        1.0 - bt * betacf(b, a, 1.0 - x) / b
    }
}

/// One-sided P(T_ν > t) of Student's t.
pub fn t_sf(t: f64, nu: f64) -> f64 {
    if !t.is_finite() {
        return if t > 0.0 { 0.0 } else { 1.0 };
    }
    let x = nu / (nu + t * t);
    let tail = 0.5 * beta_inc(nu / 2.0, 0.5, x);
    if t > 0.0 {
        tail
    } else {
        1.0 - tail
    }
}

/// One-sided p-value of Student's t-test that the mean of `d` is > 0 (`d.len() − 1` dof).
pub fn mean_greater_than_zero_p(d: &[f64]) -> f64 {
    let n = d.len();
    if n < 2 {
        return 1.0;
    }
    let m = mean(d);
    let var = d.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1) as f64;
    if var <= 0.0 {
        return if m > 0.0 { 0.0 } else { 1.0 };
    }
    t_sf(m / (var / n as f64).sqrt(), (n - 1) as f64)
}

/// P(X ≥ k) for X ~ Binomial(n, ½).
pub fn binomial_upper_tail(k: usize, n: usize) -> f64 {
    let ln2n = n as f64 * std::f64::consts::LN_2;
    let lc = |j: usize| {
        ln_gamma(n as f64 + 1.0) - ln_gamma(j as f64 + 1.0) - ln_gamma((n - j) as f64 + 1.0)
    };
    (k..=n).map(|j| (lc(j) - ln2n).exp()).sum::<f64>().min(1.0)
}

/// P(F_{d1,d2} > f).
pub fn f_sf(f: f64, d1: f64, d2: f64) -> f64 {
    if f.is_nan() || f <= 0.0 {
        return 1.0;
    }
    if !f.is_finite() {
        return 0.0;
    }
    beta_inc(d2 / 2.0, d1 / 2.0, d2 / (d2 + d1 * f)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn distributions() {
        assert!((chi2_sf(3.841, 1.0) - 0.05).abs() < 1e-3);
        assert!((t_sf(2.093, 19.0) - 0.025).abs() < 1e-3);
        assert!((f_sf(4.35, 1.0, 20.0) - 0.05).abs() < 1e-3);
    }
    #[test]
    fn spectrum_reads_a_sinusoid_at_its_frequency_and_rms() {
        // 0.3 RMS at 50 Hz, sampled at 1 kHz: the peak is at 50 Hz, and by Parseval the
        // window-normalised bins of its main lobe (Hann: ±2 bins) sum to seg × RMS².
        let x: Vec<f64> = (0..8192)
            .map(|i| 0.3 * 2f64.sqrt() * (2.0 * std::f64::consts::PI * 50.0 * i as f64 / 1e3).sin())
            .collect();
        let s = spectrum(&x, 1e3, 1024);
        let p = peaks(&s, 1.0, 1);
        assert!((p[0].0 - 50.0).abs() < 0.2, "{p:?}");
        let k = (50.0 * 1024.0 / 1e3) as usize;
        let lobe: f64 = s[k - 2..=k + 2].iter().map(|(_, a)| a * a).sum();
        let rms = (lobe / 1024.0).sqrt();
        assert!((rms - 0.3).abs() < 0.003, "{rms}");
    }
}
