//! A ring of Polaroid 6500 style ultrasonic range finders.
//!
//! The model is deliberately as bad as the real sensor, because the
//! avoidance code has to cope with the real one:
//!
//! - **Cone, not ray.** A transducer reports the *nearest* surface point inside
//!   its beam cone (±`beam_half_angle_deg` about its axis), not the point on
//!   its axis. Objects off the axis therefore read short and their bearing is
//!   only known to within the cone.
//! - **Specular surfaces.** Smooth walls and cylinders reflect like mirrors:
//!   a point only echoes back if the sound arrives within `critical_angle_deg`
//!   of its surface normal. A wall met at a glancing angle is invisible.
//! - **Blanking.** The transducer rings after it fires; an echo from nearer
//!   than `min_range_m` arrives during that time and is lost, so a target
//!   that close reads *max range* (no echo) — exactly the dangerous case.
//! - **Multipath.** With no valid direct echo, sound sometimes bounces off
//!   several surfaces and returns late, giving a reading longer than the true
//!   distance along the axis.
//! - **Noise and spurious readings.** Gaussian range noise whose standard
//!   deviation grows with range, and rare readings at a random range
//!   (crosstalk from other transducers, ambient ultrasound).
//!
//! Echoes are found analytically per shape (see [`SonarRing::scan_ideal`]).
//! Corner and edge diffraction is not modelled. A candidate echo point hidden
//! by another shape is dropped; the shape is then only seen if another of its
//! candidate points is the nearest visible one (each shape offers one).

use nalgebra::{Isometry2, Point2, Rotation2, Vector2};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::geometry::{EPS, Shape, cross, edges};
use crate::world::World;

/// Parameters of the ring. `Default` is the seed paper's robot: sixteen
/// Polaroid 6500 transducers every 22.5° on a 0.2 m radius rim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SonarConfig {
    /// Number of transducers, evenly spaced; transducer 0 looks forward.
    pub count: usize,
    /// Distance of the transducers from the robot centre (they sit on the rim).
    pub mount_radius_m: f64,
    /// Blanking distance: targets nearer than this give no echo (max range).
    pub min_range_m: f64,
    /// Longest measurable range; also the "no echo" reading.
    pub max_range_m: f64,
    /// Half the beam width (the 6500 has a roughly 30° cone).
    pub beam_half_angle_deg: f64,
    /// Incidence (from the surface normal) above which a surface gives no echo.
    pub critical_angle_deg: f64,
    /// Constant part of the range noise standard deviation, metres.
    pub noise_sd_m: f64,
    /// Part of the range noise standard deviation proportional to range.
    pub noise_rel: f64,
    /// Probability, when there is no valid echo, of a long multipath reading
    /// instead of max range.
    pub multipath_prob: f64,
    /// Probability that any reading is replaced by a uniform random range.
    pub spurious_prob: f64,
}

impl Default for SonarConfig {
    fn default() -> Self {
        SonarConfig {
            count: 16,
            mount_radius_m: 0.2,
            min_range_m: 0.15,
            max_range_m: 10.7,
            beam_half_angle_deg: 15.0,
            critical_angle_deg: 30.0,
            noise_sd_m: 0.01,
            noise_rel: 0.01,
            multipath_prob: 0.03,
            spurious_prob: 0.002,
        }
    }
}

/// A [`SonarConfig`] value that makes no physical sense.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct InvalidSonarConfig {
    /// The offending field name.
    pub field: &'static str,
    /// What is wrong with it.
    pub message: String,
}

impl SonarConfig {
    /// Check that every value is usable (finite, in range, consistent).
    pub fn validate(&self) -> Result<(), InvalidSonarConfig> {
        let bad = |field, message: &str| {
            Err(InvalidSonarConfig {
                field,
                message: message.to_owned(),
            })
        };
        let finite_nonneg = [
            ("mount_radius_m", self.mount_radius_m),
            ("min_range_m", self.min_range_m),
            ("noise_sd_m", self.noise_sd_m),
            ("noise_rel", self.noise_rel),
        ];
        if self.count == 0 || self.count > 256 {
            return bad("count", "must be between 1 and 256");
        }
        for (field, v) in finite_nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, "must be a finite number >= 0");
            }
        }
        if !(self.max_range_m.is_finite() && self.max_range_m > self.min_range_m) {
            return bad("max_range_m", "must be finite and greater than min_range_m");
        }
        for (field, v) in [
            ("beam_half_angle_deg", self.beam_half_angle_deg),
            ("critical_angle_deg", self.critical_angle_deg),
        ] {
            if !(v > 0.0 && v < 90.0) {
                return bad(field, "must be between 0 and 90 degrees (exclusive)");
            }
        }
        for (field, v) in [
            ("multipath_prob", self.multipath_prob),
            ("spurious_prob", self.spurious_prob),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, "must be a probability in [0, 1]");
            }
        }
        Ok(())
    }
}

