//! The shipped robot configuration's camera example is valid once
//! uncommented, and gives the camera it documents.

use std::path::Path;

use robot_daemon::serve::config::ServeConfig;

#[test]
fn deploy_robot_toml_camera_example_parses_when_uncommented() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/robot.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let uncommented: String = text
        .lines()
        .map(|l| l.strip_prefix("# ").filter(|l| l.starts_with("camera_")).unwrap_or(l))
        .collect::<Vec<_>>()
        .join("\n");
    let config: ServeConfig = toml::from_str(&uncommented).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (config.camera_hz, config.camera_latency_s, config.camera_fov_deg),
        (Some(5.0), Some(0.2), Some(60.0))
    );
    let camera = config
        .settle()
        .unwrap_or_else(|e| panic!("{e}"))
        .camera
        .expect("a camera");
    // The example repeats the defaults: uncommenting it changes nothing.
    assert_eq!(Some(camera), ServeConfig::default().settle().unwrap().camera);
}
