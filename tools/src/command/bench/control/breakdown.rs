//! `--breakdown`: where the tip error comes from, per part of the loop.

use super::*;

/// Where a run's tip error comes from (`--breakdown`), 3-D RMS over the scored span, µm.
///
/// * The tip error e(k) is regressed per axis on the true involuntary motion x(k) and its
///   one-sample difference Δx(k): the fitted part (`coherent`) is tracking — a gain error
///   (`gain_err_pct`, > 0: too little cancelled) and a lag (`lag_ms`, > 0: the tip's
///   correction comes late; e ≈ c·Δx ≈ c·T·ẋ); the rest (`incoherent`) is what no gain or delay
///   explains: sensor noise through the estimators, the tremor's changes the predictor does not
///   follow, and the actuator's nonlinearity.
/// * `actuator_nonlin`: the true manipulator displacement d(k) regressed per axis on the
///   commanded one (world frame, true orientation) c(k−1) and Δc(k−1); what is left is the
///   hysteresis the inverse did not remove, creep and the kinematics' error — the part of
///   `incoherent` the actuator makes. `actuator_lag_ms` is the fitted delay from command to
///   displacement beyond the one period it is held.
/// * `null_est`, `tremor_est`: the estimation stage's null tip and the tremor stage's tremor at
///   sample k against truth at k; `integral`: the integral term of the law.
///
/// The sensor-noise share is found by switching the tracker noise off in a scenario file
/// (`[sim.tracker.noise] enabled = false`) and comparing `incoherent`.
#[derive(Debug, Clone, Serialize)]
pub struct Breakdown {
    pub coherent_um: f64,
    pub incoherent_um: f64,
    pub gain_err_pct: f64,
    pub lag_ms: f64,
    pub actuator_nonlin_um: f64,
    pub actuator_lag_ms: f64,
    pub integral_um: f64,
    pub null_est_um: f64,
    pub tremor_est_um: f64,
}

/// Per axis, the normal equations of `y ≈ a·u + c·Δu`, and Σ y².
#[derive(Default, Clone, Copy)]
pub(super) struct Regress2 {
    suu: f64,
    sud: f64,
    sdd: f64,
    suy: f64,
    sdy: f64,
    syy: f64,
}

impl Regress2 {
    pub(super) fn add(&mut self, u: f64, du: f64, y: f64) {
        self.suu += u * u;
        self.sud += u * du;
        self.sdd += du * du;
        self.suy += u * y;
        self.sdy += du * y;
        self.syy += y * y;
    }

    /// `(a, c, Σ fitted², Σ residual²)`.
    pub(super) fn solve(&self) -> (f64, f64, f64, f64) {
        let det = self.suu * self.sdd - self.sud * self.sud;
        let (a, c) = if det > 1e-12 * (self.suu * self.sdd).max(1e-300) {
            (
                (self.sdd * self.suy - self.sud * self.sdy) / det,
                (self.suu * self.sdy - self.sud * self.suy) / det,
            )
        } else {
            (0.0, 0.0)
        };
        let fit = (a * self.suy + c * self.sdy).clamp(0.0, self.syy);
        (a, c, fit, self.syy - fit)
    }
}

/// Accumulators of [`Breakdown`].
#[derive(Default)]
pub(super) struct BreakdownAcc {
    n: usize,
    int2: f64,
    null2: f64,
    trem2: f64,
    err: [Regress2; 3],
    act: [Regress2; 3],
    prev_tremor_m: Option<[f64; 3]>,
    /// World-frame commands of the last two samples, newest first.
    cmd_w: [Option<[f64; 3]>; 2],
}

