//! Every shipped scenario in `scenarios/` parses with the real structs and
//! makes sense: a header comment, a collision-free start and goal, and a
//! time limit a 0.15 m/s robot can meet.

use std::path::PathBuf;

use nalgebra::Point2;
use sim_robot::distance_to_polyline;
use sim_robot::scenario::Scenario;

fn scenario_files() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("scenarios/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_scenario_parses_and_is_sane() {
    let files = scenario_files();
    assert!(files.len() >= 7, "{files:?}");
    for file in files {
        let text = std::fs::read_to_string(&file).expect("readable");
        assert!(text.starts_with('#'), "{}: needs a header comment", file.display());
        let s = Scenario::load(&file).unwrap_or_else(|e| panic!("{e}"));
        let world = s.world();
        let r = s.robot.radius_m;
        let start_clear = world.clearance(s.robot.start, r, 0.0);
        assert!(start_clear > 0.05, "{}: start clearance {start_clear}", file.display());
        let goal = *s.operator.waypoints.last().expect("a goal");
        assert!(world.clearance(goal, r, 0.0) > 0.05, "{}: goal blocked", file.display());
        let mut route = vec![s.robot.start];
        route.extend(&s.operator.waypoints);
        let length: f64 = route.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        assert!(
            s.duration_s >= 1.5 * length / s.operator.speed_mps,
            "{}: duration too short",
            file.display()
        );
    }
}

/// A robot that ignores obstacles, moving along the route at the operator's
/// speed: the smallest clearance it meets.
fn blind_min_clearance(s: &Scenario) -> f64 {
    let mut route = vec![s.robot.start];
    route.extend(&s.operator.waypoints);
    let mut min = f64::INFINITY;
    let dt = 0.05;
    let mut t = 0.0;
    let mut travelled = 0.0;
    while t < s.duration_s {
        let mut left = travelled;
        let mut pos: Point2<f64> = *route.last().expect("non-empty");
        for w in route.windows(2) {
            let len = (w[1] - w[0]).norm();
            if left <= len {
                pos = w[0] + (w[1] - w[0]) * (left / len);
                break;
            }
            left -= len;
        }
        assert!(distance_to_polyline(pos, &route) < 1e-9);
        min = min.min(s.world().clearance(pos, s.robot.radius_m, t));
        t += dt;
        travelled += s.operator.speed_mps * dt;
    }
    min
}

#[test]
fn figure_scenarios_block_a_blind_robot() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    for name in ["fig12.toml", "fig14.toml", "u-trap.toml", "doorway.toml"] {
        let s = Scenario::load(&dir.join(name)).expect("parses");
        let c = blind_min_clearance(&s);
        assert!(
            c < 0.0,
            "{name}: a robot ignoring obstacles should hit one (clearance {c})"
        );
    }
    let fig11 = Scenario::load(&dir.join("fig11.toml")).expect("parses");
    let c = blind_min_clearance(&fig11);
    // The channel is centred on the route: each surface is 0.4 m from it,
    // leaving 0.2 m either side of the 0.2 m radius robot.
    assert!((c - 0.2).abs() < 0.01, "fig11 channel clearance {c}");
}
