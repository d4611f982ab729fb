//! Replay of the real M2S2 recordings (`[sim.replay]`): the 2 kHz null tip keeps the recorded
//! spectrum below 100 Hz, passes through every recorded sample, has no interpolation images,
//! the tremor truth is the file's tremor, bad files are refused naming them, and everything is
//! deterministic and fast-forward exact.
// Per-axis, per-sample index loops read like the DSP they implement.
#![allow(clippy::needless_range_loop)]

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use rustfft::num_complex::Complex;

use steadytip_datasets::m2s2;
use steadytip_models::tremor::zerophase::Reference;
use steadytip_sim::{
    sample_time_s, scenarios, Instrument, ReplayEnd, ReplayOrientation, SimConfig, SimError,
};

const FS: f64 = 2000.0;
const UP: usize = 8;

fn data_dir() -> PathBuf {
    m2s2::find_shared_dir(Path::new(env!("CARGO_MANIFEST_DIR")))
        .expect("shared/data/tremor-m2s2 not found (set STEADYTIP_DATA)")
}

fn files() -> Vec<PathBuf> {
    let f = m2s2::csv_files(&data_dir()).unwrap();
    assert_eq!(f.len(), 8, "{f:?}");
    f
}

fn cfg_for(file: &Path) -> SimConfig {
    let mut c = SimConfig {
        tip_home_m: [0.01, -0.02, 0.03],
        ..SimConfig::default()
    };
    c.replay.enabled = true;
    c.replay.file = file.to_path_buf();
    c
}

/// The trimmed recording in m, relative to its first sample, per axis.
fn recorded_m(file: &Path) -> Vec<Vec<f64>> {
    let r = m2s2::read(file).unwrap().trimmed();
    (0..3)
        .map(|a| {
            r.pos_mm
                .iter()
                .map(|p| (p[a] - r.pos_mm[0][a]) * 1e-3)
                .collect()
        })
        .collect()
}

/// Null tip relative to home at 2 kHz, `n` samples, per axis.
fn replayed_m(inst: &Instrument, n: usize) -> [Vec<f64>; 3] {
    let home = inst.config().tip_home_m;
    let mut out = [(); 3].map(|_| Vec::with_capacity(n));
    for k in 0..n {
        let p = inst.hand_pose(sample_time_s(k as u64)).null_tip_pos_m;
        for a in 0..3 {
            out[a].push(p[a] - home[a]);
        }
    }
    out
}

/// Welch PSD (one-sided, units²/Hz): `count` Hann segments of `seg` samples, 50 % overlap,
/// each with its least-squares line removed.
fn welch(x: &[f64], fs: f64, seg: usize, count: usize) -> Vec<f64> {
    let w: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (2.0 * PI * i as f64 / seg as f64).cos())
        .collect();
    let u: f64 = w.iter().map(|v| v * v).sum();
    let mut psd = vec![0.0; seg / 2 + 1];
    let fft = rustfft::FftPlanner::new().plan_fft_forward(seg);
    for s in 0..count {
        let y = &x[s * seg / 2..s * seg / 2 + seg];
        let tm = (seg - 1) as f64 / 2.0;
        let ym = y.iter().sum::<f64>() / seg as f64;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (i, v) in y.iter().enumerate() {
            sxy += (i as f64 - tm) * (v - ym);
            sxx += (i as f64 - tm).powi(2);
        }
        let slope = sxy / sxx;
        let mut buf: Vec<Complex<f64>> = (0..seg)
            .map(|i| Complex::new((y[i] - ym - slope * (i as f64 - tm)) * w[i], 0.0))
            .collect();
        fft.process(&mut buf);
        for (k, p) in psd.iter_mut().enumerate() {
            let one_sided = if k == 0 || k == seg / 2 { 1.0 } else { 2.0 };
            *p += one_sided * buf[k].norm_sqr() / (fs * u * count as f64);
        }
    }
    psd
}

