//! Obstacle shapes and the distance and ray queries the world and the sonar
//! need. All shapes are two-sided: a wall reflects from either face.

use nalgebra::{Point2, Vector2};
use serde::{Deserialize, Serialize};

/// Lengths below this are treated as zero (degenerate segments, rays grazing).
pub const EPS: f64 = 1e-12;

/// An obstacle outline in world coordinates (metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Shape {
    /// A cylinder seen from above: a person, a pillar, a bin.
    Circle {
        /// Centre.
        center: Point2<f64>,
        /// Radius, positive.
        radius: f64,
    },
    /// A thin wall from `a` to `b`.
    Segment {
        /// First end.
        a: Point2<f64>,
        /// Second end.
        b: Point2<f64>,
    },
    /// A closed polygon (the last point joins the first); solid inside.
    Polygon {
        /// Vertices in order (either orientation), at least three.
        points: Vec<Point2<f64>>,
    },
}

impl Shape {
    /// The point that follows an obstacle's motion: the circle centre, the
    /// segment's `a`, the polygon's first vertex.
    pub fn reference_point(&self) -> Point2<f64> {
        match self {
            Shape::Circle { center, .. } => *center,
            Shape::Segment { a, .. } => *a,
            Shape::Polygon { points } => points.first().copied().unwrap_or_else(Point2::origin),
        }
    }

    /// The same shape moved by `offset`.
    pub fn translated(&self, offset: Vector2<f64>) -> Shape {
        match self {
            Shape::Circle { center, radius } => Shape::Circle {
                center: center + offset,
                radius: *radius,
            },
            Shape::Segment { a, b } => Shape::Segment {
                a: a + offset,
                b: b + offset,
            },
            Shape::Polygon { points } => Shape::Polygon {
                points: points.iter().map(|p| p + offset).collect(),
            },
        }
    }

    /// A circle containing the whole shape: a cheap lower bound on distances.
    pub fn bounding_circle(&self) -> (Point2<f64>, f64) {
        match self {
            Shape::Circle { center, radius } => (*center, *radius),
            Shape::Segment { a, b } => (nalgebra::center(a, b), (b - a).norm() / 2.0),
            Shape::Polygon { points } => {
                if points.is_empty() {
                    return (Point2::origin(), 0.0);
                }
                let sum = points.iter().fold(Vector2::zeros(), |s, p| s + p.coords);
                let c = Point2::from(sum / points.len() as f64);
                let r = points.iter().map(|p| (p - c).norm()).fold(0.0, f64::max);
                (c, r)
            }
        }
    }

    /// Signed distance from `p` to the shape's surface: positive outside,
    /// negative inside a circle or polygon. Segments have no inside, so the
    /// distance to a wall is never negative.
    pub fn signed_distance(&self, p: Point2<f64>) -> f64 {
        match self {
            Shape::Circle { center, radius } => (p - center).norm() - radius,
            Shape::Segment { a, b } => (p - closest_on_segment(p, *a, *b)).norm(),
            Shape::Polygon { points } => {
                let d = edges(points)
                    .map(|(a, b)| (p - closest_on_segment(p, a, b)).norm())
                    .fold(f64::INFINITY, f64::min);
                if polygon_contains(points, p) { -d } else { d }
            }
        }
    }

    /// The surface point nearest to `p`.
    pub fn closest_point(&self, p: Point2<f64>) -> Point2<f64> {
        match self {
            Shape::Circle { center, radius } => {
                let d = p - center;
                let n = d.norm();
                if n < EPS {
                    center + Vector2::new(*radius, 0.0)
                } else {
                    center + d * (radius / n)
                }
            }
            Shape::Segment { a, b } => closest_on_segment(p, *a, *b),
            Shape::Polygon { points } => edges(points)
                .map(|(a, b)| closest_on_segment(p, a, b))
                .min_by(|x, y| (p - x).norm_squared().total_cmp(&(p - y).norm_squared()))
                .unwrap_or(p),
        }
    }

    /// Whether a disc of `radius` at `center` touches or overlaps the shape.
    pub fn collides_with_disc(&self, center: Point2<f64>, radius: f64) -> bool {
        self.signed_distance(center) <= radius
    }

    /// Distance along the ray `origin + t·dir` (with `dir` a unit vector) to
    /// the first surface crossing with `0 ≤ t ≤ max_t`, if any. A ray that
    /// starts inside a circle reports where it leaves it.
    pub fn ray_hit(&self, origin: Point2<f64>, dir: Vector2<f64>, max_t: f64) -> Option<f64> {
        let t = match self {
            Shape::Circle { center, radius } => ray_circle(origin, dir, *center, *radius),
            Shape::Segment { a, b } => ray_segment(origin, dir, *a, *b),
            Shape::Polygon { points } => edges(points)
                .filter_map(|(a, b)| ray_segment(origin, dir, a, b))
                .min_by(f64::total_cmp),
        }?;
        (t <= max_t).then_some(t)
    }
}

/// The edges of a closed polygon, last vertex back to the first.
pub fn edges(points: &[Point2<f64>]) -> impl Iterator<Item = (Point2<f64>, Point2<f64>)> + '_ {
    let n = points.len();
    (0..n).map(move |i| (points[i], points[(i + 1) % n]))
}