/// The ring: configuration plus its own seeded noise source, so two rings
/// with the same seed read the same numbers.
#[derive(Debug, Clone)]
pub struct SonarRing {
    config: SonarConfig,
    rng: ChaCha8Rng,
    /// Scratch list of (lower bound of distance, obstacle index), reused
    /// between scans to avoid allocating.
    order: Vec<(f64, usize)>,
}

/// One transducer's geometry in the world frame at scan time.
struct Transducer {
    pos: Point2<f64>,
    axis: Vector2<f64>,
}

impl SonarRing {
    /// A ring with `config`, its noise seeded by `seed`; refused when the
    /// config is not one a ring can have ([`SonarConfig::validate`]).
    pub fn new(config: SonarConfig, seed: u64) -> Result<Self, InvalidSonarConfig> {
        config.validate()?;
        Ok(SonarRing {
            config,
            rng: ChaCha8Rng::seed_from_u64(seed),
            order: Vec::new(),
        })
    }

    /// The ring's parameters.
    pub fn config(&self) -> &SonarConfig {
        &self.config
    }

    /// Bearing of transducer k in the robot frame, radians: k·360/count
    /// degrees CCW from the heading (k = 0 forward, k = 4 left with 16).
    pub fn bearing(&self, k: usize) -> f64 {
        k as f64 * std::f64::consts::TAU / self.config.count.max(1) as f64
    }

    /// Position of transducer `k` on the rim in the robot frame.
    pub fn mount_point(&self, k: usize) -> Point2<f64> {
        let b = self.bearing(k);
        Point2::new(b.cos(), b.sin()) * self.config.mount_radius_m
    }

    fn transducer(&self, pose: &Isometry2<f64>, k: usize) -> Transducer {
        let b = self.bearing(k);
        Transducer {
            pos: pose * self.mount_point(k),
            axis: pose.rotation * Vector2::new(b.cos(), b.sin()),
        }
    }

    /// One scan of every transducer at time t. `ranges[k]` is measured from
    /// transducer k (on the rim), in metres, in [min_range, max_range];
    /// max_range means "no echo".
    pub fn scan(&mut self, world: &World, pose: &Isometry2<f64>, t: f64) -> Vec<f64> {
        let mut order = std::mem::take(&mut self.order);
        sort_by_bound(world, pose, t, &self.config, &mut order);
        let c = &self.config;
        let (min, max) = (c.min_range_m, c.max_range_m);
        let mut ranges = Vec::with_capacity(c.count);
        for k in 0..c.count {
            let tr = self.transducer(pose, k);
            let reading = match nearest_echo(world, &order, &tr, t, c) {
                Some(r) => {
                    let sd = c.noise_sd_m + c.noise_rel * r;
                    let n: f64 = StandardNormal.sample(&mut self.rng);
                    r + sd * n
                }
                None if self.rng.random::<f64>() < c.multipath_prob => {
                    match first_hit(world, &order, tr.pos, tr.axis, t, max) {
                        Some(d) => d * self.rng.random_range(1.5..3.0),
                        None => max,
                    }
                }
                None => max,
            };
            let reading = if self.rng.random::<f64>() < c.spurious_prob {
                self.rng.random_range(min..=max)
            } else {
                reading
            };
            ranges.push(reading.clamp(min, max));
        }
        self.order = order;
        ranges
    }

    /// Same physics with no noise, multipath or spurious readings (for tests
    /// and geometry checks).
    pub fn scan_ideal(&self, world: &World, pose: &Isometry2<f64>, t: f64) -> Vec<f64> {
        let mut order = Vec::new();
        sort_by_bound(world, pose, t, &self.config, &mut order);
        (0..self.config.count)
            .map(|k| {
                let tr = self.transducer(pose, k);
                nearest_echo(world, &order, &tr, t, &self.config).unwrap_or(self.config.max_range_m)
            })
            .collect()
    }
}

/// Fill `order` with (lower bound on the distance from any transducer,
/// obstacle index) for obstacles that could be within range, nearest first.
/// Every per-transducer search walks this list and stops as soon as the bound
/// exceeds the best answer so far, so far obstacles cost one bound each.
fn sort_by_bound(world: &World, pose: &Isometry2<f64>, t: f64, c: &SonarConfig, order: &mut Vec<(f64, usize)>) {
    order.clear();
    let centre = Point2::from(pose.translation.vector);
    for i in 0..world.obstacles().len() {
        let (bc, br) = world.bound_at(i, t);
        let lb = ((bc - centre).norm() - br - c.mount_radius_m).max(0.0);
        if lb <= c.max_range_m {
            order.push((lb, i));
        }
    }
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
}

