//! The surgeon's hand: pose of the instrument as a pure function of time.
//!
//! All randomness is drawn once, when the motion is built (myoclonic jerks are Poisson events
//! hashed per one-second slot from a key drawn then); afterwards every quantity is a closed
//! form of `t`. That makes the motion reproducible at any sample index without replaying the
//! past (fast-forward after a restart) and lets the accelerometer model differentiate positions
//! numerically at any instant.

use std::f64::consts::{PI, TAU};
use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::{CalibrationConfig, Scenario, SimConfig};
use crate::replay::{Replay, ReplayOrientation};
use crate::tracker::PoissonEvents;

/// Period between pointing targets.
pub const POINTING_PERIOD_S: f64 = 2.0;
/// Duration of each minimum-jerk pointing move (the rest of the period is a dwell).
pub const POINTING_MOVE_S: f64 = 1.0;
/// Distance of each pointing target from home; consecutive targets lie roughly on opposite
/// sides of home, so the moves are ~0.8–1 mm long.
pub const POINTING_RADIUS_M: f64 = 0.5e-3;
/// Radius of the `circle` scenario (Ø 200 µm, as in the NTU manipulator tracking test).
pub const CIRCLE_RADIUS_M: f64 = 100e-6;
/// Frequency of the `circle` scenario.
pub const CIRCLE_FREQ_HZ: f64 = 0.25;
/// Longest allowed myoclonic jerk, s (they are short; this also bounds the look-back).
pub const JERK_MAX_DURATION_S: f64 = 0.5;

/// One tremor oscillator: a sinusoid whose frequency and amplitude wander slowly.
///
/// Instantaneous frequency `f(t) = f0 + Δf·sin(2π t/T_f + φ_f)`; its phase is integrated in closed
/// form, `θ(t) = φ0 + 2π f0 t − Δf·T_f·(cos(2π t/T_f + φ_f) − cos φ_f)`, so `θ` is a pure function
/// of `t`. The envelope `1 + m·sin(2π t/T_a + φ_a)` is normalised so the RMS is `rms`.
#[derive(Debug, Clone)]
struct Oscillator {
    f0_hz: f64,
    spread_hz: f64,
    phase0_rad: f64,
    freq_period_s: f64,
    freq_phase_rad: f64,
    amp_period_s: f64,
    amp_phase_rad: f64,
    /// Peak amplitude of the unmodulated carrier: `rms·√2/√(1 + m²/2)`.
    peak: f64,
    modulation: f64,
}

impl Oscillator {
    fn draw(rng: &mut ChaCha8Rng, f0_hz: f64, spread_hz: f64, rms: f64, modulation: f64) -> Self {
        // Draw every parameter unconditionally so the stream position never depends on config.
        let phase0_rad = rng.random_range(0.0..TAU);
        let freq_period_s = rng.random_range(5.0..10.0);
        let freq_phase_rad = rng.random_range(0.0..TAU);
        let amp_period_s = rng.random_range(3.0..8.0);
        let amp_phase_rad = rng.random_range(0.0..TAU);
        Self {
            f0_hz,
            spread_hz,
            phase0_rad,
            freq_period_s,
            freq_phase_rad,
            amp_period_s,
            amp_phase_rad,
            peak: rms * 2f64.sqrt() / (1.0 + 0.5 * modulation * modulation).sqrt(),
            modulation,
        }
    }

    fn phase_rad(&self, t_s: f64) -> f64 {
        let arg = TAU * t_s / self.freq_period_s + self.freq_phase_rad;
        self.phase0_rad + TAU * self.f0_hz * t_s
            - self.spread_hz * self.freq_period_s * (arg.cos() - self.freq_phase_rad.cos())
    }

    fn value(&self, t_s: f64) -> f64 {
        let envelope =
            1.0 + self.modulation * (TAU * t_s / self.amp_period_s + self.amp_phase_rad).sin();
        self.peak * envelope * self.phase_rad(t_s).sin()
    }
}

/// A slow smooth wander: two sinusoids in 0.02–0.2 Hz with weights 0.6 and 0.4, so the peak is at
/// most `amp`.
#[derive(Debug, Clone)]
struct Wander {
    f_hz: [f64; 2],
    phase_rad: [f64; 2],
    amp: f64,
}

