//! `steadytip estimate`: the orientation Kalman filter of `steadytip-models` run offline on a
//! recorded IMU file, writing `t,qw,qx,qy,qz` so anyone can score it.

use super::{Execute, Outcome};
use crate::CliError;
use clap::ValueEnum;
use std::path::{Path, PathBuf};
use steadytip_datasets::{mpu6050, repoimu};
use steadytip_models::filters::orientation::{orientation_flags, ImuSample};
use steadytip_models::{OrientationKf, OrientationKfConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImuFormat {
    /// RepoIMU / `ahrs` test file: `;`-separated, 2 header rows, t, Vicon wxyz, acc m/s²,
    /// gyro rad/s, mag.
    Repoimu,
    /// MPU6050 log (`t_s,ax_g,…,gz_dps,temp_C`, gzip or plain); the magnetometer is read from
    /// the `…hmc5883l…` file beside it if there is one.
    Mpu6050,
    /// Any delimited file with one header row (gzip or plain): the columns and units named by
    /// `--time`/`--rate`, `--gyro`, `--accel`, `--mag` and their unit flags.
    Columns,
}

/// Units of an angular rate column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RateUnit {
    #[value(name = "rad/s")]
    RadPerS,
    #[value(name = "deg/s")]
    DegPerS,
}

/// Units of an acceleration column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AccelUnit {
    #[value(name = "m/s2")]
    MPerS2,
    /// Standard gravity, 9.80665 m/s².
    G,
}

/// Units of a time column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TimeUnit {
    S,
    Ms,
    Us,
}

/// Where `--format columns` finds each quantity in a delimited file of any layout (the
/// delimiter and a header row are detected: `steadytip_datasets::table`). A column is named as
/// in the header row, or by its 1-based number.
#[derive(clap::Args, Debug, Clone)]
pub struct Columns {
    /// Time column; or give `--rate`.
    #[arg(long, value_name = "COL")]
    pub time: Option<String>,
    #[arg(long, value_enum, default_value = "s")]
    pub time_unit: TimeUnit,
    /// Sample rate, Hz, for a file without a time column (with `--time`, it must agree with
    /// the column's median step within 1 %).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Angular rate columns x,y,z.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',')]
    pub gyro: Vec<String>,
    #[arg(long, value_enum, default_value = "rad/s")]
    pub gyro_unit: RateUnit,
    /// Specific-force columns x,y,z (+g up at rest; a file that reports gravity's direction
    /// instead is negated with `--accel-negate`).
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',')]
    pub accel: Vec<String>,
    #[arg(long, value_enum, default_value = "m/s2")]
    pub accel_unit: AccelUnit,
    #[arg(long)]
    pub accel_negate: bool,
    /// Magnetometer columns x,y,z, any unit (only direction and relative size matter); none:
    /// no heading reference.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',')]
    pub mag: Vec<String>,
}

#[derive(clap::Args)]
pub struct EstimateArgs {
    /// Recorded IMU file.
    #[arg(long)]
    pub imu_csv: PathBuf,
    #[arg(long, value_enum, default_value = "repoimu")]
    pub format: ImuFormat,
    /// Output CSV (`t,qw,qx,qy,qz`, body → world, North-West-Up). Default: standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Filter configuration (TOML, fields of `OrientationKfConfig`). Default: the built-in
    /// figures derived from sensor noise (see `steadytip-models::orientation`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub columns: Columns,
}

