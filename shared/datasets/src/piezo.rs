//! The PICMA P-885.91 piezo-stack records in `../shared/data/piezo-picma-p885/`
//! (Aye & Ang, ICSTSD 2018; MIT licence, see the folder's LICENSE).
//!
//! Both files are tab-separated numbers without a header, sampled at 200 Hz (the upstream
//! scripts: `Fs = 200`, a 1 Hz sine is 200 samples per cycle, which the data confirm).
//! - `Model_Vi_Do.dat`, 7 columns: column 1 the drive voltage (V, 0…3.6 V), column 5 the
//!   capacitive-sensor displacement (µm, with an arbitrary offset).
//! - `Test_Vi_Do_Di.dat`, 11 columns: column 1 the drive sent, column 5 the measured
//!   displacement, column 9 the desired displacement (µm, zero-mean). The sensor reads the
//!   drive of sample k at sample k + 1 in this file (upstream `PhaseLag = 1`). Runs without
//!   compensation drive a fixed linear map of the desired trajectory; runs with the authors'
//!   inverse do not ([`PiezoRecord::segments`] tells them apart).
//!
//! Other columns are unused channels and ignored.

use crate::DataError;
use std::path::{Path, PathBuf};

/// Sample rate of both files.
pub const SAMPLE_RATE_HZ: f64 = 200.0;

/// One record.
#[derive(Debug, Clone, PartialEq)]
pub struct PiezoRecord {
    pub path: PathBuf,
    pub sample_rate_hz: f64,
    pub drive_v: Vec<f64>,
    pub disp_um: Vec<f64>,
    /// Desired displacement (µm), only in the 11-column test file.
    pub desired_um: Option<Vec<f64>>,
}

/// How a stretch of a test record was driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    /// The drive is a fixed linear map of the desired displacement: no compensation.
    Linear,
    /// A trajectory is tracked with some other (the authors' inverse-hysteresis) drive.
    Compensated,
    /// Nothing is tracked (the desired displacement is 0 throughout).
    Idle,
}

impl PiezoRecord {
    /// The least-squares linear map `drive ≈ a + b · desired` over the samples that track
    /// something, if the record has a desired column and it moves.
    pub fn linear_map(&self) -> Option<(f64, f64)> {
        let d = self.desired_um.as_ref()?;
        let pts: Vec<(f64, f64)> = d
            .iter()
            .zip(&self.drive_v)
            .filter(|(d, _)| d.abs() > 1e-9)
            .map(|(d, v)| (*d, *v))
            .collect();
        // Upstream always drives the first tracking cycle uncompensated, and that drive is
        // exactly linear in the desired displacement: fit the map there.
        let head: Vec<(f64, f64)> = pts.iter().take(150).cloned().collect();
        if head.len() < 10 {
            return None;
        }
        let n = head.len() as f64;
        let (sx, sy) = head
            .iter()
            .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
        let (mx, my) = (sx / n, sy / n);
        let (sxx, sxy) = head.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
            (a + (x - mx).powi(2), b + (x - mx) * (y - my))
        });
        if sxx <= 0.0 {
            return None;
        }
        let b = sxy / sxx;
        Some((my - b * mx, b))
    }

    /// Splits a test record into runs of whole windows of `window` samples, each labelled.
    /// A window is `Linear` when every sample's drive is within 1 mV of the linear map.
    pub fn segments(&self, window: usize) -> Vec<(std::ops::Range<usize>, Drive)> {
        let (Some(d), Some((a, b))) = (self.desired_um.as_ref(), self.linear_map()) else {
            return vec![];
        };
        let window = window.max(1);
        let mut out: Vec<(std::ops::Range<usize>, Drive)> = vec![];
        let mut k = 0;
        while k + window <= d.len() {
            let r = k..k + window;
            let idle = d[r.clone()].iter().all(|v| v.abs() < 1e-9);
            let linear = r
                .clone()
                .all(|i| (self.drive_v[i] - (a + b * d[i])).abs() < 1e-3);
            let label = if idle {
                Drive::Idle
            } else if linear {
                Drive::Linear
            } else {
                Drive::Compensated
            };
            match out.last_mut() {
                Some((last, l)) if *l == label && last.end == r.start => last.end = r.end,
                _ => out.push((r, label)),
            }
            k += window;
        }
        out
    }
}

