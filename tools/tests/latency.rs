//! `steadytip latency` measures logs and live runs, with the baselines in the same invocation.

mod common;

use common::st;
use std::process::Output;

fn json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn needs_exactly_one_source() {
    for args in [vec!["latency"], vec!["latency", "x.mcap", "--live"]] {
        let o = st(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
    }
    let o = st(&["latency", "/nonexistent.mcap"]);
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nonexistent"));
}

#[test]
fn a_recorded_run_gives_every_hop_and_counts_every_sample() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("run.mcap");
    let inst = format!("lat-rec-{}", std::process::id());
    let o = st(&[
        "run",
        "-q",
        "--clock",
        "lockstep",
        "--duration",
        "1",
        "--instance",
        &inst,
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = json(&st(&["latency", rec.to_str().unwrap(), "--json"]));
    let p = &r["pipeline"];
    assert_eq!(p["samples"], 2000);
    assert_eq!(p["end_to_end_us"]["count"], 2000);
    for hop in ["sensing", "estimation", "tremor", "actuation"] {
        assert_eq!(p["hops_us"][hop]["count"], 2000, "{hop}");
    }
    assert!(r.get("ratios").is_none(), "no baseline asked");
}

#[test]
fn live_with_baselines_reports_every_chain_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("run.toml");
    std::fs::write(
        &cfg,
        format!("[run]\ninstance = \"lat-live-{}\"\n", std::process::id()),
    )
    .unwrap();
    let plots = dir.path().join("plots");
    let r = json(&st(&[
        "latency",
        "--live",
        "--baseline",
        "--duration",
        "1",
        "--json",
        "--config",
        cfg.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]));
    for chain in ["pipeline", "udp_chain", "ipc_chain", "bare_timer"] {
        let c = &r[chain];
        let n = c["samples"].as_u64().unwrap();
        assert!(n >= 1900, "{chain}: {n} samples in 1 s at 2 kHz");
        let e2e = &c["end_to_end_us"];
        assert!(e2e["p50"].as_f64().unwrap() <= e2e["p99"].as_f64().unwrap());
        assert!(c["deadline_miss_rate"].as_f64().unwrap() <= 1.0);
    }
    // Datagrams crossed all four hop processes. UDP drops what a stalled hop's socket buffer
    // cannot hold: with a build running beside this test on the 2-core CI host 931 of ~2000
    // reached the sink. A chain that does not carry (none) or carries only its first
    // buffer's worth is still seen.
    let crossed = r["udp_chain"]["hops_us"]["actuation"]["count"]
        .as_u64()
        .unwrap();
    assert!(crossed > 500, "{crossed} datagrams reached the sink");
    // The stage-less iceoryx2 chain loses nothing: every sample crossed every hop.
    let ipc = &r["ipc_chain"]["hops_us"];
    for hop in ["sensing", "estimation", "tremor", "actuation"] {
        assert_eq!(ipc[hop]["count"], r["ipc_chain"]["samples"], "{hop}: {ipc}");
    }
    // The pipeline's tail: 1 % of its on-time samples, each counted under one part.
    let tail = &r["pipeline_tail"];
    let n = tail["samples"].as_u64().unwrap();
    assert!(n >= 10, "{tail}");
    let by: u64 = tail["largest_part"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(by, n, "{tail}");
    // Every CPU's steadiness: 4000 repetitions of the fixed work, a positive duration, a
    // slowed share that is a fraction.
    let cpus = r["cpu_steadiness"].as_array().expect("cpu_steadiness");
    assert!(!cpus.is_empty(), "{r}");
    for (i, c) in cpus.iter().enumerate() {
        // CPUs in order (one this process may not use is left out).
        assert!(c["cpu"].as_u64().unwrap() >= i as u64, "{c}");
        assert_eq!(c["work_us"]["count"], 4000, "{c}");
        assert!(c["work_us"]["p50"].as_f64().unwrap() > 0.0, "{c}");
        let f = c["slowed_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&f), "{c}");
    }
    assert!(r["ratios"]["ipc_over_pipeline_p50"].as_f64().unwrap() > 0.0);
    assert!(r["ratios"]["udp_over_pipeline_p99"].as_f64().unwrap() > 0.0);
    for name in ["pipeline", "udp-chain", "ipc-chain", "bare-timer"] {
        assert!(
            plots.join(format!("latency-{name}.svg")).is_file(),
            "{name}"
        );
    }
}