/// The samples of a `--format columns` file.
fn load_columns(path: &Path, c: &Columns) -> Result<Vec<ImuSample>, CliError> {
    let usage = |m: String| CliError::Usage(format!("{}: {m}", path.display()));
    if c.gyro.is_empty() || c.accel.is_empty() {
        return Err(usage(
            "--format columns needs --gyro X,Y,Z and --accel X,Y,Z".into(),
        ));
    }
    let t = steadytip_datasets::table::read(path).map_err(|e| CliError::Usage(e.to_string()))?;
    let col = |name: &str| t.column(name).map_err(|e| CliError::Usage(e.to_string()));
    let three = |names: &[String]| -> Result<[&[f64]; 3], CliError> {
        match names {
            [x, y, z] => Ok([col(x)?, col(y)?, col(z)?]),
            _ => Err(usage(format!("{names:?}: give three columns, x,y,z"))),
        }
    };
    let n = t.rows();
    if n < 2 {
        return Err(usage("fewer than two data rows".into()));
    }
    let time_scale = match c.time_unit {
        TimeUnit::S => 1.0,
        TimeUnit::Ms => 1e-3,
        TimeUnit::Us => 1e-6,
    };
    let t_s: Vec<f64> = match (&c.time, c.rate) {
        (Some(name), rate) => {
            let ts: Vec<f64> = col(name)?.iter().map(|v| v * time_scale).collect();
            if let Some(r) = rate {
                let median = steadytip_datasets::table::median_step(&ts);
                if !(median > 0.0 && ((1.0 / median) / r - 1.0).abs() <= 0.01) {
                    return Err(usage(format!(
                        "--rate {r} Hz contradicts the time column {name:?}: its median step is {median} s ({:.3} Hz)",
                        1.0 / median
                    )));
                }
            }
            ts
        }
        (None, Some(r)) if r.is_finite() && r > 0.0 => (0..n).map(|i| i as f64 / r).collect(),
        (None, Some(r)) => {
            return Err(usage(format!(
                "--rate {r}: must be a positive number of Hz"
            )))
        }
        (None, None) => {
            return Err(usage(
                "--format columns needs --time COL or --rate HZ".into(),
            ))
        }
    };
    let gyro_scale = match c.gyro_unit {
        RateUnit::RadPerS => 1.0,
        RateUnit::DegPerS => std::f64::consts::PI / 180.0,
    };
    let accel_scale = match c.accel_unit {
        AccelUnit::MPerS2 => 1.0,
        AccelUnit::G => steadytip_models::filters::orientation::STANDARD_GRAVITY_MPS2,
    } * if c.accel_negate { -1.0 } else { 1.0 };
    let g = three(&c.gyro)?;
    let a = three(&c.accel)?;
    let m = if c.mag.is_empty() {
        None
    } else {
        Some(three(&c.mag)?)
    };
    Ok((0..n)
        .map(|i| ImuSample {
            t_s: t_s[i],
            gyro_rad_s: std::array::from_fn(|k| g[k][i] * gyro_scale),
            accel_mps2: std::array::from_fn(|k| a[k][i] * accel_scale),
            mag: m.map_or([f64::NAN; 3], |m| std::array::from_fn(|k| m[k][i])),
        })
        .collect())
}

/// Samples of `path` as the filter takes them.
pub fn load(path: &Path, format: ImuFormat, columns: &Columns) -> Result<Vec<ImuSample>, CliError> {
    let data_err = |e: steadytip_datasets::DataError| CliError::Usage(e.to_string());
    match format {
        ImuFormat::Columns => load_columns(path, columns),
        ImuFormat::Repoimu => Ok(repoimu::read_repoimu(path)
            .map_err(data_err)?
            .into_iter()
            .map(|r| ImuSample {
                t_s: r.t_s,
                gyro_rad_s: r.gyro_rad_s,
                accel_mps2: r.accel_mps2,
                mag: r.mag,
            })
            .collect()),
        ImuFormat::Mpu6050 => {
            let imu = mpu6050::read_mpu6050(path).map_err(data_err)?;
            let mag = match mpu6050::hmc5883l_sibling(path).filter(|p| p.exists()) {
                Some(p) => mpu6050::read_hmc5883l(&p).map_err(data_err)?,
                None => Vec::new(),
            };
            let (Some(first), Some(last)) = (imu.first(), imu.last()) else {
                return Err(CliError::Usage(format!("{}: no samples", path.display())));
            };
            // The stamps are burst read-out times while the samples were taken at a steady
            // rate (../shared/data/README.md): re-time by index at the mean rate.
            let span_s = last.t_s - first.t_s;
            let n = imu.len();
            if !(span_s.is_finite() && span_s > 0.0 && n > 1) {
                return Err(CliError::Usage(format!(
                    "{}: time stamps do not span a positive interval",
                    path.display()
                )));
            }
            let dt_s = span_s / (n - 1) as f64;
            let mut j = 0;
            Ok(imu
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    // Latest field read at or before this sample's read-out stamp.
                    while j + 1 < mag.len() && mag[j + 1].t_s <= s.t_s {
                        j += 1;
                    }
                    let m = mag
                        .get(j)
                        .filter(|m| m.t_s <= s.t_s && s.t_s - m.t_s < 1.0)
                        .map_or([f64::NAN; 3], |m| m.mag_gauss);
                    ImuSample {
                        t_s: first.t_s + i as f64 * dt_s,
                        gyro_rad_s: s.gyro_rad_s,
                        accel_mps2: s.accel_mps2,
                        mag: m,
                    }
                })
                .collect())
        }
    }
}

