//! Sensing stage: hardware voltages → calibrated SI measurements with validity.

use crate::calibration::Calibration;
use crate::error::{finite, non_zero, path, positive, ModelError};
use serde::{Deserialize, Serialize};
use steadytip_contract::{
    flags, CalibratedSample, RawSample, VALID_GYRO, VALID_MAG, VALID_TRACKER,
};

/// Linear calibration of the IMU channels and the limits that mark a reading as bad.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensingConfig {
    /// Zero-g output of each accelerometer axis, V (order of `RawSample::accel_v`).
    pub accel_bias_v: [f64; 6],
    /// Sensitivity of each accelerometer axis, V/g (sign allowed: an axis may be mounted
    /// reversed).
    pub accel_scale_v_per_g: [f64; 6],
    /// Standard gravity used to turn g into m/s².
    pub gravity_mps2: f64,
    /// `[low, high]` output rails, V: a reading at or beyond a rail is clipped by the sensor
    /// and tells nothing about the true acceleration.
    pub accel_rail_v: [f64; 2],
    /// Zero-field output of each magnetometer axis, V.
    pub mag_bias_v: [f64; 3],
    /// Magnetometer sensitivity, V/µT.
    pub mag_scale_v_per_ut: [f64; 3],
    /// Temperature sensor output at 0 °C, V.
    pub temp_offset_v: f64,
    /// Temperature sensor sensitivity, V/°C.
    pub temp_scale_v_per_c: f64,
    /// A calibrated |specific force| above this on a channel is out of range (not a real
    /// reading of the instrument), m/s²: flagged, the last good value held.
    pub accel_range_mps2: f64,
    /// Measuring range of the gyroscope (instruments that have one), rad/s: a reading at or
    /// beyond it is clipped by the sensor, so it is flagged and the last good value held.
    pub gyro_range_rad_s: f64,
    /// Calibration file made by `steadytip calibrate` (format: [`crate::calibration`]). When
    /// set, its accelerometer model (linear or phenomenological, with temperature
    /// compensation if it has it) and magnetometer hard/soft-iron correction replace
    /// `accel_bias_v`, `accel_scale_v_per_g` and `gravity_mps2`; the magnetometer is first
    /// converted with `mag_bias_v`/`mag_scale_v_per_ut`. Read once when the stage is built
    /// (relative paths from the process's working directory).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration_file: Option<String>,
}

impl Default for SensingConfig {
    fn default() -> Self {
        Self {
            accel_bias_v: [2.5; 6],
            accel_scale_v_per_g: [1.0; 6],
            gravity_mps2: 9.80665,
            accel_rail_v: [0.05, 4.95],
            mag_bias_v: [2.5; 3],
            mag_scale_v_per_ut: [0.01; 3],
            temp_offset_v: 0.5,
            temp_scale_v_per_c: 0.01,
            accel_range_mps2: 50.0,
            // The simulated gyroscope's ±300 °/s.
            gyro_range_rad_s: 300f64.to_radians(),
            calibration_file: None,
        }
    }
}

impl SensingConfig {
    pub fn validate(&self) -> Result<(), ModelError> {
        self.validate_in("sensing")
    }

    /// Validates with field names under `section`.
    pub fn validate_in(&self, s: &str) -> Result<(), ModelError> {
        for (i, v) in self.accel_bias_v.iter().enumerate() {
            finite(&path(s, &format!("accel_bias_v[{i}]")), *v)?;
        }
        for (i, v) in self.accel_scale_v_per_g.iter().enumerate() {
            non_zero(&path(s, &format!("accel_scale_v_per_g[{i}]")), *v)?;
        }
        positive(&path(s, "gravity_mps2"), self.gravity_mps2)?;
        let [lo, hi] = self.accel_rail_v;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(ModelError::invalid(
                path(s, "accel_rail_v"),
                format!("must be finite with low < high (got [{lo}, {hi}])"),
            ));
        }
        for (i, v) in self.mag_bias_v.iter().enumerate() {
            finite(&path(s, &format!("mag_bias_v[{i}]")), *v)?;
        }
        for (i, v) in self.mag_scale_v_per_ut.iter().enumerate() {
            non_zero(&path(s, &format!("mag_scale_v_per_ut[{i}]")), *v)?;
        }
        finite(&path(s, "temp_offset_v"), self.temp_offset_v)?;
        non_zero(&path(s, "temp_scale_v_per_c"), self.temp_scale_v_per_c)?;
        positive(&path(s, "accel_range_mps2"), self.accel_range_mps2)?;
        positive(&path(s, "gyro_range_rad_s"), self.gyro_range_rad_s)?;
        Ok(())
    }
}