impl Wander {
    fn draw(rng: &mut ChaCha8Rng, amp: f64) -> Self {
        let f_hz = [rng.random_range(0.02..0.2), rng.random_range(0.02..0.2)];
        let phase_rad = [rng.random_range(0.0..TAU), rng.random_range(0.0..TAU)];
        Self {
            f_hz,
            phase_rad,
            amp,
        }
    }

    fn value(&self, t_s: f64) -> f64 {
        self.amp
            * (0.6 * (TAU * self.f_hz[0] * t_s + self.phase_rad[0]).sin()
                + 0.4 * (TAU * self.f_hz[1] * t_s + self.phase_rad[1]).sin())
    }
}

/// SplitMix64: a tiny stateless hash, used to derive the n-th pointing target from a key so
/// that targets exist for every segment without storing them.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Uniform in [0, 1) from a hash.
fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// The pose of the hand at one instant and its decomposition.
#[derive(Debug, Clone, Copy)]
pub struct HandPose {
    /// `p0 + intent(t)`: where the surgeon means the tip to be.
    pub intent_pos_m: Vector3<f64>,
    /// Physiological tremor at the tip.
    pub tremor_m: Vector3<f64>,
    /// Myoclonic jerks at the tip (the whole hand moves).
    pub jerk_m: Vector3<f64>,
    /// Slow drift at the tip (in neither intent nor tremor).
    pub drift_m: Vector3<f64>,
    /// `intent + tremor + jerk + drift`: the tip with the manipulator at neutral.
    pub null_tip_pos_m: Vector3<f64>,
    /// Handle marker position.
    pub handle_pos_m: Vector3<f64>,
    /// World-from-body orientation of the handle.
    pub orientation: UnitQuaternion<f64>,
}

/// Seeded hand motion; see the module documentation.
#[derive(Debug, Clone)]
pub struct HandMotion {
    scenario: Scenario,
    home_m: Vector3<f64>,
    tip_offset_body_m: Vector3<f64>,
    tremor: [Oscillator; 3],
    angular_tremor: [Oscillator; 3],
    drift: [Wander; 3],
    wander: [Wander; 3],
    base: UnitQuaternion<f64>,
    target_key: u64,
    jerks: Option<Jerks>,
    calibration: Vec<CalSegment>,
    /// A recorded hand replacing the synthetic translation ([`crate::replay`]).
    replay: Option<(Arc<Replay>, ReplayOrientation)>,
}

/// Myoclonic jerks: Poisson arrivals, `A·sin⁴(π·τ/D)` along a random unit direction.
#[derive(Debug, Clone)]
struct Jerks {
    events: PoissonEvents,
    amp_min_m: f64,
    amp_max_m: f64,
    duration_s: f64,
}

impl Jerks {
    fn value(&self, t_s: f64) -> Vector3<f64> {
        let mut sum = Vector3::zeros();
        let d = self.duration_s;
        self.events.for_each_in(t_s - d, t_s, |e| {
            let tau = t_s - e.t_s;
            if tau < 0.0 || tau > d {
                return;
            }
            let amp = self.amp_min_m + (self.amp_max_m - self.amp_min_m) * e.u[0];
            // Uniform direction on the sphere from two uniforms.
            let z = 2.0 * e.u[1] - 1.0;
            let phi = TAU * e.u[2];
            let r = (1.0 - z * z).max(0.0).sqrt();
            let dir = Vector3::new(r * phi.cos(), r * phi.sin(), z);
            // sin⁴ starts and ends with zero velocity, acceleration and jerk: the accelerometers
            // see a smooth (if violent) motion, not a step.
            let s = (PI * tau / d).sin();
            sum += dir * (amp * s * s * s * s);
        });
        sum
    }
}

/// What a segment of the calibration schedule does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CalMotion {
    /// Held still at `orientation`.
    Hold {
        /// World-from-body orientation.
        orientation: UnitQuaternion<f64>,
        /// Which body axis points up (0 = x, 1 = y, 2 = z) and its sign (±1).
        up_axis: usize,
        /// +1: the axis points up (reads +1 g), −1: down.
        up_sign: f64,
    },
    /// Minimum-jerk rotation from one orientation to another.
    Move {
        /// Start orientation.
        from: UnitQuaternion<f64>,
        /// End orientation.
        to: UnitQuaternion<f64>,
    },
    /// Roll about the tool axis at tilt α: `Rx(α)·Rz(β)`, β from −180° to 180°.
    Sweep {
        /// Tilt of the tool axis from vertical, rad.
        tilt_rad: f64,
    },
}

