//! Configuration: defaults, TOML round trip, and refusal of bad values naming the field.

use steadytip_sim::{Instrument, Scenario, SimConfig, SimError};

fn field_of(e: &SimError) -> &str {
    match e {
        SimError::InvalidConfig { field, .. } => field,
        SimError::Replay { .. } => "sim.replay.file",
    }
}

#[test]
fn defaults_are_valid_and_match_the_pipeline_nominals() {
    let c = SimConfig::default();
    c.validate().unwrap();
    assert_eq!(c.seed, 1);
    assert_eq!(c.scenario, Scenario::Hold);
    let i = &c.imu;
    assert_eq!((i.accel_bias_v, i.accel_scale_v_per_g), (2.5, 1.0));
    assert_eq!((i.mag_bias_v, i.mag_scale_v_per_ut), (2.5, 0.01));
    assert_eq!((i.temp_offset_v, i.temp_scale_v_per_c), (0.5, 0.01));
    // The sensing stage flags readings at its rails 0.05 / 4.95 V as saturated: the simulated
    // sensor clips exactly there.
    assert_eq!(i.saturation.accel_rail_v, [0.05, 4.95]);
    assert_eq!(
        (
            c.manipulator.amplification,
            c.manipulator.stroke_m,
            c.manipulator.amplifier.max_v
        ),
        (9.4, 12.5e-6, 100.0)
    );
}

#[test]
fn toml_round_trip_and_partial_files() {
    let c = SimConfig::default();
    let text = toml::to_string(&c).unwrap();
    let back: SimConfig = toml::from_str(&text).unwrap();
    assert_eq!(back, c);

    let partial: SimConfig =
        toml::from_str("scenario = \"circle\"\nseed = 7\ntremor_amp_m = 3e-5\n").unwrap();
    assert_eq!(partial.scenario, Scenario::Circle);
    assert_eq!(partial.seed, 7);
    assert_eq!(partial.tremor_amp_m, 3e-5);
    assert_eq!(partial.drift_m, c.drift_m);
    let p: SimConfig = toml::from_str("scenario = \"pointing\"").unwrap();
    assert_eq!(p.scenario, Scenario::Pointing);
}

#[test]
fn unknown_key_or_scenario_is_refused() {
    let e = toml::from_str::<SimConfig>("tremor_amp = 1e-5").unwrap_err();
    assert!(e.to_string().contains("tremor_amp"), "{e}");
    let e = toml::from_str::<SimConfig>("scenario = \"spiral\"").unwrap_err();
    assert!(e.to_string().contains("spiral"), "{e}");
    let e = toml::from_str::<SimConfig>("[imu.noise]\nvrw = 1e-4\n").unwrap_err();
    assert!(e.to_string().contains("vrw"), "{e}");
    let e = toml::from_str::<SimConfig>("[imu.cross_axis]\nenabled = 1\n").unwrap_err();
    assert!(e.to_string().contains("enabled"), "{e}");
}

