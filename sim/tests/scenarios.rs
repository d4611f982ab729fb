//! Scenario files and the config schema the `--help` generator reads.

use std::path::PathBuf;

use steadytip_sim::{Instrument, Scenario, SimConfig};

fn repo_file(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel)
}

fn sim_section(path: &PathBuf) -> SimConfig {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut doc: toml::Table =
        toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let sim = doc
        .remove("sim")
        .unwrap_or_else(|| panic!("{}: no [sim] table", path.display()));
    sim.try_into()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_scenario_file_parses_validates_and_names_its_scenario() {
    let cases = [
        ("hold", Scenario::Hold),
        ("pointing", Scenario::Pointing),
        ("tracing", Scenario::Circle),
        ("calibration", Scenario::Calibration),
        ("clamped", Scenario::Clamped),
        // The hand is a recording; the scenario only has to be a hand-held one.
        ("replay", Scenario::Hold),
    ];
    for (name, scenario) in cases {
        let path = repo_file(&format!("config/scenarios/{name}.toml"));
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("# Scenario \""),
            "{name}: needs a comment header"
        );
        let cfg = sim_section(&path);
        assert_eq!(cfg.scenario, scenario, "{name}");
        cfg.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut inst = Instrument::new(&cfg).unwrap();
        let (raw, _) = inst.sample(0);
        assert!(raw.accel_v.iter().all(|v| v.is_finite()), "{name}");
    }
    // And the [sim] section of the default run config.
    sim_section(&repo_file("config/default.toml"))
        .validate()
        .unwrap();
}

/// Walk a JSON schema: every object property must have a description (the `--help` list is
/// generated from them) and a default.
fn check_documented(
    v: &serde_json::Value,
    root: &serde_json::Value,
    path: &str,
    missing: &mut Vec<String>,
    visited: &mut usize,
) {
    let resolve = |v: &serde_json::Value| -> serde_json::Value {
        match v.get("$ref").and_then(|r| r.as_str()) {
            Some(r) => {
                let name = r.rsplit('/').next().unwrap();
                root["$defs"][name].clone()
            }
            None => v.clone(),
        }
    };
    let v = resolve(v);
    if let Some(props) = v.get("properties").and_then(|p| p.as_object()) {
        for (k, p) in props {
            let here = format!("{path}.{k}");
            *visited += 1;
            let has_desc =
                p.get("description").is_some() || resolve(p).get("description").is_some();
            if !has_desc {
                missing.push(format!("{here}: no description"));
            }
            if p.get("default").is_none() {
                missing.push(format!("{here}: no default"));
            }
            check_documented(p, root, &here, missing, visited);
        }
    }
}

#[test]
fn schema_documents_every_field_with_a_default() {
    let schema = serde_json::to_value(schemars::schema_for!(SimConfig)).unwrap();
    let (mut missing, mut visited) = (Vec::new(), 0);
    check_documented(&schema, &schema, "sim", &mut missing, &mut visited);
    assert!(missing.is_empty(), "{missing:#?}");
    // The walk reached the nested tables (≈ 90 fields in all).
    assert!(visited > 80, "only {visited} fields visited");
    // Spot checks of the nesting the CLI lists.
    let text = schema.to_string();
    for key in [
        "vrw_mps2_per_sqrt_hz",
        "cross_axis",
        "latency_samples",
        "hard_iron_ut",
        "sweep_tilts_deg",
    ] {
        assert!(text.contains(key), "{key}");
    }
}
