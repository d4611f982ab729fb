//! Any delimited numeric table: the reader behind every tool that takes "a file and the names
//! or numbers of its columns" (`identify`, `fit-hysteresis --input/--output`).
//!
//! - The delimiter is the first of `,` `\t` `;` found in the first data line; without one,
//!   runs of spaces separate the fields.
//! - The first line is a header when any of its fields is not a number (an empty first field,
//!   as a spreadsheet writes above an index column, does not make it data); without a header
//!   the columns are `c1`, `c2`, ….
//! - Blank lines and lines starting with `#` are skipped; gzip is read transparently; an empty
//!   field or `nan` is NaN; a row with another number of fields is an error naming its line.
//! - A column is named by its header name, by its 1-based number (`5`) or as `c5`.

use crate::mpu6050::open_maybe_gz;
use crate::DataError;
use std::io::Read;
use std::path::{Path, PathBuf};

/// A numeric table read from a delimited text file.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub path: PathBuf,
    /// Header names, or `c1`, `c2`, … when the file has no header row.
    pub names: Vec<String>,
    /// `columns[j][i]` = row i of column j.
    pub columns: Vec<Vec<f64>>,
    /// Whether the first line was a header row.
    pub header: bool,
}

fn parse_field(f: &str) -> Option<f64> {
    if f.is_empty() || f.eq_ignore_ascii_case("nan") {
        Some(f64::NAN)
    } else {
        f.parse::<f64>().ok()
    }
}

/// Reads `path` (see the module doc).
pub fn read(path: &Path) -> Result<Table, DataError> {
    let mut text = String::new();
    open_maybe_gz(path)?
        .read_to_string(&mut text)
        .map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    parse(path, &text)
}

/// Parses the text of `path` (see the module doc).
pub fn parse(path: &Path, text: &str) -> Result<Table, DataError> {
    let fmt = |line: usize, reason: String| DataError::Format {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .collect();
    let Some(&(_, first)) = lines.first() else {
        return Err(fmt(1, "empty file: no rows".into()));
    };
    let delim = [b',', b'\t', b';']
        .into_iter()
        .find(|d| first.as_bytes().contains(d));
    let mut rows: Vec<(usize, Vec<String>)> = Vec::with_capacity(lines.len());
    match delim {
        Some(d) => {
            let body: String = lines.iter().map(|(_, l)| format!("{l}\n")).collect();
            let mut rdr = csv::ReaderBuilder::new()
                .delimiter(d)
                .has_headers(false)
                .flexible(true)
                .from_reader(body.as_bytes());
            for (rec, (line, _)) in rdr.records().zip(&lines) {
                let rec = rec.map_err(|e| fmt(*line, e.to_string()))?;
                rows.push((*line, rec.iter().map(|f| f.trim().to_string()).collect()));
            }
        }
        None => {
            for (line, l) in &lines {
                rows.push((*line, l.split_whitespace().map(str::to_string).collect()));
            }
        }
    }
    for (_, r) in rows.iter_mut() {
        while r.len() > 1 && r.last().is_some_and(|f| f.is_empty()) {
            r.pop();
        }
    }
    let header = rows[0]
        .1
        .iter()
        .any(|f| !f.is_empty() && parse_field(f).is_none());
    let width = rows[0].1.len();
    let names: Vec<String> = if header {
        rows[0]
            .1
            .iter()
            .enumerate()
            .map(|(j, f)| {
                if f.is_empty() {
                    format!("c{}", j + 1)
                } else {
                    f.clone()
                }
            })
            .collect()
    } else {
        (1..=width).map(|j| format!("c{j}")).collect()
    };
    let mut columns = vec![Vec::with_capacity(rows.len()); width];
    for (line, r) in rows.iter().skip(usize::from(header)) {
        if r.len() != width {
            return Err(fmt(
                *line,
                format!("{} fields, the first row has {width}", r.len()),
            ));
        }
        for (j, (col, f)) in columns.iter_mut().zip(r).enumerate() {
            col.push(parse_field(f).ok_or_else(|| {
                fmt(
                    *line,
                    format!("column {:?}: {f:?} is not a number", names[j]),
                )
            })?);
        }
    }
    if columns[0].is_empty() {
        return Err(fmt(rows[0].0, "a header and no data rows".into()));
    }
    Ok(Table {
        path: path.to_path_buf(),
        names,
        columns,
        header,
    })
}

/// Index of column `col` among `names`: its name, its 1-based number, or `c<number>`.
pub fn find(names: &[String], col: &str) -> Option<usize> {
    let by_number = |s: &str| {
        s.parse::<usize>()
            .ok()
            .filter(|&k| (1..=names.len()).contains(&k))
            .map(|k| k - 1)
    };
    names
        .iter()
        .position(|n| n == col)
        .or_else(|| by_number(col))
        .or_else(|| col.strip_prefix('c').and_then(by_number))
}

/// The median of the finite steps of a time column (NaN with none): a time base robust to
/// the odd gap or duplicate stamp.
pub fn median_step(t: &[f64]) -> f64 {
    let mut d: Vec<f64> = t
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|v| v.is_finite())
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(f64::NAN)
}

