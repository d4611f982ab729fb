//! The [NTU] inertial estimation chain, a pure state machine: angular rate from the
//! configured source (differential accelerometers or a gyroscope), quaternion propagation fused
//! with TRIAD of gravity and magnetic north in the quaternion Kalman filter, gravity removal in
//! the world frame, the augmented-state KF per world axis and the tip displacement
//! `Δp_tip = v T + ^W C_B (Ω × P_tip) T` ([NTU]'s tip-displacement equation, its rotation
//! term per step), kept in the tremor band by a band-pass on the tip velocity ([`TremorBand`]).

use crate::error::{path, positive, ModelError};
use crate::filters::askf::{AugmentedKf, AugmentedKfConfig};
use crate::filters::orientation::{
    orientation_flags, quat_to_dcm, ImuSample, OrientationKf, OrientationKfConfig, Quat,
    QUAT_IDENTITY, STANDARD_GRAVITY_MPS2,
};
use crate::kinematics::{DifferentialKinematics, KinematicsConfig};
use crate::tremor::zerophase::{butter_bandpass, Iir};
use serde::{Deserialize, Serialize};

/// Where the angular rate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RateSource {
    /// [NTU]'s instrument: integrated angular acceleration of the accelerometer array.
    Differential,
    /// A rate gyroscope (common IMUs).
    Gyro,
}

/// Configuration of [`InertialEstimator`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InertialConfig {
    pub rate_source: RateSource,
    pub kinematics: KinematicsConfig,
    /// The quaternion KF. Its "gyro" terms describe the rate source: for the differential
    /// source the integrated rate walks like a gyro bias (see the defaults). A table that names
    /// only some fields keeps these defaults for the rest.
    #[serde(deserialize_with = "orientation_over_defaults")]
    pub orientation: OrientationKfConfig,
    pub askf: AugmentedKfConfig,
    /// Time constant of the leak on the integral of the band-passed velocity (first-order
    /// high-pass, corner 1/(2πτ)), s: it only removes the integration constant, the band-pass
    /// has removed the slow errors already. Default 0.5 (0.32 Hz, 1.8° of phase at 10 Hz).
    pub displacement_leak_s: f64,
    /// The tremor band of the displacement, Hz: a causal Butterworth band-pass (2nd-order
    /// prototype) on the tip velocity before it is integrated, so that neither the attitude
    /// error × g nor the integrated rate's walk (both below ~1 Hz) reaches the double
    /// integral. Default the tremor scoring band, 6–16 Hz.
    pub displacement_band_hz: [f64; 2],
    /// How many times the velocity goes through that band-pass (1–3). The noise that reaches
    /// a displacement rises as f⁻⁴ below the band while one pass falls only as f², so with
    /// one pass most of the noise is the skirt below 6 Hz; a second pass cuts the noise bound
    /// by 30 % (`steadytip bench estimation`: 23.4 → 16.7 µm). Default 2.
    pub displacement_band_passes: u32,
    /// Take out the band's phase and gain at each axis's own tremor frequency (0 = off): the
    /// displacement and its quadrature (the band-passed velocity over ω) are combined so that
    /// a sinusoid at that frequency comes out with unit gain and no phase error, whatever the
    /// band. The frequency is `√(⟨v²⟩/⟨d²⟩)` of one more pass of the band over this window,
    /// s. Where the displacement drives the stacks the band's phase is tip error: the NTU
    /// instrument's config sets 0.2 s (`config/itrem.toml` has the figures).
    pub displacement_phase_window_s: f64,
    /// Longest gap crossed by prediction, samples; a longer one restarts the filters.
    pub max_gap_samples: u32,
}

/// An `orientation` table over [`differential_orientation_defaults`]: a partial table would
/// otherwise take `OrientationKfConfig::default()` for what it leaves out, a generic filter's
/// figures in other units (`steadytip bench estimation` with only the gates set: 123° RMS
/// instead of 0.88°). Unknown fields are refused as everywhere else.
fn orientation_over_defaults<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<OrientationKfConfig, D::Error> {
    use serde::de::Error;
    let given = toml::Table::deserialize(d)?;
    let mut table =
        toml::Table::try_from(differential_orientation_defaults()).map_err(D::Error::custom)?;
    for (k, v) in given {
        if !table.contains_key(&k) {
            let known: Vec<&str> = table.keys().map(String::as_str).collect();
            return Err(D::Error::custom(format!(
                "unknown field `{k}`, expected one of {}",
                known.join(", ")
            )));
        }
        table.insert(k, v);
    }
    toml::Value::Table(table)
        .try_into()
        .map_err(D::Error::custom)
}

/// Quaternion-KF defaults for the differential source, from the resolution of the default
/// geometry (`DifferentialKinematics::resolution` with the ADXL-203's 22.1 mm/s²): the worst
/// axis has σ_Ω̇ ≈ 3.1 rad/s² per sample over its 10 mm lever, so the integrated rate walks
/// with K = σ_Ω̇·√T ≈ 0.07 rad/s/√s (the filter's bias random walk); what is left white is the
/// solver's own discretisation error (1e-4 rad/s/√Hz).
pub fn differential_orientation_defaults() -> OrientationKfConfig {
    OrientationKfConfig {
        gyro_arw_rad_s_sqrt_hz: 1e-4,
        gyro_bias_rw_rad_s_sqrt_s: 0.07,
        // The integration starts from rest: the initial rate is known to the hand's stillness.
        gyro_bias_init_rad_s: 0.05,
        // [NTU]'s figure: σ_A = 22.1/√2 mm/s² for the origin's specific force (two chips per axis).
        accel_noise_mps2: 0.0156,
        // Hand-held tremor and slow motion: ~0.3 m/s² of specific force that is not gravity.
        accel_motion_mps2: 0.3,
        lever_arm_m: 0.1,
        // The simulator's HMC-2003-class 0.1 µT white noise (units: µT here).
        mag_noise: 0.1,
        // The integrated rate walks fast (K above), so heading must come from the field on a
        // ~1 s scale: a calibrated magnetometer in a still field (the simulator's has no
        // disturbance) is trusted to 3 mrad per 1 s correlation time. With the RepoIMU
        // default (0.05 rad, 30 s) heading follows the drifting rate and is lost within 20 s
        // (`steadytip bench estimation`: > 100° vs 0.9° RMS).
        mag_disturbance_rad: 0.003,
        mag_disturbance_corr_s: 1.0,
        ..OrientationKfConfig::default()
    }
}

