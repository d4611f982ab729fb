//! The tests find the workspace's binaries in `target/<profile>`, and `cargo test` builds a
//! package's binaries there only when that package has an integration test (or a bench). A
//! binary in a package without one is missing on a clean checkout — CI failed so once, when
//! the bridge tests lived here and the bridge package had none.

use std::path::Path;

#[test]
fn every_package_with_a_binary_has_an_integration_test() {
    let root = steadytip_tests::repo_root();
    let manifest: toml::Table = std::fs::read_to_string(root.join("Cargo.toml"))
        .expect("workspace manifest")
        .parse()
        .expect("workspace manifest parses");
    let members = manifest["workspace"]["members"]
        .as_array()
        .expect("workspace.members");
    let mut checked = 0;
    for m in members {
        let dir = root.join(m.as_str().expect("member is a path"));
        let own: toml::Table = std::fs::read_to_string(dir.join("Cargo.toml"))
            .expect("member manifest")
            .parse()
            .expect("member manifest parses");
        let has_bin = own.contains_key("bin")
            || dir.join("src/main.rs").exists()
            || dir.join("src/bin").is_dir();
        if has_bin {
            checked += 1;
            assert!(
                has_test(&dir.join("tests")),
                "{} has a binary but no tests/*.rs: `cargo test` would not build it",
                dir.display()
            );
        }
    }
    assert!(checked >= 8, "found only {checked} packages with binaries");
}

fn has_test(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.path().extension().is_some_and(|x| x == "rs"))
    })
}
