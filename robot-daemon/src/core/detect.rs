//! Collision-vector detection from raw sonar ranges (seed §3.2.1, eq 16–18).
//!
//! 1. Segment the ring into runs of adjacent transducers whose echoes are
//!    continuous (their ranges differ by less than [`Continuity`] allows).
//! 2. Within a run, each local minimum of range is an obstacle, taken
//!    nearest first, with at most its two neighbours: the seed's argument
//!    that a surface more than one transducer (22.5°) from the nearest
//!    return is seen at over 30° incidence. So one obstacle uses at most
//!    three sensors, and a run along a room's walls gives one obstacle per
//!    wall rather than one for the whole room.
//! 3. Case I (one sensor): C = −L_min. Case II (two): C is the normal from
//!    the line P_min P_other to the robot centre. Case III (three): the same
//!    with the line through the two neighbours P_L P_R.
//!
//! C points from the obstacle to the robot centre; its length is the
//! distance. Obstacles are then associated between DAP cycles by bearing so
//! that the damper of eq 19 sees the rate of change of the same obstacle's
//! distance.

use nalgebra::{Point2, Vector2};

use super::gains::Gains;
use super::sonar::Echo;

/// Which of the seed's cases produced a collision vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Seen by one transducer: a small cylinder, e.g. a person (eq 16).
    I,
    /// Seen by two adjacent transducers (eq 17–18).
    II,
    /// Seen by three adjacent transducers (eq 17–18 on the outer two).
    III,
}

/// One obstacle's collision vector.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionVector {
    /// C: from the obstacle's nearest point to the robot centre, robot frame.
    pub vector: Vector2<f64>,
    /// How it was found.
    pub case: Case,
    /// The transducer with the shortest return (L_min).
    pub nearest_sensor: usize,
    /// Every transducer used, L_min first.
    pub sensors: Vec<usize>,
}

impl CollisionVector {
    /// ‖C‖, the distance from the robot centre to the obstacle.
    pub fn distance(&self) -> f64 {
        self.vector.norm()
    }

    /// Ĉ, the unit vector from the obstacle towards the robot.
    pub fn unit(&self) -> Vector2<f64> {
        self.vector / self.distance().max(1e-9)
    }
}

/// When two adjacent echoes belong to the same surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Continuity {
    /// Largest range difference accepted at any distance (m).
    pub absolute_m: f64,
    /// Largest range difference accepted as a fraction of the shorter range.
    /// A plane seen by neighbours 22.5° apart within the 30° critical angle
    /// gives ranges that differ by up to about 15%.
    pub relative: f64,
}

impl Default for Continuity {
    fn default() -> Self {
        Continuity {
            absolute_m: 0.3,
            relative: 0.25,
        }
    }
}

impl Continuity {
    /// Whether two distances (m) can be the same surface.
    pub fn joins_distances(&self, da: f64, db: f64) -> bool {
        (da - db).abs() <= self.absolute_m.max(self.relative * da.min(db))
    }

    fn joins(&self, a: &Echo, b: &Echo) -> bool {
        self.joins_distances(a.distance(), b.distance())
    }
}

/// Every obstacle's collision vector in a scan, nearest first.
/// `echoes[k]` is transducer k's echo in ring order (see
/// [`super::sonar::SonarLayout::echoes`]); `half_beam` is the beam's half
/// opening angle (rad).
pub fn collision_vectors(echoes: &[Option<Echo>], continuity: Continuity, half_beam: f64) -> Vec<CollisionVector> {
    let mut found: Vec<CollisionVector> = runs(echoes, continuity)
        .iter()
        .flat_map(|run| obstacles_in_run(run, echoes, half_beam))
        .collect();
    found.sort_by(|a, b| a.distance().total_cmp(&b.distance()));
    found
}