impl Execute for EstimateArgs {
    fn run(self) -> Result<Outcome, CliError> {
        let a = self;
        let cfg = match &a.config {
            None => OrientationKfConfig::default(),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| CliError::Usage(format!("{}: {e}", p.display())))?;
                toml::from_str(&text)
                    .map_err(|e| CliError::Usage(format!("{}: {e}", p.display())))?
            }
        };
        let mut kf = OrientationKf::new(&cfg).map_err(|e| CliError::Usage(e.to_string()))?;
        let samples = load(&a.imu_csv, a.format, &a.columns)?;
        if samples.is_empty() {
            return Err(CliError::Usage(format!(
                "{}: no samples",
                a.imu_csv.display()
            )));
        }
        let mut out = String::with_capacity(samples.len() * 64);
        out.push_str("t,qw,qx,qy,qz\n");
        let mut counts = [0usize; 7];
        let mut last = None;
        for s in &samples {
            let o = kf.step(s);
            for (bit, c) in counts.iter_mut().enumerate() {
                if o.flags & (1 << bit) != 0 {
                    *c += 1;
                }
            }
            let [w, x, y, z] = o.q;
            out.push_str(&format!("{},{w:.9},{x:.9},{y:.9},{z:.9}\n", o.t_s));
            last = Some(o);
        }
        let text = match &a.out {
            Some(p) => {
                std::fs::write(p, out)
                    .map_err(|e| CliError::Io(format!("write {}: {e}", p.display())))?;
                String::new()
            }
            None => out,
        };
        let names = [
            (orientation_flags::UNINITIALISED, "uninitialised"),
            (orientation_flags::GYRO_INVALID, "gyro invalid"),
            (orientation_flags::ACCEL_REJECTED, "accel rejected"),
            (orientation_flags::MAG_REJECTED, "mag rejected"),
            (orientation_flags::MAG_DISTURBED, "mag disturbed"),
            (orientation_flags::TIME_GAP, "time gap"),
            (orientation_flags::TIME_INVALID, "time invalid"),
        ];
        let flagged: Vec<String> = names
            .iter()
            .map(|(bit, n)| format!("{n} {}", counts[bit.trailing_zeros() as usize]))
            .collect();
        eprintln!(
            "estimate: {} samples; flagged: {}",
            samples.len(),
            flagged.join(", ")
        );
        if let Some(o) = last {
            eprintln!(
            "estimate: final gyro bias [{:.5}, {:.5}, {:.5}] rad/s, attitude 1σ [{:.3}, {:.3}, {:.3}]°",
            o.gyro_bias_rad_s[0],
            o.gyro_bias_rad_s[1],
            o.gyro_bias_rad_s[2],
            o.attitude_sigma_rad[0].to_degrees(),
            o.attitude_sigma_rad[1].to_degrees(),
            o.attitude_sigma_rad[2].to_degrees()
        );
        }
        Ok(Outcome::text(text).passed(kf.is_initialised()))
    }
}
