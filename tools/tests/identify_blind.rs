//! Blind identification of every effect of the library. Each case makes data with
//! exactly one effect present and undeclared, writes it as a CSV with column names the tool has
//! never seen, and runs `steadytip identify` with its default settings; the tool must name
//! that effect first, and the steps naming it must remove at least half of the validation
//! RMSE's excess over the noise floor (the known measurement noise).
//!
//! Where the data come from:
//! - **Piezo stack** (`steadytip_sim::Manipulator`, the simulator's actuator physics at 20 kHz):
//!   open-loop multisine drive of stack 0 (`dac_volts`), its extension (`stack_um`, µm) plus
//!   white measurement noise of [`PIEZO_NOISE_UM`] (a displacement sensor; the simulator's
//!   truth is noise-free). Every manipulator effect is off except the one under test:
//!   delay, rate-dependent gain (the rate term of the simulator's rate-dependent PI model with a
//!   single linear operator), hysteresis (its play-operator bank, rate-independent, no dead
//!   zones), asymmetric saturation (its dead-zone operators on a linear play sum), creep, and
//!   the 120 Hz resonance (unmodelled dynamics; the drive then reaches up to 100 Hz).
//! - **Accelerometer** (`steadytip_sim::ImuModel`, the simulator's sensor model): the
//!   instrument tumbles slowly with a little hand acceleration; the output is channel 0
//!   (`acc_x_volts`), the input the true specific force along its axis (`ref_x_g`), the other
//!   five channels and the temperature sensor are further columns. Only white noise (the
//!   ADXL-203's rated 22.1 mm/s²) and the effect under test are on: warm-up temperature drift
//!   (with the temperature column: temperature; without it: drift in time), [NTU]'s
//!   cross-axis model (coupling) and the cubic non-linearity (a higher harmonic).
//! - **Periodic disturbance** (the simulator has none): the clean accelerometer data plus
//!   50 Hz mains pick-up of 1 mV on the output (phase and exact frequency drawn per seed).

mod common;

use common::BIN;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::TAU;
use std::path::Path;
use std::process::Command;
use steadytip_sim::{
    DriveConfig, ImuConfig, ImuModel, Manipulator, ManipulatorConfig, Waveform, G_MPS2,
};

const RATE_HZ: f64 = 2000.0;
const DURATION_S: f64 = 20.0;
/// White noise of the displacement measurement, µm (0.016 % of the 12.5 µm stroke).
const PIEZO_NOISE_UM: f64 = 0.002;

/// One data set: columns (the first is `t`, s), the output and inputs, the noise RMS.
struct Data {
    names: Vec<String>,
    cols: Vec<Vec<f64>>,
    output: &'static str,
    inputs: &'static [&'static str],
    noise: f64,
}

impl Data {
    fn write_csv(&self, path: &Path) {
        let mut s = self.names.join(",") + "\n";
        for i in 0..self.cols[0].len() {
            let row: Vec<String> = self.cols.iter().map(|c| format!("{:e}", c[i])).collect();
            s += &row.join(",");
            s.push('\n');
        }
        std::fs::write(path, s).unwrap();
    }
    fn drop_column(mut self, name: &str) -> Self {
        let i = self.names.iter().position(|n| n == name).unwrap();
        self.names.remove(i);
        self.cols.remove(i);
        self
    }
}

fn times() -> Vec<f64> {
    let n = (DURATION_S * RATE_HZ) as usize;
    (0..n).map(|i| i as f64 / RATE_HZ).collect()
}

/// The manipulator with every effect off (the amplifier's range still applies).
fn quiet_manipulator() -> ManipulatorConfig {
    let mut m = ManipulatorConfig::default();
    m.hysteresis.enabled = false;
    m.creep.enabled = false;
    m.dynamics.enabled = false;
    m.delay.enabled = false;
    m.amplifier.enabled = false;
    m
}

/// Open-loop multisine drive of stack 0 and its measured extension: row k holds the drive
/// written at t_k and the extension at t_{k+1}, after it acted for one period.
fn piezo(seed: u64, cfg: &ManipulatorConfig, band_hz: [f64; 2]) -> Data {
    let drive = DriveConfig {
        enabled: true,
        waveform: Waveform::Multisine,
        seed,
        band_hz,
        components: 5,
        ..DriveConfig::default()
    };
    let mut m = Manipulator::new(cfg, &drive, 1.0 / RATE_HZ).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let noise = Normal::new(0.0, PIEZO_NOISE_UM).unwrap();
    let t = times();
    let (mut v, mut x) = (vec![], vec![]);
    for k in 0..t.len() as u64 {
        v.push(m.drive_voltages(k).unwrap()[0]);
        m.advance_to(k + 1);
        x.push(m.extension_m()[0] * 1e6 + noise.sample(&mut rng));
    }
    Data {
        names: vec!["t".into(), "dac_volts".into(), "stack_um".into()],
        cols: vec![t, v, x],
        output: "stack_um",
        inputs: &["dac_volts"],
        noise: PIEZO_NOISE_UM,
    }
}

