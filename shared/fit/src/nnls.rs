//! Bound-constrained linear least squares: `min ‖A x − b‖₂` with `x_i ≥ lower_i` for the
//! bounded variables and the rest free (Lawson–Hanson active set).
//!
//! Why this shape: hysteresis weights must stay ≥ 0 (the loop of a play superposition is only
//! physical and invertible with non-negative weights), offsets are free. The tall data matrix
//! (thousands of samples × tens of operators) is reduced once by a faer QR of `[A b]` to the
//! small triangle `R`, `q` with `‖A x − b‖² = ‖R x − q‖² + ρ²`; the active-set iterations
//! then only touch the p×p problem. A tiny ridge (relative 1e-10) keeps `R` non-singular when
//! neighbouring play operators are nearly collinear, which they always are.

use faer::linalg::solvers::SolveLstsq;
use faer::Mat;
use steadytip_models::ModelError;

/// Solves the bounded least-squares problem. `a` is row-major by sample: `a(k, j)` is the
/// value of feature `j` at sample `k`, given as a closure to avoid a copy. `lower[j]` is
/// `Some(bound)` for a bounded variable, `None` for a free one.
pub(crate) fn bounded_lsq(
    rows: usize,
    cols: usize,
    a: impl Fn(usize, usize) -> f64,
    b: &[f64],
    lower: &[Option<f64>],
) -> Result<Vec<f64>, ModelError> {
    if cols == 0 || lower.len() != cols || b.len() != rows || rows < cols {
        return Err(ModelError::InvalidData(format!(
            "least squares needs at least as many samples as unknowns (got {rows} samples, {cols} unknowns)"
        )));
    }
    // Shift the bounded variables so every bound is 0: x = lower + x'.
    let shift: Vec<f64> = lower.iter().map(|l| l.unwrap_or(0.0)).collect();
    let col_norm2: Vec<f64> = (0..cols)
        .map(|j| (0..rows).map(|k| a(k, j).powi(2)).sum::<f64>())
        .collect();
    let ridge = 1e-10 * col_norm2.iter().cloned().fold(0.0, f64::max).max(1e-300);
    let lam = ridge.sqrt();
    let m = Mat::<f64>::from_fn(rows + cols, cols + 1, |k, j| {
        if k < rows {
            if j < cols {
                a(k, j)
            } else {
                b[k] - (0..cols).map(|i| a(k, i) * shift[i]).sum::<f64>()
            }
        } else if j == k - rows {
            lam
        } else if j == cols {
            // The ridge pulls toward the bound-shifted origin, i.e. toward x = lower.
            0.0
        } else {
            0.0
        }
    });
    if !(0..rows + cols).all(|k| (0..=cols).all(|j| m[(k, j)].is_finite())) {
        return Err(ModelError::InvalidData(
            "least squares: non-finite feature or target".into(),
        ));
    }
    let qr = m.qr();
    let rfull = qr.thin_R();
    let r = Mat::<f64>::from_fn(cols, cols, |i, j| rfull[(i, j)]);
    let q: Vec<f64> = (0..cols).map(|i| rfull[(i, cols)]).collect();
    let bounded: Vec<bool> = lower.iter().map(|l| l.is_some()).collect();
    let x = active_set(&r, &q, &bounded)?;
    Ok(x.iter().zip(&shift).map(|(x, s)| x + s).collect())
}

/// Least squares on the columns `set` of `r` only; the other unknowns are 0.
fn sub_solve(r: &Mat<f64>, q: &[f64], set: &[usize]) -> Vec<f64> {
    let p = r.nrows();
    let sub = Mat::<f64>::from_fn(p, set.len(), |i, j| r[(i, set[j])]);
    let rhs = Mat::<f64>::from_fn(p, 1, |i, _| q[i]);
    let sol = sub.qr().solve_lstsq(&rhs);
    let mut z = vec![0.0; r.ncols()];
    for (j, &c) in set.iter().enumerate() {
        z[c] = sol[(j, 0)];
    }
    z
}