/// Reads either file; the column count (7 or 11) says which.
pub fn read(path: &Path) -> Result<PiezoRecord, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

/// Parses the text of either file; `path` only names the file in errors.
pub fn parse(text: &str, path: &Path) -> Result<PiezoRecord, DataError> {
    let bad = |line: usize, reason: String| DataError::Format {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut cols = None;
    let (mut drive_v, mut disp_um, mut desired) = (vec![], vec![], vec![]);
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let mut vals = Vec::with_capacity(11);
        for f in line.split_whitespace() {
            let v: f64 = f
                .parse()
                .map_err(|_| bad(line_no, format!("not a number: {f:?}")))?;
            if !v.is_finite() {
                return Err(bad(line_no, format!("non-finite value {f:?}")));
            }
            vals.push(v);
        }
        let n = *cols.get_or_insert(vals.len());
        if n != 7 && n != 11 {
            return Err(bad(
                line_no,
                format!("expected 7 (Model_Vi_Do) or 11 (Test_Vi_Do_Di) columns, got {n}"),
            ));
        }
        if vals.len() != n {
            return Err(bad(
                line_no,
                format!("{} columns where the file has {n}", vals.len()),
            ));
        }
        drive_v.push(vals[0]);
        disp_um.push(vals[4]);
        if n == 11 {
            desired.push(vals[8]);
        }
    }
    if drive_v.is_empty() {
        return Err(bad(0, "no data rows".into()));
    }
    Ok(PiezoRecord {
        path: path.to_path_buf(),
        sample_rate_hz: SAMPLE_RATE_HZ,
        drive_v,
        disp_um,
        desired_um: (cols == Some(11)).then_some(desired),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The read-only data folder beside the project root (an ancestor of this crate in a
    /// worktree or a CI clone alike).
    fn data_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .ancestors()
            .map(|a| a.join("shared/data/piezo-picma-p885"))
            .find(|p| p.is_dir())
            .expect("../shared/data/piezo-picma-p885 beside the project root")
    }

    #[test]
    fn reads_the_real_files() {
        let m = read(&data_dir().join("Model_Vi_Do.dat")).unwrap();
        assert_eq!(m.drive_v.len(), 8027);
        assert!(m.desired_um.is_none());
        let lo = m.drive_v.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = m.drive_v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        assert!(
            (lo - 0.0).abs() < 1e-3 && (hi - 3.6).abs() < 1e-3,
            "{lo} {hi}"
        );
        let t = read(&data_dir().join("Test_Vi_Do_Di.dat")).unwrap();
        assert_eq!(t.desired_um.as_ref().unwrap().len(), 14155);
        let (a, b) = t.linear_map().unwrap();
        // 0…3.6 V around 1.83 V for ±20 µm: 0.0797 V/µm.
        assert!(
            (a - 1.83).abs() < 1e-3 && (b - 0.0797).abs() < 1e-3,
            "{a} {b}"
        );
        let seg = t.segments(200);
        assert!(seg.iter().any(|(_, d)| *d == Drive::Linear));
        assert!(seg.iter().any(|(_, d)| *d == Drive::Compensated));
    }

    #[test]
    fn bad_rows_are_named() {
        let p = Path::new("x.dat");
        let row7 = "1\t2\t3\t4\t5\t6\t7\n";
        let e = parse(&format!("{row7}1\t2\t3\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("3 columns"), "{e}");
        let e = parse(&format!("{row7}1\tx\t3\t4\t5\t6\t7\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("not a number"), "{e}");
        let e = parse("1\tNaN\t3\t4\t5\t6\t7\n", p).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("non-finite"), "{e}");
        assert!(parse("", p).is_err());
        assert!(parse("1 2 3\n", p).is_err());
        let e = read(Path::new("/nonexistent/x.dat"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/x.dat"), "{e}");
    }
}
