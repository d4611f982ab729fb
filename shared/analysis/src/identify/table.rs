//! The data table identification works on: named numeric columns and a time base.

use crate::AnalysisError;

/// Named columns of equal length, sampled at `rate_hz`.
#[derive(Debug, Clone, PartialEq)]
pub struct DataTable {
    pub names: Vec<String>,
    pub columns: Vec<Vec<f64>>,
    pub rate_hz: f64,
}

impl DataTable {
    /// `rate_hz` overrides the time base; without it a column named `t` (seconds) gives it
    /// (median sample spacing).
    pub fn new(
        names: Vec<String>,
        columns: Vec<Vec<f64>>,
        rate_hz: Option<f64>,
    ) -> Result<Self, AnalysisError> {
        if names.len() != columns.len() {
            return Err(AnalysisError::input("table", "one name per column"));
        }
        if columns.is_empty() || columns[0].is_empty() {
            return Err(AnalysisError::input("data", "empty: no columns or no rows"));
        }
        let n = columns[0].len();
        if let Some((i, _)) = columns.iter().enumerate().find(|(_, c)| c.len() != n) {
            return Err(AnalysisError::input(
                &names[i],
                format!("{} rows, the first column has {n}", columns[i].len()),
            ));
        }
        let rate_hz = match rate_hz {
            Some(r) if r.is_finite() && r > 0.0 => r,
            Some(r) => return Err(AnalysisError::input("--rate", format!("{r} Hz is not > 0"))),
            None => {
                let t = names.iter().position(|s| s == "t").ok_or_else(|| {
                    AnalysisError::input(
                        "time base",
                        "no `t` column (seconds): give the sample rate (--rate HZ)",
                    )
                })?;
                let t = &columns[t];
                let mut d: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
                d.retain(|v| v.is_finite());
                if d.is_empty() {
                    return Err(AnalysisError::input("t", "needs at least two finite times"));
                }
                d.sort_by(f64::total_cmp);
                let dt = d[d.len() / 2];
                if dt.is_nan() || dt <= 0.0 {
                    return Err(AnalysisError::input(
                        "t",
                        "is not increasing (median step <= 0)",
                    ));
                }
                1.0 / dt
            }
        };
        Ok(Self {
            names,
            columns,
            rate_hz,
        })
    }

    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// The column named `name`, or an error listing the columns there are.
    pub fn column(&self, name: &str) -> Result<&[f64], AnalysisError> {
        self.index(name)
            .map(|i| self.columns[i].as_slice())
            .ok_or_else(|| {
                AnalysisError::input(
                    format!("column {name:?}"),
                    format!("not in the data; columns are {}", self.names.join(", ")),
                )
            })
    }
}
