//! Actuation stage: feedforward on the predicted hand motion plus integral feedback on the tip
//! error (Micron paper, eqs. 14–18), limited to what the piezos can do, with a safe fallback
//! when the inputs go stale.

use crate::error::{non_negative, path, positive, ModelError};
use crate::manipulator::{Manipulator, ManipulatorConfig};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use steadytip_contract::{flags, CommandSample, Header, IntentSample, StateSample};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    pub rate_hz: f64,
    pub manipulator: ManipulatorConfig,
    /// How far ahead the null tip is extrapolated, s. The command computed for sample k acts
    /// one period later, so a lead of one period cancels the first-order latency error.
    pub lead_s: f64,
    /// Integral gain on the world-frame tip error, 1/s: removes slow offsets (tip-offset
    /// calibration, piezo gain error) that feedforward alone leaves.
    pub ki_per_s: f64,
    /// Largest change of the commanded tip displacement per second, per body axis, m/s: keeps
    /// the piezos and the tissue safe from steps (start-up, tracker re-acquisition).
    pub max_slew_m_per_s: f64,
    /// Periods the last command is held when inputs are stale, before ramping to neutral:
    /// rides through a single late or lost sample without moving the tip.
    pub hold_periods: u32,
    /// Duration of the ramp from the held displacement to neutral, s.
    pub ramp_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            rate_hz: 2000.0,
            manipulator: ManipulatorConfig::default(),
            lead_s: 0.0005,
            ki_per_s: 20.0,
            max_slew_m_per_s: 0.05,
            hold_periods: 2,
            ramp_s: 0.05,
        }
    }
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("actuation")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        positive(&path(s, "rate_hz"), self.rate_hz)?;
        self.manipulator.validate_in(&path(s, "manipulator"))?;
        non_negative(&path(s, "lead_s"), self.lead_s)?;
        non_negative(&path(s, "ki_per_s"), self.ki_per_s)?;
        positive(&path(s, "max_slew_m_per_s"), self.max_slew_m_per_s)?;
        non_negative(&path(s, "ramp_s"), self.ramp_s)?;
        Ok(())
    }
}

/// The controller remembers the displacement it last commanded: every new command, whether
/// tracking, holding or ramping, starts from there under the slew limit, so the tip never
/// jumps when the mode changes.
#[derive(Debug, Clone, PartialEq)]
pub struct Controller {
    manip: Manipulator,
    dt_s: f64,
    lead_s: f64,
    ki_per_s: f64,
    max_step_m: f64,
    hold_periods: u32,
    ramp_periods: u32,
    /// Bound on each integral axis, m: more than the manipulator can ever reach is useless.
    integral_limit_m: f64,
    integral_m: [f64; 3],
    disp_body_m: [f64; 3],
    last_header: Header,
    stale_periods: u32,
    ramp_from_m: [f64; 3],
}

impl Controller {
    pub fn new(cfg: &ControllerConfig) -> Result<Self, ModelError> {
        cfg.validate()?;
        let manip = Manipulator::new(&cfg.manipulator)?;
        let dt_s = 1.0 / cfg.rate_hz;
        let ramp_periods = (cfg.ramp_s * cfg.rate_hz).ceil().min(f64::from(u32::MAX)) as u32;
        Ok(Self {
            integral_limit_m: cfg.manipulator.amplification * cfg.manipulator.stroke_m,
            manip,
            dt_s,
            lead_s: cfg.lead_s,
            ki_per_s: cfg.ki_per_s,
            max_step_m: cfg.max_slew_m_per_s * dt_s,
            hold_periods: cfg.hold_periods,
            ramp_periods,
            integral_m: [0.0; 3],
            disp_body_m: [0.0; 3],
            last_header: Header::default(),
            stale_periods: 0,
            ramp_from_m: [0.0; 3],
        })
    }

    pub fn manipulator(&self) -> &Manipulator {
        &self.manip
    }