/// One segment of the calibration schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalSegment {
    /// Start time, s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// What happens.
    pub motion: CalMotion,
}

fn min_jerk(tau: f64) -> f64 {
    let tau = tau.clamp(0.0, 1.0);
    tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau)
}

fn sweep_orientation(tilt_rad: f64, beta_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), beta_rad)
}

/// The schedule of the `calibration` scenario (see [`CalibrationConfig`]).
pub fn calibration_schedule(cfg: &CalibrationConfig) -> Vec<CalSegment> {
    let rx = |deg: f64| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians());
    let ry = |deg: f64| UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians());
    // World-from-body orientations that point body +z, +x, −z, −x, +y, −y up.
    let six = [
        (UnitQuaternion::identity(), 2, 1.0),
        (ry(-90.0), 0, 1.0),
        (rx(180.0), 2, -1.0),
        (ry(90.0), 0, -1.0),
        (rx(90.0), 1, 1.0),
        (rx(-90.0), 1, -1.0),
    ];
    let mut out = Vec::new();
    let mut t = 0.0;
    let mut push = |out: &mut Vec<CalSegment>, d: f64, motion: CalMotion| {
        out.push(CalSegment {
            start_s: t,
            duration_s: d,
            motion,
        });
        t += d;
    };
    let mut prev: Option<UnitQuaternion<f64>> = None;
    for (q, axis, sign) in six {
        if let Some(p) = prev {
            push(
                &mut out,
                cfg.transition_s,
                CalMotion::Move { from: p, to: q },
            );
        }
        push(
            &mut out,
            cfg.hold_s,
            CalMotion::Hold {
                orientation: q,
                up_axis: axis,
                up_sign: sign,
            },
        );
        prev = Some(q);
    }
    for &tilt in &cfg.sweep_tilts_deg {
        let tilt_rad = tilt.to_radians();
        let start = sweep_orientation(tilt_rad, -PI);
        if let Some(p) = prev {
            push(
                &mut out,
                cfg.transition_s,
                CalMotion::Move { from: p, to: start },
            );
        }
        push(&mut out, cfg.sweep_s, CalMotion::Sweep { tilt_rad });
        prev = Some(sweep_orientation(tilt_rad, PI));
    }
    out
}

/// Orientation of the calibration schedule at `t_s` (the last one is held afterwards).
fn calibration_orientation(schedule: &[CalSegment], t_s: f64) -> UnitQuaternion<f64> {
    let i = schedule
        .partition_point(|s| s.start_s <= t_s)
        .saturating_sub(1);
    let Some(seg) = schedule.get(i) else {
        return UnitQuaternion::identity();
    };
    let tau = if seg.duration_s > 0.0 {
        ((t_s - seg.start_s) / seg.duration_s).clamp(0.0, 1.0)
    } else {
        1.0
    };
    match seg.motion {
        CalMotion::Hold { orientation, .. } => orientation,
        CalMotion::Move { from, to } => {
            let delta = (from.inverse() * to).scaled_axis();
            from * UnitQuaternion::from_scaled_axis(delta * min_jerk(tau))
        }
        CalMotion::Sweep { tilt_rad } => {
            sweep_orientation(tilt_rad, -PI + 2.0 * PI * min_jerk(tau))
        }
    }
}

