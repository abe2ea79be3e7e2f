//! Scenario files: the documented example parses into the expected values,
//! and every kind of error names the file, line and field.

use nalgebra::Point2;
use sim_robot::scenario::{Scenario, ScenarioError};
use sim_robot::world::Motion;
use sim_robot::{Shape, SonarConfig};

const EXAMPLE: &str = r#"name = "fig11-two-obstacles"
duration_s = 120.0        # simulated time limit
seed = 1                  # noise seed; --seed overrides it

[robot]
start = [0.0, 0.0]        # metres, world frame
heading_deg = 45.0
radius_m = 0.2
wheel_base_m = 0.35

[operator]                # the scripted operator: the reference moves along these
waypoints = [[4.0, 4.0]]  # the last waypoint is the goal
speed_mps = 0.15
goal_tolerance_m = 0.2

[[obstacle]]
circle = { center = [2.0, 2.4], radius = 0.3 }

[[obstacle]]
wall = { from = [0.0, 5.0], to = [5.0, 5.0] }

[[obstacle]]
polygon = { points = [[3.0, 0.5], [3.5, 0.5], [3.5, 1.0]] }

[[obstacle]]              # a moving obstacle
circle = { center = [1.0, 3.0], radius = 0.25 }
path = { waypoints = [[1.0, 3.0], [3.0, 3.0]], speed_mps = 0.2, looped = true }

[gains]                   # optional: k_r, d_r, k_o, d_o, m_s, rho_o
[sonar]                   # optional overrides of the ring
"#;

