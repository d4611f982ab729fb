//! Constant-acceleration Kalman filter on one axis (Micron paper, eq. 10).

use crate::error::{positive, ModelError};
use nalgebra::{Matrix3, RowVector3, Vector3};

/// Kalman filter with state `[p, v, a]`, a white-jerk process model and a position measurement.
///
/// Constant acceleration is the lowest-order model that follows both slow voluntary motion and
/// a 10 Hz tremor without a velocity or acceleration bias (the paper's choice, eq. 10); the
/// jerk spectral density `jerk_psd` (m²/s⁵) is the single knob trading lag against noise.
///
/// The covariance starts at the filter's steady-state value (solved once in `new`), so the
/// gains are the converged ones from the first sample: no start-up spike in velocity from an
/// arbitrary large prior.
#[derive(Debug, Clone, PartialEq)]
pub struct CaKalman1 {
    f: Matrix3<f64>,
    q: Matrix3<f64>,
    r: f64,
    p0: Matrix3<f64>,
    x: Vector3<f64>,
    p: Matrix3<f64>,
    initialized: bool,
}

impl CaKalman1 {
    /// `dt_s`: sample period; `jerk_psd`: white-jerk spectral density, m²/s⁵; `meas_var_m2`:
    /// variance of the position measurement, m².
    pub fn new(dt_s: f64, jerk_psd: f64, meas_var_m2: f64) -> Result<Self, ModelError> {
        positive("dt_s", dt_s)?;
        positive("jerk_psd", jerk_psd)?;
        positive("meas_var_m2", meas_var_m2)?;
        let f = Matrix3::new(1.0, dt_s, 0.5 * dt_s * dt_s, 0.0, 1.0, dt_s, 0.0, 0.0, 1.0);
        let (d2, d3, d4, d5) = (dt_s.powi(2), dt_s.powi(3), dt_s.powi(4), dt_s.powi(5));
        let q = jerk_psd
            * Matrix3::new(
                d5 / 20.0,
                d4 / 8.0,
                d3 / 6.0,
                d4 / 8.0,
                d3 / 3.0,
                d2 / 2.0,
                d3 / 6.0,
                d2 / 2.0,
                dt_s,
            );
        let mut kf = Self {
            f,
            q,
            r: meas_var_m2,
            p0: Matrix3::zeros(),
            x: Vector3::zeros(),
            p: Matrix3::zeros(),
            initialized: false,
        };
        kf.p0 = kf.steady_state_covariance().ok_or_else(|| {
            ModelError::invalid(
                "jerk_psd",
                format!(
                    "the filter does not converge with jerk_psd {jerk_psd}, meas_var {meas_var_m2}, dt {dt_s}"
                ),
            )
        })?;
        kf.p = kf.p0;
        Ok(kf)
    }

    /// Iterates the Riccati recursion to its fixed point (posterior covariance). The system is
    /// observable and Q is positive definite, so it converges; the iteration cap only guards
    /// against absurd configurations.
    fn steady_state_covariance(&self) -> Option<Matrix3<f64>> {
        let mut p = Matrix3::from_diagonal(&Vector3::new(self.r, 1.0, 1.0e4));
        for _ in 0..1_000_000 {
            let prior = self.f * p * self.f.transpose() + self.q;
            let next = Self::posterior(&prior, self.r);
            if !next.iter().all(|v| v.is_finite()) {
                return None;
            }
            let change = (next - p).abs();
            let converged = change
                .iter()
                .zip(next.iter())
                .all(|(d, v)| *d <= 1e-13 * v.abs() + f64::MIN_POSITIVE);
            p = next;
            if converged {
                return Some(p);
            }
        }
        Some(p)
    }

    fn gain(prior: &Matrix3<f64>, r: f64) -> Vector3<f64> {
        // H = [1 0 0]: P Hᵀ is the first column, H P Hᵀ the (0,0) entry.
        prior.column(0) / (prior[(0, 0)] + r)
    }

    /// Joseph-form update: stays symmetric positive definite where the short form can drift.
    fn posterior(prior: &Matrix3<f64>, r: f64) -> Matrix3<f64> {
        let k = Self::gain(prior, r);
        let h = RowVector3::new(1.0, 0.0, 0.0);
        let ikh = Matrix3::identity() - k * h;
        let p = ikh * prior * ikh.transpose() + k * k.transpose() * r;
        0.5 * (p + p.transpose())
    }

