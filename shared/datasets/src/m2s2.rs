//! Reader for the M2S2 tremor recordings (`../shared/data/tremor-m2s2/*.csv`) and any CSV of the
//! same layout: no header, one row per sample, `index, x_mm, y_mm, z_mm, force` (the force
//! column may be absent). 250 Hz tool-tip position in mm recorded on NTU's M2S2 optical system.
//!
//! Every file of the shared set ends with a tracking artefact — one jump of several mm and a
//! frozen tail (data README) — so [`Recording::trimmed`] cuts each at the first sample-to-sample
//! step larger than [`TRIM_STEP_MM`] on any axis.

use crate::DataError;
use std::path::{Path, PathBuf};

/// Sample rate of the M2S2 recordings.
pub const RATE_HZ: f64 = 250.0;
/// A real tool tip does not move 1 mm in 4 ms (250 mm/s); a step that large is the tracker
/// losing its target.
pub const TRIM_STEP_MM: f64 = 1.0;

/// One recording: tip position per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub path: PathBuf,
    /// Tool-tip position x, y, z, mm.
    pub pos_mm: Vec<[f64; 3]>,
    /// Grip force column (raw units of the recording), NaN when the file has none.
    pub force: Vec<f64>,
}

impl Recording {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.pos_mm.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos_mm.is_empty()
    }

    /// Index of the first sample reached by a step larger than `max_step_mm` on any axis, or
    /// the length when there is none: the samples before it are the usable part.
    pub fn first_jump(&self, max_step_mm: f64) -> usize {
        self.pos_mm
            .windows(2)
            .position(|w| (0..3).any(|i| (w[1][i] - w[0][i]).abs() > max_step_mm))
            .map_or(self.pos_mm.len(), |i| i + 1)
    }

    /// The recording cut at its first jump larger than [`TRIM_STEP_MM`].
    pub fn trimmed(mut self) -> Recording {
        let n = self.first_jump(TRIM_STEP_MM);
        self.pos_mm.truncate(n);
        self.force.truncate(n);
        self
    }

    /// One axis in µm, the unit the tremor figures are given in.
    pub fn axis_um(&self, axis: usize) -> Vec<f64> {
        self.pos_mm.iter().map(|p| p[axis] * 1e3).collect()
    }
}

/// Reads one file. Errors name the file and the line of the first bad row: a wrong number of
/// columns, a value that is not a finite number. Blank lines are skipped.
pub fn read(path: &Path) -> Result<Recording, DataError> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &text)
}

/// Parses the text of a file (`path` only names it in errors).
pub fn parse(path: &Path, text: &str) -> Result<Recording, DataError> {
    let bad = |line: usize, reason: String| DataError::Format {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut pos_mm = Vec::new();
    let mut force = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let row = raw.trim();
        if row.is_empty() {
            continue;
        }
        let cols: Vec<&str> = row.split(',').map(str::trim).collect();
        if !(4..=5).contains(&cols.len()) {
            return Err(bad(
                line,
                format!(
                    "expected 4 or 5 comma-separated columns (index, x_mm, y_mm, z_mm[, force]), got {}",
                    cols.len()
                ),
            ));
        }
        let mut v = [f64::NAN; 5];
        for (j, c) in cols.iter().enumerate() {
            v[j] = c
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() || j == 4)
                .ok_or_else(|| {
                    bad(
                        line,
                        format!("column {}: not a finite number: {c:?}", j + 1),
                    )
                })?;
        }
        pos_mm.push([v[1], v[2], v[3]]);
        force.push(v[4]);
    }
    if pos_mm.is_empty() {
        return Err(bad(0, "no samples".into()));
    }
    Ok(Recording {
        path: path.to_path_buf(),
        pos_mm,
        force,
    })
}

/// Where the shared M2S2 recordings are (see [`crate::find_data_dir`]).
pub fn find_shared_dir(start: &Path) -> Option<PathBuf> {
    crate::find_data_dir(start, "tremor-m2s2")
}

/// The `.csv` files of a folder, sorted by name (so every run lists them in the same order).
pub fn csv_files(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let io = |source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut files = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io)? {
        let p = e.map_err(io)?.path();
        if p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("csv")) {
            files.push(p);
        }
    }
    files.sort();
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("t.csv")
    }

    #[test]
    fn parses_rows_and_trims_at_the_jump() {
        let text = "0,1.0,2.0,3.0,10\n1,1.001,2.0,3.0,10\n\n2,1.002,2.0,3.0,10\n3,6.0,2.0,3.0,10\n4,6.0,2.0,3.0,10\n";
        let r = parse(p(), text).unwrap();
        assert_eq!(r.len(), 5);
        assert_eq!(r.first_jump(TRIM_STEP_MM), 3);
        let t = r.trimmed();
        assert_eq!(t.len(), 3);
        for (got, want) in t.axis_um(0).iter().zip([1000.0, 1001.0, 1002.0]) {
            // mm → µm is one multiplication: exact to the last bit of the mm value.
            assert!((got - want).abs() < 1e-9, "{got}");
        }
        let no_force = parse(p(), "0,1,2,3\n").unwrap();
        assert!(no_force.force[0].is_nan());
        assert_eq!(no_force.clone().trimmed().len(), 1);
    }

    #[test]
    fn bad_rows_name_the_line() {
        let e = parse(p(), "0,1,2,3,4\n1,1,x,3,4\n")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "t.csv: line 2: column 3: not a finite number: \"x\"");
        let e = parse(p(), "0,1,2\n").unwrap_err().to_string();
        assert!(e.starts_with("t.csv: line 1: expected 4 or 5"), "{e}");
        let e = parse(p(), "0,1,NaN,3\n").unwrap_err().to_string();
        assert!(e.contains("line 1: column 3"), "{e}");
        assert!(parse(p(), "\n\n")
            .unwrap_err()
            .to_string()
            .contains("no samples"));
        let e = read(Path::new("/nonexistent/x.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/nonexistent/x.csv: "), "{e}");
    }
}
