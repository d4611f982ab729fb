//! The text `steadytip bench control` prints.

use super::*;

pub(super) fn text(args: &ControlArgs, r: &Report) -> String {
    let mut o = String::new();
    let opt = |v: Option<f64>, w: usize| match v {
        Some(v) => format!("{v:>w$.1}"),
        None => format!("{:>w$}", "—"),
    };
    outln!(o, "closed loop, lockstep in-process, seed {}, {} s per run (first {} s not scored); errors vs intended position (intent + drift), µm",
        args.span.seed, args.span.duration, args.span.warmup
    );
    outln!(
        o,
        "{:<9} {:<8} {:<12} {:>8} {:>8} {:>9} {:>9} {:>9} {:>10} {:>6}",
        "task",
        "sensing",
        "controller",
        "rms",
        "max",
        "red.unc%",
        "red.fb%",
        "att10dB",
        "rms_intent",
        "sat%"
    );
    for x in &r.tasks {
        outln!(
            o,
            "{:<9} {:<8} {:<12} {:>8.2} {:>8.2} {} {} {} {:>10.2} {:>6.2}",
            x.task,
            x.sensing,
            x.controller,
            x.rms_um,
            x.max_um,
            opt(x.reduction_vs_uncompensated_pct, 9),
            opt(x.reduction_vs_feedback_pct, 9),
            opt(x.attenuation_10hz_db, 9),
            x.rms_vs_intent_um,
            x.saturated_pct
        );
    }
    if args.breakdown {
        outln!(o, "\nbreakdown (µm, 3-D RMS; see `Breakdown`): tip error = coherent (gain, lag vs the tremor) + incoherent (noise, unpredicted tremor, actuator nonlinearity)"
        );
        outln!(
            o,
            "{:<9} {:<8} {:<12} {:>8} {:>8} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "task",
            "sensing",
            "controller",
            "coher",
            "incoh",
            "gain%",
            "lag_ms",
            "act_nonl",
            "act_lag",
            "integr",
            "null_est",
            "trem_est"
        );
        for x in &r.tasks {
            if let Some(b) = &x.breakdown {
                outln!(o, "{:<9} {:<8} {:<12} {:>8.2} {:>8.2} {:>7.1} {:>7.3} {:>8.2} {:>8.3} {:>8.2} {:>8.2} {:>8.2}",
                    x.task, x.sensing, x.controller, b.coherent_um, b.incoherent_um, b.gain_err_pct,
                    b.lag_ms, b.actuator_nonlin_um, b.actuator_lag_ms, b.integral_um,
                    b.null_est_um, b.tremor_est_um
                );
            }
        }
    }
    if let Some(f) = r.floor_rms_um {
        outln!(o, "clamped floor (feedback): {f:.2} µm ([Micron]: 1.4 µm); [Micron] hold-still: feedback 7.9 µm, feedback+feedforward 3.4 µm (−56.7 %)");
    }
    if let Some(v) = &r.vs_run {
        outln!(o, "multi-process vs in-process ({}, predictive, after {} s): run {:.2} µm, bench {:.2} µm, difference {:+.1} % (vs intent alone, drift counted: run {:.2}, bench {:.2} µm)\n  {}",
            v.task, v.scored_after_s, v.run_tip_error_rms_um, v.bench_tip_error_rms_um, v.difference_pct,
            v.run_tip_error_vs_intent_rms_um, v.bench_rms_vs_intent_um, v.run_command
        );
    }
    for n in &r.notes {
        outln!(o, "note: {n}");
    }
    o
}