/// Power in `[lo, hi)` Hz of a PSD with bin width `df`.
fn band(psd: &[f64], df: f64, lo: f64, hi: f64) -> f64 {
    psd.iter()
        .enumerate()
        .filter(|(k, _)| (*k as f64 * df) >= lo && (*k as f64 * df) < hi)
        .map(|(_, p)| p * df)
        .sum()
}

fn db(x: f64) -> f64 {
    10.0 * x.log10()
}

#[test]
fn replayed_tip_passes_through_every_recorded_sample() {
    for file in files() {
        let rec = recorded_m(&file);
        let inst = Instrument::new(&cfg_for(&file)).unwrap();
        let home = inst.config().tip_home_m;
        let mut worst: f64 = 0.0;
        for k in 0..rec[0].len() {
            let p = inst
                .hand_pose(sample_time_s((UP * k) as u64))
                .null_tip_pos_m;
            for a in 0..3 {
                worst = worst.max((p[a] - home[a] - rec[a][k]).abs());
            }
        }
        // Knot times are k·8·0.5 ms in floating point, off the exact knot by ~1e-16 relative;
        // the kernel's slope there is O(1), so the error is rounding (positions ≲ 10 mm).
        assert!(worst < 1e-12, "{}: {worst:e} m", file.display());
    }
}

#[test]
fn replayed_spectrum_matches_the_recording_below_100_hz_without_images() {
    // 1.024 s segments at both rates: the same bins (0.98 Hz), the same stretches of time.
    let (seg250, seg2k) = (256, 256 * UP);
    let df = 250.0 / seg250 as f64;
    let bands = [
        (0.9, 2.0),
        (2.0, 4.0),
        (4.0, 6.0),
        (6.0, 10.0),
        (10.0, 16.0),
        (16.0, 25.0),
        (25.0, 40.0),
        (40.0, 63.0),
        (63.0, 80.0),
        (80.0, 100.0),
    ];
    let mut worst_db: f64 = 0.0;
    let mut worst_acc: f64 = 0.0;
    for file in files() {
        let rec = recorded_m(&file);
        let n = rec[0].len();
        let count = (n - seg250) / (seg250 / 2) + 1;
        let inst = Instrument::new(&cfg_for(&file)).unwrap();
        let rep = replayed_m(&inst, (count + 1) * seg2k / 2);
        for a in 0..3 {
            let p250 = welch(&rec[a], 250.0, seg250, count);
            let p2k = welch(&rep[a], FS, seg2k, count);
            for &(lo, hi) in &bands {
                // The interpolator is flat to ±1e-5 dB here; what is left is the two estimators
                // (the 250 Hz one aliases the windowed segments' content above 125 Hz):
                // measured ≤ 0.016 dB on the shared files.
                let e = db(band(&p2k, df, lo, hi) / band(&p250, df, lo, hi));
                worst_db = worst_db.max(e.abs());
                assert!(
                    e.abs() < 0.05,
                    "{} axis {a} {lo}-{hi} Hz: {e:+.4} dB",
                    file.display()
                );
            }
            // Acceleration (what the accelerometers see) above 150 Hz, where only interpolation
            // images (and the Welch window's leakage) can be: far below the ADXL-203 noise of
            // 22 mm/s² RMS.
            let acc_rms = p2k
                .iter()
                .enumerate()
                .map(|(k, p)| (k as f64 * df, p))
                .filter(|(f, _)| *f >= 150.0)
                .map(|(f, p)| p * (2.0 * PI * f).powi(4) * df)
                .sum::<f64>()
                .sqrt();
            worst_acc = worst_acc.max(acc_rms);
            assert!(
                acc_rms < 1e-3,
                "{} axis {a}: {acc_rms:e} m/s²",
                file.display()
            );
        }
    }
    println!(
        "worst band error below 100 Hz {worst_db:.5} dB; acceleration above 150 Hz \
         {:.3} mm/s² RMS",
        worst_acc * 1e3
    );
}