/// Runs of adjacent transducers with continuous echoes, in ring order; a run
/// may wrap past transducer 0. A run that closes on itself all the way
/// round (a robot inside a round room) is marked so.
fn runs(echoes: &[Option<Echo>], continuity: Continuity) -> Vec<Run> {
    let n = echoes.len();
    let joined = |k: usize| match (&echoes[k], &echoes[(k + 1) % n]) {
        (Some(a), Some(b)) => n > 1 && continuity.joins(a, b),
        _ => false,
    };
    // Start after a break so that no run is cut at index 0.
    let Some(start) = (0..n).find(|&k| !joined(k)) else {
        return if n == 0 {
            vec![]
        } else {
            vec![Run {
                sensors: (0..n).collect(),
                closed: true,
            }]
        };
    };
    let mut runs = Vec::new();
    let mut current = Vec::new();
    for i in 1..=n {
        let k = (start + i) % n;
        if echoes[k].is_some() {
            current.push(k);
        }
        if !joined(k) && !current.is_empty() {
            runs.push(Run {
                sensors: std::mem::take(&mut current),
                closed: false,
            });
        }
    }
    runs
}

/// Adjacent transducers hearing one continuous surface.
struct Run {
    /// In ring order.
    sensors: Vec<usize>,
    /// The run goes all the way round: its ends are neighbours too.
    closed: bool,
}

/// The obstacles in one run: local minima nearest first, each claiming
/// itself and its free neighbours in the run.
fn obstacles_in_run(run: &Run, echoes: &[Option<Echo>], half_beam: f64) -> Vec<CollisionVector> {
    let whole_ring = run.closed;
    let run = &run.sensors;
    let len = run.len();
    let dist = |i: usize| echoes[run[i]].as_ref().map_or(f64::INFINITY, Echo::distance);
    let neighbour = |i: usize, step: isize| -> Option<usize> {
        let j = i as isize + step;
        if (0..len as isize).contains(&j) {
            Some(j as usize)
        } else if whole_ring {
            Some(j.rem_euclid(len as isize) as usize)
        } else {
            None
        }
    };
    let mut minima: Vec<usize> = (0..len)
        .filter(|&i| {
            [-1, 1]
                .iter()
                .filter_map(|&s| neighbour(i, s))
                .all(|j| dist(i) <= dist(j))
        })
        .collect();
    minima.sort_by(|&a, &b| dist(a).total_cmp(&dist(b)));

    let mut claimed = vec![false; len];
    let mut out = Vec::new();
    for i in minima {
        if claimed[i] {
            continue;
        }
        claimed[i] = true;
        let mut side = |s: isize| {
            let j = neighbour(i, s).filter(|&j| !claimed[j])?;
            claimed[j] = true;
            echoes[run[j]]
        };
        let (left, right) = (side(1), side(-1));
        if let Some(nearest) = echoes[run[i]] {
            out.push(from_echoes(&nearest, left.as_ref(), right.as_ref(), half_beam));
        }
    }
    out
}

