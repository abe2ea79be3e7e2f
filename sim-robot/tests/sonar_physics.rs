//! Sonar ring physics against hand-worked geometry, and the statistics of
//! its noise, multipath and spurious readings.

use nalgebra::{Isometry2, Point2, Vector2};
use sim_robot::Shape;
use sim_robot::sonar::{SonarConfig, SonarRing};
use sim_robot::world::{Motion, Obstacle, World};

fn p(x: f64, y: f64) -> Point2<f64> {
    Point2::new(x, y)
}

fn wall(a: Point2<f64>, b: Point2<f64>) -> Obstacle {
    Obstacle::fixed(Shape::Segment { a, b })
}

fn circle(c: Point2<f64>, r: f64) -> Obstacle {
    Obstacle::fixed(Shape::Circle { center: c, radius: r })
}

fn pose(x: f64, y: f64, deg: f64) -> Isometry2<f64> {
    Isometry2::new(Vector2::new(x, y), deg.to_radians())
}

fn ring() -> SonarRing {
    SonarRing::new(SonarConfig::default(), 7).expect("a valid ring")
}

const MAX: f64 = 10.7;

#[test]
fn bearings_follow_the_ring() {
    let r = ring();
    assert_eq!(r.bearing(0), 0.0);
    assert!((r.bearing(4) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!((r.bearing(8) - std::f64::consts::PI).abs() < 1e-12);
}

#[test]
fn wall_straight_ahead_reads_distance_minus_mount_radius() {
    let world = World::new(vec![wall(p(3.0, -5.0), p(3.0, 5.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert_eq!(ranges.len(), 16);
    assert!((ranges[0] - 2.8).abs() < 1e-12, "{}", ranges[0]);
    // Sensor 1 at 22.5°: normal is 22.5° off its axis, the cone edge at 7.5°
    // from the normal is the nearest in-cone point: h / cos 7.5°.
    let h = 3.0 - 0.2 * 22.5f64.to_radians().cos();
    assert!((ranges[1] - h / 7.5f64.to_radians().cos()).abs() < 1e-12);
    // Sensors facing away see nothing.
    assert_eq!(ranges[8], MAX);
    assert_eq!(ranges[4], MAX);
}

#[test]
fn wall_normal_40_degrees_off_axis_echoes_from_cone_edge() {
    // Heading 40°: the wall's normal (+x) is 40° off sensor 0's axis. The cone
    // edge nearest the normal is 25° from it, under the 30° critical angle.
    let world = World::new(vec![wall(p(3.0, -20.0), p(3.0, 20.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 40.0), 0.0);
    let h = 3.0 - 0.2 * 40f64.to_radians().cos();
    assert!(
        (ranges[0] - h / 25f64.to_radians().cos()).abs() < 1e-12,
        "{}",
        ranges[0]
    );
}

#[test]
fn wall_beyond_critical_angle_is_invisible() {
    // Normal 50° off the axis: every ray in the cone meets it at ≥ 35°.
    let world = World::new(vec![wall(p(3.0, -20.0), p(3.0, 20.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 50.0), 0.0);
    assert_eq!(ranges[0], MAX);
    // ...while sensor 15 (at −22.5°, so 27.5° off the normal) still sees it.
    assert!(ranges[15] < 4.0);
}

#[test]
fn circle_outside_the_cone_is_not_seen() {
    // 30° off sensor 0's axis, subtending ±4°: outside its ±15° cone, but
    // inside sensor 1's (22.5°).
    let c = p(3.0 * 30f64.to_radians().cos(), 3.0 * 30f64.to_radians().sin());
    let world = World::new(vec![circle(c, 0.2)]);
    let r = ring();
    let ranges = r.scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert_eq!(ranges[0], MAX);
    let s1 = Point2::from(r.mount_point(1).coords);
    assert!((ranges[1] - ((c - s1).norm() - 0.2)).abs() < 1e-12);
}

#[test]
fn glancing_wall_occludes_what_is_behind_it() {
    let target = circle(p(4.0, 0.0), 0.3);
    let world = World::new(vec![target.clone()]);
    let alone = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert!((alone[0] - 3.5).abs() < 1e-12);
    // A 1 m wall across the axis at 30° to it: its normal is 60° off the
    // axis, so it gives no echo itself, but the sound never reaches the circle.
    let (c, s) = (30f64.to_radians().cos() * 0.5, 30f64.to_radians().sin() * 0.5);
    let blocker = wall(p(2.0 - c, -s), p(2.0 + c, s));
    let world = World::new(vec![target, blocker]);
    let blocked = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert_eq!(blocked[0], MAX);
}

#[test]
fn nearer_obstacle_wins() {
    let world = World::new(vec![wall(p(3.0, -5.0), p(3.0, 5.0)), circle(p(1.5, 0.0), 0.2)]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert!((ranges[0] - 1.1).abs() < 1e-12);
}

#[test]
fn blanking_hides_very_close_targets() {
    // 0.1 m from the transducer: inside the 0.15 m blanking distance.
    let world = World::new(vec![wall(p(0.3, -5.0), p(0.3, 5.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert_eq!(ranges[0], MAX);
    let world = World::new(vec![wall(p(0.4, -5.0), p(0.4, 5.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert!((ranges[0] - 0.2).abs() < 1e-12);
}

#[test]
fn an_echo_after_the_blanking_distance_is_still_heard() {
    // A thin post 0.1 m from the transducer, slightly off-axis, inside the
    // blanking distance; a wall 1.8 m away is visible past it inside the
    // cone. The receiver is deaf for the post and hears the wall.
    let world = World::new(vec![circle(p(0.32, 0.03), 0.01), wall(p(2.0, -5.0), p(2.0, 5.0))]);
    let ranges = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert!((ranges[0] - 1.8).abs() < 1e-9, "{}", ranges[0]);
}

#[test]
fn polygon_and_moving_obstacle() {
    let square = Shape::Polygon {
        points: vec![p(2.0, -0.5), p(3.0, -0.5), p(3.0, 0.5), p(2.0, 0.5)],
    };
    let moving = Obstacle {
        shape: square,
        motion: Motion::Constant {
            velocity: Vector2::new(1.0, 0.0),
        },
    };
    let world = World::new(vec![moving]);
    let r = ring();
    assert!((r.scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0)[0] - 1.8).abs() < 1e-12);
    assert!((r.scan_ideal(&world, &pose(0.0, 0.0, 0.0), 2.0)[0] - 3.8).abs() < 1e-12);
    // The far face is hidden behind the near one: sensor 8 looks back and sees nothing.
    assert_eq!(r.scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0)[8], MAX);
}

#[test]
fn noisy_scans_are_deterministic_per_seed() {
    let world = World::new(vec![wall(p(3.0, -5.0), p(3.0, 5.0)), circle(p(0.0, 2.0), 0.4)]);
    let scans = |seed| {
        let mut ring = SonarRing::new(SonarConfig::default(), seed).expect("a valid ring");
        (0..20)
            .map(|i| ring.scan(&world, &pose(0.0, 0.0, 0.0), i as f64 * 0.25))
            .collect::<Vec<_>>()
    };
    assert_eq!(scans(3), scans(3));
    assert_ne!(scans(3), scans(4));
    for scan in scans(3) {
        assert!(scan.iter().all(|r| (0.15..=MAX).contains(r)));
    }
}

#[test]
fn noise_statistics_match_config() {
    let config = SonarConfig {
        multipath_prob: 0.0,
        spurious_prob: 0.0,
        ..SonarConfig::default()
    };
    let mut ring = SonarRing::new(config, 11).expect("a valid ring");
    let world = World::new(vec![wall(p(3.0, -5.0), p(3.0, 5.0))]);
    let n = 4000;
    let xs: Vec<f64> = (0..n)
        .map(|_| ring.scan(&world, &pose(0.0, 0.0, 0.0), 0.0)[0])
        .collect();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
    let want_sd = 0.01 + 0.01 * 2.8;
    assert!((mean - 2.8).abs() < 0.005, "mean {mean}");
    assert!((sd / want_sd - 1.0).abs() < 0.1, "sd {sd} want {want_sd}");
}

#[test]
fn multipath_readings_occur_at_configured_rate() {
    // Sensor 0 meets this wall 60° from its normal: no valid echo, but its
    // axis hits the wall about 2 m out, so multipath reads 1.5–3 × that.
    let world = World::new(vec![wall(
        p(-10.0, 12.0 * 30f64.to_radians().tan()),
        p(10.0, -8.0 * 30f64.to_radians().tan()),
    )]);
    let ideal = ring().scan_ideal(&world, &pose(0.0, 0.0, 0.0), 0.0);
    assert_eq!(ideal[0], MAX);
    let config = SonarConfig {
        spurious_prob: 0.0,
        ..SonarConfig::default()
    };
    let mut ring = SonarRing::new(config, 5).expect("a valid ring");
    let n = 10_000;
    let long: Vec<f64> = (0..n)
        .map(|_| ring.scan(&world, &pose(0.0, 0.0, 0.0), 0.0)[0])
        .filter(|r| *r < MAX)
        .collect();
    let rate = long.len() as f64 / n as f64;
    assert!((0.02..0.04).contains(&rate), "multipath rate {rate}");
    assert!(long.iter().all(|r| *r > 2.5), "{long:?}");
}

#[test]
fn spurious_readings_occur_at_configured_rate() {
    // Nothing to see: every reading is max range unless spurious.
    let world = World::new(vec![]);
    let mut ring = SonarRing::new(SonarConfig::default(), 9).expect("a valid ring");
    let scans = 20_000;
    let spurious = (0..scans)
        .flat_map(|_| ring.scan(&world, &pose(0.0, 0.0, 0.0), 0.0))
        .filter(|r| *r < MAX)
        .count();
    // Expected 0.002 × 16 × 20000 = 640.
    assert!((450..850).contains(&spurious), "spurious {spurious}");
}