/// Quaternion-KF tuning for a rate gyroscope with white noise `sigma_rad_s` per sample at
/// `rate_hz` (ARW = σ/√rate) and a constant bias of up to ~0.6 °/s (the filter's initial bias
/// σ), which walks slowly. The rest as for the differential source: the same accelerometers and
/// magnetometer correct it. `config/sim-gyro.toml` holds these numbers for the simulator's
/// gyroscope.
pub fn gyro_orientation_defaults(sigma_rad_s: f64, rate_hz: f64) -> OrientationKfConfig {
    OrientationKfConfig {
        gyro_arw_rad_s_sqrt_hz: sigma_rad_s / rate_hz.sqrt(),
        gyro_bias_rw_rad_s_sqrt_s: 1e-4,
        gyro_bias_init_rad_s: 0.01,
        ..differential_orientation_defaults()
    }
}

impl Default for InertialConfig {
    fn default() -> Self {
        Self {
            rate_source: RateSource::Differential,
            kinematics: KinematicsConfig::default(),
            orientation: differential_orientation_defaults(),
            askf: AugmentedKfConfig::default(),
            displacement_leak_s: 0.5,
            displacement_band_hz: [6.0, 16.0],
            displacement_band_passes: 2,
            displacement_phase_window_s: 0.0,
            max_gap_samples: 2000,
        }
    }
}

impl InertialConfig {
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        self.kinematics.validate_in(&path(s, "kinematics"))?;
        self.orientation.validate_in(&path(s, "orientation"))?;
        self.askf.validate_in(&path(s, "askf"))?;
        positive(&path(s, "displacement_leak_s"), self.displacement_leak_s)?;
        let [lo, hi] = self.displacement_band_hz;
        if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo < hi) {
            return Err(ModelError::invalid(
                path(s, "displacement_band_hz"),
                format!("want 0 < low < high, finite (got [{lo}, {hi}])"),
            ));
        }
        crate::error::non_negative(
            &path(s, "displacement_phase_window_s"),
            self.displacement_phase_window_s,
        )?;
        if !(1..=3).contains(&self.displacement_band_passes) {
            return Err(ModelError::invalid(
                path(s, "displacement_band_passes"),
                format!("must be 1, 2 or 3 (got {})", self.displacement_band_passes),
            ));
        }
        if self.max_gap_samples == 0 {
            return Err(ModelError::invalid(
                path(s, "max_gap_samples"),
                "must be ≥ 1 (got 0)",
            ));
        }
        Ok(())
    }
}

/// One sample for the inertial chain; `None` = that sensor unusable for this sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InertialInput {
    /// Sample number: its gaps are the time base (`t = seq / rate`), so the result is the same
    /// whatever the wall clock did.
    pub seq: u64,
    /// The six accelerometer channels (order of `RawSample::accel_v`), m/s².
    pub accel_mps2: Option<[f64; 6]>,
    /// Gyroscope, body frame, rad/s (used with [`RateSource::Gyro`]).
    pub gyro_rad_s: Option<[f64; 3]>,
    /// Magnetic field, body frame, any unit.
    pub mag: Option<[f64; 3]>,
}

/// [`InertialOutput::flags`] bits.
pub mod inertial_flags {
    /// The attitude is not initialised yet (no valid gravity seen).
    pub const UNINITIALISED: u32 = 1 << 0;
    /// The accelerometers (or, with the gyro source, the gyro) were unusable: coasted.
    pub const COASTED: u32 = 1 << 1;
    /// Samples were missing before this one: predicted across the gap.
    pub const GAP: u32 = 1 << 2;
    /// A gap longer than `max_gap_samples`: the filters restarted.
    pub const RESTARTED: u32 = 1 << 3;
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InertialOutput {
    /// World-from-body attitude (North-West-Up, magnetic north).
    pub q: Quat,
    /// Body rate, drift-corrected, rad/s.
    pub rate_rad_s: [f64; 3],
    /// Body rate before the filter's drift correction (pure integration for the differential
    /// source), rad/s.
    pub raw_rate_rad_s: [f64; 3],
    /// Angular acceleration, body frame, rad/s² (differential source; zeros with the gyro).
    pub ang_acc_rad_s2: [f64; 3],
    /// Specific force of the body origin from the array solve, body frame, m/s² (NaN when the
    /// accelerometers were unusable).
    pub specific_force_mps2: [f64; 3],
    /// Gravity-removed acceleration of the body origin, world frame, m/s².
    pub accel_world_mps2: [f64; 3],
    /// Origin velocity from the augmented-state KF, world frame, m/s.
    pub velocity_mps: [f64; 3],
    /// Estimated accelerometer bias per world axis (the ASKF's b_a), m/s².
    pub accel_bias_mps2: [f64; 3],
    /// Tremor-band tip displacement, world frame, m.
    pub tip_disp_m: [f64; 3],
    /// [`inertial_flags`] bits.
    pub flags: u32,
    /// The orientation filter's own flags ([`orientation_flags`]).
    pub orientation_flags: u32,
}

/// The inertial chain; see the module documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct InertialEstimator {
    cfg: InertialConfig,
    /// Tip relative to the body origin, body frame, m.
    tip_body_m: [f64; 3],
    rate_hz: f64,
    kin: DifferentialKinematics,
    qkf: OrientationKf,
    qkf0: OrientationKf,
    askf: [AugmentedKf; 3],
    askf0: AugmentedKf,
    bias_rad_s: [f64; 3],
    last_seq: Option<u64>,
    last_raw_rate: [f64; 3],
    band: TremorBand,
}

/// The tremor band of an inertial displacement: a causal Butterworth band-pass, applied
/// `passes` times on each axis of a velocity, integrated with a leak, and optionally
/// compensated at each axis's tremor frequency ([`PhaseLock`]). The bench runs the truth
/// through the same filter, so an estimate and its truth are compared in one band.
#[derive(Debug, Clone, PartialEq)]
pub struct TremorBand {
    /// `[axis][pass]`.
    bp: Vec<[Iir; 3]>,
    bp0: Iir,
    leak: f64,
    dt_s: f64,
    band_hz: [f64; 2],
    /// The band's geometric centre, Hz: the compensation's frequency before one is seen, and
    /// where its weights sit on average.
    centre_hz: f64,
    /// The integral of the band-passed velocity, m.
    integral_m: [f64; 3],
    lock: Option<[PhaseLock; 3]>,
    disp_m: [f64; 3],
}

