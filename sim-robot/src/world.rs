//! The simulated world: obstacles whose positions are pure functions of time,
//! so any instant can be queried in any order (sonar, plots, metrics).

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

use crate::geometry::Shape;

/// How an obstacle moves. Its shape's reference point (see
/// [`Shape::reference_point`]) follows the motion; the rest of the shape
/// translates with it (no rotation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Motion {
    /// Never moves.
    Static,
    /// Drifts at a constant velocity from its placement at t = 0.
    Constant {
        /// World-frame velocity, m/s.
        velocity: Vector2<f64>,
    },
    /// Walks a polyline at constant speed, starting at `waypoints[0]` at t = 0
    /// (the shape is displaced by `position(t) − waypoints[0]`).
    Path {
        /// Polyline vertices, world frame.
        waypoints: Vec<Point2<f64>>,
        /// Speed along the polyline, m/s; zero or less means standing still.
        speed_mps: f64,
        /// Close the loop (last back to first) and repeat forever; otherwise
        /// stop at the last waypoint.
        looped: bool,
    },
}

impl Motion {
    /// Displacement of the reference point at time `t` relative to t = 0.
    pub fn displacement_at(&self, t: f64) -> Vector2<f64> {
        match self {
            Motion::Static => Vector2::zeros(),
            Motion::Constant { velocity } => velocity * t,
            Motion::Path {
                waypoints,
                speed_mps,
                looped,
            } => match path_state(waypoints, *speed_mps, *looped, t) {
                Some((pos, _)) => pos - waypoints[0],
                None => Vector2::zeros(),
            },
        }
    }

    /// World-frame velocity at time `t` (zero once a non-looped path ends).
    pub fn velocity_at(&self, t: f64) -> Vector2<f64> {
        match self {
            Motion::Static => Vector2::zeros(),
            Motion::Constant { velocity } => *velocity,
            Motion::Path {
                waypoints,
                speed_mps,
                looped,
            } => path_state(waypoints, *speed_mps, *looped, t)
                .map(|(_, v)| v)
                .unwrap_or_else(Vector2::zeros),
        }
    }
}

/// Position and velocity along a path at `t`; `None` when the path cannot move
/// (no waypoints, zero length or non-positive speed). Times before 0 are
/// treated as 0.
fn path_state(waypoints: &[Point2<f64>], speed: f64, looped: bool, t: f64) -> Option<(Point2<f64>, Vector2<f64>)> {
    let first = *waypoints.first()?;
    let n = waypoints.len();
    let legs = if looped { n } else { n - 1 };
    let leg = |i: usize| (waypoints[i], waypoints[(i + 1) % n]);
    let total: f64 = (0..legs).map(|i| (leg(i).1 - leg(i).0).norm()).sum();
    if !(speed > 0.0 && total > 0.0 && total.is_finite()) {
        return Some((first, Vector2::zeros()));
    }
    let s = speed * t.max(0.0);
    let mut s = if looped {
        s.rem_euclid(total)
    } else if s >= total {
        return Some((waypoints[n - 1], Vector2::zeros()));
    } else {
        s
    };
    for i in 0..legs {
        let (a, b) = leg(i);
        let len = (b - a).norm();
        if len <= 0.0 {
            continue;
        }
        if s <= len || i + 1 == legs {
            let dir = (b - a) / len;
            return Some((a + dir * s.min(len), dir * speed));
        }
        s -= len;
    }
    Some((first, Vector2::zeros()))
}

/// One obstacle: a shape placed at t = 0 and how it moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Outline at t = 0.
    pub shape: Shape,
    /// Motion of the reference point.
    pub motion: Motion,
}

impl Obstacle {
    /// A static obstacle.
    pub fn fixed(shape: Shape) -> Self {
        Obstacle {
            shape,
            motion: Motion::Static,
        }
    }

    /// Displacement from the t = 0 placement.
    pub fn displacement_at(&self, t: f64) -> Vector2<f64> {
        self.motion.displacement_at(t)
    }

    /// World-frame velocity at `t`.
    pub fn velocity_at(&self, t: f64) -> Vector2<f64> {
        self.motion.velocity_at(t)
    }

