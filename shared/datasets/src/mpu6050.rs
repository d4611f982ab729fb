//! The static MPU6050 + HMC5883L log (`../shared/data/imu-static-mpu6050/`), and the generic
//! header-row CSV table it is stored as (plain or gzip, comma-separated).
//!
//! The time stamps of that log are burst read-out times (samples ~2 ms apart in bursts, with
//! 50–500 ms gaps) while the sample count grows linearly at ~99.3 Hz: readers return the stamps
//! as recorded and leave the choice of time base to the analysis.

use crate::DataError;
use flate2::read::MultiGzDecoder;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

/// Standard gravity, m/s², to convert the MPU6050's g to SI.
const G_MPS2: f64 = 9.80665;

/// A CSV file with one header row and numeric columns.
#[derive(Debug, Clone, PartialEq)]
pub struct CsvTable {
    pub path: PathBuf,
    /// Column names as in the header row (trimmed).
    pub headers: Vec<String>,
    /// `columns[j][i]` = row i of column j. Empty fields and `nan` are NaN.
    pub columns: Vec<Vec<f64>>,
}

impl CsvTable {
    /// Index of the column named `name` (exact, after trimming).
    pub fn index(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| h == name)
    }

    /// The column named `name`, or a [`DataError::Format`] listing the names there are.
    pub fn column(&self, name: &str) -> Result<&[f64], DataError> {
        self.index(name)
            .map(|j| self.columns[j].as_slice())
            .ok_or_else(|| DataError::Format {
                path: self.path.clone(),
                line: 1,
                reason: format!(
                    "no column named {name:?}; columns are {}",
                    self.headers.join(", ")
                ),
            })
    }

    pub fn rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }
}

/// Opens a file, transparently decompressing gzip (detected by its magic bytes, not the name).
pub fn open_maybe_gz(path: &Path) -> Result<Box<dyn Read>, DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = File::open(path).map_err(io)?;
    let mut magic = [0u8; 2];
    let n = f.read(&mut magic).map_err(io)?;
    let f = File::open(path).map_err(io)?;
    if n == 2 && magic == [0x1f, 0x8b] {
        Ok(Box::new(BufReader::new(MultiGzDecoder::new(f))))
    } else {
        Ok(Box::new(BufReader::new(f)))
    }
}

/// Reads a header-row CSV with `delimiter`. Every row must have as many fields as the header
/// (a trailing empty field from a trailing delimiter is tolerated); non-numeric text is an
/// error naming the line, empty fields are NaN (a missing value, for the consumer to flag).
pub fn read_csv_table(path: &Path, delimiter: u8) -> Result<CsvTable, DataError> {
    read_csv_table_skip(path, delimiter, 0)
}

/// As [`read_csv_table`], after skipping `skip_rows` rows after the header.
pub(crate) fn read_csv_table_skip(
    path: &Path,
    delimiter: u8,
    skip_rows: usize,
) -> Result<CsvTable, DataError> {
    let reader = open_maybe_gz(path)?;
    let mut rdr = csv::ReaderBuilder::new()
        .delimiter(delimiter)
        .has_headers(false)
        .flexible(true)
        .from_reader(reader);
    let fmt = |line: usize, reason: String| DataError::Format {
        path: path.to_path_buf(),
        line,
        reason,
    };
    let mut records = rdr.records();
    let header = match records.next() {
        None => return Err(fmt(1, "empty file: no header row".into())),
        Some(r) => r.map_err(|e| fmt(1, e.to_string()))?,
    };
    let mut headers: Vec<String> = header.iter().map(|h| h.trim().to_string()).collect();
    while headers.last().is_some_and(|h| h.is_empty()) {
        headers.pop();
    }
    if headers.is_empty() {
        return Err(fmt(1, "header row has no column names".into()));
    }
    let mut columns = vec![Vec::new(); headers.len()];
    for (i, rec) in records.enumerate() {
        let line = i + 2;
        let rec = rec.map_err(|e| fmt(line, e.to_string()))?;
        if i < skip_rows {
            continue;
        }
        if rec.iter().all(|f| f.trim().is_empty()) {
            continue; // blank line
        }
        let fields: Vec<&str> = rec.iter().collect();
        let extra_empty = fields.len() > headers.len()
            && fields[headers.len()..].iter().all(|f| f.trim().is_empty());
        if fields.len() != headers.len() && !extra_empty {
            return Err(fmt(
                line,
                format!("{} fields, the header has {}", fields.len(), headers.len()),
            ));
        }
        for (j, col) in columns.iter_mut().enumerate() {
            let f = fields.get(j).map_or("", |f| f.trim());
            let v = if f.is_empty() {
                f64::NAN
            } else {
                f.parse::<f64>().map_err(|_| {
                    fmt(
                        line,
                        format!("column {:?}: {f:?} is not a number", headers[j]),
                    )
                })?
            };
            col.push(v);
        }
    }
    Ok(CsvTable {
        path: path.to_path_buf(),
        headers,
        columns,
    })
}

/// One MPU6050 sample in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mpu6050Sample {
    /// Read-out time stamp as recorded, s (bursty, see the module docs).
    pub t_s: f64,
    /// Accelerometer, m/s² (the log's g × 9.80665), sensor axes as logged.
    pub accel_mps2: [f64; 3],
    /// Gyro, rad/s (the log's °/s converted).
    pub gyro_rad_s: [f64; 3],
    pub temp_c: f64,
}