/// One axis's phase compensation: the band's output `d` and its quadrature `u = v/ω` (the
/// band-passed velocity over the tremor's ω) have complex gains `G_d`, `G_u` from the true
/// displacement at ω; real weights with `α·G_d + β·G_u = 1` give a sinusoid at ω back exactly.
/// ω comes from the mean powers of one more pass of the band, `ω² = ⟨v²⟩/⟨d²⟩` (exact for a
/// sinusoid), kept in the band: read from the output itself, the skirt's share of a pointing
/// hand's slow millimetres pulls ω below the tremor (the replayed surgeon's hand: 39 % of the
/// tremor removed uncompensated, −5 % compensated from one pass).
#[derive(Debug, Clone, PartialEq)]
struct PhaseLock {
    /// The extra pass, and its leaky integral, m.
    bp: Iir,
    integral_m: f64,
    /// Per-sample weight of the power means.
    smooth: f64,
    /// Two smoothing stages each: the powers ripple at 2ω, and the band's phase is steep
    /// enough in frequency (~36°/Hz for two passes of 6–16 Hz) that one stage's ±2.5 %
    /// ripple in ω would cost more than it corrects.
    disp_power: [f64; 2],
    vel_power: [f64; 2],
}

impl PhaseLock {
    /// At rest: the extra pass `bp` from rest, the powers at 0.
    fn new(bp: Iir, smooth: f64) -> Self {
        Self {
            bp,
            integral_m: 0.0,
            smooth,
            disp_power: [0.0; 2],
            vel_power: [0.0; 2],
        }
    }

    /// One sample of the band-passed velocity (leak `leak`, step `dt_s`): ω, rad/s, if seen.
    fn step(&mut self, v: f64, leak: f64, dt_s: f64) -> Option<f64> {
        let v = self.bp.step(v);
        let d = leak * self.integral_m + dt_s * v;
        self.integral_m = d;
        let k = self.smooth;
        self.disp_power[0] += k * (d * d - self.disp_power[0]);
        self.disp_power[1] += k * (self.disp_power[0] - self.disp_power[1]);
        self.vel_power[0] += k * (v * v - self.vel_power[0]);
        self.vel_power[1] += k * (self.vel_power[0] - self.vel_power[1]);
        (self.disp_power[1] > 0.0).then(|| (self.vel_power[1] / self.disp_power[1]).sqrt())
    }
}

impl TremorBand {
    /// The band `band_hz` (2nd-order prototype) `passes` times, the leak `leak_s`, at
    /// `rate_hz`; compensated at the tremor frequency seen over `phase_window_s` (0 = not).
    pub fn new(
        band_hz: [f64; 2],
        passes: u32,
        leak_s: f64,
        phase_window_s: f64,
        rate_hz: f64,
    ) -> Result<Self, ModelError> {
        let bp0 = Iir::new(&butter_bandpass(2, band_hz[0], band_hz[1], rate_hz)?);
        let lock = (phase_window_s > 0.0).then(|| {
            // Two stages of half the window: the same mean lag as one of the whole.
            let smooth = 1.0 - (-2.0 / (phase_window_s * rate_hz)).exp();
            [(); 3].map(|_| PhaseLock::new(bp0.clone(), smooth))
        });
        Ok(Self {
            bp: vec![[bp0.clone(), bp0.clone(), bp0.clone()]; passes.max(1) as usize],
            bp0,
            leak: (-1.0 / (leak_s * rate_hz)).exp(),
            dt_s: 1.0 / rate_hz,
            band_hz,
            centre_hz: (band_hz[0] * band_hz[1]).sqrt(),
            integral_m: [0.0; 3],
            lock,
            disp_m: [0.0; 3],
        })
    }

    /// The band of configuration `cfg`.
    pub fn of(cfg: &InertialConfig, rate_hz: f64) -> Result<Self, ModelError> {
        Self::new(
            cfg.displacement_band_hz,
            cfg.displacement_band_passes,
            cfg.displacement_leak_s,
            cfg.displacement_phase_window_s,
            rate_hz,
        )
    }

    /// One sample's velocity, m/s: the displacement in the band, m.
    pub fn step(&mut self, vel_mps: &[f64; 3]) -> [f64; 3] {
        for i in 0..3 {
            let v = self
                .bp
                .iter_mut()
                .fold(vel_mps[i], |v, pass| pass[i].step(v));
            let d = self.leak * self.integral_m[i] + self.dt_s * v;
            self.integral_m[i] = d;
            self.disp_m[i] = match &mut self.lock {
                None => d,
                Some(lock) => {
                    let [lo, hi] = self.band_hz;
                    let f_hz = lock[i]
                        .step(v, self.leak, self.dt_s)
                        .map_or(self.centre_hz, |w| {
                            (w / std::f64::consts::TAU).clamp(lo, hi)
                        });
                    let (alpha, beta) = self.weights(f_hz);
                    alpha * d + beta * v
                }
            };
        }
        self.disp_m
    }

    /// The weights on the integral and on the band-passed velocity that give a displacement
    /// at `f_hz` back with unit gain and no phase error (`β` includes the 1/ω of the
    /// quadrature).
    fn weights(&self, f_hz: f64) -> (f64, f64) {
        let w = std::f64::consts::TAU * f_hz;
        let (g_v, leak) = self.velocity_gains(f_hz);
        // From the displacement x: v = jω·x, so G_d = jω·bp·leak and G_u = j·bp.
        let j = nalgebra::Complex::new(0.0, 1.0);
        let g_d = j * w * g_v * leak;
        let g_u = j * g_v;
        let det = g_d.re * g_u.im - g_u.re * g_d.im;
        if det.abs() < 1e-12 {
            return (1.0, 0.0);
        }
        // [Re G_d, Re G_u; Im G_d, Im G_u]·[α, β/ω]ᵀ = [1, 0]ᵀ.
        (g_u.im / det, -g_d.im / det / w)
    }

