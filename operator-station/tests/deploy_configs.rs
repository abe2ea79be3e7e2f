//! The shipped operator configuration parses with the real structs and
//! settles into valid settings: the example can never drift from the code.

use std::path::Path;

use operator_station::config::DriveConfig;
use operator_station::drive::Dial;

#[test]
fn deploy_operator_toml_parses_and_settles() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/operator.toml");
    let settings = DriveConfig::load(&path)
        .and_then(DriveConfig::settle)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(settings.dial, Dial::Connect { ref server_name, .. } if server_name == "robot"));
    assert_eq!(settings.haptics.stale_after_s, 0.15);
}
