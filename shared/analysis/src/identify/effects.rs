//! The library of candidate effects: each turns the data into regressors that a model linear
//! in its parameters can take on. Every threshold and time constant is set from the data
//! (input range, quantiles, record length, sample rate), never from outside knowledge.

use super::stats::{mean, peaks, spectrum};
use std::collections::BTreeMap;
use steadytip_models::hysteresis::PlayBank;

/// A parameter of a found effect.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum Param {
    Num(f64),
    Text(String),
    List(Vec<f64>),
}

/// The kinds of effect the library knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EffectKind {
    Delay,
    Rate,
    Hysteresis,
    Saturation,
    Creep,
    Drift,
    Temperature,
    Coupling,
    Periodic,
    Harmonic,
    Dynamics,
    Autoregressive,
}

impl EffectKind {
    pub fn name(self) -> &'static str {
        match self {
            EffectKind::Delay => "delay",
            EffectKind::Rate => "rate",
            EffectKind::Hysteresis => "hysteresis",
            EffectKind::Saturation => "saturation",
            EffectKind::Creep => "creep",
            EffectKind::Drift => "drift",
            EffectKind::Temperature => "temperature",
            EffectKind::Coupling => "coupling",
            EffectKind::Periodic => "periodic",
            EffectKind::Harmonic => "harmonic",
            EffectKind::Dynamics => "dynamics",
            EffectKind::Autoregressive => "autoregressive",
        }
    }
}

/// One regressor column over the whole record.
#[derive(Debug, Clone, PartialEq)]
pub struct Col {
    pub name: String,
    pub data: Vec<f64>,
}

/// A candidate: columns to add, and model columns replaced (a pure delay replaces the input
/// and every term derived from it by their lagged copies, adding no parameter).
#[derive(Debug, Clone)]
pub struct Candidate {
    pub kind: EffectKind,
    /// Identifies the candidate so the same effect is not added twice.
    pub key: String,
    pub source: String,
    pub add: Vec<Col>,
    pub replace: Vec<(usize, Col)>,
    pub params: BTreeMap<String, Param>,
}

impl Candidate {
    fn new(kind: EffectKind, source: &str, add: Vec<Col>) -> Self {
        let mut params = BTreeMap::new();
        params.insert("source".into(), Param::Text(source.into()));
        Self {
            kind,
            key: format!("{}:{source}", kind.name()),
            source: source.into(),
            add,
            replace: vec![],
            params,
        }
    }
    pub fn n_params(&self) -> usize {
        self.add.len()
    }
}

/// What the generators see.
pub struct Context<'a> {
    pub rate_hz: f64,
    pub n_train: usize,
    pub t_s: &'a [f64],
}

pub fn lag(x: &[f64], d: usize) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|i| if i >= d { x[i - d] } else { x[0] })
        .collect()
}

/// The `q` quantile of an ascending-sorted sample.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The training segment of `x`, sorted (the dead-zone knees are its quantiles; sorted once per
/// input, not once per knee and step).
pub fn sorted_train(ctx: &Context, x: &[f64]) -> Vec<f64> {
    let mut v = x[..ctx.n_train].to_vec();
    v.sort_by(f64::total_cmp);
    v
}

fn range(x: &[f64]) -> (f64, f64) {
    x.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        })
}

/// Central-difference derivative, per second.
pub fn derivative(x: &[f64], rate_hz: f64) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (x[b] - x[a]) * rate_hz / (b - a).max(1) as f64
        })
        .collect()
}

/// Pure delay of input `x` (base column `idx`): the lag 1..=max that best matches the part
/// of the output the input explains, `partial = residual + b·x`.
pub fn delay(
    ctx: &Context,
    name: &str,
    idx: usize,
    x: &[f64],
    partial: &[f64],
) -> Option<Candidate> {
    let nt = ctx.n_train;
    let max = max_lag(ctx);
    let mx = mean(&x[..nt]);
    let xc: Vec<f64> = x[..nt].iter().map(|v| v - mx).collect();
    let pm = mean(&partial[..nt]);
    let pc: Vec<f64> = partial[..nt].iter().map(|v| v - pm).collect();
    // Σ_{i ≥ max} pc[i]·xc[i − d] for every d in one cache-blocked pass, and the norms of
    // the lagged windows from a running sum of squares.
    let num = super::stats::lagged_dots(&pc, &xc, max, max);
    let mut sq = vec![0.0; nt + 1];
    for (i, v) in xc.iter().enumerate() {
        sq[i + 1] = sq[i] + v * v;
    }
    let score = |d: usize| {
        let den = (sq[nt - d] - sq[max - d]).max(0.0).sqrt();
        if den > 0.0 {
            num[d] / den
        } else {
            0.0
        }
    };
    let s0 = score(0);
    let (best, sb) = (1..=max)
        .map(|d| (d, score(d)))
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()).then(b.0.cmp(&a.0)))?;
    if sb.abs() <= s0.abs() {
        return None;
    }
    Some(delayed(
        ctx,
        name,
        best,
        vec![(idx, lagged_input(name, x, best))],
    ))
}

