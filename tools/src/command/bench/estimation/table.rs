//! The text `steadytip bench estimation` prints.

use super::*;

pub(super) fn text(r: &Report) -> String {
    let mut txt = String::new();
    let nz = &r.noise;
    outln!(txt, "estimation in the simulator: scenario {}, seed {}, {} s at 2 kHz (first {} s not scored), {}",
        r.scenario,
        r.seed,
        r.duration_s,
        r.warmup_s,
        if nz.calibrated_errors_off {
            "calibratable sensor errors off (a calibrated instrument)"
        } else {
            "every sensor error on, sensing with the calibration file"
        }
    );
    outln!(txt, "noise: accelerometers {:.1} mm/s² white per sample, random walk {:.1e} m/s²/√s, bias instability {:.1e} m/s²; gyros (3G-3A) {:.2} °/s; magnetometer {:.2} µT; tracker {:.0} µm / {:.1e} rad",
        nz.accel_white_mps2_per_sample * 1e3,
        nz.accel_random_walk_mps2_sqrt_s,
        nz.accel_bias_instability_mps2,
        nz.gyro_white_deg_s_per_sample,
        nz.mag_white_ut,
        nz.tracker_pos_m * 1e6,
        nz.tracker_rot_rad
    );
    outln!(
        txt,
        "accelerometer chips at {:?} m; predicted Ω̇ σ per sample {:.3?} rad/s²",
        nz.accel_pos_body_m,
        nz.predicted_ang_acc_sigma_rad_s2
    );
    outln!(txt, "\norientation error vs truth (°)");
    outln!(
        txt,
        "{:<50} {:>8} {:>8} {:>10} {:>10}",
        "filter",
        "rms",
        "max",
        "rms first",
        "rms last"
    );
    for o in &r.orientation {
        outln!(
            txt,
            "{:<50} {:>8.3} {:>8.3} {:>10.3} {:>10.3}",
            o.filter,
            o.rms_deg,
            o.max_deg,
            o.rms_first_deg,
            o.rms_last_deg
        );
    }
    outln!(
        txt,
        "\nbody-rate error vs truth, std per axis x / y / z (°/s)"
    );
    for x in &r.rate {
        outln!(
            txt,
            "{:<50} {:>9.4} {:>9.4} {:>9.4}",
            x.source,
            x.std_deg_s[0],
            x.std_deg_s[1],
            x.std_deg_s[2]
        );
    }
    outln!(txt, "\nangular resolution per sample, all-accelerometer (6A) vs conventional (3G-3A) IMU ([NTU] table)"
    );
    outln!(
        txt,
        "{:<5} {:>10} {:>10} {:>10} {:>8} {:>9} | {:>9} {:>9} {:>7} {:>10}",
        "axis",
        "3G-3A °/s",
        "6A °/s",
        "6A pred.",
        "lever",
        "improv.",
        "seed 3G3A",
        "seed 6A",
        "seed ×",
        "seed lever"
    );
    for x in &r.resolution {
        outln!(txt, "{:<5} {:>10.4} {:>10.5} {:>10.5} {:>5.1} mm {:>8.1}× | {:>9.2} {:>9.2e} {:>6.0}× {:>7.1} mm",
            x.axis,
            x.gyro_3g3a_deg_s,
            x.accel_6a_deg_s,
            x.accel_6a_predicted_deg_s,
            x.lever_m * 1e3,
            x.improvement,
            x.seed_3g3a_deg_s,
            x.seed_6a_deg_s,
            x.seed_improvement,
            x.seed_lever_m * 1e3
        );
    }
    outln!(txt, "\ntip displacement in the tremor band ({}–{} Hz × {}, leak {} s), error vs truth (µm); truth band RMS {:.2} µm",
        r.tip_band_hz[0], r.tip_band_hz[1], r.tip_band_passes, r.tip_band_leak_s,
        r.tip_band_signal_rms_um
    );
    for x in &r.tip {
        outln!(
            txt,
            "{:<50} {:>10.2} {:>10.2}",
            x.estimate,
            x.rms_um,
            x.max_um
        );
    }
    let b = &r.tip_noise_bound;
    outln!(txt, "noise bound of the stage's band from the IMU's Allan terms: {:.2} µm (translational alone {:.2}, angular alone {:.2}); the stage's error is {:.2}× it",
        b.total_um, b.translational_um, b.angular_um, b.stage_error_ratio
    );
    if !r.tracker_pose.is_empty() {
        outln!(txt, "\ntracker pose, closed loop, {} s (first {} s not scored), 3-D RMS error vs truth of the sample the tracker saw; true tip speed RMS {:.2} mm/s, handle rate RMS {:.2} °/s",
            r.pose_duration_s, r.warmup_s, r.pose_tip_speed_rms_mm_s, r.pose_handle_rate_rms_deg_s
        );
        outln!(
            txt,
            "{:<72} {:>7} {:>8} {:>7} {:>8} {:>8} {:>8} {:>7} {:>9}",
            "filter",
            "tip µm",
            "tip mm/s",
            "hdl µm",
            "hdl mm/s",
            "hdl µrad",
            "hdl °/s",
            "null µm",
            "null mm/s"
        );
        let o = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.4}"));
        for x in &r.tracker_pose {
            outln!(
                txt,
                "{:<72} {:>7.3} {:>8} {:>7.3} {:>8} {:>8.3} {:>8} {:>7.3} {:>9}",
                x.filter,
                x.tip_pos_rms_um,
                o(x.tip_vel_rms_mm_s),
                x.handle_pos_rms_um,
                o(x.handle_vel_rms_mm_s),
                x.handle_rot_rms_urad,
                o(x.handle_rate_rms_deg_s),
                x.null_tip_pos_rms_um,
                o(x.null_tip_vel_rms_mm_s)
            );
        }
    }
    txt
}
