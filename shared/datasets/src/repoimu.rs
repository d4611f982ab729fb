//! The RepoIMU trial shipped with Python `ahrs` (`../shared/data/imu-repoimu-vicon/repoIMU.csv`,
//! Szczęsna et al. 2016): MEMS IMU at 100 Hz with Vicon orientation ground truth.
//!
//! `;`-separated, two header rows (group names, then axis names), 14 columns: time s, Vicon
//! quaternion w x y z, accelerometer m/s² x y z, gyro rad/s x y z, magnetometer (normalised)
//! x y z. The IMU and Vicon frames may differ by a constant rotation.

use crate::mpu6050::open_maybe_gz;
use crate::DataError;
use std::path::Path;

/// One row of the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RepoImuSample {
    pub t_s: f64,
    /// Vicon orientation `[w, x, y, z]` (ground truth, Vicon's own world and body frames).
    pub vicon_quat: [f64; 4],
    /// Specific force, IMU frame, m/s² (+g up at rest).
    pub accel_mps2: [f64; 3],
    pub gyro_rad_s: [f64; 3],
    /// Magnetic field, IMU frame, normalised to ~1.
    pub mag: [f64; 3],
}

/// Reads the file; fields that are empty come back NaN (for the filter to flag), text that is
/// not a number or a row without 14 fields is an error naming the line.
pub fn read_repoimu(path: &Path) -> Result<Vec<RepoImuSample>, DataError> {
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(b';')
        .has_headers(false)
        .flexible(true)
        .from_reader(open_maybe_gz(path)?);
    let fmt = |line: usize, reason: String| DataError::Format {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut out = Vec::new();
    for (i, rec) in rdr.records().enumerate() {
        let line = i + 1;
        let rec = rec.map_err(|e| fmt(line, e.to_string()))?;
        if line == 1 {
            if !rec.get(0).is_some_and(|h| h.starts_with("Time")) {
                return Err(fmt(
                    line,
                    "not a RepoIMU file: first header is not 'Time (s)'".into(),
                ));
            }
            continue;
        }
        if line == 2 || rec.iter().all(|f| f.trim().is_empty()) {
            continue; // axis names; blank line
        }
        let mut v = [0.0f64; 14];
        if rec.len() < 14 {
            return Err(fmt(line, format!("{} fields, expected 14", rec.len())));
        }
        for (j, slot) in v.iter_mut().enumerate() {
            let f = rec.get(j).unwrap_or("").trim();
            *slot = if f.is_empty() {
                f64::NAN
            } else {
                f.parse()
                    .map_err(|_| fmt(line, format!("field {}: {f:?} is not a number", j + 1)))?
            };
        }
        out.push(RepoImuSample {
            t_s: v[0],
            vicon_quat: [v[1], v[2], v[3], v[4]],
            accel_mps2: [v[5], v[6], v[7]],
            gyro_rad_s: [v[8], v[9], v[10]],
            mag: [v[11], v[12], v[13]],
        });
    }
    if out.is_empty() {
        return Err(fmt(1, "no data rows".into()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("steadytip-repoimu-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    const HEAD: &str = "Time (s);Vicon Orientation;;;;IMU Acceleration;;;IMU Gyroscope;;;IMU Magnetometer;;;\n;W;X;Y;Z;X;Y;Z;X;Y;Z;X;Y;Z;\n";

    #[test]
    fn columns_land_in_their_fields() {
        let p = tmp(
            "a.csv",
            &format!("{HEAD}0.08;1;0;0;0;-0.07;0.21;9.79;0.002;-0.006;;-0.33;0.19;-0.88\n"),
        );
        let r = read_repoimu(&p).unwrap();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].t_s, 0.08);
        assert_eq!(r[0].vicon_quat, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(r[0].accel_mps2, [-0.07, 0.21, 9.79]);
        assert_eq!(r[0].gyro_rad_s[..2], [0.002, -0.006]);
        assert!(r[0].gyro_rad_s[2].is_nan(), "empty field = missing");
        assert_eq!(r[0].mag, [-0.33, 0.19, -0.88]);
    }

    #[test]
    fn bad_files_name_the_line() {
        let e = read_repoimu(&tmp("b.csv", &format!("{HEAD}0.08;1;0\n")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("expected 14"), "{e}");
        let e = read_repoimu(&tmp("c.csv", "t_s,a\n1,2\n"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a RepoIMU file"), "{e}");
        let e = read_repoimu(&tmp("d.csv", HEAD)).unwrap_err().to_string();
        assert!(e.contains("no data rows"), "{e}");
    }
}
