//! Fuzz the config loader (`config::parse`, `load`, `load_section`): arbitrary bytes, arbitrary
//! text and structurally plausible TOML with random keys and values must give `Ok` or an `Err`
//! with a message naming the file, never a panic. Short enough to run in CI.

use proptest::prelude::*;
use serde::Deserialize;
use steadytip_runtime::config::{load, load_section, parse};
use steadytip_runtime::RuntimeError;

/// A section shaped like the real ones: typed fields, unknown keys refused.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(dead_code)]
struct Section {
    rate_hz: f64,
    seed: u64,
    name: String,
    on: bool,
    cpu: Option<usize>,
    gains: [f64; 3],
    band: Vec<f64>,
    inner: Inner,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[allow(dead_code)]
struct Inner {
    k: u32,
    mode: Mode,
}

#[derive(Debug, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Mode {
    #[default]
    Realtime,
    Lockstep,
}

const KEYS: &[&str] = &[
    "rate_hz", "seed", "name", "on", "cpu", "gains", "band", "inner", "k", "mode", "rat_hz", "",
    "a.b", "\"q\"",
];

const VALUES: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "+nan",
    "1e309",
    "-0.0",
    "0x7fffffffffffffff",
    "18446744073709551616",
    "true",
    "false",
    "\"realtime\"",
    "\"lockstep\"",
    "\"\"",
    "[]",
    "[1.0, 2.0, 3.0]",
    "[1, \"a\"]",
    "{}",
    "{ k = 1 }",
    "{ mode = \"x\" }",
    "1979-05-27T07:32:00Z",
    "'''\nx'''",
    "\"\\u0000\"",
    "\"\\uD800\"",
    "[[]]",
    "=",
];

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(KEYS).prop_map(str::to_string),
        "[a-z_]{1,8}",
    ]
}

/// A TOML value as text: valid scalars, edge numbers, junk.
fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        any::<i64>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| format!("{v:?}")),
        prop::sample::select(VALUES).prop_map(str::to_string),
        "\"[ -~]{0,12}\"",
        prop::collection::vec(any::<f64>(), 0..5).prop_map(|v| {
            let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
            format!("[{}]", items.join(", "))
        }),
    ]
}

/// A document of `[section]` headers (some repeated, some arrays of tables) and `key = value`.
fn document() -> impl Strategy<Value = String> {
    let headers = &[
        "[s]",
        "[s.inner]",
        "[t]",
        "[[s]]",
        "[s",
        "[]",
        "[s.inner.k]",
    ][..];
    let line = prop_oneof![
        (key(), value()).prop_map(|(k, v)| format!("{k} = {v}")),
        prop::sample::select(headers).prop_map(str::to_string),
        "[ -~]{0,20}",
    ];
    prop::collection::vec(line, 0..16).prop_map(|l| l.join("\n"))
}

fn check<T>(r: Result<T, RuntimeError>, path: &str) {
    if let Err(e) = r {
        let msg = e.to_string();
        assert!(!msg.trim().is_empty());
        assert!(msg.contains(path), "error does not name the file: {msg}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
        check(parse::<toml::Table>("f.toml", &text), "f.toml");
        check(parse::<Section>("f.toml", &text), "f.toml");
    }

    #[test]
    fn plausible_toml_never_panics(doc in document()) {
        check(parse::<toml::Table>("f.toml", &doc), "f.toml");
        check(parse::<Section>("f.toml", &doc), "f.toml");
        if let Ok(t) = parse::<toml::Table>("f.toml", &doc) {
            // A table that parsed goes through `try_into` the way load_section takes it.
            if let Some(v) = t.get("s") {
                let _ = v.clone().try_into::<Section>();
            }
        }
    }

    #[test]
    fn files_of_arbitrary_bytes_never_panic(
        bytes in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..200),
            document().prop_map(String::into_bytes),
        ],
        section in key(),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.toml");
        std::fs::write(&p, &bytes).unwrap();
        let p = p.to_str().unwrap();
        check(load::<toml::Table>(p), p);
        check(load_section::<Section>(p, &section), p);
        check(load_section::<Section>(p, "s"), p);
        check(load_section::<Inner>(p, "inner"), p);
    }
}

#[test]
fn a_missing_file_is_a_clear_error() {
    check(
        load::<toml::Table>("/nonexistent/c.toml"),
        "/nonexistent/c.toml",
    );
    check(
        load_section::<Section>("/nonexistent/c.toml", "s"),
        "/nonexistent/c.toml",
    );
}