impl HandMotion {
    /// Draw the motion parameters from `rng` in a fixed order.
    pub fn new(cfg: &SimConfig, rng: &mut ChaCha8Rng) -> Self {
        let f0 = cfg.tremor_freq_hz;
        let df = cfg.tremor_freq_spread_hz;
        let m = cfg.tremor_amp_modulation;
        let tremor = std::array::from_fn(|_| Oscillator::draw(rng, f0, df, cfg.tremor_amp_m, m));
        let angular_tremor =
            std::array::from_fn(|_| Oscillator::draw(rng, f0, df, cfg.angular_tremor_rad, m));
        let drift = std::array::from_fn(|_| Wander::draw(rng, cfg.drift_m));
        let wander = std::array::from_fn(|_| Wander::draw(rng, cfg.orientation_wander_rad));
        let target_key = rng.random::<u64>();
        // Drawn unconditionally, after everything else, so adding jerks did not change the
        // other motion parameters of a seed.
        let jerk_key = rng.random::<u64>();
        let j = &cfg.jerks;
        let hand_moves = !matches!(cfg.scenario, Scenario::Calibration | Scenario::Clamped);
        let jerks = (hand_moves && j.enabled && j.rate_per_s > 0.0).then(|| Jerks {
            events: PoissonEvents::new(jerk_key, j.rate_per_s, 1.0),
            amp_min_m: j.amp_min_m,
            amp_max_m: j.amp_max_m,
            duration_s: j.duration_s,
        });
        let calibration = if cfg.scenario == Scenario::Calibration {
            calibration_schedule(&cfg.calibration)
        } else {
            Vec::new()
        };
        Self {
            scenario: cfg.scenario,
            home_m: Vector3::from(cfg.tip_home_m),
            tip_offset_body_m: Vector3::from(cfg.tip_offset_body_m),
            tremor,
            angular_tremor,
            drift,
            wander,
            base: UnitQuaternion::from_axis_angle(&Vector3::x_axis(), cfg.tilt_deg.to_radians()),
            target_key,
            jerks,
            calibration,
            replay: None,
        }
    }

    /// The same hand, its tip following `replay` (the synthetic voluntary motion, tremor,
    /// drift and jerks are no longer used; the orientation is made as `orientation` says).
    /// The random draws of [`new`](Self::new) are unchanged, so a seed's wander is the same
    /// with and without replay.
    pub fn with_replay(mut self, replay: Arc<Replay>, orientation: ReplayOrientation) -> Self {
        self.replay = Some((replay, orientation));
        self
    }

    /// The recording the tip follows, if any.
    pub fn replay(&self) -> Option<&Replay> {
        self.replay.as_ref().map(|(r, _)| r.as_ref())
    }

    /// True when a hand holds the instrument (tremor, jerks, drift and wander apply); false on
    /// the calibration fixture and in the vise.
    pub fn hand_moves(&self) -> bool {
        !matches!(self.scenario, Scenario::Calibration | Scenario::Clamped)
    }

