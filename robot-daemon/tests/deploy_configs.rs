//! The shipped robot configuration parses with the real structs and
//! settles into valid settings: the example can never drift from the code.

use std::path::{Path, PathBuf};

use robot_daemon::serve::config::ServeConfig;

/// `deploy/robot.toml` with the commented-out settings whose names start
/// with `prefix` uncommented.
fn robot_toml_with(prefix: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| l.strip_prefix("# ").filter(|l| l.starts_with(prefix)).unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn deploy_robot_toml_parses_and_settles() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml");
    let config = ServeConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(config.command_timeout_ms, Some(150));
    let settings = config.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(settings.command_timeout_s <= 0.2);
    assert_eq!(settings.listen.map(|a| a.port()), Some(4433));
}

/// The commented-out impairment example is valid too, once uncommented.
#[test]
fn deploy_robot_toml_netem_example_parses_when_uncommented() {
    let config: ServeConfig = toml::from_str(&robot_toml_with("netem_")).unwrap_or_else(|e| panic!("{e}"));
    assert!(config.netem_up.is_some() && config.netem_down.is_some() && config.netem_seed.is_some());
    let settings = config.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(!settings.impairment.is_none());
}

/// The commented-out CAN options are valid too, once uncommented with
/// `backend = "can"`: the real base, not a simulator.
#[test]
fn deploy_robot_toml_can_example_parses_when_uncommented() {
    use robot_daemon::serve::config::BackendChoice;
    let uncommented: String = robot_toml_with("can_")
        .lines()
        .map(|l| {
            if l == "backend = \"sim\"" {
                "backend = \"can\""
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let config: ServeConfig = toml::from_str(&uncommented).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(config.can_interface.as_deref(), Some("can0"));
    assert!(config.can_ticks_per_m.is_some() && config.can_scan_period_ms.is_some());
    let settings = config.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(!settings.backend.is_simulated());
    match settings.backend {
        BackendChoice::Can { interface, config } => {
            assert_eq!(interface, "can0");
            assert_eq!(config.odometry.wheel_base_m, 0.35);
            assert!(
                (config.limits.sonar_s - 0.15).abs() < 1e-12,
                "{}",
                config.limits.sonar_s
            );
        }
        other => panic!("not the CAN base: {other:?}"),
    }
}

/// The camera example repeats the defaults: valid, and uncommenting it
/// changes nothing.
#[test]
fn deploy_robot_toml_camera_example_parses_when_uncommented() {
    let config: ServeConfig = toml::from_str(&robot_toml_with("camera_")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (config.camera_hz, config.camera_latency_s, config.camera_fov_deg),
        (Some(5.0), Some(0.2), Some(60.0))
    );
    let camera = config
        .settle()
        .unwrap_or_else(|e| panic!("{e}"))
        .camera
        .expect("a camera");
    assert_eq!(Some(camera), ServeConfig::default().settle().unwrap().camera);
}

/// The record example is valid once uncommented, and a flag overrides it.
#[test]
fn deploy_robot_toml_record_example_parses_and_settles_when_uncommented() {
    let config: ServeConfig = toml::from_str(&robot_toml_with("record = ")).unwrap();
    let flags = ServeConfig {
        record: Some("flag.mcap".into()),
        ..Default::default()
    };
    assert_eq!(
        config.clone().settle().unwrap().record,
        Some(PathBuf::from("/var/lib/teleop/robot.mcap"))
    );
    assert_eq!(
        config.overridden_by(flags).settle().unwrap().record,
        Some("flag.mcap".into())
    );
    assert_eq!(ServeConfig::default().settle().unwrap().record, None);
}