/// The longest delay tried: 50 ms, 10–200 samples, at most a tenth of the training segment.
pub fn max_lag(ctx: &Context) -> usize {
    ((0.05 * ctx.rate_hz).round() as usize)
        .clamp(10, 200)
        .min(ctx.n_train / 10)
}

/// Input `x` lagged by `d` samples, as a model column.
pub fn lagged_input(name: &str, x: &[f64], d: usize) -> Col {
    Col {
        name: format!("{name}(t-{d})"),
        data: lag(x, d),
    }
}

/// The delay candidate of `lag` samples that replaces the columns `replace`.
pub fn delayed(ctx: &Context, name: &str, lag: usize, replace: Vec<(usize, Col)>) -> Candidate {
    let mut c = Candidate::new(EffectKind::Delay, name, vec![]);
    c.replace = replace;
    c.params
        .insert("lag_samples".into(), Param::Num(lag as f64));
    c.params
        .insert("delay_s".into(), Param::Num(lag as f64 / ctx.rate_hz));
    c
}

/// The kinds whose columns derive from one input (a delay of the input applies to them).
pub const DERIVED: [EffectKind; 6] = [
    EffectKind::Rate,
    EffectKind::Hysteresis,
    EffectKind::Saturation,
    EffectKind::Creep,
    EffectKind::Harmonic,
    EffectKind::Dynamics,
];

pub fn rate(ctx: &Context, name: &str, x: &[f64]) -> Candidate {
    let dx = derivative(x, ctx.rate_hz);
    let mx = mean(&x[..ctx.n_train]);
    let add = vec![
        Col {
            name: format!("d{name}/dt"),
            data: dx.clone(),
        },
        Col {
            name: format!("|d{name}/dt|"),
            data: dx.iter().map(|v| v.abs()).collect(),
        },
        Col {
            name: format!("|d{name}/dt|*{name}"),
            data: dx.iter().zip(x).map(|(d, v)| d.abs() * (v - mx)).collect(),
        },
    ];
    Candidate::new(EffectKind::Rate, name, add)
}

/// Play-operator thresholds as fractions of the input's range on the training segment.
pub const PLAY_FRACTIONS: [f64; 7] = [0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4];

pub fn hysteresis(ctx: &Context, name: &str, x: &[f64]) -> Candidate {
    let (lo, hi) = range(&x[..ctx.n_train]);
    let r: Vec<f64> = PLAY_FRACTIONS.iter().map(|f| f * (hi - lo)).collect();
    let mut bank = PlayBank::new(r.clone(), x[0]);
    let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(x.len()); r.len()];
    for &v in x {
        bank.step(v);
        for (c, s) in cols.iter_mut().zip(bank.state_v()) {
            c.push(*s);
        }
    }
    let add = cols
        .into_iter()
        .zip(&r)
        .map(|(data, r)| Col {
            name: format!("play[{name}, r={r:.4e}]"),
            data,
        })
        .collect();
    let mut c = Candidate::new(EffectKind::Hysteresis, name, add);
    c.params.insert("thresholds".into(), Param::List(r));
    c
}

pub const DEADZONE_QUANTILES_LOW: [f64; 3] = [0.05, 0.15, 0.3];
pub const DEADZONE_QUANTILES_HIGH: [f64; 3] = [0.7, 0.85, 0.95];

/// `sorted`: the input's training segment, sorted ([`sorted_train`]).
pub fn saturation(name: &str, x: &[f64], sorted: &[f64]) -> Candidate {
    let xt = sorted;
    let mut add = vec![];
    let mut knees = vec![];
    for q in DEADZONE_QUANTILES_LOW {
        let d = quantile(xt, q);
        knees.push(d);
        add.push(Col {
            name: format!("min({name}-{d:.4e},0)"),
            data: x.iter().map(|v| (v - d).min(0.0)).collect(),
        });
    }
    for q in DEADZONE_QUANTILES_HIGH {
        let d = quantile(xt, q);
        knees.push(d);
        add.push(Col {
            name: format!("max({name}-{d:.4e},0)"),
            data: x.iter().map(|v| (v - d).max(0.0)).collect(),
        });
    }
    let mut c = Candidate::new(EffectKind::Saturation, name, add);
    c.params.insert("knees".into(), Param::List(knees));
    c
}