/// Range of the nearest valid, visible echo beyond the blanking distance for
/// one transducer, or `None`. An echo inside the blanking distance returns
/// while the receiver is still deaf, so the transducer reports the first
/// echo after it, as a Polaroid 6500 does, or nothing.
fn nearest_echo(world: &World, order: &[(f64, usize)], tr: &Transducer, t: f64, c: &SonarConfig) -> Option<f64> {
    let half = c.beam_half_angle_deg.to_radians();
    let crit = c.critical_angle_deg.to_radians();
    // Candidates kept sorted with the nearest last. Obstacles are pulled in
    // bound order only while their bound is below the nearest candidate, so a
    // candidate popped from the list is nearer than anything not yet examined.
    let mut candidates: Vec<(f64, Point2<f64>)> = Vec::new();
    let mut next = 0;
    loop {
        let mut added = false;
        while let Some(&(lb, i)) = order.get(next) {
            if candidates.last().is_some_and(|&(r, _)| lb > r) {
                break;
            }
            next += 1;
            let ob = &world.obstacles()[i];
            let offset = ob.displacement_at(t);
            // Work in the obstacle's t = 0 frame to avoid copying the shape.
            let s = tr.pos - offset;
            if let Some((r, p)) = shape_echo(&ob.shape, s, tr.axis, half, crit)
                && r <= c.max_range_m
            {
                candidates.push((r, p + offset));
                added = true;
            }
            if added {
                candidates.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
                added = false;
            }
        }
        let (r, p) = candidates.pop()?;
        if r >= c.min_range_m && visible(world, order, tr.pos, p, r, t) {
            return Some(r);
        }
    }
}

/// Whether nothing blocks the straight path from `s` to `p` (at distance `r`).
fn visible(world: &World, order: &[(f64, usize)], s: Point2<f64>, p: Point2<f64>, r: f64, t: f64) -> bool {
    if r < EPS {
        return true;
    }
    let dir = (p - s) / r;
    // Stop just short of p so the echoing surface does not hide itself.
    let reach = r - 1e-9 - 1e-9 * r;
    first_hit(world, order, s, dir, t, reach).is_none()
}

/// First surface crossing along a ray, up to `max_t`.
fn first_hit(
    world: &World,
    order: &[(f64, usize)],
    s: Point2<f64>,
    dir: Vector2<f64>,
    t: f64,
    max_t: f64,
) -> Option<f64> {
    let mut best: Option<f64> = None;
    for &(lb, i) in order {
        if lb > best.unwrap_or(max_t) {
            break;
        }
        let ob = &world.obstacles()[i];
        let local = s - ob.displacement_at(t);
        if let Some(h) = ob.shape.ray_hit(local, dir, best.unwrap_or(max_t)) {
            best = Some(h);
        }
    }
    best
}

/// Nearest point of `shape` that echoes back to a transducer at `s` with
/// unit axis `axis`: inside the cone and under the critical incidence.
/// Returns (range, point). Visibility is checked by the caller.
pub fn shape_echo(
    shape: &Shape,
    s: Point2<f64>,
    axis: Vector2<f64>,
    half: f64,
    crit: f64,
) -> Option<(f64, Point2<f64>)> {
    match shape {
        Shape::Circle { center, radius } => circle_echo(*center, *radius, s, axis, half, crit),
        Shape::Segment { a, b } => segment_echo(*a, *b, s, axis, half, crit),
        Shape::Polygon { points } => edges(points)
            .filter_map(|(a, b)| segment_echo(a, b, s, axis, half, crit))
            .min_by(|x, y| x.0.total_cmp(&y.0)),
    }
}

/// Circle: the point nearest `s` has zero incidence; if it lies in the cone
/// it is the echo. Otherwise incidence grows away from it, so the best point
/// is where the nearer cone edge first meets the circle.
fn circle_echo(
    c: Point2<f64>,
    r: f64,
    s: Point2<f64>,
    axis: Vector2<f64>,
    half: f64,
    crit: f64,
) -> Option<(f64, Point2<f64>)> {
    let d = c - s;
    let dist = d.norm();
    if dist <= r {
        // Transducer inside the obstacle: nothing sensible to report.
        return None;
    }
    let phi = cross(axis, d).atan2(axis.dot(&d));
    if phi.abs() <= half {
        let range = dist - r;
        return Some((range, s + d * (range / dist)));
    }
    let edge = Rotation2::new(half.copysign(phi)) * axis;
    let along = d.dot(&edge);
    let disc = r * r - (dist * dist - along * along);
    if along <= 0.0 || disc < 0.0 {
        return None;
    }
    let range = along - disc.sqrt();
    let p = s + edge * range;
    let normal = (p - c) / r;
    let cos_inc = (-edge).dot(&normal).clamp(-1.0, 1.0);
    (cos_inc.acos() < crit).then_some((range, p))
}