/// Calibrates each sample and holds the last good value of anything that is missing, so
/// downstream always receives finite numbers and learns from the flags and `valid_mask` which
/// of them are fresh.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensing {
    cfg: SensingConfig,
    cal: Option<Calibration>,
    last: CalibratedSample,
}

impl Sensing {
    /// With the nominal numbers of `cfg`. Refuses a config naming a `calibration_file`: the
    /// shell must load it ([`crate::files::calibration`]) and call [`Self::with_calibration`].
    pub fn new(cfg: &SensingConfig) -> Result<Self, ModelError> {
        if let Some(f) = &cfg.calibration_file {
            return Err(ModelError::invalid(
                "sensing.calibration_file",
                format!("{f}: the file must be loaded by the caller (Sensing::with_calibration)"),
            ));
        }
        Self::with_calibration(cfg, None)
    }

    /// With the parsed `calibration_file` (`None`: the nominal numbers of `cfg`); the file name
    /// itself is not used.
    pub fn with_calibration(
        cfg: &SensingConfig,
        cal: Option<Calibration>,
    ) -> Result<Self, ModelError> {
        let cfg = SensingConfig {
            calibration_file: None,
            ..cfg.clone()
        };
        cfg.validate()?;
        if let Some(c) = &cal {
            c.validate()?;
        }
        let last = CalibratedSample {
            // Identity, not the all-zero default: held values must be a valid pose.
            handle_quat: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        Ok(Self { cfg, cal, last })
    }

    /// The calibration in use (`None`: nominal numbers).
    pub fn calibration(&self) -> Option<&Calibration> {
        self.cal.as_ref()
    }

    pub fn step(&mut self, raw: &RawSample) -> CalibratedSample {
        let c = &self.cfg;
        let mut out = self.last;
        out.header = raw.header;
        out.valid_mask = 0;
        let mut flag_bits = 0;

        // Temperature first: the calibration's temperature compensation needs it.
        let temp = (raw.temp_v - c.temp_offset_v) / c.temp_scale_v_per_c;
        let temp_ok = temp.is_finite() && (-60.0..=150.0).contains(&temp);
        if temp_ok {
            out.temp_c = temp;
        } else {
            flag_bits |= flags::INVALID_INPUT;
        }

        let [lo, hi] = c.accel_rail_v;
        let mut ok = [false; 6];
        for i in 0..6 {
            let v = raw.accel_v[i];
            if !v.is_finite() {
                flag_bits |= flags::INVALID_INPUT;
            } else if v <= lo || v >= hi {
                flag_bits |= flags::INVALID_INPUT | flags::ACCEL_SATURATED;
            } else {
                ok[i] = true;
            }
        }
        let accel: [Option<f64>; 6] = match &self.cal {
            Some(cal) => cal.accel_mps2(&raw.accel_v, &ok, Some(out.temp_c)),
            None => std::array::from_fn(|i| {
                ok[i].then(|| {
                    (raw.accel_v[i] - c.accel_bias_v[i]) / c.accel_scale_v_per_g[i] * c.gravity_mps2
                })
            }),
        };
        for i in 0..6 {
            match accel[i] {
                Some(a) if a.is_finite() && a.abs() <= c.accel_range_mps2 => {
                    out.accel_mps2[i] = a;
                    out.valid_mask |= 1 << i;
                }
                // Saturated or non-finite inputs were flagged above; what is left is an
                // out-of-range result or an unusable cross-axis input.
                _ => flag_bits |= flags::INVALID_INPUT,
            }
        }

        let mut mag = [0, 1, 2].map(|i| (raw.mag_v[i] - c.mag_bias_v[i]) / c.mag_scale_v_per_ut[i]);
        if let Some(cal) = &self.cal {
            mag = cal.mag_ut(mag);
        }
        if mag.iter().all(|m| m.is_finite()) {
            out.mag_ut = mag;
            out.valid_mask |= VALID_MAG;
        } else {
            flag_bits |= flags::INVALID_INPUT;
        }

        // An instrument without a gyroscope leaves the field at its last good value (zero)
        // and the bit clear, with no flag: nothing is wrong.
        if raw.gyro_valid != 0 {
            let w = raw.gyro_rad_s;
            if w.iter()
                .all(|v| v.is_finite() && v.abs() < c.gyro_range_rad_s)
            {
                out.gyro_rad_s = w;
                out.valid_mask |= VALID_GYRO;
            } else {
                flag_bits |= flags::INVALID_INPUT;
            }
        }

        match tracker_pose(raw) {
            Some((tip, handle, quat)) => {
                out.tip_pos_m = tip;
                out.handle_pos_m = handle;
                out.handle_quat = quat;
                out.valid_mask |= VALID_TRACKER;
            }
            None => {
                flag_bits |= flags::TRACKER_LOST;
                // The tracker said it saw the markers but the numbers are unusable: that is
                // bad input, not merely an occlusion.
                if raw.tracker_valid != 0 {
                    flag_bits |= flags::INVALID_INPUT;
                }
            }
        }

        out.header.flags |= flag_bits;
        self.last = out;
        out
    }
}

/// The tracker pose with a normalised quaternion, or `None` when it must not be used.
fn tracker_pose(raw: &RawSample) -> Option<([f64; 3], [f64; 3], [f64; 4])> {
    if raw.tracker_valid == 0 {
        return None;
    }
    let all_finite = raw
        .tracker_tip_pos_m
        .iter()
        .chain(&raw.tracker_handle_pos_m)
        .chain(&raw.tracker_handle_quat)
        .all(|v| v.is_finite());
    if !all_finite {
        return None;
    }
    let q = raw.tracker_handle_quat;
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    // A norm far from 1 means a corrupt quaternion, not a rounding error: refuse it rather
    // than normalise garbage into a plausible-looking pose.
    if !(0.5..=2.0).contains(&n) {
        return None;
    }
    Some((
        raw.tracker_tip_pos_m,
        raw.tracker_handle_pos_m,
        q.map(|v| v / n),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use steadytip_contract::{Header, VALID_ALL, VALID_GYRO};

    fn good_raw(seq: u64) -> RawSample {
        RawSample {
            header: Header {
                seq,
                t_sample_ns: seq * 500_000,
                t_pub_ns: [seq, 0, 0, 0, 0],
                flags: flags::LATE,
                pub_count: 0,
            },
            accel_v: [2.5, 3.5, 2.0, 2.5, 2.6, 2.4],
            mag_v: [2.8, 2.2, 2.5],
            temp_v: 0.75,
            tracker_tip_pos_m: [0.01, 0.02, 0.2],
            tracker_handle_pos_m: [0.01, 0.02, 0.02],
            tracker_handle_quat: [2.0, 0.0, 0.0, 0.0],
            tracker_valid: 1,
            gyro_valid: 0,
            gyro_rad_s: [0.0; 3],
        }
    }

    #[test]
    fn calibrates_a_good_sample() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        let raw = good_raw(3);
        let c = s.step(&raw);
        assert_eq!(c.header, raw.header);
        assert_eq!(c.valid_mask, VALID_ALL);
        let g = 9.80665;
        let want = [0.0, g, -0.5 * g, 0.0, 0.1 * g, -0.1 * g];
        for i in 0..6 {
            assert!(
                (c.accel_mps2[i] - want[i]).abs() < 1e-12,
                "{i}: {}",
                c.accel_mps2[i]
            );
        }
        assert!((c.mag_ut[0] - 30.0).abs() < 1e-9 && (c.mag_ut[1] + 30.0).abs() < 1e-9);
        assert!((c.temp_c - 25.0).abs() < 1e-9);
        assert_eq!(c.handle_quat, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(c.tip_pos_m, raw.tracker_tip_pos_m);
        assert_eq!(c.handle_pos_m, raw.tracker_handle_pos_m);
    }

    #[test]
    fn accel_outside_rails_is_saturated_and_held() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        let first = s.step(&good_raw(0));
        let mut raw = good_raw(1);
        raw.accel_v[1] = 4.99;
        raw.accel_v[4] = 0.0;
        let c = s.step(&raw);
        assert_eq!(c.valid_mask, VALID_ALL & !(1 << 1) & !(1 << 4));
        assert_eq!(c.accel_mps2[1], first.accel_mps2[1]);
        assert_eq!(c.accel_mps2[4], first.accel_mps2[4]);
        assert_ne!(c.header.flags & flags::ACCEL_SATURATED, 0);
        assert_ne!(c.header.flags & flags::INVALID_INPUT, 0);
        assert_ne!(c.header.flags & flags::LATE, 0, "upstream flags kept");
    }

    #[test]
    fn non_finite_accel_is_invalid_not_saturated() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        let first = s.step(&good_raw(0));
        let mut raw = good_raw(1);
        raw.accel_v[0] = f64::NAN;
        raw.mag_v[2] = f64::INFINITY;
        raw.temp_v = f64::NAN;
        let c = s.step(&raw);
        assert_eq!(c.valid_mask & 1, 0);
        assert_eq!(c.valid_mask & VALID_MAG, 0);
        assert_eq!(c.accel_mps2[0], first.accel_mps2[0]);
        assert_eq!(c.mag_ut, first.mag_ut);
        assert_eq!(c.temp_c, first.temp_c);
        assert_ne!(c.header.flags & flags::INVALID_INPUT, 0);
        assert_eq!(c.header.flags & flags::ACCEL_SATURATED, 0);
    }

    #[test]
    fn gyro_is_passed_when_present_and_held_when_clipped_or_non_finite() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        // No gyroscope: bit clear, no flag, the field zero.
        let c = s.step(&good_raw(0));
        assert_eq!(c.valid_mask & VALID_GYRO, 0);
        assert_eq!(c.header.flags & flags::INVALID_INPUT, 0);
        assert_eq!(c.gyro_rad_s, [0.0; 3]);
        let mut raw = good_raw(1);
        raw.gyro_valid = 1;
        raw.gyro_rad_s = [0.1, -0.2, 0.3];
        let c = s.step(&raw);
        assert_eq!(c.valid_mask, VALID_ALL | VALID_GYRO);
        assert_eq!(c.gyro_rad_s, raw.gyro_rad_s);
        for bad in [f64::NAN, 300f64.to_radians(), -1e9] {
            let mut r = good_raw(2);
            r.gyro_valid = 1;
            r.gyro_rad_s = [0.5, bad, 0.0];
            let c = s.step(&r);
            assert_eq!(c.valid_mask & VALID_GYRO, 0, "{bad}");
            assert_ne!(c.header.flags & flags::INVALID_INPUT, 0, "{bad}");
            assert_eq!(
                c.gyro_rad_s, raw.gyro_rad_s,
                "{bad}: the last good value is held"
            );
        }
    }

