//! Fuzz the full run config: `steadytip_runtime::config::parse` into `RunConfig` and
//! `RunConfig::validate`, as `RunConfig::load` does. Inputs: arbitrary text, and the default
//! config with random leaves replaced by random values and random keys added. Always `Ok` or
//! an `Err` with a non-empty message, never a panic; and a config that validates must build
//! every stage and its fault schedule without a panic.

use proptest::prelude::*;
use steadytip_launcher::{faults, LaunchError, RunConfig};
use steadytip_models::{Controller, Estimator, Sensing, TremorFilter};
use toml::Value;

fn parse(text: &str) -> Result<RunConfig, LaunchError> {
    let c: RunConfig = steadytip_runtime::config::parse("run.toml", text)
        .map_err(|e| LaunchError::Config(e.to_string()))?;
    c.validate()?;
    Ok(c)
}

/// What a validated config is used for: it must not panic either.
fn use_config(c: &RunConfig) {
    Sensing::new(&c.sensing).expect("validated sensing builds");
    Estimator::new(&c.estimation).expect("validated estimation builds");
    TremorFilter::new(&c.tremor).expect("validated tremor builds");
    Controller::new(&c.actuation).expect("validated actuation builds");
    let _ = c.samples();
    for p in steadytip_contract::PROCESSES {
        let _ = c.policy(p);
    }
    // Only a modest number of chaos faults is scheduled here (see the report on unbounded counts).
    if u64::from(c.chaos.kills) + u64::from(c.chaos.stops) <= 10_000 {
        let _ = faults::schedule(&c.faults, &c.chaos, c.run.duration_s);
    }
}

fn check(text: &str) {
    match parse(text) {
        Ok(c) => use_config(&c),
        Err(e) => assert!(!e.to_string().trim().is_empty()),
    }
}

/// Every leaf of a TOML tree, as a path of keys/indices.
fn leaves(v: &Value, path: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        Value::Table(t) => {
            for (k, x) in t {
                path.push(k.clone());
                leaves(x, path, out);
                path.pop();
            }
        }
        Value::Array(a) if !a.is_empty() && a.iter().all(|x| !x.is_table()) => {
            out.push(path.clone());
            for (i, x) in a.iter().enumerate() {
                path.push(format!("#{i}"));
                leaves(x, path, out);
                path.pop();
            }
        }
        _ => out.push(path.clone()),
    }
}

fn get_mut<'a>(v: &'a mut Value, path: &[String]) -> Option<&'a mut Value> {
    let mut cur = v;
    for k in path {
        cur = match k.strip_prefix('#') {
            Some(i) => cur.as_array_mut()?.get_mut(i.parse::<usize>().ok()?)?,
            None => cur.as_table_mut()?.get_mut(k)?,
        };
    }
    Some(cur)
}

const WORDS: &[&str] = &[
    "never",
    "on-failure",
    "always",
    "kill",
    "stop",
    "sim",
    "realtime",
    "lockstep",
    "hold",
    "pointing",
    "circle",
    "flc",
    "wflc",
    "wflc_flc",
    "bmflc",
    "kf",
    "bandpass",
    "apcbp",
    "awf",
    "awf3",
    "sensing",
    "estimation",
    "tremor",
    "actuation",
    "logger",
    "instrument",
    "",
    "a/b",
    "steadytip",
    "x",
];

fn value() -> impl Strategy<Value = Value> {
    let scalar = prop_oneof![
        any::<i64>().prop_map(Value::Integer),
        prop::sample::select(&[0i64, 1, -1, 2, 3, 500, 499, 2000, u32::MAX as i64, i64::MAX][..])
            .prop_map(Value::Integer),
        any::<f64>().prop_map(Value::Float),
        prop::sample::select(
            &[
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                0.0,
                -0.0,
                1e-3,
                1e-300,
                5e-324,
                1e300,
                2000.0,
                0.5,
                1.0,
                60.0,
                1e7,
                -1.0,
            ][..]
        )
        .prop_map(Value::Float),
        any::<bool>().prop_map(Value::Boolean),
        prop::sample::select(WORDS).prop_map(|s| Value::String(s.into())),
        "[ -~]{0,10}".prop_map(Value::String),
    ];
    prop_oneof![
        6 => scalar.clone(),
        1 => prop::collection::vec(scalar, 0..5).prop_map(Value::Array),
        1 => Just(Value::Table(Default::default())),
    ]
}

