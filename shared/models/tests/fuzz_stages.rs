//! Fuzz every stage's input: Sensing, Estimator, TremorFilter and Controller (alone and chained
//! as in `Pipeline`) fed arbitrary f64 (NaN, ±inf, subnormals, 1e300, …) in every field and
//! arbitrary header fields. No panic; every non-finite output carries INVALID_INPUT or
//! STALE_INPUT; the command's `piezo_v` is always finite and inside the drive range.

use proptest::prelude::*;
use steadytip_contract::{
    flags, CalibratedSample, Header, IntentSample, RawSample, StateSample, STAGES,
};
use steadytip_models::{
    Controller, ControllerConfig, Estimator, EstimatorConfig, FilterKind, ModelFiles, Pipeline,
    PipelineConfig, Sensing, SensingConfig, TremorConfig, TremorFilter,
};

const BAD: u32 = flags::INVALID_INPUT | flags::STALE_INPUT;

/// Mostly the nasty values, some plausible ones so that stages also reach their normal paths.
fn num() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => prop::sample::select(&[
            f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY, f64::MAX, f64::MIN,
            f64::MIN_POSITIVE, 5e-324, -5e-324, 1e300, -1e300, 1e-300, 0.0, -0.0, 1.0, 2.5,
            0.05, 4.95,
        ][..]),
        2 => any::<f64>(),
        3 => -1.0..1.0f64,
        2 => 0.0..5.0f64,
    ]
}

fn arr<const N: usize>() -> impl Strategy<Value = [f64; N]> {
    prop::array::uniform(num())
}

fn header() -> impl Strategy<Value = Header> {
    (
        any::<u64>(),
        any::<u64>(),
        prop::array::uniform::<_, STAGES>(any::<u64>()),
        any::<u32>(),
        any::<u32>(),
    )
        .prop_map(|(seq, t_sample_ns, t_pub_ns, flags, pub_count)| Header {
            seq,
            t_sample_ns,
            t_pub_ns,
            flags,
            pub_count,
        })
}

fn raw() -> impl Strategy<Value = RawSample> {
    (
        header(),
        arr::<6>(),
        arr::<3>(),
        num(),
        (arr::<3>(), arr::<3>(), arr::<4>()),
        prop_oneof![Just(0u32), Just(1u32), any::<u32>()],
        (
            prop_oneof![Just(0u32), Just(1u32), any::<u32>()],
            arr::<3>(),
        ),
    )
        .prop_map(
            |(header, accel_v, mag_v, temp_v, (tip, handle, quat), tv, (gv, gyro))| RawSample {
                header,
                accel_v,
                mag_v,
                temp_v,
                tracker_tip_pos_m: tip,
                tracker_handle_pos_m: handle,
                tracker_handle_quat: quat,
                tracker_valid: tv,
                gyro_valid: gv,
                gyro_rad_s: gyro,
            },
        )
}

fn calibrated() -> impl Strategy<Value = CalibratedSample> {
    (
        header(),
        arr::<6>(),
        arr::<3>(),
        num(),
        (arr::<3>(), arr::<3>(), arr::<4>()),
        (any::<u32>(), arr::<3>()),
    )
        .prop_map(
            |(header, accel_mps2, mag_ut, temp_c, (tip, handle, quat), (valid_mask, gyro))| {
                CalibratedSample {
                    header,
                    accel_mps2,
                    mag_ut,
                    temp_c,
                    tip_pos_m: tip,
                    handle_pos_m: handle,
                    handle_quat: quat,
                    valid_mask,
                    reserved: 0,
                    gyro_rad_s: gyro,
                }
            },
        )
}

fn state() -> impl Strategy<Value = StateSample> {
    (
        header(),
        (arr::<3>(), arr::<3>(), arr::<3>()),
        (arr::<3>(), arr::<3>(), arr::<3>()),
        (arr::<3>(), arr::<4>(), arr::<3>()),
        (arr::<4>(), arr::<3>(), arr::<3>(), any::<u64>()),
    )
        .prop_map(
            |(header, (tp, tv, ta), (np, nv, na), (hp, hq, hr), (iq, ir, id, iseq))| StateSample {
                header,
                tip_pos_m: tp,
                tip_vel_mps: tv,
                tip_acc_mps2: ta,
                null_tip_pos_m: np,
                null_tip_vel_mps: nv,
                null_tip_acc_mps2: na,
                handle_pos_m: hp,
                handle_quat: hq,
                handle_rate_rad_s: hr,
                imu_quat: iq,
                imu_rate_rad_s: ir,
                imu_tip_disp_m: id,
                imu_seq: iseq,
            },
        )
}

