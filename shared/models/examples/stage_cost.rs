//! Compute cost of each stage per sample (median over runs): `cargo run --release -p
//! steadytip-models --example stage_cost`.
use std::time::Instant;
use steadytip_contract::*;
use steadytip_models::*;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let mut p = Pipeline::new(&PipelineConfig::default()).expect("default config is valid");
    let mut raw = RawSample {
        accel_v: [2.5, 3.5, 2.5, 3.5, 2.5, 2.5],
        mag_v: [2.7, 2.5, 2.1],
        temp_v: 0.75,
        tracker_handle_quat: [1.0, 0.0, 0.0, 0.0],
        tracker_valid: 1,
        ..Default::default()
    };
    let n = 20_000;
    let (mut ts, mut te, mut tt, mut tc) = (vec![], vec![], vec![], vec![]);
    for k in 0..n {
        raw.header.seq = k;
        let x = 20e-6 * (k as f64 * 0.0314).sin();
        raw.tracker_tip_pos_m = [x, -x, 0.5 * x];
        raw.tracker_handle_pos_m = [x, x, -0.18];
        let t0 = Instant::now();
        let c = p.sensing.step(&raw);
        let t1 = Instant::now();
        let s = p.estimator.step(&c);
        let t2 = Instant::now();
        let i = p.tremor.step(&s);
        let t3 = Instant::now();
        let cmd = p.controller.step(&i, &s);
        let t4 = Instant::now();
        std::hint::black_box(cmd);
        ts.push((t1 - t0).as_secs_f64() * 1e6);
        te.push((t2 - t1).as_secs_f64() * 1e6);
        tt.push((t3 - t2).as_secs_f64() * 1e6);
        tc.push((t4 - t3).as_secs_f64() * 1e6);
    }
    println!(
        "{{\"sensing_us\": {:.3}, \"estimation_us\": {:.3}, \"tremor_us\": {:.3}, \"actuation_us\": {:.3}}}",
        median(ts), median(te), median(tt), median(tc)
    );
}
