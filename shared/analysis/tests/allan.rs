//! Allan deviation against the closed forms of white noise and random walk, with tolerances
//! from the estimator's own confidence (equivalent degrees of freedom, NIST SP 1065).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use steadytip_analysis::allan::{
    edf_random_walk_fm, factors_for_taus, loglog_slope, noise_terms, octave_factors,
    overlapping_adev, resample_binned,
};
use steadytip_analysis::AnalysisError;

const RATE_HZ: f64 = 100.0;

fn white(n: usize, sigma: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let z: f64 = StandardNormal.sample(&mut rng);
            sigma * z
        })
        .collect()
}

/// White noise of per-sample σ at rate fs: σ_A(τ) = σ/√m, N = σ/√fs. Every octave point must
/// be within 4 relative standard deviations (1/√(2·edf)) of it.
#[test]
fn white_noise_follows_sigma_over_sqrt_tau() {
    let sigma = 0.01;
    let n = 200_000;
    let y = white(n, sigma, 1);
    let pts = overlapping_adev(&y, RATE_HZ, &octave_factors(n)).unwrap();
    assert_eq!(pts.len(), 17, "octaves m = 1 … 2^16");
    for p in &pts {
        let expected = sigma / (p.m as f64).sqrt();
        let rel = p.adev / expected - 1.0;
        let tol = 4.0 / (2.0 * p.edf_white).sqrt();
        assert!(
            rel.abs() < tol,
            "tau {} s: adev {} vs {expected} ({rel:+.4}, tol {tol:.4})",
            p.tau_s,
            p.adev
        );
    }
    let slope = loglog_slope(&pts, 0.01, 100.0).unwrap();
    assert!((slope + 0.5).abs() < 0.02, "slope {slope}");
    let terms = noise_terms(&pts);
    let n_true = sigma / RATE_HZ.sqrt();
    let n_est = terms.white_n.unwrap();
    // Dominated by the short-τ points (edf ~ 10⁵): 1 % is > 4σ.
    assert!((n_est / n_true - 1.0).abs() < 0.01, "N {n_est} vs {n_true}");
    assert!(terms.rate_random_walk_k.is_none(), "{terms:?}");
}

/// Random walk with per-sample step q: rate random walk K = q·√fs, σ_A(τ) = K·√(τ/3) for
/// τ ≫ τ0; exactly, for the sampled walk, σ_A² = q²(2m² + 1)/(6m).
#[test]
fn random_walk_has_slope_plus_half() {
    let q = 1e-4;
    let n = 200_000;
    let mut acc = 0.0;
    let y: Vec<f64> = white(n, q, 2)
        .into_iter()
        .map(|s| {
            acc += s;
            acc
        })
        .collect();
    let pts = overlapping_adev(&y, RATE_HZ, &octave_factors(n)).unwrap();
    let k_true = q * RATE_HZ.sqrt();
    for p in pts.iter().filter(|p| p.m >= 4) {
        let m = p.m as f64;
        let expected = q * ((2.0 * m * m + 1.0) / (6.0 * m)).sqrt();
        assert!((expected / (k_true * (p.tau_s / 3.0).sqrt()) - 1.0).abs() < 0.04);
        let rel = p.adev / expected - 1.0;
        let edf = edf_random_walk_fm(n + 1, p.m);
        let tol = 4.0 / (2.0 * edf).sqrt();
        assert!(
            rel.abs() < tol,
            "tau {} s: adev {} vs {expected} ({rel:+.3}, tol {tol:.3})",
            p.tau_s,
            p.adev
        );
    }
    // The slope over well-averaged τ (edf > 50): +½ within a few % of the line.
    let slope = loglog_slope(&pts, 0.04, 20.0).unwrap();
    assert!((slope - 0.5).abs() < 0.05, "slope {slope}");
    let k_est = noise_terms(&pts).rate_random_walk_k.unwrap();
    assert!((k_est / k_true - 1.0).abs() < 0.15, "K {k_est} vs {k_true}");
}