    /// The passes' gain at `f_hz` and the leaky integral's `T/(1 − λz⁻¹)`.
    fn velocity_gains(&self, f_hz: f64) -> (nalgebra::Complex<f64>, nalgebra::Complex<f64>) {
        let rate_hz = 1.0 / self.dt_s;
        let zi = nalgebra::Complex::from_polar(1.0, -std::f64::consts::TAU * f_hz / rate_hz);
        let bp = self.bp0.response(f_hz, rate_hz).powi(self.bp.len() as i32);
        (bp, self.dt_s / (1.0 - self.leak * zi))
    }

    /// Power gain from a velocity at `f_hz` to the band's displacement, s² (the band-pass
    /// passes, the leaky integral `d ← λ d + T v`, and the compensation's weights as at the
    /// band's centre, where they sit on average).
    pub fn power_gain(&self, f_hz: f64) -> f64 {
        let (g_v, leak) = self.velocity_gains(f_hz);
        let (alpha, beta) = match self.lock {
            None => (1.0, 0.0),
            Some(_) => self.weights(self.centre_hz),
        };
        (g_v * (leak * alpha + beta)).norm_sqr()
    }

    /// Variance of the band's displacement for a velocity of one-sided PSD `vel_psd(f)`,
    /// m²: `∫ vel_psd · power_gain df` over 1 mHz … Nyquist (trapezoid on a log grid).
    pub fn displacement_variance(&self, vel_psd: impl Fn(f64) -> f64) -> f64 {
        let (f0, f1, steps) = (1e-3f64, 0.5 / self.dt_s, 4000);
        let dlnf = (f1 / f0).ln() / steps as f64;
        (0..=steps)
            .map(|k| {
                let f = f0 * (k as f64 * dlnf).exp();
                // ∫ g df = ∫ g f d(ln f).
                let w = if k == 0 || k == steps { 0.5 } else { 1.0 } * dlnf * f;
                w * self.power_gain(f) * vel_psd(f)
            })
            .sum()
    }

    pub fn disp_m(&self) -> [f64; 3] {
        self.disp_m
    }

    pub fn reset(&mut self) {
        for pass in &mut self.bp {
            *pass = [self.bp0.clone(), self.bp0.clone(), self.bp0.clone()];
        }
        if let Some(lock) = &mut self.lock {
            for l in lock {
                *l = PhaseLock::new(self.bp0.clone(), l.smooth);
            }
        }
        self.integral_m = [0.0; 3];
        self.disp_m = [0.0; 3];
    }
}

/// An IMU's noise as its Allan terms, per sensor channel.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuNoise {
    /// Accelerometer white noise (velocity random walk N), m/s²/√Hz.
    pub accel_white_mps2_sqrt_hz: f64,
    /// Accelerometer bias random walk (Allan K), m/s²/√s.
    pub accel_random_walk_mps2_sqrt_s: f64,
    /// Gyroscope white noise (angle random walk N), rad/s/√Hz (the gyro rate source only).
    pub gyro_white_rad_s_sqrt_hz: f64,
}

/// The tremor-band tip error that the sensor noise alone leaves in [`InertialEstimator`]'s
/// displacement, 3-D RMS, m: the floor of an estimate of this structure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseBound {
    /// The origin's specific-force noise, integrated twice.
    pub translational_m: f64,
    /// The rate noise (integrated Ω̇, or the gyro's) times the tip lever, integrated once.
    pub angular_m: f64,
    /// The tip's: with the differential source both parts come from the same six channels
    /// and partly cancel (their correlation, [`DifferentialKinematics::point_accel_gain`]);
    /// with a gyro they are independent.
    pub total_m: f64,
}

impl InertialEstimator {
    /// The noise bound of this configuration for an IMU with noise `n`: the velocity-error
    /// spectrum each noise term leaves (one-sided PSDs: white `2N²`, random walk
    /// `2K²/(2πf)²`, mapped through the array's solve), through the band's own power gain
    /// ([`TremorBand::displacement_variance`]). The tilt error's `g·δθ`
    /// is left out: at the band's low edge it is `g/((2π·6 Hz)²·L) ≈ 4 %` of the lever term
    /// for a 180 mm tip, under 0.2 % in variance.
    pub fn noise_bound(&self, n: &ImuNoise) -> NoiseBound {
        use std::f64::consts::PI;
        let (acc_gain, ang_gain, _) = self.kin.resolution(1.0, 1.0);
        let p = self.tip_body_m;
        let p2: f64 = p.iter().map(|v| v * v).sum();
        // The tip's squared lever about each body axis.
        let lever2 = p.map(|v| p2 - v * v);
        let acc2: f64 = acc_gain.iter().map(|a| a * a).sum();
        let ang2: f64 = (0..3).map(|i| ang_gain[i].powi(2) * lever2[i]).sum();
        let tip2 = self.kin.point_accel_gain(p).powi(2);
        let gyro2 = 2.0 * n.gyro_white_rad_s_sqrt_hz.powi(2) * lever2.iter().sum::<f64>();
        let integral = |f: f64| (2.0 * PI * f).powi(-2);
        // One channel's acceleration noise, integrated once to a velocity.
        let channel = |f: f64| {
            integral(f)
                * (2.0 * n.accel_white_mps2_sqrt_hz.powi(2)
                    + 2.0 * n.accel_random_walk_mps2_sqrt_s.powi(2) * integral(f))
        };
        let band = &self.band;
        let trans = band.displacement_variance(|f| acc2 * channel(f));
        let tip = band.displacement_variance(|f| tip2 * channel(f));
        let ang = match self.cfg.rate_source {
            RateSource::Differential => band.displacement_variance(|f| ang2 * channel(f)),
            RateSource::Gyro => band.displacement_variance(|_| gyro2),
        };
        NoiseBound {
            translational_m: trans.sqrt(),
            angular_m: ang.sqrt(),
            total_m: match self.cfg.rate_source {
                RateSource::Differential => tip.sqrt(),
                RateSource::Gyro => (trans + ang).sqrt(),
            },
        }
    }