/// The simulator's rate-dependent modified PI model reduced to one part of it: `weights` on
/// `thresholds_v` (V), rate coefficients `rate`, dead zones `dz` with weights `dzw`.
fn hysteresis_cfg(
    thresholds_v: Vec<f64>,
    weights: Vec<f64>,
    rate: Vec<f64>,
    dz: Vec<f64>,
    dzw: Vec<f64>,
) -> ManipulatorConfig {
    let mut m = quiet_manipulator();
    let h = &mut m.hysteresis;
    h.enabled = true;
    h.thresholds_v = thresholds_v;
    h.weights = weights;
    h.rate_coefficients_s_per_v = rate;
    h.deadzone_thresholds_v = dz;
    h.deadzone_weights = dzw;
    m
}

fn piezo_case(seed: u64, effect: &str) -> Data {
    let mut m = quiet_manipulator();
    let mut band = [0.5, 12.0];
    match effect {
        "none" => {}
        "delay" => {
            m.delay.enabled = true;
            m.delay.delay_s = 0.005;
        }
        // y = (1 + c·|dV/dt|)·V: the gain grows by 10 % at 3 kV/s.
        "rate" => m = hysteresis_cfg(vec![0.0], vec![1.0], vec![3.3e-5], vec![0.0], vec![1.0]),
        "hysteresis" => m = play_bank_only(),
        // The slope drops by 30 % above 60 V and by another 30 % above 80 V.
        "saturation" => {
            m = hysteresis_cfg(
                vec![0.0],
                vec![1.0],
                vec![0.0],
                vec![0.0, 60.0, 80.0],
                vec![1.0, -0.3, -0.3],
            )
        }
        "creep" => m.creep.enabled = true,
        "creep3" => {
            m.creep.enabled = true;
            m.creep.fractions = vec![0.03; 3];
        }
        "dynamics" => {
            m.dynamics.enabled = true;
            band = [2.0, 100.0];
        }
        "hysteresis+creep" => {
            // Creep three times the default, so that its size is a tenth of the hysteresis'
            // rather than a thirtieth (below what the play bank leaves of the hysteresis).
            m = play_bank_only();
            m.creep.enabled = true;
            m.creep.fractions = vec![0.03; 3];
        }
        other => panic!("no piezo case {other}"),
    }
    piezo(seed, &m, band)
}

/// The simulator's default play operators, rate independent, without dead zones.
fn play_bank_only() -> ManipulatorConfig {
    let d = steadytip_sim::HysteresisConfig::default();
    let n = d.weights.len();
    hysteresis_cfg(
        d.thresholds_v,
        d.weights,
        vec![0.0; n],
        vec![0.0],
        vec![1.0],
    )
}