    /// The shape placed at time `t`.
    pub fn shape_at(&self, t: f64) -> Shape {
        match self.motion {
            Motion::Static => self.shape.clone(),
            _ => self.shape.translated(self.displacement_at(t)),
        }
    }

    /// Whether the obstacle ever moves.
    pub fn is_static(&self) -> bool {
        matches!(self.motion, Motion::Static)
    }
}

/// Contacts of a disc with the world, counted as the simulated bases count
/// them: the robot touches when its clearance is below 0, and each move
/// from free to touching is one contact (a bumper pressed, not held).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Contacts {
    /// Onsets so far.
    pub count: u32,
    /// Touching now.
    pub touching: bool,
}

impl Contacts {
    /// The robot's disc (`centre`, `radius_m`) in `world` at `now_s`:
    /// whether it touches, counting an onset.
    pub fn sense(&mut self, world: &World, centre: Point2<f64>, radius_m: f64, now_s: f64) -> bool {
        let touching = world.clearance(centre, radius_m, now_s) < 0.0;
        if touching && !self.touching {
            self.count += 1;
        }
        self.touching = touching;
        touching
    }
}

/// The obstacles, with their bounding circles precomputed (in the t = 0
/// placement) so queries can skip far obstacles cheaply.
#[derive(Debug, Clone, Default)]
pub struct World {
    obstacles: Vec<Obstacle>,
    bounds: Vec<(Point2<f64>, f64)>,
}

impl World {
    /// A world of these obstacles (used as given; the scenario loader is where
    /// values are validated).
    pub fn new(obstacles: Vec<Obstacle>) -> Self {
        let bounds = obstacles.iter().map(|o| o.shape.bounding_circle()).collect();
        World { obstacles, bounds }
    }

    /// The obstacles in their t = 0 placement.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Bounding circle (centre, radius) of obstacle `i` at time `t`.
    ///
    /// # Panics
    /// If `i >= self.obstacles().len()` (an index from this world is assumed).
    pub fn bound_at(&self, i: usize, t: f64) -> (Point2<f64>, f64) {
        let (c, r) = self.bounds[i];
        (c + self.obstacles[i].displacement_at(t), r)
    }

    /// Signed clearance between a disc and the nearest obstacle surface at time
    /// t (negative when penetrating). `f64::INFINITY` when no obstacles.
    pub fn clearance(&self, center: Point2<f64>, radius: f64, t: f64) -> f64 {
        self.obstacles
            .iter()
            .map(|o| {
                // Query in the obstacle's t = 0 frame: no shape is copied.
                let local = center - o.displacement_at(t);
                o.shape.signed_distance(local)
            })
            .fold(f64::INFINITY, f64::min)
            - radius
    }

    /// Shapes placed at time t (moving obstacles moved), e.g. for plotting.
    pub fn shapes_at(&self, t: f64) -> Vec<Shape> {
        self.obstacles.iter().map(|o| o.shape_at(t)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64) -> Point2<f64> {
        Point2::new(x, y)
    }

    #[test]
    fn clearance_of_disc() {
        let w = World::new(vec![
            Obstacle::fixed(Shape::Circle {
                center: p(2.0, 0.0),
                radius: 0.5,
            }),
            Obstacle::fixed(Shape::Segment {
                a: p(-1.0, -5.0),
                b: p(-1.0, 5.0),
            }),
        ]);
        assert!((w.clearance(p(0.0, 0.0), 0.2, 0.0) - 0.8).abs() < 1e-12);
        assert!((w.clearance(p(1.4, 0.0), 0.2, 0.0) + 0.1).abs() < 1e-12);
        assert_eq!(World::new(vec![]).clearance(p(0.0, 0.0), 0.2, 0.0), f64::INFINITY);
    }

    #[test]
    fn constant_velocity_moves_shape() {
        let o = Obstacle {
            shape: Shape::Circle {
                center: p(0.0, 0.0),
                radius: 0.3,
            },
            motion: Motion::Constant {
                velocity: Vector2::new(0.5, -0.1),
            },
        };
        assert_eq!(o.shape_at(2.0).reference_point(), p(1.0, -0.2));
        assert_eq!(o.velocity_at(7.0), Vector2::new(0.5, -0.1));
    }
}
