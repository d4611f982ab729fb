//! End-to-end check of the binaries' outside contract (see `steadytip_tests::service_cli`).

const BRIDGE: &str = env!("CARGO_BIN_EXE_steadytip-bridge");
const REPLAY: &str = env!("CARGO_BIN_EXE_steadytip-replay");

#[test]
fn help_names_the_config_section() {
    steadytip_tests::service_cli::help_names_section(BRIDGE, "bridge");
    steadytip_tests::service_cli::help_names_section(REPLAY, "replay");
}

#[test]
fn unknown_key_in_its_section_is_refused() {
    steadytip_tests::service_cli::refuses_unknown_key(BRIDGE, "bridge");
    steadytip_tests::service_cli::refuses_unknown_key(REPLAY, "replay");
}