/// Accelerometer data with only white noise and the effects named on.
fn imu(seed: u64, effects: &[&str]) -> Data {
    let mut c = ImuConfig::default();
    c.cross_axis.enabled = false;
    c.nonlinearity.enabled = false;
    c.temperature.enabled = false;
    c.misalignment.enabled = false;
    c.noise.arw_mps2_per_sqrt_s = 0.0;
    c.noise.bias_instability_mps2 = 0.0;
    for e in effects {
        match *e {
            "coupling" => c.cross_axis.enabled = true,
            "harmonic" => c.nonlinearity.enabled = true,
            // Warm-up compressed into the record: τ = T/3 (curved, settles) for the case with
            // the temperature column, τ = T (a gentle drift) for the one without.
            "temperature" | "drift" => {
                c.temperature.enabled = true;
                c.temperature.warmup_rise_c = 20.0;
                let tau = if *e == "drift" {
                    DURATION_S
                } else {
                    DURATION_S / 3.0
                };
                c.temperature.time_scale = c.temperature.warmup_tau_s / tau;
            }
            "periodic" | "none" => {}
            other => panic!("no imu case {other}"),
        }
    }
    let mut s = [0u8; 32];
    s[..8].copy_from_slice(&seed.to_le_bytes());
    let model = ImuModel::new(&c, 1.0 / RATE_HZ, s, 0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Slow tumbling: the direction of gravity in the body frame from three slow multisines,
    // plus a little hand acceleration (1–15 Hz, ~0.05 g per axis).
    let comp = |rng: &mut ChaCha8Rng, lo: f64, hi: f64, n: usize| -> Vec<(f64, f64, f64)> {
        (0..n)
            .map(|_| {
                (
                    lo * (hi / lo).powf(rng.random::<f64>()),
                    rng.random::<f64>() * TAU,
                    0.5 + rng.random::<f64>(),
                )
            })
            .collect()
    };
    let slow: Vec<_> = (0..3).map(|_| comp(&mut rng, 0.03, 0.4, 3)).collect();
    let fast: Vec<_> = (0..3).map(|_| comp(&mut rng, 1.0, 15.0, 4)).collect();
    let eval = |c: &[(f64, f64, f64)], t: f64| -> f64 {
        c.iter().map(|(f, p, a)| a * (TAU * f * t + p).sin()).sum()
    };
    let mains_hz = 50.0 + 0.2 * (rng.random::<f64>() - 0.5);
    let mains_ph = rng.random::<f64>() * TAU;
    let periodic = effects.contains(&"periodic");
    let noise = Normal::new(0.0, 1.0).unwrap();
    let t = times();
    let mut cols = vec![vec![]; 9];
    for (k, &ts) in t.iter().enumerate() {
        let d: Vec<f64> = (0..3).map(|j| eval(&slow[j], ts)).collect();
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-9);
        let f =
            nalgebra::Vector3::from_fn(|j, _| G_MPS2 * (d[j] / norm + 0.02 * eval(&fast[j], ts)));
        let mut gauss = || noise.sample(&mut rng);
        let mut v = model.accel_v(k as u64, ts, &[f, f, f], &mut gauss);
        if periodic {
            v[0] += 1e-3 * (TAU * mains_hz * ts + mains_ph).sin();
        }
        let temp = model.temp_v(ts, &mut gauss);
        cols[0].push(ts);
        cols[1].push(f[0] / G_MPS2);
        for ch in 0..6 {
            cols[2 + ch].push(v[ch]);
        }
        cols[8].push(temp);
    }
    let names = [
        "t",
        "ref_x_g",
        "acc_x_volts",
        "acc_z1_volts",
        "acc_y2_volts",
        "acc_z2_volts",
        "acc_x3_volts",
        "acc_y3_volts",
        "temp_volts",
    ];
    // The rated white noise, V (1 V/g).
    let sd = c.noise.vrw_mps2_per_sqrt_hz * RATE_HZ.sqrt() / G_MPS2;
    Data {
        names: names.iter().map(|s| s.to_string()).collect(),
        cols,
        output: "acc_x_volts",
        inputs: &["ref_x_g"],
        noise: sd,
    }
}

fn case(seed: u64, effect: &str) -> Data {
    match effect {
        "temperature" | "coupling" | "harmonic" | "periodic" => imu(seed, &[effect]),
        "drift" => imu(seed, &["drift"]).drop_column("temp_volts"),
        "imu-none" => imu(seed, &["none"]),
        "imu-harmonic+periodic" => imu(seed, &["harmonic", "periodic"]),
        _ => piezo_case(seed, effect),
    }
}

fn identify(dir: &Path, name: &str, d: &Data) -> serde_json::Value {
    let f = dir.join(format!("{name}.csv"));
    d.write_csv(&f);
    let o = Command::new(BIN)
        .arg("identify")
        .arg(&f)
        .args(["--output", d.output, "--inputs", &d.inputs.join(",")])
        .args(["--json", "-q"])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    // The tool's candidate-by-candidate scores, when asked for.
    if std::env::var_os("STEADYTIP_IDENTIFY_DEBUG").is_some() {
        eprintln!("== {name}\n{}", String::from_utf8_lossy(&o.stderr));
    }
    serde_json::from_slice(&o.stdout).unwrap()
}