#[test]
fn bad_values_name_the_field() {
    type Edit = fn(&mut SimConfig);
    let cases: &[(Edit, &str)] = &[
        (|c| c.tremor_amp_m = f64::NAN, "sim.tremor_amp_m"),
        (|c| c.tremor_amp_m = -1e-6, "sim.tremor_amp_m"),
        (|c| c.tremor_amp_m = 0.01, "sim.tremor_amp_m"),
        (|c| c.drift_m = -1.0, "sim.drift_m"),
        (|c| c.angular_tremor_rad = -1e-4, "sim.angular_tremor_rad"),
        (|c| c.tremor_freq_hz = f64::INFINITY, "sim.tremor_freq_hz"),
        (|c| c.tremor_freq_hz = 0.0, "sim.tremor_freq_hz"),
        (
            |c| c.tremor_freq_spread_hz = 20.0,
            "sim.tremor_freq_spread_hz",
        ),
        (
            |c| c.tremor_amp_modulation = 1.0,
            "sim.tremor_amp_modulation",
        ),
        (
            |c| c.imu.saturation.accel_rail_v = [5.0, 0.0],
            "sim.imu.saturation.accel_rail_v",
        ),
        (
            |c| c.imu.saturation.accel_rail_v = [1.0, 1.0],
            "sim.imu.saturation.accel_rail_v",
        ),
        (
            |c| c.imu.noise.vrw_mps2_per_sqrt_hz = -0.1,
            "sim.imu.noise.vrw_mps2_per_sqrt_hz",
        ),
        (
            |c| c.imu.noise.arw_mps2_per_sqrt_s = f64::NAN,
            "sim.imu.noise.arw_mps2_per_sqrt_s",
        ),
        (
            |c| c.imu.noise.bias_instability_tau_min_s = 0.001,
            "sim.imu.noise.bias_instability_tau_min_s",
        ),
        (
            |c| c.imu.noise.bias_instability_tau_max_s = 0.2,
            "sim.imu.noise.bias_instability_tau_max_s",
        ),
        (
            |c| c.imu.accel_scale_v_per_g = 0.0,
            "sim.imu.accel_scale_v_per_g",
        ),
        (
            |c| c.imu.accel_pos_body_m[2][1] = f64::NAN,
            "sim.imu.accel_pos_body_m[2]",
        ),
        (
            |c| c.imu.cross_axis.scale_normal_per_g[3] = 0.5,
            "sim.imu.cross_axis.scale_normal_per_g",
        ),
        (
            |c| c.imu.bias_scale.scale_error[0] = -0.9,
            "sim.imu.bias_scale.scale_error",
        ),
        (
            |c| c.imu.temperature.warmup_tau_s = 0.0,
            "sim.imu.temperature.warmup_tau_s",
        ),
        (
            |c| c.imu.temperature.time_scale = -1.0,
            "sim.imu.temperature.time_scale",
        ),
        (
            |c| c.imu.misalignment.axis_rotation_rad[4][0] = 1.0,
            "sim.imu.misalignment.axis_rotation_rad[4]",
        ),
        (|c| c.imu.quantisation.bits = 0, "sim.imu.quantisation.bits"),
        (
            |c| c.imu.quantisation.bits = 33,
            "sim.imu.quantisation.bits",
        ),
        (
            |c| c.imu.quantisation.range_v = [5.0, 0.0],
            "sim.imu.quantisation.range_v",
        ),
        (
            |c| c.imu.mag_iron.soft_iron = [[0.0; 3]; 3],
            "sim.imu.mag_iron.soft_iron",
        ),
        (
            |c| c.imu.mag_iron.hard_iron_ut[1] = f64::INFINITY,
            "sim.imu.mag_iron.hard_iron_ut",
        ),
        (
            |c| c.tracker.latency_samples = 5000,
            "sim.tracker.latency_samples",
        ),
        (
            |c| c.tracker.dropout.duration_max_s = 100.0,
            "sim.tracker.dropout.duration_max_s",
        ),
        (|c| c.jerks.amp_max_m = 1e-6, "sim.jerks.amp_max_m"),
        (|c| c.jerks.duration_s = 0.0, "sim.jerks.duration_s"),
        (|c| c.jerks.rate_per_s = -1.0, "sim.jerks.rate_per_s"),
        (
            |c| c.calibration.hold_s = f64::NAN,
            "sim.calibration.hold_s",
        ),
        (
            |c| c.calibration.sweep_tilts_deg = vec![400.0],
            "sim.calibration.sweep_tilts_deg",
        ),
        (
            |c| c.tip_offset_body_m[2] = f64::NAN,
            "sim.tip_offset_body_m",
        ),
        (
            |c| c.imu.noise.mag_white_ut = -1.0,
            "sim.imu.noise.mag_white_ut",
        ),
        (
            |c| c.imu.mag_inclination_deg = 95.0,
            "sim.imu.mag_inclination_deg",
        ),
        (
            |c| c.tracker.noise.pos_m = f64::NAN,
            "sim.tracker.noise.pos_m",
        ),
        (
            |c| c.manipulator.stroke_m = -12.5e-6,
            "sim.manipulator.stroke_m",
        ),
        (
            |c| c.manipulator.stroke_m = -12.5e-6,
            "sim.manipulator.stroke_m",
        ),
        (
            |c| c.manipulator.amplifier.max_v = 0.0,
            "sim.manipulator.amplifier.max_v",
        ),
        (
            |c| c.manipulator.amplification = f64::NAN,
            "sim.manipulator.amplification",
        ),
        (
            |c| c.manipulator.amplifier.time_constant_s = -1e-4,
            "sim.manipulator.amplifier.time_constant_s",
        ),
        (
            |c| c.manipulator.actuator_angles_deg[0] = f64::INFINITY,
            "sim.manipulator.actuator_angles_deg",
        ),
        (
            |c| c.imu.temperature.ambient_c = f64::NAN,
            "sim.imu.temperature.ambient_c",
        ),
    ];
    for (edit, field) in cases {
        let mut c = SimConfig::default();
        edit(&mut c);
        let e = c.validate().unwrap_err();
        assert_eq!(field_of(&e), *field, "{e}");
        let msg = e.to_string();
        assert!(msg.starts_with(field) && msg.contains("(got "), "{msg}");
        assert!(Instrument::new(&c).is_err());
    }
    let c = SimConfig {
        tremor_amp_m: -1e-6,
        ..SimConfig::default()
    };
    assert_eq!(
        c.validate().unwrap_err().to_string(),
        "sim.tremor_amp_m: must be finite and in 0e0..=1e-3 (got -1e-6)"
    );
}
