//! End-to-end check of the binary's outside contract (see `steadytip_tests::service_cli`).

const BIN: &str = env!("CARGO_BIN_EXE_steadytip-sensing");

#[test]
fn help_names_the_config_section() {
    steadytip_tests::service_cli::help_names_section(BIN, "sensing");
}

#[test]
fn unknown_key_in_its_section_is_refused() {
    steadytip_tests::service_cli::refuses_unknown_key(BIN, "sensing");
}
