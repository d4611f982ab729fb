//! The default stack's hysteresis loop, measured in the simulator: loop width (max descending −
//! ascending extension at equal voltage, % of stroke) for full-range triangles of rising
//! frequency with only the hysteresis on, then with every effect on (creep, resonance, delay
//! and amplifier add their own lag to the loop, as on the real stack).
//!
//! `cargo run --release -p steadytip-sim --example piezo_loops`

use steadytip_sim::{period_s, DriveConfig, Manipulator, ManipulatorConfig, Waveform};

fn width_pct(m: &ManipulatorConfig, f_hz: f64) -> f64 {
    let drive = DriveConfig {
        enabled: true,
        waveform: Waveform::Triangle,
        center_v: 50.0,
        amplitude_v: 50.0,
        frequency_hz: f_hz,
        fade_in_s: 0.0,
        ..DriveConfig::default()
    };
    let mut man = Manipulator::new(m, &drive, period_s()).expect("valid config");
    let per = (1.0 / (f_hz * period_s())).round() as u64;
    // Settle for 3 periods (creep), measure the 4th.
    let (mut up, mut down) = (Vec::new(), Vec::new());
    let mut prev = f64::NAN;
    for k in 0..4 * per {
        let v = man.drive_voltages(k).expect("drive on")[0];
        man.advance_to(k + 1);
        if k >= 3 * per {
            let p = (v, man.extension_m()[0]);
            if v > prev {
                up.push(p)
            } else if v < prev {
                down.push(p)
            }
        }
        prev = v;
    }
    for b in [&mut up, &mut down] {
        b.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let at = |b: &[(f64, f64)], x: f64| {
        let i = b.partition_point(|p| p.0 < x).clamp(1, b.len() - 1);
        let (a, c) = (b[i - 1], b[i]);
        a.1 + (c.1 - a.1) * (x - a.0) / (c.0 - a.0)
    };
    let w = (8..=392)
        .map(|i| f64::from(i) * 0.25)
        .map(|x| at(&down, x) - at(&up, x))
        .fold(f64::MIN, f64::max);
    100.0 * w / m.stroke_m
}

fn main() {
    let all = ManipulatorConfig::default();
    let mut hyst = all.clone();
    hyst.amplifier.enabled = false;
    hyst.creep.enabled = false;
    hyst.dynamics.enabled = false;
    hyst.delay.enabled = false;
    println!("full-range triangle 0–100 V, loop width % of stroke (seed: ~15 %)");
    println!("{:>8} {:>12} {:>12}", "f (Hz)", "hysteresis", "all effects");
    for f in [0.05, 1.0, 2.0, 5.0, 8.0, 10.0, 12.0] {
        println!(
            "{f:>8} {:>12.2} {:>12.2}",
            width_pct(&hyst, f),
            width_pct(&all, f)
        );
    }
}