impl Table {
    /// Index of column `col`: its header name, its 1-based number, or `c<number>`.
    pub fn index(&self, col: &str) -> Result<usize, DataError> {
        find(&self.names, col).ok_or_else(|| DataError::Format {
            path: self.path.clone(),
            line: 1,
            reason: format!(
                "no column {col:?} (by name or 1-based number); columns are {}",
                self.names.join(", ")
            ),
        })
    }

    pub fn column(&self, col: &str) -> Result<&[f64], DataError> {
        Ok(&self.columns[self.index(col)?])
    }

    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// The sample rate, Hz: `rate_hz`, or the median step of the time column `time` (s); with
    /// both, they must agree within 1 %. A column that is not increasing, or a rate that is not
    /// positive, is an error.
    pub fn sample_rate_hz(&self, time: Option<&str>, rate_hz: Option<f64>) -> Result<f64, String> {
        let from_time = match time {
            None => None,
            Some(t) => {
                let dt = median_step(self.column(t).map_err(|e| e.to_string())?);
                if dt.is_nan() || dt <= 0.0 {
                    return Err(format!("--time {t}: not increasing (median step {dt} s)"));
                }
                Some(1.0 / dt)
            }
        };
        match (rate_hz, from_time) {
            (Some(r), _) if !(r.is_finite() && r > 0.0) => {
                Err(format!("--rate {r}: must be a positive number of Hz"))
            }
            (Some(r), Some(f)) if (r - f).abs() > 0.01 * f => Err(format!(
                "--rate {r} Hz contradicts the time column {} ({f:.6} Hz from its median step)",
                time.unwrap_or_default()
            )),
            (Some(r), _) => Ok(r),
            (None, Some(f)) => Ok(f),
            (None, None) => {
                Err("give the sample rate (--rate HZ) or a time column (--time COL, s)".into())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(text: &str) -> Result<Table, DataError> {
        parse(Path::new("t.csv"), text)
    }

    #[test]
    fn a_header_with_an_empty_first_field_is_a_header() {
        let t = table(",drive_v,disp_um\n0,1.5,2.5\n1,1.6,2.7\n").unwrap();
        assert!(t.header);
        assert_eq!(t.names, ["c1", "drive_v", "disp_um"]);
        assert_eq!(t.column("disp_um").unwrap(), [2.5, 2.7]);
        assert_eq!(t.column("2").unwrap(), [1.5, 1.6]);
        assert_eq!(t.column("c1").unwrap(), [0.0, 1.0]);
        assert!(t.column("4").is_err());
        assert!(t
            .column("volts")
            .unwrap_err()
            .to_string()
            .contains("drive_v"));
    }

    #[test]
    fn headerless_tabs_spaces_comments_and_bad_rows() {
        let t = table("# comment\n1\t2\t\n3\t4\t\n").unwrap();
        assert!(!t.header);
        assert_eq!(t.names, ["c1", "c2"]);
        assert_eq!(t.columns, [vec![1.0, 3.0], vec![2.0, 4.0]]);
        let t = table("1  2   3\n4 5 6\n").unwrap();
        assert_eq!(t.column("c3").unwrap(), [3.0, 6.0]);
        let e = table("a,b\n1,2\n3\n").unwrap_err().to_string();
        assert!(e.contains('3') && e.contains("fields"), "{e}");
        let e = table("a,b\n1,x\n").unwrap_err().to_string();
        assert!(e.contains("\"x\" is not a number"), "{e}");
        assert!(table("a,b\n").is_err());
        assert!(table("\n\n").is_err());
    }

    #[test]
    fn the_rate_comes_from_the_flag_or_the_time_column_and_they_must_agree() {
        let t = table("t,x\n0,1\n0.0002,2\n0.0004,3\n0.0006,4\n").unwrap();
        assert!((t.sample_rate_hz(Some("t"), None).unwrap() - 5000.0).abs() < 1e-6);
        assert_eq!(t.sample_rate_hz(Some("t"), Some(5010.0)).unwrap(), 5010.0);
        let e = t.sample_rate_hz(Some("t"), Some(200.0)).unwrap_err();
        assert!(e.contains("contradicts"), "{e}");
        assert!(t.sample_rate_hz(None, None).is_err());
        assert!(t.sample_rate_hz(None, Some(-1.0)).is_err());
        assert!(t.sample_rate_hz(Some("x"), None).is_ok());
        let t = table("t,x\n1,1\n0,2\n-1,3\n").unwrap();
        assert!(t.sample_rate_hz(Some("t"), None).is_err());
    }
}
