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
}

/// Samples of `path` as the filter takes them.
pub fn load(path: &Path, format: ImuFormat) -> Result<Vec<ImuSample>, CliError> {
    let data_err = |e: steadytip_datasets::DataError| CliError::Usage(e.to_string());
    match format {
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
        let samples = load(&a.imu_csv, a.format)?;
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
