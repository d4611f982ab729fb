//! Configuration: defaults, TOML round trip, and refusal of bad values naming the field.

use steadytip_sim::{Instrument, Scenario, SimConfig, SimError};

fn field_of(e: &SimError) -> &str {
    match e {
        SimError::InvalidConfig { field, .. } => field,
    }
}

#[test]
fn defaults_are_valid_and_match_the_pipeline_nominals() {
    let c = SimConfig::default();
    c.validate().unwrap();
    assert_eq!(c.seed, 1);
    assert_eq!(c.scenario, Scenario::Hold);
    assert_eq!((c.accel_bias_v, c.accel_scale_v_per_g), (2.5, 1.0));
    assert_eq!((c.mag_bias_v, c.mag_scale_v_per_ut), (2.5, 0.01));
    assert_eq!((c.temp_offset_v, c.temp_scale_v_per_c), (0.5, 0.01));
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
        (|c| c.accel_rail_v = [5.0, 0.0], "sim.accel_rail_v"),
        (|c| c.accel_rail_v = [1.0, 1.0], "sim.accel_rail_v"),
        (|c| c.accel_noise_mps2 = -0.1, "sim.accel_noise_mps2"),
        (|c| c.accel_scale_v_per_g = 0.0, "sim.accel_scale_v_per_g"),
        (
            |c| c.accel_pos_body_m[2][1] = f64::NAN,
            "sim.accel_pos_body_m[2]",
        ),
        (
            |c| c.tip_offset_body_m[2] = f64::NAN,
            "sim.tip_offset_body_m",
        ),
        (|c| c.mag_noise_ut = -1.0, "sim.mag_noise_ut"),
        (|c| c.mag_inclination_deg = 95.0, "sim.mag_inclination_deg"),
        (|c| c.tracker_noise_m = f64::NAN, "sim.tracker_noise_m"),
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
        (|c| c.temp_c = f64::NAN, "sim.temp_c"),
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