    /// One control period for a fresh pair of inputs of the same sample.
    pub fn step(&mut self, intent: &IntentSample, state: &StateSample) -> CommandSample {
        self.last_header = intent.header;
        let Some(q) = usable_pose(intent, state) else {
            return self.degrade(intent.header, flags::INVALID_INPUT);
        };

        let v3 = Vector3::from;
        let target = v3(intent.intent_pos_m);
        let null_pred = v3(state.null_tip_pos_m) + v3(state.null_tip_vel_mps) * self.lead_s;
        let error = target - v3(state.tip_pos_m);
        let lim = self.integral_limit_m;
        let candidate =
            (v3(self.integral_m) + error * (self.ki_per_s * self.dt_s)).map(|v| v.clamp(-lim, lim));
        let d_world = target - null_pred + candidate;
        let d_body = q.inverse() * d_world;

        let (clamped, sat_ws) = self
            .manip
            .clamp_to_workspace(&[d_body.x, d_body.y, d_body.z]);
        let (disp, sat_slew) = self.slew_from_last(&clamped);
        let saturated = sat_ws || sat_slew;
        if !saturated {
            // Anti-windup: integrate only while the command is what was asked for.
            self.integral_m = [candidate.x, candidate.y, candidate.z];
        }
        self.stale_periods = 0;
        self.disp_body_m = disp;
        let mut header = intent.header;
        if saturated {
            header.flags |= flags::SATURATED;
        }
        self.command(header)
    }

    /// One control period without fresh inputs: hold, then ramp to neutral, then stay there.
    pub fn on_stale(&mut self) -> CommandSample {
        self.degrade(self.last_header, flags::STALE_INPUT)
    }

    /// Shared by stale and invalid inputs; `cause` says which it was.
    fn degrade(&mut self, mut header: Header, cause: u32) -> CommandSample {
        // The integral was built against a tip we can no longer see; starting afresh is safer
        // than resuming with a stale correction.
        self.integral_m = [0.0; 3];
        self.stale_periods = self.stale_periods.saturating_add(1);
        if self.stale_periods <= self.hold_periods {
            header.flags |= flags::HOLD | cause;
        } else {
            let k = self.stale_periods - self.hold_periods;
            if k == 1 {
                self.ramp_from_m = self.disp_body_m;
            }
            let remaining = if self.ramp_periods == 0 {
                0.0
            } else {
                1.0 - (f64::from(k) / f64::from(self.ramp_periods)).min(1.0)
            };
            let goal = self.ramp_from_m.map(|v| v * remaining);
            // A ramp shorter than the slew limit allows is stretched, never a jump.
            let (disp, _) = self.slew_from_last(&goal);
            self.disp_body_m = disp;
            header.flags |= flags::RAMP_TO_NEUTRAL | cause;
        }
        self.command(header)
    }

    /// Moves from the last commanded displacement toward `goal` by at most one period's slew
    /// on every axis. The step is scaled as a whole, so the result lies on the segment between
    /// two workspace points and therefore inside the (convex) workspace.
    fn slew_from_last(&self, goal: &[f64; 3]) -> ([f64; 3], bool) {
        let from = self.disp_body_m;
        let delta = [0, 1, 2].map(|i| goal[i] - from[i]);
        let m = delta.iter().fold(0.0_f64, |a, d| a.max(d.abs()));
        if m <= self.max_step_m {
            return (*goal, false);
        }
        let s = self.max_step_m / m;
        let out = [0, 1, 2].map(|i| from[i] + delta[i] * s);
        if self.manip.in_workspace(&out) {
            (out, true)
        } else {
            // Rounding put a boundary point a hair outside.
            (self.manip.clamp_to_workspace(&out).0, true)
        }
    }

    fn command(&self, header: Header) -> CommandSample {
        let ext = self.manip.inverse(&self.disp_body_m);
        CommandSample {
            header,
            piezo_v: self.manip.volts_from_ext(&ext),
            tip_offset_m: self.disp_body_m,
        }
    }
}