#[test]
fn interpolator_is_flat_below_100_hz_and_rejects_images() {
    // Pure sinusoids written as recordings: the gain at f and the image at 250 − f, on exact DFT
    // bins of an 8 s stretch inside the file (away from the end extension).
    let dir = std::env::temp_dir().join(format!("steadytip-replay-sines-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let amp_mm = 0.01;
    let mut worst_gain: f64 = 0.0;
    let mut worst_image = f64::NEG_INFINITY;
    for f in [1.0, 10.0, 30.0, 60.0, 90.0, 100.0] {
        let file = dir.join(format!("sine{f}.csv"));
        let text: String = (0..2500)
            .map(|n| {
                let x = amp_mm * (2.0 * PI * f * n as f64 / 250.0).sin();
                format!("{n},{x:.17e},0,0\n")
            })
            .collect();
        std::fs::write(&file, text).unwrap();
        let inst = Instrument::new(&cfg_for(&file)).unwrap();
        let home = inst.config().tip_home_m[0];
        let (k0, n) = (2000usize, 16000usize);
        let x: Vec<f64> = (k0..k0 + n)
            .map(|k| inst.hand_pose(sample_time_s(k as u64)).null_tip_pos_m.x - home)
            .collect();
        let amp_at = |fq: f64| {
            let (mut c, mut s) = (0.0, 0.0);
            for (i, v) in x.iter().enumerate() {
                let ph = 2.0 * PI * fq * (k0 + i) as f64 / FS;
                c += v * ph.cos();
                s += v * ph.sin();
            }
            2.0 * (c * c + s * s).sqrt() / n as f64
        };
        let gain_db = 20.0 * (amp_at(f) / (amp_mm * 1e-3)).log10();
        let image_db = 20.0 * (amp_at(250.0 - f) / (amp_mm * 1e-3)).log10();
        worst_gain = worst_gain.max(gain_db.abs());
        worst_image = worst_image.max(image_db);
        assert!(gain_db.abs() < 1e-3, "{f} Hz: gain {gain_db:+e} dB");
        // At 100 Hz the image (150 Hz) sits at the stopband edge.
        assert!(
            image_db < -100.0,
            "{f} Hz: image at {} Hz {image_db:.1} dB",
            250.0 - f
        );
    }
    println!("gain 1–100 Hz within ±{worst_gain:.2e} dB; worst image {worst_image:.1} dB");
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn tremor_truth_is_the_files_tremor_and_the_decomposition_adds_up() {
    let reference = Reference::new(250.0).unwrap();
    let peak_of = |psd: &[f64], df: f64| {
        let (k, _) = psd
            .iter()
            .enumerate()
            .filter(|(k, _)| (*k as f64 * df) > 4.0 && (*k as f64 * df) < 30.0)
            .fold((0, 0.0), |b, (k, p)| if *p > b.1 { (k, *p) } else { b });
        k as f64 * df
    };
    for file in files() {
        let rec = recorded_m(&file);
        let n = rec[0].len();
        let inst = Instrument::new(&cfg_for(&file)).unwrap();
        let seg = 512;
        let count = (n - seg) / (seg / 2) + 1;
        let df = 250.0 / seg as f64;
        let (mut sum250, mut sum2k) = (vec![0.0; seg / 2 + 1], vec![0.0; seg * UP / 2 + 1]);
        let m = (count + 1) * seg * UP / 2;
        let mut tremor2k = [(); 3].map(|_| Vec::with_capacity(m));
        for k in 0..m {
            let p = inst.hand_pose(sample_time_s(k as u64));
            let sum = p.intent_pos_m + p.tremor_m + p.jerk_m + p.drift_m;
            // (null − tremor) + tremor: exact up to one rounding of the ~cm null tip.
            let e = (sum - p.null_tip_pos_m).norm();
            assert!(e < 1e-16, "{} k={k}: {e:e}", file.display());
            assert_eq!(p.jerk_m + p.drift_m, nalgebra::Vector3::zeros());
            for a in 0..3 {
                tremor2k[a].push(p.tremor_m[a]);
            }
        }
        for a in 0..3 {
            let ref250 = reference.tremor(&rec[a]).unwrap();
            for (s, p) in sum250.iter_mut().zip(welch(&ref250, 250.0, seg, count)) {
                *s += p;
            }
            for (s, p) in sum2k
                .iter_mut()
                .zip(welch(&tremor2k[a], FS, seg * UP, count))
            {
                *s += p;
            }
            // At the knots the truth is the reference tremor of the file itself.
            for k in (0..m / UP).step_by(97) {
                assert!((tremor2k[a][UP * k] - ref250[k]).abs() < 1e-12);
            }
        }
        let (f250, f2k) = (peak_of(&sum250, df), peak_of(&sum2k, df));
        assert_eq!(f250, f2k, "{}", file.display());
        // The shared files' tremor peaks lie at 7.8–11.7 Hz (README: near 10–12 Hz).
        assert!((7.0..=12.5).contains(&f2k), "{}: {f2k} Hz", file.display());
        // Almost all the truth tremor's power is inside the 6–16 Hz reference band.
        let inside = band(&sum2k, df, 6.0, 16.0) / band(&sum2k, df, 0.0, 1000.0);
        assert!(inside > 0.8, "{}: {inside}", file.display());
    }
}

#[test]
fn bad_files_are_refused_naming_them() {
    let dir = std::env::temp_dir().join(format!("steadytip-replay-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("missing.csv");
    let e = Instrument::new(&cfg_for(&missing)).unwrap_err();
    assert!(
        matches!(&e, SimError::Replay { path, .. } if path == &missing),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.starts_with("sim.replay.file ") && msg.contains(&*missing.to_string_lossy()),
        "{msg}"
    );

    let malformed = dir.join("bad.csv");
    std::fs::write(&malformed, "0,1,2,3\n1,1,x,3\n").unwrap();
    let msg = Instrument::new(&cfg_for(&malformed))
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains(&*malformed.to_string_lossy()) && msg.contains("line 2"),
        "{msg}"
    );

    let short = dir.join("short.csv");
    std::fs::write(&short, "0,1,2,3\n1,1,2,3\n").unwrap();
    let msg = Instrument::new(&cfg_for(&short)).unwrap_err().to_string();
    assert!(
        msg.contains("short.csv") && msg.contains("at least 250"),
        "{msg}"
    );

    let field = |c: &SimConfig| match c.validate().unwrap_err() {
        SimError::InvalidConfig { field, .. } => field,
        e => panic!("{e}"),
    };
    let mut c = SimConfig::default();
    c.replay.enabled = true;
    assert_eq!(field(&c), "sim.replay.file");
    let good = files()[0].clone();
    let mut c = cfg_for(&good);
    c.replay.axis_map = [1, 1, 3];
    assert_eq!(field(&c), "sim.replay.axis_map");
    let mut c = cfg_for(&good);
    c.replay.scale = 0.0;
    assert_eq!(field(&c), "sim.replay.scale");
    let mut c = cfg_for(&good);
    c.scenario = steadytip_sim::Scenario::Clamped;
    assert_eq!(field(&c), "sim.replay.enabled");
    let mut c = cfg_for(&good);
    c.replay.start_s = 1000.0;
    match Instrument::new(&c).unwrap_err() {
        SimError::InvalidConfig { field, reason, .. } => {
            assert_eq!(field, "sim.replay.start_s");
            assert!(reason.contains(&*good.to_string_lossy()), "{reason}");
        }
        e => panic!("{e}"),
    }
    // Disabled, the file is never looked at.
    let mut c = cfg_for(&missing);
    c.replay.enabled = false;
    Instrument::new(&c).unwrap();
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn deterministic_and_fast_forward_exact() {
    let cfg = cfg_for(&files()[4]);
    let bits = |s: &(
        steadytip_contract::RawSample,
        steadytip_contract::TruthSample,
    )| { format!("{s:?}") };
    let mut a = Instrument::new(&cfg).unwrap();
    let mut b = Instrument::new(&cfg).unwrap();
    let run_a: Vec<String> = (0..4000).map(|k| bits(&a.sample(k))).collect();
    let run_b: Vec<String> = (0..4000).map(|k| bits(&b.sample(k))).collect();
    assert_eq!(run_a, run_b);
    let mut c = Instrument::new(&cfg).unwrap();
    c.fast_forward(3000);
    for k in 3000..4000 {
        assert_eq!(bits(&c.sample(k)), run_a[k as usize], "seq {k}");
    }
    // The tip does not depend on the seed (the sensor noise does).
    let mut other = cfg.clone();
    other.seed = 7;
    let mut d = Instrument::new(&other).unwrap();
    let (raw_a, truth_a) = Instrument::new(&cfg).unwrap().sample(123);
    let (raw_d, truth_d) = d.sample(123);
    assert_eq!(truth_a.null_tip_pos_m, truth_d.null_tip_pos_m);
    assert_ne!(raw_a.accel_v, raw_d.accel_v);
}

#[test]
fn mapping_start_end_and_orientation() {
    let file = files()[0].clone();
    let rec = recorded_m(&file);
    let n = rec[0].len();
    let dur = (n - 1) as f64 / 250.0;
    let base = cfg_for(&file);
    let at = |c: &SimConfig, t: f64| {
        let i = Instrument::new(c).unwrap();
        let home = nalgebra::Vector3::from(c.tip_home_m);
        i.hand_pose(t).null_tip_pos_m - home
    };
    // Signed permutation and scale.
    let mut c = base.clone();
    c.replay.axis_map = [2, -1, 3];
    c.replay.scale = 2.0;
    let (p, q) = (at(&c, 0.4), at(&base, 0.4));
    assert!((p.x - 2.0 * q.y).abs() < 1e-15 && (p.y + 2.0 * q.x).abs() < 1e-15);
    assert!((p.z - 2.0 * q.z).abs() < 1e-15);
    // start_s shifts time and re-homes.
    let mut c = base.clone();
    c.replay.start_s = 2.0;
    let d = at(&c, 1.0) - (at(&base, 3.0) - at(&base, 2.0));
    assert!(d.norm() < 1e-12, "{d}");
    // Mirror: symmetric about the last sample; hold: frozen there.
    let i = Instrument::new(&base).unwrap();
    for tau in [0.0013, 0.1, 0.77] {
        let (u, v) = (i.hand_pose(dur - tau), i.hand_pose(dur + tau));
        assert!((u.null_tip_pos_m - v.null_tip_pos_m).norm() < 1e-12);
        assert!((u.tremor_m - v.tremor_m).norm() < 1e-12);
    }
    let mut c = base.clone();
    c.replay.end = ReplayEnd::Hold;
    let last = nalgebra::Vector3::new(rec[0][n - 1], rec[1][n - 1], rec[2][n - 1]);
    assert!((at(&c, dur + 5.0) - last).norm() < 1e-12);
    // Orientation: constant is the tilt alone; the default wanders slowly, without tremor.
    let mut c = base.clone();
    c.replay.orientation = ReplayOrientation::Constant;
    let i = Instrument::new(&c).unwrap();
    let q0 = i.hand_pose(0.0).orientation;
    assert!(i.hand_pose(7.3).orientation.angle_to(&q0) < 1e-15);
    let i = Instrument::new(&base).unwrap();
    let angle: Vec<f64> = (0..2000)
        .map(|k| i.hand_pose(k as f64 * 5e-3).orientation.angle_to(&q0))
        .collect();
    let max_step = angle
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    // ≤ 0.2 Hz wander of ≤ 5 mrad: ≤ 2π·0.2·5e-3·5 ms ≈ 3.1e-5 rad per 5 ms step.
    assert!(max_step < 4e-5, "{max_step}");
}

#[test]
fn the_replay_preset_loads_from_the_repo_layout() {
    let table = scenarios::load("replay").unwrap();
    let cfg: SimConfig = toml::Value::Table(table).try_into().unwrap();
    assert!(cfg.replay.enabled);
    assert!(cfg.replay.file.starts_with("../shared/data"));
    let mut inst = Instrument::new(&cfg).unwrap();
    let (raw, truth) = inst.sample(0);
    assert!(raw.accel_v.iter().all(|v| v.is_finite()));
    assert_eq!(truth.null_tip_pos_m, cfg.tip_home_m);
}