/// Creep time constants: four, log-spaced from max(20 samples, T/300) to T/5 (T: record).
pub fn creep_time_constants(ctx: &Context, n: usize) -> Vec<f64> {
    let t = n as f64 / ctx.rate_hz;
    let lo = (20.0 / ctx.rate_hz).max(t / 300.0);
    let hi = t / 5.0;
    if hi <= lo * 1.5 {
        return vec![];
    }
    (0..4)
        .map(|j| lo * (hi / lo).powf(j as f64 / 3.0))
        .collect()
}

pub fn first_order_lag(x: &[f64], tau_s: f64, rate_hz: f64) -> Vec<f64> {
    let a = (-1.0 / (tau_s * rate_hz)).exp();
    let mut c = x[0];
    x.iter()
        .map(|&v| {
            c = a * c + (1.0 - a) * v;
            c
        })
        .collect()
}

pub fn creep(ctx: &Context, name: &str, x: &[f64]) -> Option<Candidate> {
    let taus = creep_time_constants(ctx, x.len());
    if taus.is_empty() {
        return None;
    }
    let add = taus
        .iter()
        .map(|&tau| Col {
            name: format!("lag[{name}, tau={tau:.3e}s]"),
            data: first_order_lag(x, tau, ctx.rate_hz),
        })
        .collect();
    let mut c = Candidate::new(EffectKind::Creep, name, add);
    c.params
        .insert("time_constants_s".into(), Param::List(taus));
    Some(c)
}

pub fn drift(ctx: &Context) -> Candidate {
    let t = ctx.t_s;
    let add = vec![
        Col {
            name: "t".into(),
            data: t.to_vec(),
        },
        Col {
            name: "t^2".into(),
            data: t.iter().map(|v| v * v).collect(),
        },
    ];
    Candidate::new(EffectKind::Drift, "time", add)
}

/// Another column `z` (a temperature, another axis or channel): `z`, its curvature
/// `(z − z̄)²` and its products with each input `(z − z̄)·u` — an offset and a gain that depend
/// on `z`, as temperature changes a sensor's bias and scale factor and as [NTU]'s
/// phenomenological cross-axis model makes bias quadratic in the other axes and the scale
/// factor depend on the normal axis.
pub fn coupling(ctx: &Context, name: &str, x: &[f64], inputs: &[(&str, &[f64])]) -> Candidate {
    let lname = name.to_ascii_lowercase();
    let kind = if lname.contains("temp") {
        EffectKind::Temperature
    } else {
        EffectKind::Coupling
    };
    let m = mean(&x[..ctx.n_train]);
    let mut add = vec![
        Col {
            name: name.into(),
            data: x.to_vec(),
        },
        Col {
            name: format!("({name}-{m:.4e})^2"),
            data: x.iter().map(|v| (v - m) * (v - m)).collect(),
        },
    ];
    for (u_name, u) in inputs {
        add.push(Col {
            name: format!("({name}-{m:.4e})*{u_name}"),
            data: x.iter().zip(*u).map(|(v, w)| (v - m) * w).collect(),
        });
    }
    let mut c = Candidate::new(kind, name, add);
    c.params.insert("centre".into(), Param::Num(m));
    c
}

