// scratch: not committed
use steadytip_models::tremor::zerophase::{removed_pct, Reference};
use steadytip_models::{AxisFilter, FilterKind, TremorConfig};
fn main() {
    let dir = "/work/shared/data/tremor-m2s2";
    let mut files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().map_or(false, |e| e == "csv")).collect();
    files.sort();
    let extra = std::env::var("T").unwrap_or_default();
    let kinds: Vec<FilterKind> = std::env::var("K").map(|k| k.split(',').map(|n| FilterKind::from_name(n).unwrap()).collect()).unwrap_or(FilterKind::ALL.to_vec());
    let lat = 0.004;
    let reference = Reference::new(250.0).unwrap();
    let data: Vec<Vec<Vec<f64>>> = files.iter().map(|f| {
        let t = std::fs::read_to_string(f).unwrap();
        let rows: Vec<[f64;3]> = t.lines().filter(|l| !l.trim().is_empty()).map(|l| { let c: Vec<f64> = l.split(',').map(|v| v.trim().parse().unwrap()).collect(); [c[1],c[2],c[3]] }).collect();
        let n = rows.windows(2).position(|w| (0..3).any(|i| (w[1][i]-w[0][i]).abs() > 1.0)).map_or(rows.len(), |i| i+1);
        (0..3).map(|a| rows[..n].iter().map(|r| r[a]*1e3).collect()).collect()
    }).collect();
    for kind in kinds {
        let mut cfg: TremorConfig = toml::from_str(&extra).unwrap();
        cfg.rate_hz = 250.0; cfg.filter = kind; cfg.latency_ms = lat * 1e3;
        let t0 = std::time::Instant::now();
        let (mut s0, mut s1) = (0.0, 0.0);
        let mut per = vec![];
        for d in &data {
            let (mut f0, mut f1) = (0.0, 0.0);
            for x in d {
                let r = reference.tremor(x).unwrap();
                let mut f = AxisFilter::new(&cfg).unwrap();
                let mut est = vec![0.0; x.len()]; let mut pred = vec![0.0; x.len()];
                for k in 0..x.len() { let e = f.step(x[k]*1e-6); est[k] = e.tremor*1e6; pred[k] = e.pred*1e6; }
                let h = (lat*250.0f64).round() as usize;
                let mut el = vec![0.0; x.len()];
                for k in h..x.len() { el[k] = pred[k-h]; }
                f0 += removed_pct(&r, &est, 500).unwrap()/3.0;
                f1 += removed_pct(&r, &el, 500).unwrap()/3.0;
            }
            per.push(format!("{:.1}", f0));
            s0 += f0 / data.len() as f64; s1 += f1 / data.len() as f64;
        }
        println!("{:10} {:6.1} {:6.1}  {:?} {:.2}s", kind.name(), s0, s1, per, t0.elapsed().as_secs_f64());
    }
}
