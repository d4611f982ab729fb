//! `steadytip bench hysteresis`: [NTU]'s tracking table on the simulator's stack, short
//! signals.
//!
//! Bounds: the target of ≤ 1.0 % of p-p for the rate-dependent inverse, and [NTU]'s ordering
//! (none > rate-independent > rate-dependent). The simulated loop is ~15 % of the stroke
//! wide, which a linear drive leaves as error (several % of p-p) and an inverse of the
//! identified loop removes: ≥ 3× less error is asserted (measured ≈ 10×); the rate-dependent
//! model adds the loop's widening with rate, a smaller gain on top.

mod common;

use common::BIN;
use std::process::Command;
use steadytip_models::hysteresis::{HysteresisModelFile, ModelKind};

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .args(["bench", "hysteresis"])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn rate_dependent_inverse_tracks_best_within_one_percent() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stack.toml");
    let o = bench(&[
        "--json",
        "--train-s",
        "8",
        "--test-s",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let pct = |what: &str| {
        v["lines"]
            .as_array()
            .unwrap()
            .iter()
            .find(|l| l["what"] == what)
            .unwrap_or_else(|| panic!("{what} in {v}"))["rmse_pct_pp"]
            .as_f64()
            .unwrap()
    };
    let (none, ri, rd) = (pct("none"), pct("rate-independent"), pct("rate-dependent"));
    assert!(rd <= 1.0, "rate-dependent {rd} % of p-p");
    assert!(rd < ri && ri < none, "{none} > {ri} > {rd}");
    assert!(
        none >= 3.0 * ri,
        "hysteresis inverse gains little: {none} vs {ri}"
    );
    // The test stays inside the stack: no drive clipped by the amplifier's range.
    for l in v["lines"].as_array().unwrap() {
        if l["what"] != "none" {
            assert_eq!(l["clipped_samples"], 0, "{l}");
        }
    }
    // --out writes the rate-independent model (bench control's default) with provenance.
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("# Hysteresis model of the simulated piezo stack"));
    assert!(text.contains("steadytip bench hysteresis"));
    let m = HysteresisModelFile::from_toml_str(&text).unwrap();
    assert_eq!(m.model, ModelKind::Mpi);
    assert!(m.fit.unwrap().validation_rmse_um > 0.0);
}

#[test]
fn bad_arguments_exit_2_naming_the_option() {
    for (args, needle) in [
        (vec!["--train-s", "1"], "--train-s"),
        (vec!["--test-s", "0.5"], "--test-s"),
        (vec!["--operators", "1"], "--operators"),
        (vec!["--out-model", "pi"], "--out-model"),
        (vec!["--scenario", "hold"], "[sim.drive]"),
        (
            vec!["--tremor", "no-such-recording.csv"],
            "no-such-recording.csv",
        ),
    ] {
        let o = bench(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {o:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}
