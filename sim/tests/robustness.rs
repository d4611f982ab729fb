//! No input makes the simulator panic or produce non-physical output.

use proptest::prelude::*;
use steadytip_contract::CommandSample;
use steadytip_sim::{Instrument, Scenario, SimConfig};

fn scenario() -> impl Strategy<Value = Scenario> {
    prop_oneof![
        Just(Scenario::Hold),
        Just(Scenario::Pointing),
        Just(Scenario::Circle),
        Just(Scenario::Calibration),
        Just(Scenario::Clamped)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn any_commands_keep_outputs_physical(
        seed in any::<u64>(),
        sc in scenario(),
        volts in prop::collection::vec(prop::array::uniform3(prop::num::f64::ANY), 1..40),
        // Up to ~17 min: fast-forwarding the IMU's stateful noise costs ~50 draws per 10 ms block.
        start in 0u64..2_000_000,
    ) {
        let cfg = SimConfig { seed, scenario: sc, ..SimConfig::default() };
        let mut inst = Instrument::new(&cfg).unwrap();
        inst.fast_forward(start);
        for (k, v) in volts.iter().enumerate() {
            let seq = start + k as u64;
            let (raw, truth) = inst.sample(seq);
            prop_assert_eq!(raw.header.seq, seq);
            let rail = cfg.imu.saturation.accel_rail_v;
            for a in raw.accel_v {
                // Quantisation may round a railed value by half an LSB.
                prop_assert!((rail[0] - 1e-4..=rail[1] + 1e-4).contains(&a), "{}", a);
            }
            for e in truth.piezo_ext_m {
                prop_assert!((0.0..=cfg.manipulator.stroke_m).contains(&e));
            }
            prop_assert_eq!(raw.tracker_valid, 1);
            let all = raw.mag_v.iter().chain(&raw.tracker_tip_pos_m).chain(&raw.tracker_handle_pos_m)
                .chain(&raw.tracker_handle_quat).chain(&truth.tip_pos_m).chain(&truth.handle_quat)
                .chain(std::iter::once(&raw.temp_v));
            for x in all {
                prop_assert!(x.is_finite());
            }
            let qn: f64 = raw.tracker_handle_quat.iter().map(|x| x * x).sum();
            prop_assert!((qn - 1.0).abs() < 1e-9);
            // The tip never leaves the manipulator's workspace around the null tip.
            let d: f64 = truth.tip_pos_m.iter().zip(truth.null_tip_pos_m)
                .map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
            let m = &cfg.manipulator;
            // Farthest reach: a corner of the lateral hexagon, 1.16 × the inscribed radius,
            // with margin because hysteresis leaves the rest extension off mid-stroke.
            let reach = 1.4 * inst.manipulator().geometry().lateral_reach_m();
            prop_assert!(d <= reach.hypot(m.amplification * m.stroke_m), "{}", d);
            inst.apply(&CommandSample { piezo_v: *v, ..CommandSample::default() });
        }
    }
}

/// Extreme but valid configurations: every numeric bound at its edge. None may panic or put a
/// non-finite number where a measurement is reported.
#[test]
fn extreme_valid_configs_stay_finite() {
    type Edit = fn(&mut SimConfig);
    let edits: &[(&str, Edit)] = &[
        ("fast big tremor", |c| {
            c.tremor_freq_hz = 100.0;
            c.tremor_freq_spread_hz = 99.9;
            c.tremor_amp_m = 1e-3;
            c.tremor_amp_modulation = 0.999;
            c.angular_tremor_rad = 0.05;
            c.orientation_wander_rad = 0.2;
            c.drift_m = 1e-2;
        }),
        ("jerk storm", |c| {
            c.jerks.rate_per_s = 100.0;
            c.jerks.amp_min_m = 1e-2;
            c.jerks.amp_max_m = 1e-2;
            c.jerks.duration_s = 0.5;
        }),
        ("noise at its bounds", |c| {
            let n = &mut c.imu.noise;
            n.vrw_mps2_per_sqrt_hz = 10.0;
            n.arw_mps2_per_sqrt_s = 10.0;
            n.bias_instability_mps2 = 10.0;
            n.bias_instability_tau_min_s = 0.1;
            n.bias_instability_tau_max_s = 1e6;
            n.mag_white_ut = 1e3;
            n.temp_white_c = 100.0;
        }),
        ("single-member bank", |c| {
            c.imu.noise.bias_instability_tau_min_s = 5.0;
            c.imu.noise.bias_instability_tau_max_s = 5.0;
        }),
        ("instant warm-up", |c| {
            c.imu.temperature.time_scale = 1e9;
            c.imu.temperature.warmup_tau_s = 1e-9;
            c.imu.temperature.warmup_rise_c = 100.0;
            c.imu.temperature.bias_tempco_v_per_c = [0.1; 6];
            c.imu.temperature.scale_tempco_per_c = [1e-2; 6];
        }),
        ("cross-axis at its bounds", |c| {
            let x = &mut c.imu.cross_axis;
            x.inplane_v_per_g = [1.0; 6];
            x.inplane_v_per_g2 = [-1.0; 6];
            x.normal_v_per_g = [1.0; 6];
            x.normal_v_per_g2 = [1.0; 6];
            x.scale_normal_per_g = [-0.2; 6];
            x.scale_normal_per_g2 = [0.1; 6];
            c.imu.nonlinearity.cubic_per_g2 = [-0.1; 6];
            c.imu.misalignment.axis_rotation_rad = [[0.2; 3]; 6];
        }),
        ("1-bit ADC", |c| c.imu.quantisation.bits = 1),
        ("32-bit ADC, tight rails", |c| {
            c.imu.quantisation.bits = 32;
            c.imu.saturation.accel_rail_v = [2.5, 2.5 + 1e-9];
            c.imu.saturation.mag_rail_v = [-1e3, 1e3];
        }),
        ("near-singular soft iron", |c| {
            c.imu.mag_iron.soft_iron = [[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1001]];
            c.imu.mag_iron.hard_iron_ut = [1e3, -1e3, 1e3];
        }),
        ("slow, lossy tracker", |c| {
            c.tracker.latency_samples = 2000;
            c.tracker.dropout.enabled = true;
            c.tracker.dropout.rate_per_s = 100.0;
            c.tracker.dropout.duration_min_s = 10.0;
            c.tracker.dropout.duration_max_s = 10.0;
            c.tracker.noise.pos_m = 0.1;
            c.tracker.noise.rot_rad = 0.1;
        }),
        ("zero-length calibration", |c| {
            c.scenario = Scenario::Calibration;
            c.calibration.hold_s = 0.0;
            c.calibration.transition_s = 0.0;
            c.calibration.sweep_s = 0.0;
        }),
        ("calibration without sweeps", |c| {
            c.scenario = Scenario::Calibration;
            c.calibration.sweep_tilts_deg = vec![];
            c.calibration.hold_s = 1e-3;
        }),
    ];
    for (name, edit) in edits {
        let mut cfg = SimConfig::default();
        edit(&mut cfg);
        cfg.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut inst = Instrument::new(&cfg).unwrap();
        for seq in (0..3000).chain([100_000, 5_000_000, u64::MAX / 2]) {
            let (raw, truth) = inst.sample(seq);
            let measured = raw
                .accel_v
                .iter()
                .chain(&raw.mag_v)
                .chain(std::iter::once(&raw.temp_v));
            assert!(
                measured.clone().all(|v| v.is_finite()),
                "{name} seq {seq}: {raw:?}"
            );
            if raw.tracker_valid == 1 {
                let t = raw
                    .tracker_tip_pos_m
                    .iter()
                    .chain(&raw.tracker_handle_pos_m)
                    .chain(&raw.tracker_handle_quat);
                assert!(t.clone().all(|v| v.is_finite()), "{name} seq {seq}");
            }
            let tr = truth
                .tip_pos_m
                .iter()
                .chain(&truth.handle_pos_m)
                .chain(&truth.handle_quat)
                .chain(&truth.tremor_m);
            assert!(tr.clone().all(|v| v.is_finite()), "{name} seq {seq}");
        }
    }
}
