//! Moving obstacles: positions along looped and one-way paths at
//! hand-computed times.

use nalgebra::{Point2, Vector2};
use sim_robot::Shape;
use sim_robot::world::{Motion, Obstacle, World};

fn p(x: f64, y: f64) -> Point2<f64> {
    Point2::new(x, y)
}

fn walker(looped: bool) -> Obstacle {
    Obstacle {
        shape: Shape::Circle {
            center: p(0.0, 0.0),
            radius: 0.25,
        },
        motion: Motion::Path {
            waypoints: vec![p(0.0, 0.0), p(2.0, 0.0), p(2.0, 1.0)],
            speed_mps: 0.5,
            looped,
        },
    }
}

fn centre(o: &Obstacle, t: f64) -> Point2<f64> {
    o.shape_at(t).reference_point()
}

#[test]
fn looped_path_positions() {
    let o = walker(true);
    let loop_len = 3.0 + 5f64.sqrt();
    assert!((centre(&o, 0.0) - p(0.0, 0.0)).norm() < 1e-12);
    assert!((centre(&o, 2.0) - p(1.0, 0.0)).norm() < 1e-12);
    assert!((centre(&o, 5.0) - p(2.0, 0.5)).norm() < 1e-12);
    assert_eq!(o.velocity_at(5.0), Vector2::new(0.0, 0.5));
    // 3.5 m along: 0.5 m down the closing leg from (2, 1) back to (0, 0).
    let back = p(2.0, 1.0) + Vector2::new(-2.0, -1.0) / 5f64.sqrt() * 0.5;
    assert!((centre(&o, 7.0) - back).norm() < 1e-12);
    // One full loop later, the same place.
    assert!((centre(&o, 2.0 + loop_len / 0.5) - p(1.0, 0.0)).norm() < 1e-9);
}

#[test]
fn one_way_path_stops_at_the_end() {
    let o = walker(false);
    assert!((centre(&o, 5.0) - p(2.0, 0.5)).norm() < 1e-12);
    assert!((centre(&o, 100.0) - p(2.0, 1.0)).norm() < 1e-12);
    assert_eq!(o.velocity_at(100.0), Vector2::zeros());
}

#[test]
fn polygon_is_displaced_from_first_waypoint() {
    let o = Obstacle {
        shape: Shape::Polygon {
            points: vec![p(5.0, 5.0), p(6.0, 5.0), p(6.0, 6.0)],
        },
        motion: Motion::Path {
            waypoints: vec![p(0.0, 0.0), p(0.0, 10.0)],
            speed_mps: 1.0,
            looped: false,
        },
    };
    let Shape::Polygon { points } = o.shape_at(3.0) else {
        panic!("shape changed kind")
    };
    assert_eq!(points, vec![p(5.0, 8.0), p(6.0, 8.0), p(6.0, 9.0)]);
}

#[test]
fn clearance_follows_moving_obstacles() {
    let world = World::new(vec![walker(true)]);
    // At t = 2 the walker is at (1, 0): a 0.2 m disc at (1, 1) has 0.55 m.
    assert!((world.clearance(p(1.0, 1.0), 0.2, 2.0) - 0.55).abs() < 1e-12);
    assert!(world.clearance(p(1.0, 0.0), 0.2, 2.0) < 0.0);
    assert_eq!(world.shapes_at(2.0)[0].reference_point(), p(1.0, 0.0));
}