/// A `[[faults]]` entry, mostly well formed.
fn fault() -> impl Strategy<Value = Value> {
    (value(), value(), value(), value(), any::<bool>()).prop_map(|(at, p, a, f, junk)| {
        let mut t = toml::Table::new();
        t.insert("at_s".into(), at);
        t.insert("process".into(), p);
        t.insert("action".into(), a);
        t.insert("for_s".into(), f);
        if junk {
            t.insert("junk".into(), Value::Integer(1));
        }
        Value::Table(t)
    })
}

fn base() -> Value {
    let mut v = Value::try_from(RunConfig::default()).unwrap();
    // Give the schedule-related sections something to mutate.
    let t = v.as_table_mut().unwrap();
    let mut chaos = toml::Table::new();
    chaos.insert("kills".into(), Value::Integer(3));
    chaos.insert("stops".into(), Value::Integer(2));
    chaos.insert("end_s".into(), Value::Float(5.0));
    chaos.insert("processes".into(), Value::Array(vec!["sensing".into()]));
    t.insert("chaos".into(), Value::Table(chaos));
    let mut pol = toml::Table::new();
    pol.insert("restart".into(), "never".into());
    let mut procs = toml::Table::new();
    procs.insert("sensing".into(), Value::Table(pol));
    t.insert("processes".into(), Value::Table(procs));
    v
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,300}") {
        check(&text);
    }

    #[test]
    fn mutated_default_config_never_panics(
        edits in prop::collection::vec((any::<prop::sample::Index>(), value()), 1..6),
        extra in prop::option::of(("[a-z_]{1,10}", value())),
        faults in prop::collection::vec(fault(), 0..3),
    ) {
        let mut doc = base();
        let mut paths = Vec::new();
        leaves(&doc, &mut Vec::new(), &mut paths);
        for (i, v) in edits {
            let p = &paths[i.index(paths.len())];
            if let Some(slot) = get_mut(&mut doc, p) {
                *slot = v;
            }
        }
        let t = doc.as_table_mut().unwrap();
        if let Some((k, v)) = extra {
            // An unknown key in a random section (or at the top).
            let sections: Vec<String> = t.keys().cloned().collect();
            let s = &sections[k.len() % sections.len()];
            match t.get_mut(s).and_then(Value::as_table_mut) {
                Some(sec) => { sec.insert(k, v); }
                None => { t.insert(k, v); }
            }
        }
        if !faults.is_empty() {
            t.insert("faults".into(), Value::Array(faults));
        }
        // A tree the TOML writer cannot express is not an input a file can hold.
        let Ok(text) = toml::to_string(&doc) else { return Ok(()); };
        check(&text);
    }
}

#[test]
fn the_unmutated_base_is_valid() {
    let text = toml::to_string(&base()).unwrap();
    parse(&text).unwrap();
}

/// Findings of this fuzzing, kept as regressions: each of these validated and then panicked
/// (or overflowed) in `faults::schedule`.
#[test]
fn chaos_edge_cases_are_refused_or_scheduled() {
    for chaos in [
        // A stop shorter than the 2 ms minimum draw: `random_range(0.002..=0.001)` panicked.
        "kills = 0\nstops = 1\nend_s = 5.0\nstop_max_s = 0.001",
        // An infinite window: `random_range(1.0..inf)` panicked.
        "kills = 1\nend_s = inf",
        // kills + stops overflowed u32 (wrapped to 0 in release: chaos silently ignored).
        "kills = 4294967295\nstops = 1\nend_s = 5.0",
        // Billions of faults: the schedule would exhaust memory.
        "kills = 4000000000\nend_s = 5.0",
    ] {
        let text = format!("[chaos]\n{chaos}\n");
        match parse(&text) {
            Ok(c) => use_config(&c),
            Err(e) => assert!(e.to_string().contains("chaos."), "{e}"),
        }
    }
    // The overflowing and huge counts must be refused, not ignored.
    assert!(parse("[chaos]\nkills = 4294967295\nstops = 1\nend_s = 5.0\n").is_err());
    assert!(parse("[chaos]\nkills = 4000000000\nend_s = 5.0\n").is_err());
}
