//! The shipped operator configuration and example stick script parse with
//! the real code and settle into valid settings: the examples can never
//! drift from it.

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

/// The commented-out impairment example is valid too, once uncommented.
#[test]
fn deploy_operator_toml_netem_example_parses_when_uncommented() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/operator.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let uncommented: String = text
        .lines()
        .map(|l| l.strip_prefix("# ").filter(|l| l.starts_with("netem_")).unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n");
    let config: DriveConfig = toml::from_str(&uncommented).unwrap_or_else(|e| panic!("{e}"));
    assert!(config.netem_up.is_some() && config.netem_down.is_some() && config.netem_seed.is_some());
    let settings = config.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(!settings.impairment.is_none());
}

#[test]
fn the_shipped_example_script_parses() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/example.csv");
    let script = operator_station::input::ScriptInput::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let (stick, done) = script.at(2.0);
    assert!(stick.deadman && !done && stick.x_m.x == 0.5);
    assert!(script.at(11.0).1, "the script ends after its last row");
}