fn effects(j: &serde_json::Value) -> Vec<String> {
    j["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["effect"].as_str().unwrap().to_string())
        .collect()
}

/// Fraction of the excess RMSE over the noise removed by the steps naming `effect`.
fn removed_by(j: &serde_json::Value, effect: &str, noise: f64) -> f64 {
    let r0 = j["rmse_initial"].as_f64().unwrap();
    let fall: f64 = j["steps"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["effect"] == effect)
        .map(|s| s["rmse_before"].as_f64().unwrap() - s["rmse_after"].as_f64().unwrap())
        .sum();
    fall / (r0 - noise)
}

/// Every effect of the library, hidden, each on two seeds.
#[test]
fn each_effect_is_found_first() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("delay", "delay"),
        ("rate", "rate"),
        ("hysteresis", "hysteresis"),
        ("saturation", "saturation"),
        ("creep", "creep"),
        ("dynamics", "dynamics"),
        ("temperature", "temperature"),
        ("drift", "drift"),
        ("coupling", "coupling"),
        ("harmonic", "harmonic"),
        ("periodic", "periodic"),
    ];
    let mut failures = vec![];
    for (name, expect) in cases {
        for seed in [1, 2] {
            let d = case(seed, name);
            let j = identify(dir.path(), &format!("{name}{seed}"), &d);
            let e = effects(&j);
            let removed = removed_by(&j, expect, d.noise);
            eprintln!(
                "{name:<12} seed {seed}: rmse {:.4e} -> {:.4e} (noise {:.4e}), removed {:.0} % of the excess, steps {e:?}",
                j["rmse_initial"].as_f64().unwrap(),
                j["rmse_final"].as_f64().unwrap(),
                d.noise,
                100.0 * removed
            );
            if e.first().map(String::as_str) != Some(expect) || removed < 0.5 {
                failures.push(format!("{name} seed {seed}: {e:?}, removed {removed:.2}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Nothing hidden: nothing significant, on several seeds of both sources.
#[test]
fn no_false_positives() {
    let dir = tempfile::tempdir().unwrap();
    for seed in 1..=4 {
        for src in ["none", "imu-none"] {
            let d = case(seed, src);
            let j = identify(dir.path(), &format!("{src}{seed}"), &d);
            assert!(effects(&j).is_empty(), "{src} seed {seed}: {j}");
        }
    }
}

/// An effect's own size: the RMS of what it adds to the output (the data with it minus the
/// same data — same drive, motion and noise — without it), less the part the base model
/// (intercept + gain on the input, least squares over the whole record) absorbs.
fn intrinsic_size(seed: u64, name: &str, clean: &str) -> f64 {
    let (with, without) = (case(seed, name), case(seed, clean));
    let col = |d: &Data, n: &str| d.cols[d.names.iter().position(|x| x == n).unwrap()].clone();
    let (y1, y0) = (col(&with, with.output), col(&without, without.output));
    let u = col(&with, with.inputs[0]);
    let diff: Vec<f64> = y1.iter().zip(&y0).map(|(a, b)| a - b).collect();
    let n = diff.len() as f64;
    let (mu, md) = (u.iter().sum::<f64>() / n, diff.iter().sum::<f64>() / n);
    let suu: f64 = u.iter().map(|v| (v - mu) * (v - mu)).sum();
    let sud: f64 = u.iter().zip(&diff).map(|(a, b)| (a - mu) * (b - md)).sum();
    let k = sud / suu;
    (diff
        .iter()
        .zip(&u)
        .map(|(d, v)| (d - md - k * (v - mu)).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
}

/// Two effects at once: both found, the larger first (sizes: [`intrinsic_size`]).
#[test]
fn two_effects_in_order_of_size() {
    let dir = tempfile::tempdir().unwrap();
    for (both, a, b, clean) in [
        ("hysteresis+creep", "hysteresis", "creep3", "none"),
        ("imu-harmonic+periodic", "harmonic", "periodic", "imu-none"),
    ] {
        let (ea, eb) = (intrinsic_size(3, a, clean), intrinsic_size(3, b, clean));
        let (big, small) = if ea >= eb { (a, b) } else { (b, a) };
        let j = identify(dir.path(), both, &case(3, both));
        let e = effects(&j);
        eprintln!(
            "{both}: size {a} {ea:.3e}, {b} {eb:.3e}: rmse {:.3e}, steps {:?}",
            j["rmse_initial"].as_f64().unwrap(),
            j["steps"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| format!(
                    "{} -> {:.3e}",
                    s["effect"],
                    s["rmse_after"].as_f64().unwrap()
                ))
                .collect::<Vec<_>>()
        );
        // The effect a case is named after (`creep3` is creep).
        let pos = |k: &str| {
            let k = k.trim_end_matches(|c: char| c.is_ascii_digit());
            e.iter().position(|x| x == k)
        };
        let (pb, ps) = (pos(big), pos(small));
        assert!(pb.is_some() && ps.is_some(), "{both}: {e:?}");
        assert!(pb < ps, "{both}: {big} (larger) after {small}: {e:?}");
    }
}
