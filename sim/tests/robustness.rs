//! No input makes the simulator panic or produce non-physical output.

use proptest::prelude::*;
use steadytip_contract::CommandSample;
use steadytip_sim::{Instrument, Scenario, SimConfig};

fn scenario() -> impl Strategy<Value = Scenario> {
    prop_oneof![
        Just(Scenario::Hold),
        Just(Scenario::Pointing),
        Just(Scenario::Circle)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn any_commands_keep_outputs_physical(
        seed in any::<u64>(),
        sc in scenario(),
        volts in prop::collection::vec(prop::array::uniform3(prop::num::f64::ANY), 1..40),
        start in 0u64..10_000_000,
    ) {
        let cfg = SimConfig { seed, scenario: sc, ..SimConfig::default() };
        let mut inst = Instrument::new(&cfg).unwrap();
        inst.fast_forward(start);
        for (k, v) in volts.iter().enumerate() {
            let seq = start + k as u64;
            let (raw, truth) = inst.sample(seq);
            prop_assert_eq!(raw.header.seq, seq);
            for a in raw.accel_v {
                prop_assert!((cfg.accel_rail_v[0]..=cfg.accel_rail_v[1]).contains(&a));
            }
            for e in truth.piezo_ext_m {
                prop_assert!((0.0..=cfg.manipulator.stroke_m).contains(&e));
            }
            let all = raw.mag_v.iter().chain(&raw.tracker_tip_pos_m).chain(&raw.tracker_handle_pos_m)
                .chain(&raw.tracker_handle_quat).chain(&truth.tip_pos_m).chain(&truth.handle_quat);
            for x in all {
                prop_assert!(x.is_finite());
            }
            let qn: f64 = raw.tracker_handle_quat.iter().map(|x| x * x).sum();
            prop_assert!((qn - 1.0).abs() < 1e-9);
            // The tip never leaves the manipulator's workspace around the null tip.
            let d: f64 = truth.tip_pos_m.iter().zip(truth.null_tip_pos_m)
                .map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
            let m = &cfg.manipulator;
            prop_assert!(d <= m.amplification.max(m.lateral_amplification) * m.stroke_m);
            inst.apply(&CommandSample { piezo_v: *v, ..CommandSample::default() });
        }
    }
}
