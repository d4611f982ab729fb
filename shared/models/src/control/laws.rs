//! The control laws: the world-frame tip displacement each wants.

use super::*;

impl Controller {
    /// The control law: the world-frame displacement wanted and the integral it would commit.
    pub(super) fn law(
        &mut self,
        intent: &IntentSample,
        state: &StateSample,
    ) -> (Vector3<f64>, [f64; 3]) {
        let v3 = Vector3::from;
        let target = v3(intent.intent_pos_m);
        let error = target - v3(state.tip_pos_m);
        let lim = self.integral_limit_m;
        let integrate =
            |ki: f64, i: [f64; 3]| (v3(i) + error * (ki * self.dt_s)).map(|v| v.clamp(-lim, lim));
        match self.kind {
            ControllerKind::None => (Vector3::zeros(), [0.0; 3]),
            ControllerKind::Predictive => {
                let cand = integrate(self.ki_per_s, self.law.integral_m);
                let null = v3(state.null_tip_pos_m);
                let null_pred = null + self.null_advance(intent, state);
                (target - null_pred + cand, cand.into())
            }
            ControllerKind::Feedback | ControllerKind::FeedbackFf => {
                let cand = integrate(self.pid.ki_per_s, self.law.integral_m);
                // ė = ṗ_s − ṗ_tip; the set point moves at voluntary speed, neglected (eq. 16).
                let de = -v3(state.tip_vel_mps);
                let mut d = error * self.pid.kp + cand + de * self.pid.kd_s;
                if self.kind == ControllerKind::FeedbackFf {
                    d += self.feedforward(state) * self.ff.aggressiveness;
                }
                (d, cand.into())
            }
        }
    }

    /// Eq. 17 on the hand-velocity error (the null-tip velocity above the voluntary band).
    fn feedforward(&mut self, state: &StateSample) -> Vector3<f64> {
        let v = state.null_tip_vel_mps;
        let l = &mut self.law;
        if !l.vel_lp_started {
            for i in 0..3 {
                l.vel_lp[i].reset(v[i]);
            }
            l.vel_lp_started = true;
        }
        let leak = 1.0 - 2.0 * PI * self.ff.leak_hz * self.dt_s;
        let lim = self.integral_limit_m;
        let mut d = Vector3::zeros();
        for i in 0..3 {
            let v_hp = v[i] - l.vel_lp[i].step(v[i]);
            l.ff_int_m[i] = (l.ff_int_m[i] * leak + v_hp * self.dt_s).clamp(-lim, lim);
            d[i] = -(self.ff.kp_s * v_hp
                + self.ff.ki * l.ff_int_m[i]
                + self.ff.kd_s2 * state.null_tip_acc_mps2[i]);
        }
        d
    }

    /// How far the null tip moves between the state's sample and the moment the command
    /// takes effect, as `predictive` predicts it (world frame).
    ///
    /// With a tremor prediction (`tremor_pred_m` at `H = prediction_horizon_ns`) the tremor
    /// is taken as a sinusoid at the estimated frequency `f` through the current estimate
    /// `x₀` and the prediction `x_H`, and evaluated at `h` = latency + the actuator's phase
    /// lag at `f` (as time). (Not plus the hysteresis model's fitted delay: the fit picks a
    /// whole number of samples for the same amplifier and resonance lag that
    /// [`PredictiveConfig::response`] models, so adding both led the tremor by the rounding — with
    /// the 32-operator fit's 1 ms, 0.37 ms too early by `bench control --breakdown`.)
    /// `x_h = x₀ cos ωh + (x_H − x₀ cos ωH)·sin ωh / sin ωH`, divided by the actuator's gain
    /// at `f`. (Linear in `h` when `f` is unknown.) The voluntary part needs no prediction:
    /// the hand carries the tip along it. Without a prediction: the velocity over `lead_s`.
    fn null_advance(&self, intent: &IntentSample, state: &StateSample) -> Vector3<f64> {
        if intent.prediction_horizon_ns == 0 {
            return Vector3::from(state.null_tip_vel_mps) * self.lead_s;
        }
        let big_h = intent.prediction_horizon_ns as f64 * 1e-9;
        Vector3::from_fn(|i, _| {
            let (x0, xh) = (intent.tremor_m[i], intent.tremor_pred_m[i]);
            let f = intent.freq_hz[i];
            let (x, g) = if f.is_finite() && f > 0.5 && f < 0.25 / big_h {
                let w = 2.0 * PI * f;
                let (g, lag) = self.predictive.response(f);
                let h = self.predictive.latency_s + lag / w;
                let a_cos = (xh - x0 * (w * big_h).cos()) / (w * big_h).sin();
                (x0 * (w * h).cos() + a_cos * (w * h).sin(), g)
            } else {
                let h = self.predictive.latency_s;
                (x0 + (xh - x0) * h / big_h, 1.0)
            };
            let x = x / g.max(0.1);
            if x.is_finite() {
                x - x0
            } else {
                0.0
            }
        })
    }
}