/// The frequency within ±`df` of `f` that maximises the periodogram of the whole training
/// residual (the least-squares frequency of one sinusoid in white noise): a grid of a quarter
/// of its main lobe's half-width (1/T), then golden sections around the best. The Welch peak
/// is good to a fraction of its bin; over a validation segment as long as the training one a
/// frequency off by 1/(20 T) already turns the phase by a sixth of a cycle.
fn refine_frequency(ctx: &Context, r: &[f64], f: f64, df: f64) -> f64 {
    let n = r.len();
    let m = mean(r);
    let t = &ctx.t_s[..n];
    let power = |f: f64| {
        let w = 2.0 * std::f64::consts::PI * f;
        let (mut re, mut im) = (0.0, 0.0);
        for (v, t) in r.iter().zip(t) {
            let (s, c) = (w * t).sin_cos();
            re += (v - m) * c;
            im += (v - m) * s;
        }
        re * re + im * im
    };
    let span_s = n as f64 / ctx.rate_hz;
    let step = 0.25 / span_s;
    let k = (df / step).ceil() as i64;
    let (mut best, mut pb) = (f, power(f));
    for i in -k..=k {
        let g = f + i as f64 * step;
        if g > 0.0 {
            let p = power(g);
            if p > pb {
                (best, pb) = (g, p);
            }
        }
    }
    let (mut lo, mut hi) = ((best - step).max(f64::MIN_POSITIVE), best + step);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
    let (mut p1, mut p2) = (power(x1), power(x2));
    while hi - lo > 1e-6 * step {
        if p1 > p2 {
            (hi, x2, p2) = (x2, x1, p1);
            x1 = hi - phi * (hi - lo);
            p1 = power(x1);
        } else {
            (lo, x1, p1) = (x1, x2, p2);
            x2 = lo + phi * (hi - lo);
            p2 = power(x2);
        }
    }
    let g = 0.5 * (lo + hi);
    if power(g) >= pb {
        g
    } else {
        best
    }
}

/// A sinusoid at the training residual's largest spectral peak: at the Welch peak's
/// frequency, or with `refine` at the least-squares frequency near it ([`refine_frequency`]).
pub fn periodic(ctx: &Context, resid_train: &[f64], refine: bool) -> Option<Candidate> {
    let seg = (resid_train.len() / 4)
        .next_power_of_two()
        .clamp(256, 1 << 15);
    let seg = if seg > resid_train.len() {
        seg / 2
    } else {
        seg
    };
    let spec = spectrum(resid_train, ctx.rate_hz, seg);
    if spec.len() < 8 {
        return None;
    }
    let df = spec[1].0;
    let (f, a) = *peaks(&spec, 3.0 * df, 1).first()?;
    let f = if refine {
        refine_frequency(ctx, resid_train, f, df)
    } else {
        f
    };
    let w = 2.0 * std::f64::consts::PI * f;
    let add = vec![
        Col {
            name: format!("sin(2pi {f:.4} t)"),
            data: ctx.t_s.iter().map(|t| (w * t).sin()).collect(),
        },
        Col {
            name: format!("cos(2pi {f:.4} t)"),
            data: ctx.t_s.iter().map(|t| (w * t).cos()).collect(),
        },
    ];
    let mut c = Candidate::new(EffectKind::Periodic, &format!("{f:.3} Hz"), add);
    c.key = format!("periodic:{:.2}", f);
    c.params.insert("freq_hz".into(), Param::Num(f));
    c.params.insert("peak_amplitude_rms".into(), Param::Num(a));
    Some(c)
}

pub fn harmonic(ctx: &Context, name: &str, x: &[f64]) -> Candidate {
    let (lo, hi) = range(&x[..ctx.n_train]);
    let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
    let u: Vec<f64> = x.iter().map(|v| (v - mid) / half).collect();
    let add = vec![
        Col {
            name: format!("{name}~^2"),
            data: u.iter().map(|v| v * v).collect(),
        },
        Col {
            name: format!("{name}~^3"),
            data: u.iter().map(|v| v * v * v).collect(),
        },
    ];
    let mut c = Candidate::new(EffectKind::Harmonic, name, add);
    c.params.insert("centre".into(), Param::Num(mid));
    c.params.insert("half_range".into(), Param::Num(half));
    c
}

pub const DYNAMICS_LAGS: usize = 10;

pub fn dynamics(name: &str, x: &[f64]) -> Candidate {
    let add = (1..=DYNAMICS_LAGS)
        .map(|d| Col {
            name: format!("{name}(t-{d})"),
            data: lag(x, d),
        })
        .collect();
    let mut c = Candidate::new(EffectKind::Dynamics, name, add);
    c.params
        .insert("lags".into(), Param::Num(DYNAMICS_LAGS as f64));
    c
}

pub const AR_LAGS: usize = 8;

pub fn autoregressive(name: &str, y: &[f64]) -> Candidate {
    let add = (1..=AR_LAGS)
        .map(|d| Col {
            name: format!("{name}(t-{d})"),
            data: lag(y, d),
        })
        .collect();
    let mut c = Candidate::new(EffectKind::Autoregressive, name, add);
    c.params.insert("lags".into(), Param::Num(AR_LAGS as f64));
    c
}