/// The handle orientation if the inputs can be acted on: all used values finite, a
/// quaternion that is plausibly a rotation, and a tracked tip (without it the feedback would
/// act on an extrapolation).
fn usable_pose(intent: &IntentSample, state: &StateSample) -> Option<UnitQuaternion<f64>> {
    let lost = (intent.header.flags | state.header.flags) & flags::TRACKER_LOST != 0;
    let finite = intent
        .intent_pos_m
        .iter()
        .chain(&state.tip_pos_m)
        .chain(&state.null_tip_pos_m)
        .chain(&state.null_tip_vel_mps)
        .chain(&state.handle_quat)
        .all(|v| v.is_finite());
    if lost || !finite {
        return None;
    }
    let [w, x, y, z] = state.handle_quat;
    let n = (w * w + x * x + y * y + z * z).sqrt();
    (0.5..=2.0)
        .contains(&n)
        .then(|| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const FS: f64 = 2000.0;

    fn intent(k: u64, pos: [f64; 3]) -> IntentSample {
        IntentSample {
            header: Header {
                seq: k,
                t_sample_ns: k * 500_000,
                ..Default::default()
            },
            intent_pos_m: pos,
            ..Default::default()
        }
    }

    fn quat_arr(q: &UnitQuaternion<f64>) -> [f64; 4] {
        let c = q.quaternion();
        [c.w, c.i, c.j, c.k]
    }

    fn rms(v: &[f64]) -> f64 {
        (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
    }

    /// Closed loop with a one-period actuation delay: the tip at k+1 is the null tip at k+1
    /// plus the displacement commanded at k (piezos reproduce `volts` exactly). Returns
    /// (tip error RMS, null-tip tremor RMS) over the last second, norms over the 3 axes.
    fn simulate(cfg: &ControllerConfig) -> (f64, f64) {
        let mut c = Controller::new(cfg).unwrap();
        let manip = c.manipulator().clone();
        let q = UnitQuaternion::from_euler_angles(0.2, -0.3, 0.5);
        let target = [0.01, 0.02, 0.2];
        let (f, amp) = (10.0, 30e-6);
        let dir = [1.0 / 3f64.sqrt(); 3];
        let mut ext = [0.0; 3];
        let (mut err, mut trem) = (Vec::new(), Vec::new());
        for k in 0..4000u64 {
            let t = k as f64 / FS;
            let w = 2.0 * PI * f;
            let null = [0, 1, 2].map(|i| target[i] + dir[i] * amp * (w * t).sin());
            let null_vel = [0, 1, 2].map(|i| dir[i] * amp * w * (w * t).cos());
            let d_b = manip.forward(&ext);
            let d_w = q * Vector3::from(d_b);
            let tip = [0, 1, 2].map(|i| null[i] + d_w[i]);
            let state = StateSample {
                header: intent(k, target).header,
                tip_pos_m: tip,
                null_tip_pos_m: null,
                null_tip_vel_mps: null_vel,
                handle_quat: quat_arr(&q),
                ..Default::default()
            };
            let cmd = c.step(&intent(k, target), &state);
            assert_eq!(cmd.header.seq, k);
            ext = manip.ext_from_volts(&cmd.piezo_v);
            if k >= 2000 {
                let e = [0, 1, 2].map(|i| tip[i] - target[i]);
                err.push((e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt());
                trem.push(amp * (w * t).sin());
            }
        }
        (rms(&err), rms(&trem))
    }

    #[test]
    fn cancels_tremor_with_one_period_latency() {
        // Tip error at k+1 = null(k+1) − null(k) − v(k)·lead ≈ tremor·[ωT(1 − lead/T)] in
        // phase quadrature plus ½(ωT)² from curvature; the integral term adds O(ki·T) of it.
        let t_s = 1.0 / FS;
        let wt = 2.0 * PI * 10.0 * t_s;
        for lead_s in [0.0, 0.5 * t_s, t_s] {
            let cfg = ControllerConfig {
                lead_s,
                ..Default::default()
            };
            let (e, tremor) = simulate(&cfg);
            let bound = tremor * (wt * (1.0 - lead_s / t_s) + 0.5 * wt * wt) * 1.2 + 1e-9;
            assert!(
                e < bound,
                "lead {lead_s}: err {e} tremor {tremor} bound {bound}"
            );
            assert!(e < 0.05 * tremor);
        }
    }

    #[test]
    fn integral_removes_offset() {
        // The tip is off by a constant the feedforward does not know about (wrong tip offset):
        // the integral must remove it.
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let manip = c.manipulator().clone();
        let bias = [5e-6, -3e-6, 2e-6];
        let mut ext = [0.0; 3];
        let mut e = [0.0; 3];
        for k in 0..4000 {
            let d = manip.forward(&ext);
            let tip = [0, 1, 2].map(|i| bias[i] + d[i]);
            e = tip;
            let state = StateSample {
                tip_pos_m: tip,
                handle_quat: [1.0, 0.0, 0.0, 0.0],
                ..Default::default()
            };
            let cmd = c.step(&intent(k, [0.0; 3]), &state);
            ext = manip.ext_from_volts(&cmd.piezo_v);
        }
        // Integral loop with gain ki: error decays as exp(−ki·t) = e^−40 after 2 s.
        assert!(e.iter().all(|v| v.abs() < 1e-12), "{e:?}");
    }

    fn tracking_state() -> StateSample {
        StateSample {
            tip_pos_m: [0.0; 3],
            null_tip_pos_m: [-20e-6, 0.0, 0.0],
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn stale_holds_then_ramps_then_resumes_without_jump() {
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        let mut last = CommandSample::default();
        for k in 0..10 {
            last = c.step(&intent(k, [0.0; 3]), &tracking_state());
        }
        assert!((last.tip_offset_m[0] - 20e-6).abs() < 1e-15);
        assert_eq!(last.header.flags, 0);

        for _ in 0..2 {
            let h = c.on_stale();
            assert_eq!(h.piezo_v, last.piezo_v);
            assert_eq!(h.tip_offset_m, last.tip_offset_m);
            assert_eq!(h.header.seq, 9);
            assert_eq!(h.header.flags, flags::HOLD | flags::STALE_INPUT);
        }
        let ramp_periods = 100; // 0.05 s at 2 kHz
        let mut prev = last.tip_offset_m[0];
        for j in 1..=ramp_periods {
            let r = c.on_stale();
            assert_eq!(r.header.flags, flags::RAMP_TO_NEUTRAL | flags::STALE_INPUT);
            assert_eq!(r.header.seq, 9);
            let want = 20e-6 * (1.0 - j as f64 / ramp_periods as f64);
            assert!((r.tip_offset_m[0] - want).abs() < 1e-15, "{j}");
            assert!(r.tip_offset_m[0] <= prev);
            prev = r.tip_offset_m[0];
        }
        let n = c.on_stale();
        assert_eq!(n.tip_offset_m, [0.0; 3]);
        assert_eq!(n.piezo_v, [50.0; 3]);

        // Resume: 20 µm requested, 25 µm per period allowed → one step; with a tighter slew it
        // must take several.
        let cfg = ControllerConfig {
            ki_per_s: 0.0,
            max_slew_m_per_s: 0.004, // 2 µm per period
            ..Default::default()
        };
        let mut c = Controller::new(&cfg).unwrap();
        for _ in 0..200 {
            c.on_stale();
        }
        let r = c.step(&intent(300, [0.0; 3]), &tracking_state());
        assert!((r.tip_offset_m[0] - 2e-6).abs() < 1e-15);
        assert_ne!(r.header.flags & flags::SATURATED, 0);
        assert_eq!(r.header.seq, 300);
    }

    #[test]
    fn invalid_input_degrades_like_stale() {
        let mut c = Controller::new(&ControllerConfig::default()).unwrap();
        let good = c.step(&intent(0, [0.0; 3]), &tracking_state());
        let mut bad = tracking_state();
        bad.null_tip_vel_mps[2] = f64::NAN;
        let h = c.step(&intent(1, [0.0; 3]), &bad);
        assert_eq!(h.header.seq, 1);
        assert_eq!(h.header.flags, flags::HOLD | flags::INVALID_INPUT);
        assert_eq!(h.piezo_v, good.piezo_v);
        let mut lost = tracking_state();
        lost.header.flags = flags::TRACKER_LOST;
        let h = c.step(&intent(2, [0.0; 3]), &lost);
        assert_ne!(h.header.flags & flags::HOLD, 0);
        let mut zero_q = tracking_state();
        zero_q.handle_quat = [0.0; 4];
        let r = c.step(&intent(3, [0.0; 3]), &zero_q);
        assert_ne!(r.header.flags & flags::RAMP_TO_NEUTRAL, 0);
    }

    #[test]
    fn rejects_bad_config() {
        let mut cfg = ControllerConfig::default();
        cfg.manipulator.amplification = f64::NAN;
        let e = Controller::new(&cfg).unwrap_err().to_string();
        assert!(e.starts_with("actuation.manipulator.amplification:"), "{e}");
        let cfg = ControllerConfig {
            max_slew_m_per_s: 0.0,
            ..Default::default()
        };
        assert!(cfg.validate().is_err());
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => -1e-4..1e-4f64,
            2 => 0.15..0.25f64,
            2 => proptest::num::f64::ANY,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(f64::MAX),
            1 => Just(1e300),
        ]
    }

    fn arr3() -> impl Strategy<Value = [f64; 3]> {
        prop::array::uniform3(any_f64())
    }

    fn quat() -> impl Strategy<Value = [f64; 4]> {
        prop_oneof![
            3 => (-PI..PI, -1.5..1.5f64, -PI..PI).prop_map(|(r, p, y)| {
                quat_arr(&UnitQuaternion::from_euler_angles(r, p, y))
            }),
            1 => prop::array::uniform4(any_f64()),
        ]
    }

    #[derive(Debug, Clone)]
    enum Input {
        Step(Box<(IntentSample, StateSample)>),
        Stale,
    }

    fn input() -> impl Strategy<Value = Input> {
        let step = (
            arr3(),
            arr3(),
            arr3(),
            arr3(),
            quat(),
            any::<u32>(),
            any::<u64>(),
        )
            .prop_map(|(ip, tp, np, nv, q, fl, seq)| {
                let mut i = intent(seq, ip);
                i.header.flags = fl & 0x1ff;
                let s = StateSample {
                    header: i.header,
                    tip_pos_m: tp,
                    null_tip_pos_m: np,
                    null_tip_vel_mps: nv,
                    handle_quat: q,
                    ..Default::default()
                };
                Input::Step(Box::new((i, s)))
            });
        prop_oneof![4 => step, 1 => Just(Input::Stale)]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        #[test]
        fn outputs_are_always_safe(inputs in prop::collection::vec(input(), 1..60)) {
            let cfg = ControllerConfig::default();
            let mut c = Controller::new(&cfg).unwrap();
            let max_step = cfg.max_slew_m_per_s / cfg.rate_hz;
            let mut prev = [0.0; 3];
            for inp in &inputs {
                let cmd = match inp {
                    Input::Step(b) => {
                        let (i, s) = &**b;
                        let cmd = c.step(i, s);
                        prop_assert_eq!(cmd.header.seq, i.header.seq);
                        cmd
                    }
                    Input::Stale => c.on_stale(),
                };
                prop_assert!(cmd.piezo_v.iter().all(|v| v.is_finite() && (0.0..=100.0).contains(v)),
                    "{:?}", cmd);
                prop_assert!(c.manipulator().in_workspace(&cmd.tip_offset_m), "{:?}", cmd);
                for i in 0..3 {
                    prop_assert!((cmd.tip_offset_m[i] - prev[i]).abs() <= max_step * (1.0 + 1e-9),
                        "slew {:?} → {:?}", prev, cmd.tip_offset_m);
                }
                prev = cmd.tip_offset_m;
            }
        }
    }
}