/// Eq 16–18 for one obstacle: the nearest echo and its neighbours on the
/// counter-clockwise (left) and clockwise (right) side, where present.
///
/// The seed places each echo on its transducer's axis. A transducer hears
/// a plane at the point of its cone nearest the plane's normal, so the
/// neighbours of L_min, whose axes are 22.5° off the normal, really heard
/// the plane 7.5° off it: on their axes the points sit 7% too close and the
/// normal tilts by up to 5°. So once the line gives a normal, every echo is
/// moved to the direction within its cone closest to that normal and the
/// line fitted again; for a plane this converges to it exactly.
pub fn from_echoes(nearest: &Echo, left: Option<&Echo>, right: Option<&Echo>, half_beam: f64) -> CollisionVector {
    let case_one = || CollisionVector {
        vector: -nearest.point,
        case: Case::I,
        nearest_sensor: nearest.sensor,
        sensors: vec![nearest.sensor],
    };
    let (pair, case, sensors) = match (left, right) {
        (Some(l), Some(r)) => ((l, r), Case::III, vec![nearest.sensor, l.sensor, r.sensor]),
        (Some(o), None) | (None, Some(o)) => ((nearest, o), Case::II, vec![nearest.sensor, o.sensor]),
        (None, None) => return case_one(),
    };
    let mut line = (pair.0.point, pair.1.point);
    let mut foot = Vector2::zeros();
    for _ in 0..=MAX_CONE_REFINEMENTS {
        let Some(f) = foot_of_perpendicular(Point2::origin(), line.0.into(), line.1.into()) else {
            return case_one();
        };
        let moved = (f.coords - foot).norm();
        foot = f.coords;
        if foot.norm() < 1e-6 {
            return case_one();
        }
        if moved < CONE_TOLERANCE_M {
            break;
        }
        let normal = foot.y.atan2(foot.x);
        line = (pair.0.towards(normal, half_beam), pair.1.towards(normal, half_beam));
    }
    // An echo is only heard within the critical angle of the surface normal,
    // so a normal far off the nearest echo's bearing means the points were
    // not on one surface (a corner, two objects): fall back to Case I.
    if foot.angle(&nearest.point) > MAX_NORMAL_OFF_NEAREST {
        return case_one();
    }
    // Never claim the obstacle is further than the nearest echo says.
    let distance = foot.norm().min(nearest.distance());
    CollisionVector {
        vector: -foot.normalize() * distance,
        case,
        nearest_sensor: nearest.sensor,
        sensors,
    }
}

/// Most times the echoes are re-placed in their cones after the first fit;
/// a plane converges to [`CONE_TOLERANCE_M`] in three or four.
const MAX_CONE_REFINEMENTS: usize = 8;

/// The foot of the perpendicular moving less than this ends the refinement (m).
const CONE_TOLERANCE_M: f64 = 1e-7;

/// Largest angle between C and L_min that a single surface can produce:
/// the 30° critical angle plus the beam's 15° half-width.
const MAX_NORMAL_OFF_NEAREST: f64 = 45.0 * std::f64::consts::PI / 180.0;

/// P_o, the foot of the perpendicular from `p` to the line through `a` and
/// `b`: P_o = a + ((p − a)·t̂) t̂ with t̂ = (b − a)/‖b − a‖. This vector form
/// replaces the seed's eq 18, which divides by the slope and so fails for
/// vertical and horizontal lines. `None` when `a` and `b` coincide.
pub fn foot_of_perpendicular(p: Point2<f64>, a: Point2<f64>, b: Point2<f64>) -> Option<Point2<f64>> {
    let t = b - a;
    let len = t.norm();
    if len < 1e-9 {
        return None;
    }
    let t = t / len;
    Some(a + (p - a).dot(&t) * t)
}

/// Remembers last cycle's obstacles by world bearing, to give each new
/// collision vector the rate of change of the same obstacle's distance.
///
/// Two obstacles are the same only if their bearings are within
/// [`ASSOCIATION_GATE`] and their distances continuous (as for adjacent
/// echoes, [`Continuity`]): matching a new close obstacle with a far one in
/// the same direction would give the damper an absurd rate.
#[derive(Debug, Clone, Default)]
pub struct ObstacleTracker {
    previous: Vec<Tracked>,
    continuity: Continuity,
}

/// An obstacle as last seen.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Tracked {
    bearing: f64,
    distance: f64,
    rate: f64,
}

/// Largest change of an obstacle's world bearing between two DAP cycles for
/// it to count as the same obstacle (rad): 1.5 sensor spacings.
pub const ASSOCIATION_GATE: f64 = 34.0 * std::f64::consts::PI / 180.0;

/// Largest distance rate believed (m/s): faster than a running person
/// closing on a robot at full speed is a misassociation, not a motion.
pub const MAX_RATE_MPS: f64 = 5.0;