fn intent() -> impl Strategy<Value = IntentSample> {
    (
        header(),
        (arr::<3>(), arr::<3>(), arr::<3>()),
        (arr::<3>(), arr::<3>()),
        any::<u64>(),
    )
        .prop_map(|(header, (ip, tr, tp), (f, a), h)| IntentSample {
            header,
            intent_pos_m: ip,
            tremor_m: tr,
            tremor_pred_m: tp,
            freq_hz: f,
            amp_m: a,
            prediction_horizon_ns: h,
        })
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn assert_flagged(all_finite: bool, header: &Header, what: &str) {
    assert!(
        all_finite || header.flags & BAD != 0,
        "{what}: non-finite output without INVALID/STALE flag (flags {:#x})",
        header.flags
    );
}

fn check_cal(c: &CalibratedSample) {
    let ok = finite(&c.accel_mps2)
        && finite(&c.mag_ut)
        && c.temp_c.is_finite()
        && finite(&c.tip_pos_m)
        && finite(&c.handle_pos_m)
        && finite(&c.handle_quat);
    assert_flagged(ok, &c.header, "sensing");
}

fn check_state(s: &StateSample) {
    let ok = [
        &s.tip_pos_m[..],
        &s.tip_vel_mps,
        &s.tip_acc_mps2,
        &s.null_tip_pos_m,
        &s.null_tip_vel_mps,
        &s.null_tip_acc_mps2,
        &s.handle_pos_m,
        &s.handle_quat,
        &s.handle_rate_rad_s,
    ]
    .iter()
    .all(|v| finite(v));
    assert_flagged(ok, &s.header, "estimation");
}

fn check_intent(i: &IntentSample) {
    let ok = [
        &i.intent_pos_m[..],
        &i.tremor_m,
        &i.tremor_pred_m,
        &i.freq_hz,
        &i.amp_m,
    ]
    .iter()
    .all(|v| finite(v));
    assert_flagged(ok, &i.header, "tremor");
}

fn check_cmd(c: &steadytip_contract::CommandSample, full_v: f64) {
    for v in c.piezo_v {
        assert!(
            v.is_finite() && (0.0..=full_v).contains(&v),
            "piezo_v {v} outside 0..={full_v} (flags {:#x})",
            c.header.flags
        );
    }
    assert_flagged(finite(&c.tip_offset_m), &c.header, "actuation");
}

/// A plausible first sample so that filters are initialised before the garbage arrives.
fn good_raw(k: u64) -> RawSample {
    RawSample {
        header: Header {
            seq: k,
            t_sample_ns: k * 500_000,
            ..Default::default()
        },
        accel_v: [2.5; 6],
        mag_v: [2.5; 3],
        temp_v: 0.75,
        tracker_tip_pos_m: [0.0, 0.0, 0.18],
        tracker_handle_pos_m: [0.0; 3],
        tracker_handle_quat: [1.0, 0.0, 0.0, 0.0],
        tracker_valid: 1,
        gyro_valid: 0,
        gyro_rad_s: [0.0; 3],
    }
}

fn filter_kind() -> impl Strategy<Value = FilterKind> {
    prop::sample::select(FilterKind::ALL.to_vec())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn sensing_never_panics_and_flags(inputs in prop::collection::vec(raw(), 1..24)) {
        let mut s = Sensing::new(&SensingConfig::default()).unwrap();
        for r in &inputs {
            check_cal(&s.step(r));
        }
    }

    #[test]
    fn estimator_never_panics_and_flags(inputs in prop::collection::vec(calibrated(), 1..24)) {
        let mut e = Estimator::new(&EstimatorConfig::default()).unwrap();
        for c in &inputs {
            check_state(&e.step(c));
        }
    }

    #[test]
    fn tremor_never_panics_and_flags(
        kind in filter_kind(),
        inputs in prop::collection::vec(state(), 1..24),
    ) {
        let cfg = TremorConfig { filter: kind, ..TremorConfig::default() };
        let mut t = TremorFilter::new(&cfg).unwrap();
        for s in &inputs {
            check_intent(&t.step(s));
        }
    }

    #[test]
    fn controller_command_is_always_safe(
        pairs in prop::collection::vec((intent(), state(), any::<bool>()), 1..24),
        volts in prop_oneof![Just(100.0), 1e-3..1e4f64],
    ) {
        let mut cfg = ControllerConfig::default();
        cfg.manipulator.volts_per_stroke = volts;
        let mut c = Controller::new(&cfg).unwrap();
        for (i, s, stale) in &pairs {
            let cmd = if *stale { c.on_stale() } else { c.step(i, s) };
            check_cmd(&cmd, volts);
        }
    }

    #[test]
    fn pipeline_survives_garbage_after_a_good_start(
        kind in filter_kind(),
        inputs in prop::collection::vec(raw(), 1..32),
    ) {
        let mut cfg = PipelineConfig::default();
        cfg.tremor.filter = kind;
        let mut p = Pipeline::new(&cfg, &ModelFiles::default()).unwrap();
        for k in 0..50 {
            p.step(&good_raw(k));
        }
        for (k, r) in inputs.iter().enumerate() {
            // Interleave good samples so the stages go back and forth between paths.
            let r = if k % 3 == 2 { good_raw(50 + k as u64) } else { *r };
            let (cal, st, int, cmd) = p.step(&r);
            check_cal(&cal);
            check_state(&st);
            check_intent(&int);
            check_cmd(&cmd, cfg.actuation.manipulator.volts_per_stroke);
        }
    }
}