    /// Pointing target `n` relative to home: home for n = 0, else on a circle of radius
    /// [`POINTING_RADIUS_M`] (±15° elevation) at azimuth `φ_n = φ_key + n·(π + 0.6) ± 0.4 rad`.
    /// Consecutive targets are thus 170°–260° apart in azimuth, i.e. every move is about
    /// 0.77–1 mm long (never a degenerate tiny move), and the direction keeps changing.
    pub fn pointing_target_m(&self, n: u64) -> Vector3<f64> {
        if n == 0 {
            return Vector3::zeros();
        }
        let h1 = splitmix64(self.target_key ^ splitmix64(n));
        let h2 = splitmix64(h1);
        let base = TAU * unit(splitmix64(self.target_key));
        let azimuth = base + n as f64 * (PI + 0.6) + 0.8 * (unit(h1) - 0.5);
        let elevation = (unit(h2) - 0.5) * (PI / 6.0);
        POINTING_RADIUS_M
            * Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            )
    }

    /// Voluntary motion relative to home (for a replay: the recording minus its tremor).
    pub fn intent_offset_m(&self, t_s: f64) -> Vector3<f64> {
        if let Some((r, _)) = &self.replay {
            let (pos, tremor) = r.at(t_s);
            return pos - tremor;
        }
        match self.scenario {
            Scenario::Hold | Scenario::Calibration | Scenario::Clamped => Vector3::zeros(),
            Scenario::Circle => {
                let a = TAU * CIRCLE_FREQ_HZ * t_s;
                CIRCLE_RADIUS_M * Vector3::new(a.cos() - 1.0, a.sin(), 0.0)
            }
            Scenario::Pointing => {
                let t = t_s.max(0.0);
                let seg = (t / POINTING_PERIOD_S).floor();
                // Saturating float → int conversion: no panic even for absurd times.
                let n = seg as u64;
                let tau = ((t - seg * POINTING_PERIOD_S) / POINTING_MOVE_S).clamp(0.0, 1.0);
                // Minimum-jerk profile: zero velocity and acceleration at both ends.
                let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
                let from = self.pointing_target_m(n);
                let to = self.pointing_target_m(n.saturating_add(1));
                from + (to - from) * s
            }
        }
    }

    /// The full pose at `t_s`.
    pub fn pose(&self, t_s: f64) -> HandPose {
        if let Some((r, orientation)) = &self.replay {
            return self.replay_pose(r, *orientation, t_s);
        }
        let intent_pos_m = self.home_m + self.intent_offset_m(t_s);
        let (tremor_m, jerk_m, drift_m, orientation) = if self.hand_moves() {
            let tremor_m = Vector3::from_fn(|i, _| self.tremor[i].value(t_s));
            let jerk_m = self
                .jerks
                .as_ref()
                .map_or_else(Vector3::zeros, |j| j.value(t_s));
            let drift_m = Vector3::from_fn(|i, _| self.drift[i].value(t_s));
            let rot_body = Vector3::from_fn(|i, _| {
                self.angular_tremor[i].value(t_s) + self.wander[i].value(t_s)
            });
            let q = self.base * UnitQuaternion::from_scaled_axis(rot_body);
            (tremor_m, jerk_m, drift_m, q)
        } else if self.scenario == Scenario::Calibration {
            let z = Vector3::zeros();
            (z, z, z, calibration_orientation(&self.calibration, t_s))
        } else {
            let z = Vector3::zeros();
            (z, z, z, self.base)
        };
        let null_tip_pos_m = intent_pos_m + tremor_m + jerk_m + drift_m;
        let handle_pos_m = null_tip_pos_m - orientation * self.tip_offset_body_m;
        HandPose {
            intent_pos_m,
            tremor_m,
            jerk_m,
            drift_m,
            null_tip_pos_m,
            handle_pos_m,
            orientation,
        }
    }
}

impl HandMotion {
    fn replay_pose(&self, r: &Replay, orientation: ReplayOrientation, t_s: f64) -> HandPose {
        let (pos, tremor_m) = r.at(t_s);
        let null_tip_pos_m = self.home_m + pos;
        let wander = || Vector3::from_fn(|i, _| self.wander[i].value(t_s));
        let rot_body = match orientation {
            ReplayOrientation::Constant => Vector3::zeros(),
            ReplayOrientation::Wander => wander(),
            ReplayOrientation::Synthetic => {
                wander() + Vector3::from_fn(|i, _| self.angular_tremor[i].value(t_s))
            }
        };
        let orientation = self.base * UnitQuaternion::from_scaled_axis(rot_body);
        HandPose {
            // `null_tip − tremor`: the decomposition adds up to one rounding.
            intent_pos_m: null_tip_pos_m - tremor_m,
            tremor_m,
            jerk_m: Vector3::zeros(),
            drift_m: Vector3::zeros(),
            null_tip_pos_m,
            handle_pos_m: null_tip_pos_m - orientation * self.tip_offset_body_m,
            orientation,
        }
    }
}

/// Central second difference `(f(t+h) − 2f(t) + f(t−h))/h²`.
///
/// Truncation error is `h²/12·f⁗`: for a 10 Hz sinusoid and h = 1 ms that is a relative
/// `(2π·10·h)²/12 ≈ 3.3·10⁻⁴`, and the round-off `ε·|f|/h²` is ~10⁻¹⁰ m/s² for |f| ≲ 1 m — both
/// far below the ADXL-203 noise of 22 mm/s².
pub fn second_difference<F>(f: F, t_s: f64, h_s: f64) -> Vector3<f64>
where
    F: Fn(f64) -> Vector3<f64>,
{
    second_difference_of(f(t_s - h_s), f(t_s), f(t_s + h_s), h_s)
}

/// [`second_difference`] from the three values already evaluated at `t − h`, `t`, `t + h`.
pub fn second_difference_of(
    minus: Vector3<f64>,
    centre: Vector3<f64>,
    plus: Vector3<f64>,
    h_s: f64,
) -> Vector3<f64> {
    (plus - 2.0 * centre + minus) / (h_s * h_s)
}