impl ObstacleTracker {
    /// Matches this cycle's obstacles (`world_bearing`, distance) to last
    /// cycle's, nearest bearing first, each used once, and returns each
    /// one's distance rate (m/s, negative when closing): Δd/dt through
    /// [`Gains::filter_rate`], or 0 for an obstacle seen for the first time.
    /// Then remembers these.
    pub fn rates(&mut self, current: &[(f64, f64)], dt: f64, gains: &Gains) -> Vec<f64> {
        let mut pairs: Vec<(f64, usize, usize)> = current
            .iter()
            .enumerate()
            .flat_map(|(i, c)| {
                self.previous
                    .iter()
                    .enumerate()
                    .map(move |(j, p)| (angle_between(c.0, p.bearing), i, j))
            })
            .filter(|&(gap, i, j)| {
                gap <= ASSOCIATION_GATE && self.continuity.joins_distances(current[i].1, self.previous[j].distance)
            })
            .collect();
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut matched: Vec<Option<Tracked>> = vec![None; current.len()];
        let mut used = vec![false; self.previous.len()];
        for (_, i, j) in pairs {
            if matched[i].is_none() && !used[j] {
                matched[i] = Some(self.previous[j]);
                used[j] = true;
            }
        }
        let dt = dt.max(1e-6);
        let tracked: Vec<Tracked> = current
            .iter()
            .zip(&matched)
            .map(|(&(bearing, distance), prev)| Tracked {
                bearing,
                distance,
                rate: prev.map_or(0.0, |p| {
                    let raw = ((distance - p.distance) / dt).clamp(-MAX_RATE_MPS, MAX_RATE_MPS);
                    gains.filter_rate(p.rate, raw, dt)
                }),
            })
            .collect();
        let rates = tracked.iter().map(|t| t.rate).collect();
        self.previous = tracked;
        rates
    }

    /// Forgets every obstacle.
    pub fn reset(&mut self) {
        self.previous.clear();
    }
}