/// White noise plus a slow random walk: both terms found, and a floor between them.
#[test]
fn white_plus_random_walk_gives_both_terms_and_a_floor() {
    let (sigma, q) = (0.01, 2e-6);
    let n = 300_000;
    let w = white(n, sigma, 3);
    let steps = white(n, q, 4);
    let mut acc = 0.0;
    let y: Vec<f64> = w
        .iter()
        .zip(&steps)
        .map(|(a, b)| {
            acc += b;
            a + acc
        })
        .collect();
    let pts = overlapping_adev(&y, RATE_HZ, &octave_factors(n)).unwrap();
    let t = noise_terms(&pts);
    let n_true = sigma / RATE_HZ.sqrt();
    assert!((t.white_n.unwrap() / n_true - 1.0).abs() < 0.02, "{t:?}");
    assert!(t.rate_random_walk_k.is_some(), "{t:?}");
    // White and random-walk lines cross at τ = √3·N/K: the minimum must be near it.
    let k_true = q * RATE_HZ.sqrt();
    let tau_cross = 3f64.sqrt() * n_true / k_true;
    let tau_b = t.bias_instability_tau_s.unwrap();
    assert!(
        tau_b > tau_cross / 4.0 && tau_b < tau_cross * 4.0,
        "floor at {tau_b} s, lines cross at {tau_cross} s"
    );
}

#[test]
fn taus_are_picked_like_allantools() {
    // round(τ·fs), deduplicated, at least one term left.
    let f = factors_for_taus(
        &[0.01, 0.014, 0.016, 0.02, 1.0, -1.0, f64::NAN, 1e9],
        100.0,
        1000,
    );
    assert_eq!(f, vec![1, 2, 100]);
    assert_eq!(octave_factors(8), vec![1, 2, 4]);
}

/// Bursty stamps (10 samples 2 ms apart, then a 98 ms pause, i.e. 100 Hz on average) with
/// some lost bursts: binning on the stamps at the mean rate gives a uniform series of the
/// right length, interpolating the lost bins; the result still has a white-noise slope.
#[test]
fn bursty_and_lossy_stamps_are_binned() {
    let n = 50_000;
    let y = white(n, 1.0, 5);
    let mut t = Vec::with_capacity(n);
    let mut ys = Vec::with_capacity(n);
    for (i, v) in y.iter().enumerate() {
        let burst = i / 10;
        if burst % 50 == 17 {
            continue; // lost burst
        }
        t.push(burst as f64 * 0.1 + (i % 10) as f64 * 0.002);
        ys.push(*v);
    }
    let r = resample_binned(&t, &ys, 10.0).unwrap();
    // 0.1 s bins: one per burst, lost bursts interpolated.
    assert_eq!(r.values.len(), n / 10);
    assert_eq!(r.empty_bins, (n / 10) / 50);
    assert!(r.values.iter().all(|v| v.is_finite()));
    let pts = overlapping_adev(&r.values, r.rate_hz, &octave_factors(r.values.len())).unwrap();
    let slope = loglog_slope(&pts, 0.2, 100.0).unwrap();
    assert!((slope + 0.5).abs() < 0.05, "slope {slope}");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    fn is_input<T: std::fmt::Debug>(r: Result<T, AnalysisError>, what: &str) {
        match r {
            Err(AnalysisError::Input { .. }) => {}
            other => panic!("{what}: {other:?}"),
        }
    }
    is_input(overlapping_adev(&[], 100.0, &[1]), "empty");
    is_input(overlapping_adev(&[1.0, 2.0], 100.0, &[1]), "too short");
    is_input(
        overlapping_adev(&[1.0, f64::NAN, 2.0, 3.0], 100.0, &[1]),
        "NaN",
    );
    is_input(overlapping_adev(&[1.0; 10], 0.0, &[1]), "zero rate");
    is_input(overlapping_adev(&[1.0; 10], f64::NAN, &[1]), "NaN rate");
    is_input(overlapping_adev(&[1.0; 10], 100.0, &[50]), "tau too long");
    is_input(
        resample_binned(&[0.0, 1.0, 0.5], &[1.0; 3], 10.0),
        "decreasing stamps",
    );
    is_input(resample_binned(&[0.0, 1.0], &[1.0; 3], 10.0), "length");
    let msg = overlapping_adev(&[1.0, f64::NAN, 2.0, 3.0], 100.0, &[1])
        .unwrap_err()
        .to_string();
    assert!(msg.contains("sample 1"), "{msg}");
}

#[test]
fn plot_writes_an_svg() {
    let y = white(10_000, 1.0, 6);
    let pts = overlapping_adev(&y, RATE_HZ, &octave_factors(y.len())).unwrap();
    let dir = std::env::temp_dir().join(format!("steadytip-allan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("a.svg");
    steadytip_analysis::plot::plot_allan(
        &path,
        "test",
        "adev",
        &[steadytip_analysis::plot::AllanCurve {
            label: "white",
            points: &pts,
            terms: Some(noise_terms(&pts)),
        }],
    )
    .unwrap();
    let svg = std::fs::read_to_string(&path).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("white") && svg.contains("<polyline"));
    std::fs::remove_dir_all(&dir).unwrap();
}