    /// Predict and correct with position measurement `z`. The first finite measurement
    /// initializes `p = z, v = a = 0`. A non-finite `z` is treated as a missing measurement.
    pub fn update(&mut self, z: f64) -> [f64; 3] {
        if !z.is_finite() {
            return self.predict_only();
        }
        if !self.initialized {
            self.init_at(z);
            return self.state();
        }
        let x_prior = self.f * self.x;
        let p_prior = self.f * self.p * self.f.transpose() + self.q;
        let k = Self::gain(&p_prior, self.r);
        let x = x_prior + k * (z - x_prior[0]);
        let p = Self::posterior(&p_prior, self.r);
        if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            self.x = x;
            self.p = p;
        } else {
            // Only reachable with absurd magnitudes; restart on the measurement rather than
            // carry a non-finite state.
            self.init_at(z);
        }
        self.state()
    }

    /// Propagate without a measurement (tracker lost): the covariance grows, so the next
    /// measurement is weighted more heavily.
    pub fn predict_only(&mut self) -> [f64; 3] {
        if self.initialized {
            let x = self.f * self.x;
            let p = self.f * self.p * self.f.transpose() + self.q;
            if x.iter().chain(p.iter()).all(|v| v.is_finite()) {
                self.x = x;
                self.p = p;
            }
        }
        self.state()
    }

    fn init_at(&mut self, z: f64) {
        self.x = Vector3::new(z, 0.0, 0.0);
        self.p = self.p0;
        self.initialized = true;
    }

    /// `[p, v, a]`; zeros until the first measurement.
    pub fn state(&self) -> [f64; 3] {
        [self.x[0], self.x[1], self.x[2]]
    }

    /// Whether a measurement has been seen.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// Steady-state Kalman gain `[k_p, k_v, k_a]`: useful to reason about bandwidth in tests
    /// and tuning.
    pub fn steady_gain(&self) -> [f64; 3] {
        let prior = self.f * self.p0 * self.f.transpose() + self.q;
        let k = Self::gain(&prior, self.r);
        [k[0], k[1], k[2]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Noise;
    use std::f64::consts::PI;

    const DT: f64 = 1.0 / 2000.0;

    #[test]
    fn ramp_is_tracked_with_zero_velocity_error() {
        // A constant-velocity ramp is inside the CA model (zero jerk), so the steady-state
        // error of every state is zero in theory; the transient decays geometrically with the
        // closed-loop poles (a few ms here), so after 2 s what is left is rounding: position
        // rounding ε·|p| ≈ 1e-17 m differentiated over the filter's ~ms memory gives ~1e-14 m/s,
        // far below the 1e-9 relative tolerance used.
        let mut kf = CaKalman1::new(DT, 1.0, 1e-10).unwrap();
        let v = 2e-3;
        let mut s = [0.0; 3];
        for k in 0..4000 {
            s = kf.update(0.01 + v * k as f64 * DT);
        }
        assert!((s[1] - v).abs() < 1e-9 * v, "v {} vs {v}", s[1]);
        assert!(s[2].abs() < 1e-9, "a {}", s[2]);
        assert!((s[0] - (0.01 + v * 3999.0 * DT)).abs() < 1e-12);
    }

    #[test]
    fn white_noise_is_attenuated() {
        let sigma = 10e-6;
        let mut kf = CaKalman1::new(DT, 1.0, sigma * sigma).unwrap();
        let mut n = Noise::new(7);
        let mut sum2 = 0.0;
        let count = 20_000;
        for k in 0..count + 2000 {
            let s = kf.update(sigma * n.gauss());
            if k >= 2000 {
                sum2 += s[0] * s[0];
            }
        }
        let std = (sum2 / count as f64).sqrt();
        // The steady position gain k_p sets the output variance of a white input: for this
        // tuning it is ~0.1, i.e. the filter averages over ~10 samples. "Clearly below" = half.
        assert!(std < 0.5 * sigma, "std {std}");
    }

    #[test]
    fn tremor_sinusoid_error_below_raw_noise() {
        let (amp, f, sigma) = (50e-6, 10.0, 10e-6);
        let mut kf = CaKalman1::new(DT, 1.0, sigma * sigma).unwrap();
        let mut n = Noise::new(11);
        let (mut e2, mut raw2) = (0.0, 0.0);
        let count = 20_000;
        for k in 0..count + 2000 {
            let truth = amp * (2.0 * PI * f * k as f64 * DT).sin();
            let noise = sigma * n.gauss();
            let s = kf.update(truth + noise);
            if k >= 2000 {
                e2 += (s[0] - truth).powi(2);
                raw2 += noise * noise;
            }
        }
        let (e, raw) = ((e2 / count as f64).sqrt(), (raw2 / count as f64).sqrt());
        assert!(e < 0.5 * raw, "rms error {e} vs raw {raw}");
    }

    #[test]
    fn predict_only_extrapolates_and_nan_is_missing() {
        let mut kf = CaKalman1::new(DT, 1.0, 1e-10).unwrap();
        assert_eq!(kf.predict_only(), [0.0; 3]);
        let v = 1e-3;
        for k in 0..4000 {
            kf.update(v * k as f64 * DT);
        }
        let before = kf.state();
        let after = kf.update(f64::NAN);
        assert!((after[0] - (before[0] + v * DT)).abs() < 1e-12);
        assert!(after.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn rejects_bad_parameters() {
        assert!(CaKalman1::new(0.0, 1.0, 1.0).is_err());
        assert!(CaKalman1::new(DT, -1.0, 1.0).is_err());
        assert!(CaKalman1::new(DT, 1.0, f64::INFINITY).is_err());
    }
}