    #[test]
    fn tracker_loss_holds_last_pose() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        let first = s.step(&good_raw(0));
        let check = |c: &CalibratedSample, invalid: bool| {
            assert_eq!(c.valid_mask & VALID_TRACKER, 0);
            assert_ne!(c.header.flags & flags::TRACKER_LOST, 0);
            assert_eq!(c.header.flags & flags::INVALID_INPUT != 0, invalid);
            assert_eq!(c.tip_pos_m, first.tip_pos_m);
            assert_eq!(c.handle_pos_m, first.handle_pos_m);
            assert_eq!(c.handle_quat, first.handle_quat);
        };
        let mut raw = good_raw(1);
        raw.tracker_valid = 0;
        raw.tracker_tip_pos_m = [9.0; 3];
        check(&s.step(&raw), false);
        let mut raw = good_raw(2);
        raw.tracker_handle_pos_m[1] = f64::NAN;
        check(&s.step(&raw), true);
        let mut raw = good_raw(3);
        raw.tracker_handle_quat = [0.3, 0.0, 0.0, 0.0];
        check(&s.step(&raw), true);
        let mut raw = good_raw(4);
        raw.tracker_handle_quat = [0.0, 2.1, 0.0, 0.0];
        check(&s.step(&raw), true);
        // Recovery.
        let c = s.step(&good_raw(5));
        assert_ne!(c.valid_mask & VALID_TRACKER, 0);
        assert_eq!(c.header.flags & flags::TRACKER_LOST, 0);
    }

    #[test]
    fn holds_before_any_good_value_are_finite_identity() {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        let mut raw = good_raw(0);
        raw.tracker_valid = 0;
        raw.accel_v = [f64::NAN; 6];
        let c = s.step(&raw);
        assert_eq!(c.handle_quat, [1.0, 0.0, 0.0, 0.0]);
        assert!(c.accel_mps2.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn config_is_checked_and_round_trips() {
        let cfg = SensingConfig {
            accel_scale_v_per_g: [1.0, 1.0, 1.0, 0.0, 1.0, 1.0],
            ..Default::default()
        };
        let e = Sensing::new(&cfg).unwrap_err().to_string();
        assert!(e.starts_with("sensing.accel_scale_v_per_g[3]:"), "{e}");
        let cfg = SensingConfig {
            accel_rail_v: [4.0, 1.0],
            ..Default::default()
        };
        assert!(cfg.validate().is_err());
        let cfg = SensingConfig::default();
        let back: SensingConfig = toml::from_str(&toml::to_string(&cfg).unwrap()).unwrap();
        assert_eq!(back, cfg);
        let partial: SensingConfig = toml::from_str("gravity_mps2 = 9.81").unwrap();
        assert_eq!(partial.gravity_mps2, 9.81);
        assert!(toml::from_str::<SensingConfig>("gravity = 9.81").is_err());
    }
}