    /// `tip_body_m`: the tip relative to the body origin, body frame, m (must be finite);
    /// `section` names the config in errors (e.g. `estimation.inertial`).
    pub fn new(
        cfg: &InertialConfig,
        tip_body_m: [f64; 3],
        rate_hz: f64,
        section: &str,
    ) -> Result<Self, ModelError> {
        cfg.validate_in(section)?;
        for (i, v) in tip_body_m.iter().enumerate() {
            crate::error::finite(&format!("tip_body_m[{i}]"), *v)?;
        }
        let kin =
            DifferentialKinematics::new(&cfg.kinematics, rate_hz, &path(section, "kinematics"))?;
        let qkf = OrientationKf::new(&cfg.orientation)
            .map_err(|e| ModelError::invalid(path(section, "orientation"), e.to_string()))?;
        let askf0 = AugmentedKf::new(&cfg.askf, rate_hz, &path(section, "askf"))?;
        Ok(Self {
            cfg: cfg.clone(),
            tip_body_m,
            rate_hz,
            kin,
            qkf0: qkf.clone(),
            qkf,
            askf: [askf0.clone(), askf0.clone(), askf0.clone()],
            askf0,
            bias_rad_s: [0.0; 3],
            last_seq: None,
            last_raw_rate: [0.0; 3],
            band: TremorBand::of(cfg, rate_hz)?,
        })
    }

    fn restart(&mut self) {
        self.kin.reset([0.0; 3]);
        self.qkf = self.qkf0.clone();
        self.askf = [self.askf0.clone(), self.askf0.clone(), self.askf0.clone()];
        self.bias_rad_s = [0.0; 3];
        self.band.reset();
        self.last_raw_rate = [0.0; 3];
    }