/// Segment: parametrise its line as f + o·t̂ with f the foot of the
/// perpendicular from `s` (distance h). Incidence is atan(|o|/h) and the
/// direction to the point is atan(o/h) from the normal, so the segment
/// extent, the critical angle and the cone are each an interval of o; the
/// echo is the offset of their intersection closest to 0.
fn segment_echo(
    a: Point2<f64>,
    b: Point2<f64>,
    s: Point2<f64>,
    axis: Vector2<f64>,
    half: f64,
    crit: f64,
) -> Option<(f64, Point2<f64>)> {
    let ab = b - a;
    let len = ab.norm();
    if len < EPS {
        return None;
    }
    let tan = ab / len;
    let oa = -(s - a).dot(&tan);
    let foot = a + tan * (-oa);
    let to_line = foot - s;
    let h = to_line.norm();
    if h < 1e-9 {
        // On the wall's line: it is seen edge-on.
        return None;
    }
    let normal = to_line / h;
    // Axis angle in the (normal, tangent) frame.
    let alpha = axis.dot(&tan).atan2(axis.dot(&normal));
    let limit = std::f64::consts::FRAC_PI_2 - 1e-9;
    let (cone_lo, cone_hi) = (alpha - half, alpha + half);
    if cone_lo >= limit || cone_hi <= -limit {
        return None;
    }
    let lo = [oa, -h * crit.tan(), h * cone_lo.max(-limit).tan()]
        .into_iter()
        .fold(f64::NEG_INFINITY, f64::max);
    let hi = [oa + len, h * crit.tan(), h * cone_hi.min(limit).tan()]
        .into_iter()
        .fold(f64::INFINITY, f64::min);
    if lo > hi {
        return None;
    }
    let o = 0.0f64.clamp(lo, hi);
    Some(((h * h + o * o).sqrt(), foot + tan * o))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HALF: f64 = 15.0 * std::f64::consts::PI / 180.0;
    const CRIT: f64 = 30.0 * std::f64::consts::PI / 180.0;

    #[test]
    fn wall_straight_ahead_reads_perpendicular_distance() {
        let (r, p) = segment_echo(
            Point2::new(2.0, -5.0),
            Point2::new(2.0, 5.0),
            Point2::origin(),
            Vector2::x(),
            HALF,
            CRIT,
        )
        .unwrap();
        assert!((r - 2.0).abs() < 1e-12);
        assert!((p - Point2::new(2.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn wall_normal_off_axis_reads_along_cone_edge() {
        // Normal 20° off the axis: the perpendicular is outside the 15° cone,
        // the nearest in-cone point is on the cone edge at 5° from the
        // normal, incidence 5°: range h / cos(5°).
        let axis = Rotation2::new(20f64.to_radians()) * Vector2::x();
        let (r, _) = segment_echo(
            Point2::new(2.0, -5.0),
            Point2::new(2.0, 5.0),
            Point2::origin(),
            axis,
            HALF,
            CRIT,
        )
        .unwrap();
        assert!((r - 2.0 / 5f64.to_radians().cos()).abs() < 1e-12);
    }

    #[test]
    fn circle_edge_of_cone() {
        // Circle centred 25° off axis at distance 3, radius 1.5: the cone
        // edge at 15° is 10° from the centre direction, passes 3·sin 10° =
        // 0.52 m from the centre and meets the surface at asin(0.52/1.5) =
        // 20° incidence, at 3·cos 10° − sqrt(1.5² − 0.52²) = 1.547 m.
        let c = Point2::new(3.0 * 25f64.to_radians().cos(), 3.0 * 25f64.to_radians().sin());
        let (r, p) = circle_echo(c, 1.5, Point2::origin(), Vector2::x(), HALF, CRIT).unwrap();
        let edge_angle = p.y.atan2(p.x);
        assert!((edge_angle - HALF).abs() < 1e-9);
        let perp = 3.0 * 10f64.to_radians().sin();
        let expect = 3.0 * 10f64.to_radians().cos() - (1.5f64.powi(2) - perp * perp).sqrt();
        assert!((r - expect).abs() < 1e-12, "{r}");
        // Radius 1: the edge ray meets it at asin(0.52) = 31° > 30°: no echo.
        assert!(circle_echo(c, 1.0, Point2::origin(), Vector2::x(), HALF, CRIT).is_none());
        // Radius 0.3: the edge ray misses.
        assert!(circle_echo(c, 0.3, Point2::origin(), Vector2::x(), HALF, CRIT).is_none());
    }
}