#[test]
fn example_parses() {
    let s = Scenario::parse(EXAMPLE, "example.toml").expect("example parses");
    assert_eq!(s.name, "fig11-two-obstacles");
    assert_eq!(s.duration_s, 120.0);
    assert_eq!(s.seed, 1);
    assert!((s.robot.heading_rad - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert_eq!(s.robot.radius_m, 0.2);
    assert_eq!(s.operator.waypoints, vec![Point2::new(4.0, 4.0)]);
    assert_eq!(s.obstacles.len(), 4);
    assert_eq!(
        s.obstacles[0].shape,
        Shape::Circle {
            center: Point2::new(2.0, 2.4),
            radius: 0.3
        }
    );
    assert!(matches!(s.obstacles[1].shape, Shape::Segment { .. }));
    assert!(matches!(&s.obstacles[2].shape, Shape::Polygon { points } if points.len() == 3));
    assert!(matches!(
        &s.obstacles[3].motion,
        Motion::Path { looped: true, speed_mps, .. } if *speed_mps == 0.2
    ));
    assert_eq!(s.gains, Default::default());
    assert_eq!(s.sonar, SonarConfig::default());
    let pose = s.start_pose();
    assert!((pose.rotation.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert_eq!(s.world().obstacles().len(), 4);
}

#[test]
fn overrides_and_velocity() {
    let text = r#"
name = "x"
duration_s = 10
[robot]
start = [1, 2]
slip_sd = 0.02
encoder_noise_sd = 0.01
[operator]
waypoints = [[3, 4], [5, 6]]
[[obstacle]]
circle = { center = [2.0, 2.4], radius = 0.3 }
velocity = [0.1, -0.2]
[gains]
k_o = 4.0
rho_o = 1.5
[sonar]
noise_sd_m = 0.05
count = 8
"#;
    let s = Scenario::parse(text, "x.toml").expect("parses");
    assert_eq!(s.seed, 0);
    assert_eq!(s.robot.slip_sd, 0.02);
    assert_eq!(s.robot.wheel_base_m, 0.35);
    assert_eq!(s.operator.speed_mps, 0.15);
    assert_eq!(s.gains.k_o, Some(4.0));
    assert_eq!(s.gains.rho_o, Some(1.5));
    assert_eq!(s.gains.k_r, None);
    assert_eq!(s.sonar.count, 8);
    assert_eq!(s.sonar.noise_sd_m, 0.05);
    assert_eq!(s.sonar.max_range_m, 10.7);
    assert!(matches!(s.obstacles[0].motion, Motion::Constant { .. }));
    assert_eq!(s.plant_config().slip_sd, 0.02);
}

/// Parse `EXAMPLE` with `from` replaced by `to` and return the error's parts.
fn error_for(from: &str, to: &str) -> (String, usize, Option<String>, String) {
    assert!(EXAMPLE.contains(from), "test edit not found: {from}");
    let text = EXAMPLE.replacen(from, to, 1);
    match Scenario::parse(&text, "scenarios/x.toml") {
        Err(e @ ScenarioError::Parse { .. }) => {
            let msg = e.to_string();
            let ScenarioError::Parse { line, field, .. } = e else {
                unreachable!()
            };
            (msg, line, field, text)
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn unknown_field_names_file_line_and_field() {
    let (msg, line, field, _) = error_for("radius_m = 0.2", "radius_m = 0.2\nradius = 0.3");
    assert_eq!(line, 9, "{msg}");
    assert_eq!(field.as_deref(), Some("robot.radius"), "{msg}");
    assert!(msg.starts_with("scenarios/x.toml:9:"), "{msg}");
    assert!(msg.contains("unknown field"), "{msg}");
}

#[test]
fn wrong_type_names_file_line_and_field() {
    let (msg, line, field, _) = error_for("speed_mps = 0.15", "speed_mps = \"slow\"");
    assert_eq!(line, 13, "{msg}");
    assert_eq!(field.as_deref(), Some("operator.speed_mps"), "{msg}");
    assert!(msg.starts_with("scenarios/x.toml:13:"), "{msg}");
}

#[test]
fn negative_radius_names_file_line_and_field() {
    let (msg, line, field, _) = error_for("radius = 0.25", "radius = -0.25");
    assert_eq!(line, 26, "{msg}");
    assert_eq!(field.as_deref(), Some("obstacle[3].circle.radius"), "{msg}");
    assert_eq!(
        msg,
        "scenarios/x.toml:26:42: field `obstacle[3].circle.radius`: must be positive"
    );
}

#[test]
fn nested_wrong_type_in_obstacle() {
    let (msg, line, field, _) = error_for("radius = 0.3 }", "radius = \"big\" }");
    assert_eq!(line, 17, "{msg}");
    assert_eq!(field.as_deref(), Some("obstacle[0].circle.radius"), "{msg}");
}

#[test]
fn semantic_errors() {
    let cases = [
        ("waypoints = [[4.0, 4.0]]", "waypoints = []", "operator.waypoints", 12),
        (
            "polygon = { points = [[3.0, 0.5], [3.5, 0.5], [3.5, 1.0]] }",
            "polygon = { points = [[3.0, 0.5], [3.5, 0.5]] }",
            "obstacle[2].polygon.points",
            23,
        ),
        (
            "wall = { from = [0.0, 5.0], to = [5.0, 5.0] }",
            "wall = { from = [0.0, 5.0], to = [5.0, 5.0] }\ncircle = { center = [0, 0], radius = 1 }",
            "obstacle[1]",
            0,
        ),
        ("duration_s = 120.0", "duration_s = -1.0", "duration_s", 2),
        ("duration_s = 120.0", "duration_s = 1e12", "duration_s", 2),
        ("[gains] ", "[gains]\nm_s = 0.0\n", "gains.m_s", 30),
        ("[sonar] ", "[sonar]\nmax_range_m = 0.1\n", "sonar.max_range_m", 31),
        ("speed_mps = 0.2", "speed_mps = nan", "obstacle[3].path.speed_mps", 27),
    ];
    for (from, to, want_field, want_line) in cases {
        let (msg, line, field, _) = error_for(from, to);
        assert_eq!(field.as_deref(), Some(want_field), "{msg}");
        assert!(line > 0, "{msg}");
        if want_line > 0 {
            assert_eq!(line, want_line, "{msg}");
        }
        assert!(msg.starts_with("scenarios/x.toml:"), "{msg}");
    }
}

#[test]
fn missing_file_is_io_error() {
    let err = Scenario::load(std::path::Path::new("/nonexistent/s.toml")).unwrap_err();
    assert!(matches!(err, ScenarioError::Io { .. }));
    assert!(err.to_string().contains("/nonexistent/s.toml"));
}