impl BreakdownAcc {
    pub(super) fn add(
        &mut self,
        t: &TruthSample,
        state: &steadytip_contract::StateSample,
        intent: &steadytip_contract::IntentSample,
        cmd: &steadytip_contract::CommandSample,
        integral_m: [f64; 3],
        scored: bool,
    ) {
        use nalgebra::{Quaternion, UnitQuaternion, Vector3};
        let [w, x, y, z] = t.handle_quat;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        if let (Some(px), [Some(c1), Some(c2)], true) = (self.prev_tremor_m, self.cmd_w, scored) {
            self.n += 1;
            let intended = t.intended_pos_m();
            for a in 0..3 {
                let e = t.tip_pos_m[a] - intended[a];
                self.err[a].add(t.tremor_m[a], t.tremor_m[a] - px[a], e);
                let d = t.tip_pos_m[a] - t.null_tip_pos_m[a];
                self.act[a].add(c1[a], c1[a] - c2[a], d);
                self.int2 += integral_m[a].powi(2);
                self.null2 += (state.null_tip_pos_m[a] - t.null_tip_pos_m[a]).powi(2);
                self.trem2 += (intent.tremor_m[a] - t.tremor_m[a]).powi(2);
            }
        }
        self.prev_tremor_m = Some(t.tremor_m);
        let c = q * Vector3::from(cmd.tip_offset_m);
        self.cmd_w = [Some([c.x, c.y, c.z]), self.cmd_w[0]];
    }

    pub(super) fn finish(&self) -> Breakdown {
        let n = self.n.max(1) as f64;
        let um = |s2: f64| (s2 / n).sqrt() * 1e6;
        let t_ms = 1e3 / steadytip_contract::RATE_HZ;
        let (mut coh, mut inc, mut gain, mut lag, mut w) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut act_res, mut act_lag, mut act_w) = (0.0, 0.0, 0.0);
        for a in 0..3 {
            let (ga, ca, fit, res) = self.err[a].solve();
            coh += fit;
            inc += res;
            // Weighted by the axis's tremor power, so a quiet axis does not dominate.
            gain += ga * self.err[a].suu;
            lag += ca * self.err[a].suu;
            w += self.err[a].suu;
            let (aa, ac, _, ares) = self.act[a].solve();
            act_res += ares;
            // d ≈ a·c(k−1) + ac·Δc(k−1) ≈ a·c(k−1−τ/T) with τ = −ac/a periods.
            if aa.abs() > 1e-9 {
                act_lag += -ac / aa * self.act[a].suu;
                act_w += self.act[a].suu;
            }
        }
        Breakdown {
            coherent_um: um(coh),
            incoherent_um: um(inc),
            gain_err_pct: 100.0 * gain / w.max(1e-300),
            lag_ms: lag / w.max(1e-300) * t_ms,
            actuator_nonlin_um: um(act_res),
            actuator_lag_ms: act_lag / act_w.max(1e-300) * t_ms,
            integral_um: um(self.int2),
            null_est_um: um(self.null2),
            tremor_est_um: um(self.trem2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Regress2;
    use std::f64::consts::PI;

    #[test]
    fn regression_recovers_gain_and_lag_of_a_delayed_sinusoid() {
        // A tip error y = x(t) − g·x(t − τ) of a 10 Hz sinusoid is, to first order in ωτ,
        // (1 − g)·x + g·τ·ẋ, i.e. (1 − g)·x + (g·τ/T)·Δx: the fit must return a = 1 − g and
        // c·T = g·τ within the second-order terms (ωτ)²/2 ≈ 2e-4 and the half sample by
        // which the backward difference Δx lags ẋ (ωT/2 relative ≈ 1.6 %).
        let (fs, f, g, tau) = (2000.0, 10.0, 0.95, 0.001);
        let w = 2.0 * PI * f;
        let x = |t: f64| 20e-6 * (w * t).sin();
        let mut r = Regress2::default();
        for k in 1..20_000 {
            let t = k as f64 / fs;
            let (xv, dx) = (x(t), x(t) - x(t - 1.0 / fs));
            r.add(xv, dx, xv - g * x(t - tau));
        }
        let (a, c, fit, res) = r.solve();
        assert!((a - (1.0 - g)).abs() < 0.003, "gain {a}");
        let lag_s = c / fs;
        assert!((lag_s - g * tau).abs() < 0.03 * g * tau, "lag {lag_s}");
        // Almost everything is explained by gain and lag.
        assert!(res < 1e-3 * (fit + res), "{fit} {res}");
    }
}
