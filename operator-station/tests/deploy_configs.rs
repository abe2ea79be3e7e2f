//! The shipped operator configuration and example stick script parse with
//! the real code and settle into valid settings: the examples can never
//! drift from it.

use std::path::{Path, PathBuf};

use operator_station::config::DriveConfig;
use operator_station::drive::Dial;

/// `deploy/operator.toml` with the commented-out settings whose names
/// start with `prefix` uncommented.
fn operator_toml_with(prefix: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/operator.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| l.strip_prefix("# ").filter(|l| l.starts_with(prefix)).unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n")
}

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
    let config: DriveConfig = toml::from_str(&operator_toml_with("netem_")).unwrap_or_else(|e| panic!("{e}"));
    assert!(config.netem_up.is_some() && config.netem_down.is_some() && config.netem_seed.is_some());
    let settings = config.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(!settings.impairment.is_none());
}

/// The commented-out [joystick] example is valid too, once uncommented, and
/// settles into what it says.
#[test]
fn deploy_operator_toml_joystick_example_parses_when_uncommented() {
    let config = uncommented_from("# [joystick]\n");
    let j = config.settle().unwrap_or_else(|e| panic!("{e}")).devices.joystick;
    assert_eq!(j.deadman.as_deref(), Some("BTN_TRIGGER"));
    assert_eq!(j.force_gain, 0.8);
    assert_eq!(
        (j.forward.min, j.forward.centre, j.forward.max),
        (Some(0), Some(512), Some(1023))
    );
    assert_eq!((j.forward.expo, j.forward.invert), (0.2, true));
    assert_eq!((j.left.axis.as_str(), j.left.min), ("ABS_X", None));
}

/// The commented-out [serial_joystick] example is valid too, once
/// uncommented, and settles into what it says.
#[test]
fn deploy_operator_toml_serial_joystick_example_parses_when_uncommented() {
    let config = uncommented_from("# [serial_joystick]\n");
    let s = config.settle().unwrap_or_else(|e| panic!("{e}")).devices.serial;
    assert_eq!((s.baud, s.watchdog_ms), (115_200, 250));
    assert_eq!((s.x.min, s.x.centre, s.x.max, s.x.invert), (4, 509, 1019, true));
    assert_eq!(
        (s.y.centre, s.y.invert),
        (511, true),
        "the untouched axis keeps its default"
    );
    assert_eq!((s.pwm.max_duty, s.pwm.min_duty), (0.6, 0.08));
}

/// The udev rule the permission errors point to is shipped, and each rule
/// in it grants read/write to a group on what it matches.
#[test]
fn the_udev_rule_the_errors_point_to_exists_and_grants_read_write() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/99-teleop-joystick.rules");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rules: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .collect();
    assert_eq!(rules.len(), 2, "{rules:?}");
    assert!(rules[0].contains("SUBSYSTEM==\"input\"") && rules[0].contains("ENV{ID_INPUT_JOYSTICK}==\"1\""));
    assert!(rules[1].contains("SUBSYSTEM==\"tty\"") && rules[1].contains("ttyACM") && rules[1].contains("ttyUSB"));
    for rule in rules {
        assert!(
            rule.contains("MODE=\"0660\"") && rule.contains("GROUP=\"teleop\""),
            "{rule}"
        );
    }
    let message = operator_station::devices::DeviceError::PermissionDenied {
        path: "/dev/input/event5".into(),
    }
    .to_string();
    assert!(message.contains("deploy/99-teleop-joystick.rules"), "{message}");
}

#[test]
fn the_shipped_example_script_parses() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/example.csv");
    let script = operator_station::input::ScriptInput::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let (stick, done) = script.at(2.0);
    assert!(stick.deadman && !done && stick.x_m.x == 0.5);
    assert!(script.at(11.0).1, "the script ends after its last row");
}

/// deploy/operator.toml with every commented-out TOML line from `marker`
/// on uncommented (a `#` comment after a value stays a comment).
fn uncommented_from(marker: &str) -> DriveConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/operator.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let start = text
        .find(marker)
        .unwrap_or_else(|| panic!("{marker:?} in {}", path.display()));
    let is_toml = |l: &str| l.starts_with('[') || l.split_once(" = ").is_some_and(|(k, _)| !k.contains(' '));
    let uncommented: String = text[..start]
        .lines()
        .chain(
            text[start..]
                .lines()
                .map(|l| l.strip_prefix("# ").filter(|l| is_toml(l)).unwrap_or(l)),
        )
        .collect::<Vec<_>>()
        .join("\n");
    toml::from_str(&uncommented).unwrap_or_else(|e| panic!("{e}"))
}

/// The record example is valid once uncommented, and a flag overrides it.
#[test]
fn deploy_operator_toml_record_example_parses_when_uncommented_and_the_flag_wins() {
    let file: DriveConfig = toml::from_str(&operator_toml_with("record = ")).unwrap();
    assert_eq!(
        file.clone().settle().unwrap().record,
        Some(PathBuf::from("/home/alice/teleop/session.mcap"))
    );
    let flags = DriveConfig {
        record: Some("flag.mcap".into()),
        ..DriveConfig::default()
    };
    assert_eq!(
        file.overridden_by(flags).settle().unwrap().record,
        Some("flag.mcap".into())
    );
}