/// Lawson–Hanson NNLS on the reduced problem `min ‖R x − q‖`, bounded variables ≥ 0.
fn active_set(r: &Mat<f64>, q: &[f64], bounded: &[bool]) -> Result<Vec<f64>, ModelError> {
    let p = r.ncols();
    let mut passive: Vec<bool> = bounded.iter().map(|b| !b).collect();
    let set = |passive: &[bool]| (0..p).filter(|&j| passive[j]).collect::<Vec<_>>();
    let mut x = if passive.iter().any(|&f| f) {
        sub_solve(r, q, &set(&passive))
    } else {
        vec![0.0; p]
    };
    let grad = |x: &[f64]| -> Vec<f64> {
        // g = Rᵀ (q − R x): the descent direction of ½‖R x − q‖².
        let res: Vec<f64> = (0..p)
            .map(|i| q[i] - (0..p).map(|j| r[(i, j)] * x[j]).sum::<f64>())
            .collect();
        (0..p)
            .map(|j| (0..p).map(|i| r[(i, j)] * res[i]).sum())
            .collect()
    };
    let scale = grad(&vec![0.0; p])
        .iter()
        .fold(0.0f64, |m, g| m.max(g.abs()))
        .max(1e-300);
    let tol = 1e-12 * scale;
    for _ in 0..(5 * p + 20) {
        let g = grad(&x);
        let best = (0..p)
            .filter(|&j| bounded[j] && !passive[j])
            .max_by(|&i, &j| g[i].total_cmp(&g[j]));
        let Some(j) = best.filter(|&j| g[j] > tol) else {
            return Ok(x);
        };
        passive[j] = true;
        for _ in 0..(2 * p + 10) {
            let z = sub_solve(r, q, &set(&passive));
            let infeasible: Vec<usize> = (0..p)
                .filter(|&i| passive[i] && bounded[i] && z[i] <= 0.0)
                .collect();
            if infeasible.is_empty() {
                x = z;
                break;
            }
            // Step from x toward z as far as feasibility allows, then free the variables
            // that hit their bound.
            let alpha = infeasible
                .iter()
                .map(|&i| x[i] / (x[i] - z[i]))
                .fold(1.0f64, f64::min)
                .clamp(0.0, 1.0);
            for i in 0..p {
                x[i] += alpha * (z[i] - x[i]);
                if passive[i] && bounded[i] && x[i] <= 1e-15 * (1.0 + x[i].abs()) {
                    passive[i] = false;
                    x[i] = 0.0;
                }
            }
        }
    }
    // The iteration bound is generous; reaching it means a degenerate problem, and the last
    // feasible iterate is still a valid (if not optimal) answer.
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_unconstrained_when_interior_and_clamps_otherwise() {
        // b = 2 f0 - 1 f1 + 3: the bounded coefficient of f1 must be clamped to 0.
        let n = 50;
        let f0: Vec<f64> = (0..n).map(|k| (k as f64 * 0.37).sin()).collect();
        let f1: Vec<f64> = (0..n).map(|k| (k as f64 * 0.11).cos()).collect();
        let b: Vec<f64> = (0..n).map(|k| 2.0 * f0[k] - f1[k] + 3.0).collect();
        let a = |k: usize, j: usize| [f0[k], f1[k], 1.0][j];
        let x = bounded_lsq(n, 3, a, &b, &[None, None, None]).unwrap();
        assert!(
            (x[0] - 2.0).abs() < 1e-6 && (x[1] + 1.0).abs() < 1e-6,
            "{x:?}"
        );
        let x = bounded_lsq(n, 3, a, &b, &[Some(0.0), Some(0.0), None]).unwrap();
        assert!(x[1].abs() < 1e-12 && x[0] > 0.0, "{x:?}");
        let x = bounded_lsq(n, 3, a, &b, &[Some(2.5), None, None]).unwrap();
        assert!((x[0] - 2.5).abs() < 1e-12, "{x:?}");
    }
}
