//! Collision vectors from the simulated sonar ring against exact geometry:
//! a plane at a known angle and distance must give C normal to it with a
//! length within the sonar's error, and a person-sized cylinder a C pointing
//! at its centre. This is where the seed's Cases I–III meet a sensor that
//! hears the nearest point in its cone rather than the point on its axis.

use nalgebra::{Isometry2, Point2, Vector2};
use robot_daemon::core::detect::{Case, Continuity, angle_between, collision_vectors};
use robot_daemon::core::sonar::{ScanFilter, SonarLayout};
use robot_daemon::simulate::sonar_layout;
use sim_robot::geometry::Shape;
use sim_robot::sonar::{SonarConfig, SonarRing};
use sim_robot::world::{Obstacle, World};

fn layout(c: &SonarConfig) -> SonarLayout {
    sonar_layout(c)
}

/// A long wall whose nearest point from the origin is at `distance` along
/// `normal` (robot frame, robot at the origin facing +x).
fn wall(distance: f64, normal: f64) -> World {
    let n = Vector2::new(normal.cos(), normal.sin());
    let t = Vector2::new(-n.y, n.x);
    let foot = Point2::from(n * distance);
    World::new(vec![Obstacle::fixed(Shape::Segment {
        a: foot - t * 20.0,
        b: foot + t * 20.0,
    })])
}

#[test]
fn a_plane_at_any_angle_gives_its_normal() {
    let config = SonarConfig::default();
    let ring = SonarRing::new(config.clone(), 1).expect("a valid ring");
    let l = layout(&config);
    let pose = Isometry2::identity();
    for distance in [0.6, 1.0, 2.0] {
        for deg in [0.0f64, 5.0, 11.25, 17.0, 30.0, 90.0, 135.0, 200.0, 271.0] {
            let normal = deg.to_radians();
            let ranges = ring.scan_ideal(&wall(distance, normal), &pose, 0.0);
            let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), l.beam_half_angle_rad);
            let c = found
                .first()
                .unwrap_or_else(|| panic!("wall at {deg}°, {distance} m unseen: {ranges:?}"));
            assert_ne!(c.case, Case::I, "a plane is seen by more than one transducer ({deg}°)");
            let towards = -c.vector;
            let bearing = towards.y.atan2(towards.x);
            // Noiseless ranges: exact up to the cone refinement's tolerance.
            assert!(
                angle_between(bearing, normal).to_degrees() < 0.1,
                "{distance} m at {deg}°: C points {:.1}°",
                bearing.to_degrees()
            );
            assert!(
                (c.distance() - distance).abs() < 1e-3,
                "{distance} m at {deg}°: ‖C‖ = {:.3}",
                c.distance()
            );
        }
    }
}

#[test]
fn a_plane_in_noisy_scans_is_within_the_sonars_error() {
    // The ring's default noise (1 cm + 1% of range, rare spurious and
    // multipath readings) through the DAP's own scan filter: the normal and
    // distance stay within the sonar's error in nearly every scan.
    let config = SonarConfig::default();
    let mut ring = SonarRing::new(config.clone(), 11).expect("a valid ring");
    let l = layout(&config);
    let mut filter = ScanFilter::default();
    let normal = 20f64.to_radians();
    let world = wall(1.2, normal);
    let mut bearing_errors = Vec::new();
    let mut distance_errors = Vec::new();
    for t in 0..400 {
        let raw = ring.scan(&world, &Isometry2::identity(), t as f64 * 0.05);
        let ranges = filter.apply(&l, &raw, 0.05);
        let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), l.beam_half_angle_rad);
        let c = found.first().expect("the wall is always heard");
        let towards = -c.vector;
        bearing_errors.push(angle_between(towards.y.atan2(towards.x), normal).to_degrees());
        distance_errors.push((c.distance() - 1.2).abs());
    }
    let p95 = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() * 95 / 100]
    };
    let (b95, d95) = (p95(&mut bearing_errors), p95(&mut distance_errors));
    assert!(
        b95 < 5.0 && d95 < 0.05,
        "95th percentile: bearing {b95:.1}°, distance {d95:.3} m"
    );
}

#[test]
fn a_person_is_case_one_or_two_pointing_at_them() {
    let config = SonarConfig::default();
    let ring = SonarRing::new(config.clone(), 1).expect("a valid ring");
    let l = layout(&config);
    for deg in [0.0f64, 8.0, 11.25, 40.0, -100.0] {
        let b = deg.to_radians();
        let centre = Point2::new(1.25 * b.cos(), 1.25 * b.sin());
        let world = World::new(vec![Obstacle::fixed(Shape::Circle {
            center: centre,
            radius: 0.25,
        })]);
        let ranges = ring.scan_ideal(&world, &Isometry2::identity(), 0.0);
        let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), l.beam_half_angle_rad);
        assert_eq!(found.len(), 1, "one person, one obstacle at {deg}°: {found:?}");
        let c = &found[0];
        assert!(matches!(c.case, Case::I | Case::II), "{deg}°: {:?}", c.case);
        let towards = -c.vector;
        // Case I can only point along a transducer axis: within half a
        // spacing (11.25°) of the true bearing.
        assert!(
            angle_between(towards.y.atan2(towards.x), b).to_degrees() <= 11.3,
            "{deg}°"
        );
        assert!((c.distance() - 1.0).abs() < 0.1, "{deg}°: ‖C‖ = {}", c.distance());
    }
}

#[test]
fn a_corridor_gives_one_vector_per_wall() {
    let config = SonarConfig::default();
    let ring = SonarRing::new(config.clone(), 1).expect("a valid ring");
    let l = layout(&config);
    let world = World::new(vec![
        Obstacle::fixed(Shape::Segment {
            a: Point2::new(-10.0, 0.8),
            b: Point2::new(10.0, 0.8),
        }),
        Obstacle::fixed(Shape::Segment {
            a: Point2::new(-10.0, -0.8),
            b: Point2::new(10.0, -0.8),
        }),
    ]);
    let ranges = ring.scan_ideal(&world, &Isometry2::identity(), 0.0);
    let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), l.beam_half_angle_rad);
    assert_eq!(found.len(), 2, "{found:?}");
    let sum: Vector2<f64> = found.iter().map(|c| c.vector).sum();
    assert!(sum.norm() < 0.05, "opposite walls cancel: {sum}");
}