    pub fn step(&mut self, s: &InertialInput) -> InertialOutput {
        let mut flags = 0;
        let gap = self
            .last_seq
            .map_or(0, |l| s.seq.saturating_sub(l).saturating_sub(1));
        if gap > 0 {
            flags |= inertial_flags::GAP;
            if gap > u64::from(self.cfg.max_gap_samples) {
                flags |= inertial_flags::RESTARTED;
                self.restart();
            } else {
                // The missing samples: rate on its last angular acceleration, translation on
                // the model (the attitude is propagated across the gap by the filter itself).
                self.kin.coast(gap as u32);
                for _ in 0..gap {
                    for kf in &mut self.askf {
                        kf.step(None);
                    }
                    self.band.step(&[0.0; 3]);
                }
            }
        }
        self.last_seq = Some(s.seq);

        let accel = s.accel_mps2.filter(|a| a.iter().all(|v| v.is_finite()));
        // The array's centripetal term must see the true rate: the integrated one minus the
        // filter's drift estimate, or with a gyro the gyro's corrected rate.
        let offset = match self.cfg.rate_source {
            RateSource::Differential => self.bias_rad_s,
            RateSource::Gyro => {
                let k = self.kin.rate_rad_s();
                [0, 1, 2].map(|i| k[i] - (self.last_raw_rate[i] - self.bias_rad_s[i]))
            }
        };
        let kin = match accel {
            Some(a) => self.kin.step(&a, &offset),
            None => {
                self.kin.coast(1);
                None
            }
        };
        let (raw_rate, ang_acc) = match self.cfg.rate_source {
            RateSource::Differential => (
                self.kin.rate_rad_s(),
                kin.map_or([0.0; 3], |k| k.ang_acc_rad_s2),
            ),
            RateSource::Gyro => (
                s.gyro_rad_s
                    .filter(|g| g.iter().all(|v| v.is_finite()))
                    .unwrap_or([f64::NAN; 3]),
                [0.0; 3],
            ),
        };
        let rate_ok = raw_rate.iter().all(|v| v.is_finite());
        if kin.is_none() || !rate_ok {
            flags |= inertial_flags::COASTED;
        }
        if rate_ok {
            self.last_raw_rate = raw_rate;
        }
        // The origin's specific force, from the array solve with either rate source.
        let f = kin.map(|k| k.specific_force_mps2);
        let imu = ImuSample {
            t_s: s.seq as f64 / self.rate_hz,
            gyro_rad_s: raw_rate,
            accel_mps2: f.unwrap_or([f64::NAN; 3]),
            mag: s
                .mag
                .filter(|m| m.iter().all(|v| v.is_finite()))
                .unwrap_or([0.0; 3]),
        };
        let o = self.qkf.step(&imu);
        self.bias_rad_s = o.gyro_bias_rad_s;
        let rate = [0, 1, 2].map(|i| self.last_raw_rate[i] - self.bias_rad_s[i]);
        if !self.qkf.is_initialised() {
            flags |= inertial_flags::UNINITIALISED;
        }

        // Gravity removal: ^W A_E = ^W C_B ^B A − ^W g (specific force +g up at rest).
        let c = quat_to_dcm(&o.q);
        let a_w = f.filter(|_| self.qkf.is_initialised()).map(|f| {
            let mut a = [0.0; 3];
            for i in 0..3 {
                a[i] = c[i][0] * f[0] + c[i][1] * f[1] + c[i][2] * f[2];
            }
            a[2] -= STANDARD_GRAVITY_MPS2;
            a
        });
        let mut vel = [0.0; 3];
        let mut bias = [0.0; 3];
        for i in 0..3 {
            let st = self.askf[i].step(a_w.map(|a| a[i]));
            vel[i] = st[0];
            bias[i] = st[4];
        }
        // Tip velocity = origin velocity + ^W C_B (Ω × P_tip), with the raw rate: the band
        // removes its slow walk, while the filter's drift estimate moves in the band with every
        // TRIAD correction (with the drift-corrected rate the stage's error was 2.0× its noise
        // bound, with the raw one 1.0×: `steadytip bench estimation`).
        let w = self.last_raw_rate;
        let p = self.tip_body_m;
        let wxp = [
            w[1] * p[2] - w[2] * p[1],
            w[2] * p[0] - w[0] * p[2],
            w[0] * p[1] - w[1] * p[0],
        ];
        let mut tip_vel = vel;
        for i in 0..3 {
            tip_vel[i] += c[i][0] * wxp[0] + c[i][1] * wxp[1] + c[i][2] * wxp[2];
        }
        if self.qkf.is_initialised() {
            self.band.step(&tip_vel);
        }
        InertialOutput {
            q: if self.qkf.is_initialised() {
                o.q
            } else {
                QUAT_IDENTITY
            },
            rate_rad_s: rate,
            raw_rate_rad_s: self.last_raw_rate,
            ang_acc_rad_s2: ang_acc,
            specific_force_mps2: imu.accel_mps2,
            accel_world_mps2: a_w.unwrap_or([0.0; 3]),
            velocity_mps: vel,
            accel_bias_mps2: bias,
            tip_disp_m: self.band.disp_m(),
            flags,
            orientation_flags: o.flags & !orientation_flags::TIME_GAP,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filters::orientation::{propagate, quat_angle_between, quat_conj, quat_mul};
    use crate::kinematics::DEFAULT_ACCEL_POS_BODY_M;
    use crate::testutil::Noise;
    use std::f64::consts::{PI, TAU};
    use steadytip_contract::ACCEL_AXES;

    const FS: f64 = 2000.0;

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    fn rotate_to_body(q: &Quat, v: [f64; 3]) -> [f64; 3] {
        let p = quat_mul(&quat_mul(&quat_conj(q), &[0.0, v[0], v[1], v[2]]), q);
        [p[1], p[2], p[3]]
    }

    /// Body rate of the synthetic hand: 0.4 Hz wrist sway and 8 Hz angular tremor.
    fn rate(t: f64) -> ([f64; 3], [f64; 3]) {
        let (a, b) = (2.0 * PI * 0.4, 2.0 * PI * 8.0);
        let w = [
            0.3 * (a * t).sin() + 0.02 * (b * t).sin(),
            0.2 * (a * t).cos() + 0.03 * (b * t).cos(),
            0.1 * (a * t).sin() + 0.01 * (b * t).sin(),
        ];
        let wd = [
            0.3 * a * (a * t).cos() + 0.02 * b * (b * t).cos(),
            -0.2 * a * (a * t).sin() - 0.03 * b * (b * t).sin(),
            0.1 * a * (a * t).cos() + 0.01 * b * (b * t).cos(),
        ];
        (w, wd)
    }

    /// Truth attitudes and the six noisy channels plus the field of a body rotating about its
    /// origin (no linear acceleration), starting level and facing north.
    fn world(n: usize, seed: u64) -> Vec<(Quat, [f64; 6], [f64; 3])> {
        let mut noise = Noise::new(seed);
        let g_up = [0.0, 0.0, STANDARD_GRAVITY_MPS2];
        let inc = 60f64.to_radians();
        let mag_w = [50.0 * inc.cos(), 0.0, -50.0 * inc.sin()];
        let mut q = QUAT_IDENTITY;
        let mut out = Vec::with_capacity(n);
        for k in 0..n {
            let t = k as f64 / FS;
            if k > 0 {
                // Midpoint rate over the step: second-order exact attitude.
                let (w, _) = rate(t - 0.5 / FS);
                q = propagate(&q, &w, 1.0 / FS);
            }
            let (w, wd) = rate(t);
            let f0 = rotate_to_body(&q, g_up);
            let ch = std::array::from_fn(|c| {
                let p = DEFAULT_ACCEL_POS_BODY_M[c / 2];
                let tang = cross(wd, p);
                let cent = cross(w, cross(w, p));
                let ax = ACCEL_AXES[c];
                f0[ax] + tang[ax] + cent[ax] + 0.0221 * noise.gauss()
            });
            let m = rotate_to_body(&q, mag_w);
            out.push((q, ch, m.map(|v| v + 0.1 * noise.gauss())));
        }
        out
    }

    fn est() -> InertialEstimator {
        InertialEstimator::new(&InertialConfig::default(), [0.0, 0.0, 0.18], FS, "inertial")
            .unwrap()
    }

    /// A partial `orientation` table keeps the inertial chain's own defaults for what it does
    /// not name; a misspelt field is refused with the names there are.
    #[test]
    fn a_partial_orientation_table_keeps_the_chains_defaults() {
        let cfg: InertialConfig =
            toml::from_str("[orientation]\nmag_gate_fraction = 0.2\n").unwrap();
        let want = OrientationKfConfig {
            mag_gate_fraction: 0.2,
            ..differential_orientation_defaults()
        };
        assert_eq!(cfg.orientation, want);
        assert_ne!(
            want,
            OrientationKfConfig {
                mag_gate_fraction: 0.2,
                ..OrientationKfConfig::default()
            }
        );
        let e = toml::from_str::<InertialConfig>("[orientation]\nmag_gate = 0.2\n").unwrap_err();
        assert!(
            e.to_string().contains("unknown field `mag_gate`")
                && e.to_string().contains("mag_gate_fraction"),
            "{e}"
        );
        let e = toml::from_str::<InertialConfig>("[orientation]\nmag_noise = \"x\"\n").unwrap_err();
        assert!(
            e.to_string().contains("mag_noise") || e.to_string().contains("invalid type"),
            "{e}"
        );
    }

    #[test]
    fn bad_samples_are_flagged_coasted_and_recovered_from() {
        let n = 40_000;
        let w = world(n, 3);
        // Reference: the same samples without faults.
        let mut clean = est();
        let clean_err: Vec<f64> = w
            .iter()
            .enumerate()
            .map(|(k, (q, a, m))| {
                let o = clean.step(&InertialInput {
                    seq: k as u64,
                    accel_mps2: Some(*a),
                    gyro_rad_s: None,
                    mag: Some(*m),
                });
                quat_angle_between(&o.q, q)
            })
            .collect();
        // Faults at 10 s: 20 samples with a NaN channel, at 12 s 40 saturated samples (sensing
        // clears their valid bits: no accelerometers), at 14 s a 50 ms gap (100 samples never
        // delivered).
        let mut e = est();
        let mut err = vec![f64::NAN; n];
        for (k, (q, a, m)) in w.iter().enumerate() {
            if (28_000..28_100).contains(&k) {
                continue;
            }
            let mut accel = Some(*a);
            if (20_000..20_020).contains(&k) {
                let mut bad = *a;
                bad[2] = f64::NAN;
                accel = Some(bad);
            }
            if (24_000..24_040).contains(&k) {
                accel = None;
            }
            let o = e.step(&InertialInput {
                seq: k as u64,
                accel_mps2: accel,
                gyro_rad_s: None,
                mag: Some(*m),
            });
            assert!(
                o.q.iter()
                    .chain(&o.rate_rad_s)
                    .chain(&o.tip_disp_m)
                    .chain(&o.velocity_mps)
                    .all(|v| v.is_finite()),
                "non-finite output at {k}"
            );
            if (20_000..20_020).contains(&k) || (24_000..24_040).contains(&k) {
                assert_ne!(
                    o.flags & inertial_flags::COASTED,
                    0,
                    "sample {k} not flagged"
                );
            }
            if k == 28_100 {
                assert_ne!(o.flags & inertial_flags::GAP, 0);
                assert_eq!(o.flags & inertial_flags::RESTARTED, 0);
            }
            if k > 4000
                && ![20_000..20_020, 24_000..24_040, 28_100..28_101]
                    .iter()
                    .any(|r| r.contains(&k))
            {
                assert_eq!(
                    o.flags & (inertial_flags::COASTED | inertial_flags::GAP),
                    0,
                    "{k}"
                );
            }
            err[k] = quat_angle_between(&o.q, q);
        }
        let rms = |v: &[f64]| {
            let f: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
            (f.iter().map(|x| x * x).sum::<f64>() / f.len() as f64).sqrt()
        };
        let clean_rms = rms(&clean_err[4000..]);
        // Coasting 50 ms on the last angular acceleration leaves the integrated rate off by
        // up to max|Ω̈|·t²/2 = 0.03·(2π·8)²·0.05²/2 ≈ 0.094 rad/s (the 8 Hz tremor's Ω̈), which
        // the quaternion KF re-anchors over its ~0.3 s time constant: at most ≈ 0.03 rad of
        // extra attitude error on top of the clean run.
        let worst = err[19_000..30_000]
            .iter()
            .zip(&clean_err[19_000..30_000])
            .filter(|(e, _)| e.is_finite())
            .map(|(e, c)| e - c)
            .fold(0.0f64, f64::max);
        assert!(worst < 0.03, "coasting added {worst} rad");
        // Recovered: two seconds after the last fault it is the clean filter again (within
        // 20 % of its RMS, the filter's own noise being the same samples' noise).
        let (after, clean_after) = (rms(&err[32_000..]), rms(&clean_err[32_000..]));
        assert!(
            (after - clean_after).abs() < 0.2 * clean_after,
            "after {after} vs clean {clean_after}"
        );
        eprintln!(
            "clean RMS {clean_rms} rad, after faults {after} vs {clean_after}, worst extra {worst}"
        );
        // A far too long gap restarts instead of extrapolating.
        let o = e.step(&InertialInput {
            seq: 100_000,
            accel_mps2: Some(w[0].1),
            gyro_rad_s: None,
            mag: Some(w[0].2),
        });
        assert_ne!(o.flags & inertial_flags::RESTARTED, 0);
    }

    #[test]
    fn fused_attitude_does_not_drift_while_integration_does() {
        // 20 s of the synthetic hand. Fused: the TRIAD tilt of one sample is good to
        // ~σ_A/g ≈ 1.6e-3 rad and heading to ~0.1 µT/25 µT ≈ 4e-3 rad, averaged down by the
        // filter; 0.02 rad (1.1°) bounds it with margin. Pure integration of the same rate
        // carries the rate's random walk and the running-mean offset (it loses the sway's
        // slow rate), so it must end far (≥ 10×) off.
        let n = 40_000;
        let w = world(n, 8);
        let mut e = est();
        let mut q_int = QUAT_IDENTITY;
        let (mut fused_last, mut int_last) = (0.0f64, 0.0f64);
        for (k, (q, a, m)) in w.iter().enumerate() {
            let o = e.step(&InertialInput {
                seq: k as u64,
                accel_mps2: Some(*a),
                gyro_rad_s: None,
                mag: Some(*m),
            });
            if k > 0 {
                q_int = propagate(&q_int, &o.raw_rate_rad_s, 1.0 / FS);
            }
            if k >= n - 2000 {
                fused_last = fused_last.max(quat_angle_between(&o.q, q));
                int_last = int_last.max(quat_angle_between(&q_int, q));
            }
        }
        eprintln!("last second: fused max {fused_last} rad, integration max {int_last} rad");
        assert!(fused_last < 0.02, "fused {fused_last}");
        assert!(
            int_last > 10.0 * fused_last,
            "integration {int_last} vs {fused_last}"
        );
    }

    /// White acceleration (the ADXL-203's 22.1 mm/s² per sample) integrated to a velocity and
    /// put through `band` for 200 s: the displacement's RMS measured, and as the band's power
    /// gain predicts it, m.
    fn white_noise_rms(mut band: TremorBand, seed: u64) -> (f64, f64) {
        let sigma = 0.0221;
        let mut rng = Noise::new(seed);
        let (mut v, mut sum2, mut n) = (0.0, 0.0, 0);
        for k in 0..400_000 {
            v += sigma * rng.gauss() / FS;
            let d = band.step(&[v, 0.0, 0.0])[0];
            if k > 20_000 {
                sum2 += d * d;
                n += 1;
            }
        }
        let var = band.displacement_variance(|f| 2.0 * sigma * sigma / FS / (2.0 * PI * f).powi(2));
        ((sum2 / n as f64).sqrt(), var.sqrt())
    }

    /// The band's power gain is the filter it runs: white acceleration integrated to a
    /// velocity and put through the band leaves the RMS the gain predicts.
    #[test]
    fn band_power_gain_predicts_integrated_white_noise() {
        let (measured, predicted) =
            white_noise_rms(TremorBand::of(&InertialConfig::default(), FS).unwrap(), 5);
        // 190 s of a ~10 Hz-wide band: ~4000 degrees of freedom, so the measured RMS is good
        // to ~1 %; 5 % leaves room and still sees a PSD off by √2.
        assert!(
            (measured / predicted - 1.0).abs() < 0.05,
            "measured {measured} predicted {predicted}"
        );
    }

    /// Two passes of the band turn a tremor off its centre by tens of degrees; compensated at
    /// the frequency its extra pass shows, the same band gives the tremor back in phase while
    /// the frequency wanders (as the simulated hand's does: ±1 Hz over seconds).
    #[test]
    fn the_compensated_band_gives_a_wandering_tremor_back_in_phase() {
        let mut plain = TremorBand::new([6.0, 16.0], 2, 0.5, 0.0, FS).unwrap();
        let mut locked = TremorBand::new([6.0, 16.0], 2, 0.5, 0.2, FS).unwrap();
        let amp_m = 20e-6;
        let (mut phase, mut e_plain, mut e_locked, mut n) = (0.0f64, 0.0, 0.0, 0);
        for k in 0..(20.0 * FS) as usize {
            let t = k as f64 / FS;
            let f = 10.0 + 1.2 * (TAU * t / 7.0).sin();
            phase += TAU * f / FS;
            let x = amp_m * phase.sin();
            let v = amp_m * TAU * f * phase.cos();
            let (p, l) = (
                plain.step(&[v, 0.0, 0.0])[0],
                locked.step(&[v, 0.0, 0.0])[0],
            );
            if t > 3.0 {
                e_plain += (p - x).powi(2);
                e_locked += (l - x).powi(2);
                n += 1;
            }
        }
        let rel = |e: f64| (e / n as f64).sqrt() / (amp_m / 2f64.sqrt());
        let (plain, locked) = (rel(e_plain), rel(e_locked));
        // Uncompensated, the two passes turn a tremor 1.2 Hz off the centre by ~40°: an error
        // of 2·sin(20°) ≈ 0.7 of it there, ~0.5 over the wander. Compensated, what is left is
        // the power means' lag behind the frequency: the frequency moves up to 1.1 Hz/s, so
        // ~0.2 s behind it is 0.2 Hz, ~8° of the bands' ~36°/Hz, an error of ~0.13 at the
        // peak and ~0.1 RMS.
        assert!(
            plain > 0.35,
            "the plain band's error {plain:.3} of the tremor"
        );
        assert!(
            locked < 0.15 && locked < plain / 3.0,
            "the compensated band's error {locked:.3} of the tremor (plain {plain:.3})"
        );
    }

    /// The compensated band's power gain (its weights at the band's centre) still predicts
    /// what white noise leaves in it: the noise bound stays the filter's own.
    #[test]
    fn the_compensated_band_power_gain_predicts_integrated_white_noise() {
        let (measured, predicted) =
            white_noise_rms(TremorBand::new([6.0, 16.0], 2, 0.5, 0.2, FS).unwrap(), 6);
        // Noise alone sits, in power, near the band's centre, so the weights do too; 10 %
        // covers their wander and still sees a PSD off by √2.
        assert!(
            (measured / predicted - 1.0).abs() < 0.1,
            "measured {measured} predicted {predicted}"
        );
    }

    #[test]
    fn the_noise_bound_is_what_noise_alone_leaves_at_rest() {
        // A still body with the ADXL-203-class white noise on every channel (N = σ/√fs) and
        // no motion: the tip displacement is noise only, and its RMS is the bound up to what
        // the augmented-state KF does differently from a pure integral (±30 %). A bound off by
        // the PSD's factor 2 (√2) or one integration (×2π·10 Hz) falls outside.
        let sigma = 0.0221;
        let noise = ImuNoise {
            accel_white_mps2_sqrt_hz: sigma / FS.sqrt(),
            ..Default::default()
        };
        let mut e = est();
        let bound = e.noise_bound(&noise);
        let mut rng = Noise::new(11);
        let f0 = [0.0, 0.0, STANDARD_GRAVITY_MPS2];
        let mag = [25.0, 0.0, -43.3];
        let (mut sum2, mut n) = (0.0, 0);
        for k in 0..120_000u64 {
            let ch = std::array::from_fn(|c| f0[ACCEL_AXES[c]] + sigma * rng.gauss());
            let o = e.step(&InertialInput {
                seq: k,
                accel_mps2: Some(ch),
                gyro_rad_s: None,
                mag: Some(mag),
            });
            if k >= 20_000 {
                sum2 += o.tip_disp_m.iter().map(|v| v * v).sum::<f64>();
                n += 1;
            }
        }
        let rms = (sum2 / n as f64).sqrt();
        let ratio = rms / bound.total_m;
        eprintln!("at rest: {rms:e} m vs bound {bound:?}: {ratio}");
        assert!(bound.angular_m > bound.translational_m, "{bound:?}");
        assert!((0.7..1.3).contains(&ratio), "{rms} vs {bound:?}");
        // Linear in the noise, zero without it.
        let twice = e.noise_bound(&ImuNoise {
            accel_white_mps2_sqrt_hz: 2.0 * noise.accel_white_mps2_sqrt_hz,
            ..noise
        });
        assert!((twice.total_m / bound.total_m - 2.0).abs() < 1e-9);
        assert_eq!(e.noise_bound(&ImuNoise::default()).total_m, 0.0);
    }

    #[test]
    fn gyro_source_uses_the_gyro() {
        let cfg = InertialConfig {
            rate_source: RateSource::Gyro,
            ..Default::default()
        };
        let mut e = InertialEstimator::new(&cfg, [0.0; 3], FS, "i").unwrap();
        let w = world(4000, 2);
        let mut o = None;
        for (k, (_, a, m)) in w.iter().enumerate() {
            let (g, _) = rate(k as f64 / FS);
            o = Some(e.step(&InertialInput {
                seq: k as u64,
                accel_mps2: Some(*a),
                gyro_rad_s: Some(g),
                mag: Some(*m),
            }));
        }
        let o = o.unwrap();
        let (g, _) = rate(3999.0 / FS);
        assert_eq!(o.raw_rate_rad_s, g);
        let cfg = InertialConfig {
            displacement_leak_s: -1.0,
            ..Default::default()
        };
        let err = InertialEstimator::new(&cfg, [0.0; 3], FS, "estimation.inertial").unwrap_err();
        assert!(err
            .to_string()
            .starts_with("estimation.inertial.displacement_leak_s"));
        let cfg = InertialConfig {
            displacement_band_passes: 0,
            ..Default::default()
        };
        let err = InertialEstimator::new(&cfg, [0.0; 3], FS, "estimation.inertial").unwrap_err();
        assert!(err
            .to_string()
            .starts_with("estimation.inertial.displacement_band_passes"));
    }
}