/// The point of segment `a`–`b` nearest to `p`.
pub fn closest_on_segment(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> Point2<f64> {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 < EPS {
        return a;
    }
    let t = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    a + ab * t
}

/// Even-odd point-in-polygon test.
pub fn polygon_contains(points: &[Point2<f64>], p: Point2<f64>) -> bool {
    let mut inside = false;
    for (a, b) in edges(points) {
        if (a.y > p.y) != (b.y > p.y) {
            let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
            if p.x < x {
                inside = !inside;
            }
        }
    }
    inside
}

/// 2D cross product (z of the 3D one).
pub fn cross(u: Vector2<f64>, v: Vector2<f64>) -> f64 {
    u.x * v.y - u.y * v.x
}

fn ray_circle(o: Point2<f64>, dir: Vector2<f64>, c: Point2<f64>, r: f64) -> Option<f64> {
    let oc = c - o;
    let along = oc.dot(&dir);
    let perp2 = oc.norm_squared() - along * along;
    let disc = r * r - perp2;
    if disc < 0.0 {
        return None;
    }
    let half = disc.sqrt();
    let (t0, t1) = (along - half, along + half);
    if t0 >= 0.0 {
        Some(t0)
    } else if t1 >= 0.0 {
        Some(t1)
    } else {
        None
    }
}

fn ray_segment(o: Point2<f64>, dir: Vector2<f64>, a: Point2<f64>, b: Point2<f64>) -> Option<f64> {
    let ab = b - a;
    let denom = cross(dir, ab);
    if denom.abs() < EPS {
        // Parallel: a wall seen exactly edge-on is not hit.
        return None;
    }
    let ao = a - o;
    let t = cross(ao, ab) / denom;
    let u = cross(ao, dir) / denom;
    (t >= 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64) -> Point2<f64> {
        Point2::new(x, y)
    }

    #[test]
    fn circle_distance_and_ray() {
        let c = Shape::Circle {
            center: p(3.0, 4.0),
            radius: 1.0,
        };
        assert!((c.signed_distance(p(0.0, 0.0)) - 4.0).abs() < 1e-12);
        assert!((c.signed_distance(p(3.0, 4.5)) + 0.5).abs() < 1e-12);
        let dir = Vector2::new(0.6, 0.8);
        assert!((c.ray_hit(p(0.0, 0.0), dir, 10.0).unwrap() - 4.0).abs() < 1e-12);
        assert!(c.ray_hit(p(0.0, 0.0), dir, 3.9).is_none());
        assert!(c.ray_hit(p(0.0, 0.0), Vector2::new(1.0, 0.0), 10.0).is_none());
        // From inside: leaves at the far side.
        let t = c.ray_hit(p(3.0, 4.0), Vector2::new(1.0, 0.0), 10.0).unwrap();
        assert!((t - 1.0).abs() < 1e-12);
        assert!(c.collides_with_disc(p(0.0, 0.0), 4.0));
        assert!(!c.collides_with_disc(p(0.0, 0.0), 3.99));
    }

    #[test]
    fn segment_distance_and_ray() {
        let s = Shape::Segment {
            a: p(1.0, -1.0),
            b: p(1.0, 1.0),
        };
        assert!((s.signed_distance(p(0.0, 0.0)) - 1.0).abs() < 1e-12);
        // Beyond the end: distance to the end point, sqrt(1 + 4).
        assert!((s.signed_distance(p(0.0, 3.0)) - 5f64.sqrt()).abs() < 1e-12);
        let d = Vector2::new(1.0, 1.0).normalize();
        let t = s.ray_hit(p(0.0, 0.0), d, 10.0).unwrap();
        assert!((t - 2f64.sqrt()).abs() < 1e-12);
        assert!(s.ray_hit(p(0.0, 0.0), Vector2::new(-1.0, 0.0), 10.0).is_none());
        assert!(s.ray_hit(p(0.0, 0.0), Vector2::new(0.0, 1.0), 10.0).is_none());
        assert_eq!(s.closest_point(p(3.0, 0.5)), p(1.0, 0.5));
    }

    #[test]
    fn polygon_distance_inside_outside() {
        let sq = Shape::Polygon {
            points: vec![p(0.0, 0.0), p(2.0, 0.0), p(2.0, 2.0), p(0.0, 2.0)],
        };
        assert!((sq.signed_distance(p(1.0, 1.0)) + 1.0).abs() < 1e-12);
        assert!((sq.signed_distance(p(1.0, 0.5)) + 0.5).abs() < 1e-12);
        assert!((sq.signed_distance(p(3.0, 1.0)) - 1.0).abs() < 1e-12);
        assert!((sq.signed_distance(p(5.0, 6.0)) - 5.0).abs() < 1e-12);
        let t = sq.ray_hit(p(-1.0, 1.0), Vector2::new(1.0, 0.0), 10.0).unwrap();
        assert!((t - 1.0).abs() < 1e-12);
        assert!(sq.collides_with_disc(p(2.5, 1.0), 0.5));
        assert!(!sq.collides_with_disc(p(2.5, 1.0), 0.49));
    }

    #[test]
    fn translation_moves_reference_point() {
        let s = Shape::Polygon {
            points: vec![p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0)],
        };
        let m = s.translated(Vector2::new(2.0, 3.0));
        assert_eq!(m.reference_point(), p(2.0, 3.0));
        let (c, r) = m.bounding_circle();
        assert!((c - p(2.0 + 1.0 / 3.0, 3.0 + 1.0 / 3.0)).norm() < 1e-12);
        assert!(r > 0.7 && r < 0.75);
    }
}
