//! A scripted operator: stands in for a human (and the GPP) in simulations by
//! pushing the stick towards each waypoint in turn.

use nalgebra::{Isometry2, Point2, Vector2};

use crate::geometry::closest_on_segment;
use crate::scenario::OperatorSpec;

/// Waypoints closer than this count as reached even with a tighter goal
/// tolerance: the avoidance may keep the robot from touching them exactly.
const MIN_ADVANCE_RADIUS_M: f64 = 0.3;

/// Time constant of the slow-down near the goal: speed ≤ distance / this.
const ARRIVAL_TIME_S: f64 = 1.0;

/// Follows a list of waypoints at a set speed.
#[derive(Debug, Clone)]
pub struct ScriptedOperator {
    route: Vec<Point2<f64>>,
    next: usize,
    speed_mps: f64,
    goal_tolerance_m: f64,
    reached: bool,
}

impl ScriptedOperator {
    /// An operator that will drive from `start` through `spec.waypoints`.
    pub fn new(spec: &OperatorSpec, start: Point2<f64>) -> Self {
        let mut route = Vec::with_capacity(spec.waypoints.len() + 1);
        route.push(start);
        route.extend_from_slice(&spec.waypoints);
        ScriptedOperator {
            reached: route.len() == 1,
            route,
            next: 1,
            speed_mps: spec.speed_mps.max(0.0),
            goal_tolerance_m: spec.goal_tolerance_m.max(0.0),
        }
    }

    /// Desired velocity in the robot frame (x along the heading) — what the
    /// operator asks for through the stick — given the robot's true pose.
    /// Aims at the current waypoint at `speed_mps`, moves on to the next one
    /// within max(goal tolerance, 0.3 m) or once it has been passed, tapers
    /// the speed near the goal so the robot arrives rather than overshoots,
    /// and asks for nothing once the goal is reached.
    pub fn step(&mut self, pose: &Isometry2<f64>) -> Vector2<f64> {
        if self.reached {
            return Vector2::zeros();
        }
        let p = Point2::from(pose.translation.vector);
        let last = self.route.len() - 1;
        if (p - self.route[last]).norm() <= self.goal_tolerance_m {
            self.reached = true;
            return Vector2::zeros();
        }
        let advance = self.goal_tolerance_m.max(MIN_ADVANCE_RADIUS_M);
        while self.next < last {
            let (prev, target) = (self.route[self.next - 1], self.route[self.next]);
            let leg = target - prev;
            let passed = leg.norm_squared() > 0.0 && (p - prev).dot(&leg) >= leg.norm_squared();
            if (p - target).norm() <= advance || passed {
                self.next += 1;
            } else {
                break;
            }
        }
        let to = self.route[self.next] - p;
        let dist = to.norm();
        if dist <= f64::EPSILON {
            return Vector2::zeros();
        }
        let speed = if self.next == last {
            self.speed_mps.min(dist / ARRIVAL_TIME_S)
        } else {
            self.speed_mps
        };
        pose.rotation.inverse() * (to / dist * speed)
    }

    /// True once within goal tolerance of the last waypoint.
    pub fn reached_goal(&self) -> bool {
        self.reached
    }

    /// The last waypoint.
    pub fn goal(&self) -> Point2<f64> {
        self.route[self.route.len() - 1]
    }

    /// The route polyline: start followed by the waypoints.
    pub fn route(&self) -> &[Point2<f64>] {
        &self.route
    }
}

/// Distance from a point to a polyline (the tracking error metric);
/// infinity for an empty polyline.
pub fn distance_to_polyline(p: Point2<f64>, polyline: &[Point2<f64>]) -> f64 {
    match polyline {
        [] => f64::INFINITY,
        [only] => (p - only).norm(),
        _ => polyline
            .windows(2)
            .map(|w| (p - closest_on_segment(p, w[0], w[1])).norm())
            .fold(f64::INFINITY, f64::min),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(waypoints: Vec<Point2<f64>>) -> OperatorSpec {
        OperatorSpec {
            waypoints,
            speed_mps: 0.15,
            goal_tolerance_m: 0.2,
        }
    }

    #[test]
    fn points_at_waypoint_in_robot_frame() {
        let mut op = ScriptedOperator::new(&spec(vec![Point2::new(0.0, 5.0)]), Point2::origin());
        // Facing +y: the waypoint is straight ahead.
        let pose = Isometry2::new(Vector2::zeros(), std::f64::consts::FRAC_PI_2);
        let v = op.step(&pose);
        assert!((v - Vector2::new(0.15, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn advances_tapers_and_stops() {
        let wps = vec![Point2::new(2.0, 0.0), Point2::new(2.0, 2.0)];
        let mut op = ScriptedOperator::new(&spec(wps), Point2::origin());
        // Past the first waypoint: now heading for the second.
        let v = op.step(&Isometry2::new(Vector2::new(2.1, 0.0), 0.0));
        assert!(v.y > 0.0 && v.x.abs() < 0.01);
        // 0.1 m from the goal, inside the tolerance: stop.
        let v = op.step(&Isometry2::new(Vector2::new(2.0, 1.9), 0.0));
        assert_eq!(v, Vector2::zeros());
        assert!(op.reached_goal());
        let v = op.step(&Isometry2::new(Vector2::new(0.0, 0.0), 0.0));
        assert_eq!(v, Vector2::zeros());
    }

    #[test]
    fn taper_near_goal() {
        let mut op = ScriptedOperator::new(&spec(vec![Point2::new(1.0, 0.0)]), Point2::origin());
        // 0.1 m away, inside the 0.2 m tolerance: reached.
        let v = op.step(&Isometry2::new(Vector2::new(0.9, 0.0), 0.0));
        assert_eq!(v, Vector2::zeros());
        let mut op = ScriptedOperator::new(&spec(vec![Point2::new(1.0, 0.0)]), Point2::origin());
        // 0.25 m away: full speed still (0.25 m / 1 s > 0.15 m/s).
        let v = op.step(&Isometry2::new(Vector2::new(0.75, 0.0), 0.0));
        assert!((v.x - 0.15).abs() < 1e-12);
        let mut op = ScriptedOperator::new(
            &OperatorSpec {
                goal_tolerance_m: 0.05,
                ..spec(vec![Point2::new(1.0, 0.0)])
            },
            Point2::origin(),
        );
        // Tight tolerance, 0.1 m away: tapered to 0.1 m/s.
        let v = op.step(&Isometry2::new(Vector2::new(0.9, 0.0), 0.0));
        assert!((v.x - 0.1).abs() < 1e-12);
    }

    #[test]
    fn polyline_distance() {
        let line = [Point2::new(0.0, 0.0), Point2::new(4.0, 0.0), Point2::new(4.0, 4.0)];
        assert!((distance_to_polyline(Point2::new(2.0, 1.0), &line) - 1.0).abs() < 1e-12);
        assert!((distance_to_polyline(Point2::new(5.0, 2.0), &line) - 1.0).abs() < 1e-12);
        assert!((distance_to_polyline(Point2::new(-3.0, -4.0), &line) - 5.0).abs() < 1e-12);
        assert_eq!(distance_to_polyline(Point2::origin(), &[]), f64::INFINITY);
    }
}