/// The unsigned angle between two bearings (rad, in [0, π]).
pub fn angle_between(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::sonar::SonarLayout;

    const HALF_BEAM: f64 = 15.0 * std::f64::consts::PI / 180.0;

    fn layout() -> SonarLayout {
        SonarLayout::default()
    }

    fn echo(sensor: usize, x: f64, y: f64) -> Echo {
        let l = layout();
        let point = Vector2::new(x, y);
        Echo {
            sensor,
            point,
            origin: l.axis(sensor) * l.mount_radius_m,
            range: point.norm() - l.mount_radius_m,
        }
    }

    /// Ranges (from the transducer) that a plane at perpendicular distance
    /// `d` from the centre, normal at bearing `normal` (robot frame,
    /// pointing from the robot to the plane), gives on a ring of 16 with a
    /// 15° half-beam: each transducer hears the point of its cone nearest
    /// the normal, if that point is seen at under 30° incidence.
    fn plane(d: f64, normal: f64) -> Vec<f64> {
        let l = layout();
        (0..l.count)
            .map(|k| {
                let axis_off = angle_between(l.bearing(k), normal);
                let incidence = (axis_off - HALF_BEAM).max(0.0);
                let from_transducer = d - l.mount_radius_m * axis_off.cos();
                if incidence < 30f64.to_radians() && axis_off < std::f64::consts::FRAC_PI_2 {
                    from_transducer / incidence.cos()
                } else {
                    l.max_range_m
                }
            })
            .collect()
    }

    fn one_vector(ranges: &[f64]) -> CollisionVector {
        let found = collision_vectors(&layout().echoes(ranges), Continuity::default(), HALF_BEAM);
        assert_eq!(found.len(), 1, "one obstacle expected, got {found:?}");
        found.into_iter().next().expect("checked above")
    }

    #[test]
    fn foot_of_perpendicular_on_vertical_and_horizontal_lines() {
        // Vertical x = 2: the seed's slope form divides by zero here.
        let f = foot_of_perpendicular(Point2::origin(), Point2::new(2.0, -1.0), Point2::new(2.0, 3.0));
        assert!((f.expect("distinct points") - Point2::new(2.0, 0.0)).norm() < 1e-12);
        // Horizontal y = −1.5: the slope form gives 1/0 here.
        let f = foot_of_perpendicular(Point2::new(0.5, 0.0), Point2::new(-3.0, -1.5), Point2::new(4.0, -1.5));
        assert!((f.expect("distinct points") - Point2::new(0.5, -1.5)).norm() < 1e-12);
        // Slanted: x + y = 2 has its foot from the origin at (1, 1).
        let f = foot_of_perpendicular(Point2::origin(), Point2::new(2.0, 0.0), Point2::new(0.0, 2.0));
        assert!((f.expect("distinct points") - Point2::new(1.0, 1.0)).norm() < 1e-12);
        assert!(foot_of_perpendicular(Point2::origin(), Point2::new(1.0, 1.0), Point2::new(1.0, 1.0)).is_none());
    }

    #[test]
    fn case_one_is_minus_l_min() {
        let mut r = vec![10.7; 16];
        r[2] = 1.0;
        let c = one_vector(&r);
        assert_eq!(c.case, Case::I);
        let expected = -layout().axis(2) * 1.2;
        assert!((c.vector - expected).norm() < 1e-12);
    }

    #[test]
    fn case_two_gives_the_normal_to_a_plane_between_two_axes() {
        // A short panel, normal 6° off transducer 0, heard by 0 and 1 only.
        let normal = 6f64.to_radians();
        let mut ranges = vec![layout().max_range_m; 16];
        let full = plane(1.5, normal);
        ranges[0] = full[0];
        ranges[1] = full[1];
        let c = one_vector(&ranges);
        assert_eq!(c.case, Case::II);
        assert!((c.distance() - 1.5).abs() < 1e-6, "{}", c.distance());
        assert!(angle_between((-c.vector).y.atan2((-c.vector).x), normal) < 1e-6);
    }

    #[test]
    fn case_three_gives_the_normal_to_a_plane_at_any_angle() {
        for deg in [0.0f64, 5.0, -8.0, 90.0, 180.0, 200.0] {
            let normal = deg.to_radians();
            let ranges = plane(1.0, normal);
            let heard = ranges.iter().filter(|&&r| r < 10.0).count();
            let c = one_vector(&ranges);
            let expected = if heard >= 3 { Case::III } else { Case::II };
            assert_eq!(c.case, expected, "normal at {deg}°");
            assert!((c.distance() - 1.0).abs() < 1e-6, "normal at {deg}°: {}", c.distance());
            let bearing = (-c.vector).y.atan2((-c.vector).x);
            assert!(angle_between(bearing, normal) < 1e-6, "normal at {deg}°");
        }
    }

    #[test]
    fn echoes_on_the_axes_alone_would_misplace_the_plane() {
        // Without moving the echoes within their cones, the neighbours of
        // L_min put a plane 1 m ahead 7% too close: check the refinement is
        // what makes it exact.
        let ranges = plane(1.0, 0.0);
        let echoes = layout().echoes(&ranges);
        let (l, r) = (echoes[1].expect("heard"), echoes[15].expect("heard"));
        let on_axes = foot_of_perpendicular(Point2::origin(), l.point.into(), r.point.into()).expect("distinct");
        assert!(on_axes.coords.norm() < 0.95, "{}", on_axes.coords.norm());
        let c = one_vector(&ranges);
        assert!((c.distance() - 1.0).abs() < 1e-6, "{}", c.distance());
    }

    #[test]
    fn two_separate_obstacles_give_two_vectors() {
        let mut r = vec![10.7; 16];
        r[4] = 0.5; // left
        r[12] = 0.6; // right
        let found = collision_vectors(&layout().echoes(&r), Continuity::default(), HALF_BEAM);
        assert_eq!(found.len(), 2);
        assert_eq!(found[0].nearest_sensor, 4, "nearest first");
    }

    #[test]
    fn a_closed_room_gives_one_vector_per_wall() {
        // Square room 2 m × 2 m around the robot: four walls at 1 m, each
        // heard by the three transducers within 30° of its normal; the four
        // looking into the corners, at 45° to both walls, hear nothing.
        let l = layout();
        let ranges: Vec<f64> = (0..16)
            .map(|k| {
                let b = l.bearing(k);
                let cos_off = b.cos().abs().max(b.sin().abs());
                if k % 4 == 2 {
                    l.max_range_m
                } else {
                    1.0 / cos_off - l.mount_radius_m
                }
            })
            .collect();
        let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), HALF_BEAM);
        assert_eq!(found.len(), 4, "{found:?}");
        for c in &found {
            assert!((c.distance() - 1.0).abs() < 0.1);
        }
        let run_wraps = found.iter().any(|c| c.sensors.contains(&0));
        assert!(run_wraps, "the wall straight ahead spans transducers 15, 0, 1");
    }

    #[test]
    fn a_full_ring_with_one_break_does_not_join_across_it() {
        // Every transducer hears something, ranges rising all the way round
        // from 0 to 15: the only break is between 15 (far) and 0 (near).
        let l = layout();
        let ranges: Vec<f64> = (0..16).map(|k| 0.45 + 0.05 * k as f64).collect();
        let found = collision_vectors(&l.echoes(&ranges), Continuity::default(), HALF_BEAM);
        let nearest = &found[0];
        assert_eq!(nearest.nearest_sensor, 0);
        assert!(!nearest.sensors.contains(&15), "15 is across the break: {nearest:?}");
        assert_eq!(nearest.case, Case::II);
    }

    #[test]
    fn a_wide_normal_off_the_nearest_echo_falls_back_to_case_one() {
        // Neighbours on a line whose normal is 60° off L_min's bearing.
        let nearest = echo(0, 1.0, 0.0);
        let left = echo(1, 1.0, 0.1);
        let right = echo(15, 2.0, -0.477);
        let c = from_echoes(&nearest, Some(&left), Some(&right), HALF_BEAM);
        assert_eq!(c.case, Case::I);
    }

    #[test]
    fn tracker_matches_by_bearing_and_starts_new_obstacles_fresh() {
        let g = Gains::SEED_SIMULATION;
        let mut t = ObstacleTracker::default();
        assert_eq!(t.rates(&[(0.0, 1.0), (3.0, 2.0)], 0.25, &g), vec![0.0, 0.0]);
        // Both moved a little; a third appears opposite.
        let r = t.rates(&[(3.1, 1.9), (0.05, 0.9), (-1.6, 4.0)], 0.25, &g);
        assert!(
            (r[0] + 0.4).abs() < 1e-9 && (r[1] + 0.4).abs() < 1e-9 && r[2] == 0.0,
            "{r:?}"
        );
        // Across the ±π seam.
        let mut t = ObstacleTracker::default();
        t.rates(&[(3.1, 1.0)], 0.25, &g);
        assert!((t.rates(&[(-3.1, 0.9)], 0.25, &g)[0] + 0.4).abs() < 1e-9);
        // Same bearing, but 4 m further last cycle: another obstacle.
        let mut t = ObstacleTracker::default();
        t.rates(&[(0.0, 4.5)], 0.25, &g);
        assert_eq!(t.rates(&[(0.0, 0.4)], 0.25, &g), vec![0.0]);
    }

    #[test]
    fn filtered_rates_follow_a_steady_approach_and_damp_noise() {
        let g = Gains {
            rate_filter_s: 0.2,
            ..Gains::SEED_SIMULATION
        };
        let mut t = ObstacleTracker::default();
        let mut last = 0.0;
        for k in 0..40 {
            // Closing at 0.5 m/s, ±1 cm of alternating noise, 50 ms scans.
            let noise = if k % 2 == 0 { 0.01 } else { -0.01 };
            last = t.rates(&[(0.0, 2.0 - 0.025 * k as f64 + noise)], 0.05, &g)[0];
        }
        // Raw rates swing by ±0.4 m/s around −0.5; filtered ones stay near it.
        assert!((last + 0.5).abs() < 0.1, "{last}");
    }
}