/// One HMC5883L sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hmc5883lSample {
    pub t_s: f64,
    pub mag_gauss: [f64; 3],
}

fn cols<'a, const N: usize>(
    t: &'a CsvTable,
    names: [&str; N],
) -> Result<[&'a [f64]; N], DataError> {
    let mut out: [&[f64]; N] = [&[]; N];
    for (o, n) in out.iter_mut().zip(names) {
        *o = t.column(n)?;
    }
    Ok(out)
}

/// Reads `*_mpu6050.csv[.gz]` (columns `t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps,temp_C`).
pub fn read_mpu6050(path: &Path) -> Result<Vec<Mpu6050Sample>, DataError> {
    let t = read_csv_table(path, b',')?;
    let [ts, ax, ay, az, gx, gy, gz, tc] = cols(
        &t,
        [
            "t_s", "ax_g", "ay_g", "az_g", "gx_dps", "gy_dps", "gz_dps", "temp_C",
        ],
    )?;
    let d2r = std::f64::consts::PI / 180.0;
    Ok((0..t.rows())
        .map(|i| Mpu6050Sample {
            t_s: ts[i],
            accel_mps2: [ax[i] * G_MPS2, ay[i] * G_MPS2, az[i] * G_MPS2],
            gyro_rad_s: [gx[i] * d2r, gy[i] * d2r, gz[i] * d2r],
            temp_c: tc[i],
        })
        .collect())
}

/// Reads `*_hmc5883l.csv[.gz]` (columns `t_s,mx_gauss,my_gauss,mz_gauss`).
pub fn read_hmc5883l(path: &Path) -> Result<Vec<Hmc5883lSample>, DataError> {
    let t = read_csv_table(path, b',')?;
    let [ts, mx, my, mz] = cols(&t, ["t_s", "mx_gauss", "my_gauss", "mz_gauss"])?;
    Ok((0..t.rows())
        .map(|i| Hmc5883lSample {
            t_s: ts[i],
            mag_gauss: [mx[i], my[i], mz[i]],
        })
        .collect())
}

/// The magnetometer file recorded beside an MPU6050 file (`…_mpu6050.csv.gz` →
/// `…_hmc5883l.csv.gz`), if the name follows that pattern.
pub fn hmc5883l_sibling(mpu_path: &Path) -> Option<PathBuf> {
    let name = mpu_path.file_name()?.to_str()?;
    name.contains("mpu6050")
        .then(|| mpu_path.with_file_name(name.replace("mpu6050", "hmc5883l")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn tmp(name: &str, bytes: &[u8]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("steadytip-ds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    #[test]
    fn reads_plain_and_gzip_with_missing_values_as_nan() {
        let text = "t_s,a,b\n0.0,1.5,\n0.01,nan,2\n\n0.02,3,4,\n";
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(text.as_bytes()).unwrap();
        for p in [
            tmp("a.csv", text.as_bytes()),
            tmp("a.bin", &gz.finish().unwrap()),
        ] {
            let t = read_csv_table(&p, b',').unwrap();
            assert_eq!(t.headers, ["t_s", "a", "b"]);
            assert_eq!(t.rows(), 3);
            assert!(t.column("b").unwrap()[0].is_nan());
            assert!(t.column("a").unwrap()[1].is_nan());
            assert_eq!(t.column("b").unwrap()[2], 4.0);
        }
    }

    #[test]
    fn errors_name_the_line_and_the_columns() {
        let p = tmp("bad.csv", b"t_s,a\n0,1\n0.1,x\n");
        let e = read_csv_table(&p, b',').unwrap_err().to_string();
        assert!(e.contains("line 3") && e.contains("\"x\""), "{e}");
        let p = tmp("short.csv", b"t_s,a\n0,1,2,3\n");
        let e = read_csv_table(&p, b',').unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let p = tmp("ok.csv", b"t_s,a\n0,1\n");
        let e = read_mpu6050(&p).unwrap_err().to_string();
        assert!(
            e.contains("no column named \"ax_g\"") && e.contains("t_s, a"),
            "{e}"
        );
        let e = read_csv_table(&tmp("empty.csv", b""), b',').unwrap_err();
        assert!(e.to_string().contains("empty file"), "{e}");
        let e = read_csv_table(Path::new("/nonexistent/x.csv"), b',').unwrap_err();
        assert!(matches!(e, DataError::Io { .. }));
    }

    #[test]
    fn mpu6050_units_are_si() {
        let p = tmp(
            "x_mpu6050.csv",
            b"t_s,ax_g,ay_g,az_g,gx_dps,gy_dps,gz_dps,temp_C\n0.1,0,0,-1,180,0,-90,25\n",
        );
        let s = read_mpu6050(&p).unwrap()[0];
        assert_eq!(s.accel_mps2[2], -G_MPS2);
        assert!((s.gyro_rad_s[0] - std::f64::consts::PI).abs() < 1e-12);
        assert!((s.gyro_rad_s[2] + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(
            hmc5883l_sibling(&p).unwrap().file_name().unwrap(),
            "x_hmc5883l.csv"
        );
    }
}
