//! A model of the person at the joystick, for closed-loop runs without one.
//!
//! The seed's operators watch a single forward camera with a narrow view and
//! hold a joystick that pushes back. The model has the same senses and the
//! same handicaps:
//!
//! - **Sight**: camera frames ([`Camera::capture`]) show the obstacle points
//!   inside a narrow cone ahead, as of the pose they were taken at; they reach
//!   the operator late (network plus video latency) and at a low rate.
//! - **Decision**: from the newest frame it has seen, the operator steers
//!   towards the next waypoint, slows for what is visible ahead and veers
//!   away from it, and yields to the force felt in the hand: slower and
//!   along the push. Decisions reach the hand `reaction_s` later.
//! - **Hand**: the stick is where the decision puts it plus a compliance
//!   times the motors' torque τ_b, at once: a hand is a spring, not a wall.
//!
//! Three parameter sets, like the seed's three operators: [`HumanProfile::careful`],
//! [`HumanProfile::steady`] and [`HumanProfile::hasty`]. The numbers are
//! plausible, not fitted to people: reaction times of 0.25–0.4 s are the
//! usual range for a visual stimulus with a motor response.

use std::collections::VecDeque;

use nalgebra::{Isometry2, Point2, Vector2};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::operator::ScriptedOperator;
use crate::scenario::OperatorSpec;
use crate::world::World;

/// How one simulated person drives.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HumanProfile {
    /// Name, for reports.
    pub name: &'static str,
    /// Speed asked for on an open route (m/s).
    pub cruise_mps: f64,
    /// From seeing to the hand moving (s).
    pub reaction_s: f64,
    /// Camera pipeline latency on top of the network's (s).
    pub video_latency_s: f64,
    /// Frames per second the operator gets.
    pub frame_rate_hz: f64,
    /// Full horizontal field of view of the camera (rad).
    pub fov_rad: f64,
    /// How far the camera shows obstacles (m).
    pub view_range_m: f64,
    /// A visible obstacle closer than this, in the robot's path, slows the
    /// operator down (m from the robot's edge).
    pub caution_m: f64,
    /// ... to a stop at this distance (m from the robot's edge).
    pub stop_m: f64,
    /// How hard a visible obstacle turns the operator away: the sideways
    /// speed at zero distance as a fraction of the cruise speed.
    pub veer: f64,
    /// How much a felt torque slows the decision: speed ÷ (1 + this · |τ_b|).
    pub force_yield: f64,
    /// How much of the felt torque the operator adds to the decision on
    /// purpose: full torque asks for this fraction of the cruise speed.
    pub force_follow: f64,
    /// Stick displacement per unit torque from the hand's compliance.
    pub compliance: f64,
}

impl HumanProfile {
    /// Slow and watchful: the seed's "extreme care".
    pub const fn careful() -> HumanProfile {
        HumanProfile {
            name: "careful",
            cruise_mps: 0.3,
            reaction_s: 0.25,
            video_latency_s: 0.1,
            frame_rate_hz: 10.0,
            fov_rad: 50f64.to_radians(),
            view_range_m: 4.0,
            caution_m: 1.2,
            stop_m: 0.25,
            veer: 0.6,
            force_yield: 2.0,
            force_follow: 0.6,
            compliance: 0.25,
        }
    }

    /// An average operator.
    pub const fn steady() -> HumanProfile {
        HumanProfile {
            name: "steady",
            cruise_mps: 0.45,
            reaction_s: 0.3,
            video_latency_s: 0.1,
            frame_rate_hz: 10.0,
            fov_rad: 50f64.to_radians(),
            view_range_m: 4.0,
            caution_m: 0.9,
            stop_m: 0.2,
            veer: 0.5,
            force_yield: 1.5,
            force_follow: 0.5,
            compliance: 0.3,
        }
    }

    /// Fast, late and confident.
    pub const fn hasty() -> HumanProfile {
        HumanProfile {
            name: "hasty",
            cruise_mps: 0.6,
            reaction_s: 0.4,
            video_latency_s: 0.1,
            frame_rate_hz: 10.0,
            fov_rad: 50f64.to_radians(),
            view_range_m: 4.0,
            caution_m: 0.6,
            stop_m: 0.15,
            veer: 0.4,
            force_yield: 1.0,
            force_follow: 0.4,
            compliance: 0.35,
        }
    }

    /// The three, in order.
    pub const ALL: [HumanProfile; 3] = [HumanProfile::careful(), HumanProfile::steady(), HumanProfile::hasty()];

    /// The profile called `name`.
    pub fn by_name(name: &str) -> Result<HumanProfile, UnknownHuman> {
        HumanProfile::ALL
            .into_iter()
            .find(|p| p.name == name)
            .ok_or_else(|| UnknownHuman(name.to_owned()))
    }

    /// The camera this operator looks through.
    pub fn camera(&self) -> Camera {
        Camera {
            fov_rad: self.fov_rad,
            range_m: self.view_range_m,
            rays: CAMERA_RAYS,
        }
    }
}

/// An operator profile name that does not exist.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown operator `{0}`: use careful, steady or hasty")]
pub struct UnknownHuman(pub String);

/// Rays the camera casts across its view: enough to see a 0.2 m post at 4 m
/// with a 50° view.
const CAMERA_RAYS: usize = 48;

/// A forward camera, fixed to the robot as in the seed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Full horizontal field of view (rad).
    pub fov_rad: f64,
    /// Farthest surface shown (m).
    pub range_m: f64,
    /// Rays cast across the view.
    pub rays: usize,
}

/// What one camera frame shows.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrame {
    /// The robot's pose when it was taken (world frame): the operator reads
    /// where the robot is from the picture.
    pub pose: Isometry2<f64>,
    /// Visible surface points, robot frame at `pose` (x ahead, y left).
    pub points: Vec<Point2<f64>>,
}

impl Camera {
    /// The frame a camera on a robot at `pose` takes at time `t`.
    pub fn capture(&self, world: &World, pose: &Isometry2<f64>, t: f64) -> CameraFrame {
        let shapes = world.shapes_at(t);
        let origin = Point2::from(pose.translation.vector);
        let n = self.rays.max(1);
        let points = (0..n)
            .filter_map(|i| {
                let frac = if n == 1 { 0.5 } else { i as f64 / (n - 1) as f64 };
                let bearing = (frac - 0.5) * self.fov_rad;
                let dir_robot = Vector2::new(bearing.cos(), bearing.sin());
                let dir = pose.rotation * dir_robot;
                let hit = shapes
                    .iter()
                    .filter_map(|s| s.ray_hit(origin, dir, self.range_m))
                    .fold(f64::INFINITY, f64::min);
                hit.is_finite().then(|| Point2::from(dir_robot * hit))
            })
            .collect();
        CameraFrame { pose: *pose, points }
    }
}

/// The simulated person: sight, decision and hand (see the module docs).
#[derive(Debug, Clone)]
pub struct HumanOperator {
    profile: HumanProfile,
    route: ScriptedOperator,
    robot_radius_m: f64,
    /// Frames on their way to the operator's eyes: (shown at, frame).
    frames: VecDeque<(f64, CameraFrame)>,
    seen: Option<CameraFrame>,
    /// Decisions on their way to the hand: (effective at, stick).
    decisions: VecDeque<(f64, Vector2<f64>)>,
    hand: Vector2<f64>,
    rng: ChaCha8Rng,
}

/// Each decision's reaction time varies by up to this fraction either way:
/// people are not metronomes, and runs with different seeds should differ.
const REACTION_SPREAD: f64 = 0.2;
/// Hand tremor: uniform noise on each decided stick axis (stick units).
const TREMOR: f64 = 0.03;

/// The stick as the model holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanStick {
    /// X_m, each axis −1…1, x forward, y left.
    pub x_m: Vector2<f64>,
    /// The deadman is held.
    pub deadman: bool,
    /// The operator believes the goal is reached and lets go.
    pub finished: bool,
}

impl HumanOperator {
    /// An operator who will drive a robot of `robot_radius_m` from `start`
    /// along `spec`'s waypoints (its speed is replaced by the profile's);
    /// `seed` draws the variation in reaction time and the tremor.
    pub fn new(profile: HumanProfile, spec: &OperatorSpec, start: Point2<f64>, robot_radius_m: f64, seed: u64) -> Self {
        let spec = OperatorSpec {
            speed_mps: profile.cruise_mps,
            ..spec.clone()
        };
        HumanOperator {
            profile,
            route: ScriptedOperator::new(&spec, start),
            robot_radius_m,
            frames: VecDeque::new(),
            seen: None,
            decisions: VecDeque::new(),
            hand: Vector2::zeros(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x4a11_d0e5),
        }
    }

    /// The profile.
    pub fn profile(&self) -> &HumanProfile {
        &self.profile
    }

    /// The route being followed: start and waypoints.
    pub fn route(&self) -> &[Point2<f64>] {
        self.route.route()
    }

    /// A frame that will be in front of the operator from `shown_at_s`.
    pub fn show(&mut self, frame: CameraFrame, shown_at_s: f64) {
        self.frames.push_back((shown_at_s, frame));
    }

    /// The stick at `now_s`, with the motors pushing it with `torque` (robot
    /// frame, stick units); `k_m` converts speeds to stick units (m/s per unit).
    pub fn step(&mut self, now_s: f64, torque: Vector2<f64>, k_m: f64) -> HumanStick {
        while self.frames.front().is_some_and(|(at, _)| *at <= now_s) {
            self.seen = self.frames.pop_front().map(|(_, f)| f);
        }
        let finished = self.route.reached_goal();
        if let Some(frame) = self.seen.take()
            && !finished
        {
            let decision = self.decide(&frame, torque, k_m);
            self.seen = Some(frame);
            let spread = 1.0 + REACTION_SPREAD * self.rng.random_range(-1.0..=1.0);
            let tremor = Vector2::new(
                self.rng.random_range(-TREMOR..=TREMOR),
                self.rng.random_range(-TREMOR..=TREMOR),
            );
            let at = now_s + self.profile.reaction_s * spread;
            // A decision never overtakes an earlier one.
            let at = self.decisions.back().map_or(at, |(last, _)| at.max(*last));
            self.decisions.push_back((at, decision + tremor));
        }
        while self.decisions.front().is_some_and(|(at, _)| *at <= now_s) {
            if let Some((_, d)) = self.decisions.pop_front() {
                self.hand = d;
            }
        }
        let finished = self.route.reached_goal();
        if finished {
            self.hand = Vector2::zeros();
            self.decisions.clear();
        }
        let x_m = (self.hand + self.profile.compliance * torque).map(|c| c.clamp(-1.0, 1.0));
        HumanStick {
            x_m,
            deadman: self.seen.is_some() && !finished,
            finished,
        }
    }

    /// What the operator decides from one frame and the felt torque.
    fn decide(&mut self, frame: &CameraFrame, torque: Vector2<f64>, k_m: f64) -> Vector2<f64> {
        let p = &self.profile;
        let v = turn_then_go(self.route.step(&frame.pose));
        if k_m <= 0.0 {
            return Vector2::zeros();
        }
        // What is visible in the path the operator means to take: slow for
        // it, veer from it.
        let half_width = self.robot_radius_m + 0.1;
        let heading = if v.norm() > f64::EPSILON {
            v.normalize()
        } else {
            Vector2::x()
        };
        let mut ahead = f64::INFINITY;
        let mut veer: Vector2<f64> = Vector2::zeros();
        for q in &frame.points {
            let gap = q.coords.norm() - self.robot_radius_m;
            let along = q.coords.dot(&heading);
            let across = (q.coords - along * heading).norm();
            if along > 0.0 && across < half_width {
                ahead = ahead.min(gap);
            }
            if gap < p.caution_m {
                let closeness = 1.0 - (gap.max(0.0) / p.caution_m);
                veer.y -= q.y.signum() * closeness;
            }
        }
        let slow = ((ahead - p.stop_m) / (p.caution_m - p.stop_m).max(1e-6)).clamp(0.0, 1.0);
        let n = frame.points.len().max(1) as f64;
        // Veering and following the force are at most the cruise speed.
        let cruise = p.cruise_mps / k_m;
        let mut x_m = v / k_m;
        x_m.x *= slow;
        x_m.y += p.veer * cruise * (veer.y / n.sqrt()).clamp(-1.0, 1.0);
        // What the hand feels.
        x_m /= 1.0 + p.force_yield * torque.norm();
        x_m += p.force_follow * cruise * torque;
        x_m.map(|c| c.clamp(-1.0, 1.0))
    }
}

/// A person with a forward camera turns towards a target before driving at
/// it, and never backs up to reach it: the forward part of the route's
/// velocity shrinks with the bearing, and a target abeam or behind is
/// turned to at full stick sideways.
fn turn_then_go(v: Vector2<f64>) -> Vector2<f64> {
    let speed = v.norm();
    if speed <= f64::EPSILON {
        return v;
    }
    let bearing = v.y.atan2(v.x);
    let forward = speed * bearing.cos().max(0.0);
    let sideways = if bearing.abs() > std::f64::consts::FRAC_PI_2 {
        speed * bearing.signum()
    } else {
        speed * bearing.sin()
    };
    Vector2::new(forward, sideways)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Shape;
    use crate::world::Obstacle;

    fn spec(goal: Point2<f64>) -> OperatorSpec {
        OperatorSpec {
            waypoints: vec![goal],
            speed_mps: 0.0,
            goal_tolerance_m: 0.2,
        }
    }

    fn post(x: f64, y: f64) -> World {
        World::new(vec![Obstacle::fixed(Shape::Circle {
            center: Point2::new(x, y),
            radius: 0.2,
        })])
    }

    #[test]
    fn camera_sees_only_inside_its_cone_and_range() {
        let cam = HumanProfile::steady().camera();
        let ahead = cam.capture(&post(2.0, 0.0), &Isometry2::identity(), 0.0);
        assert!(!ahead.points.is_empty());
        assert!(ahead.points.iter().all(|p| (p.coords.norm() - 1.8).abs() < 0.1));
        // 60° off the heading: outside a 50° view.
        let aside = cam.capture(&post(1.0, 1.8), &Isometry2::identity(), 0.0);
        assert!(aside.points.is_empty());
        let far = cam.capture(&post(6.0, 0.0), &Isometry2::identity(), 0.0);
        assert!(far.points.is_empty());
        // Turned towards it, the robot sees it in its own frame, ahead.
        let turned = cam.capture(&post(1.0, 1.8), &Isometry2::new(Vector2::zeros(), 1.06), 0.0);
        assert!(turned.points.iter().all(|p| p.x > 1.5 && p.y.abs() < 0.3));
    }

    #[test]
    fn decisions_reach_the_hand_after_the_reaction_time() {
        let profile = HumanProfile::steady();
        let mut h = HumanOperator::new(profile, &spec(Point2::new(5.0, 0.0)), Point2::origin(), 0.25, 1);
        let frame = profile.camera().capture(&World::default(), &Isometry2::identity(), 0.0);
        // Nothing seen yet: the deadman is not held.
        assert!(!h.step(0.0, Vector2::zeros(), 1.2).deadman);
        h.show(frame, 0.1);
        assert_eq!(h.step(0.1, Vector2::zeros(), 1.2).x_m, Vector2::zeros());
        let early = h.step(
            0.1 + profile.reaction_s * (1.0 - REACTION_SPREAD) - 0.01,
            Vector2::zeros(),
            1.2,
        );
        assert!(early.deadman);
        assert_eq!(early.x_m, Vector2::zeros());
        let late = h.step(
            0.1 + profile.reaction_s * (1.0 + REACTION_SPREAD) + 0.01,
            Vector2::zeros(),
            1.2,
        );
        assert!((late.x_m.x - profile.cruise_mps / 1.2).abs() <= TREMOR, "{late:?}");
    }

    #[test]
    fn a_visible_obstacle_ahead_slows_and_turns_the_operator() {
        let profile = HumanProfile::steady();
        let world = post(0.9, 0.1);
        let mut h = HumanOperator::new(profile, &spec(Point2::new(5.0, 0.0)), Point2::origin(), 0.25, 1);
        h.show(profile.camera().capture(&world, &Isometry2::identity(), 0.0), 0.0);
        h.step(0.0, Vector2::zeros(), 1.2);
        let s = h.step(1.0, Vector2::zeros(), 1.2);
        assert!(s.x_m.x < profile.cruise_mps / 1.2 * 0.5, "{s:?}");
        // The post is a little to the left: veer right.
        assert!(s.x_m.y < 0.0, "{s:?}");
    }

    #[test]
    fn the_hand_gives_way_to_the_torque_at_once() {
        let profile = HumanProfile::careful();
        let mut h = HumanOperator::new(profile, &spec(Point2::new(5.0, 0.0)), Point2::origin(), 0.25, 1);
        h.show(
            profile.camera().capture(&World::default(), &Isometry2::identity(), 0.0),
            0.0,
        );
        h.step(0.0, Vector2::zeros(), 1.2);
        let free = h.step(1.0, Vector2::zeros(), 1.2);
        let pushed = h.step(1.0, Vector2::new(-0.5, 0.0), 1.2);
        assert!((free.x_m.x - pushed.x_m.x - 0.5 * profile.compliance).abs() < 1e-9);
        // And, a reaction time later, the decision yields too.
        let later = h.step(
            1.0 + profile.reaction_s * (1.0 + REACTION_SPREAD) + 0.01,
            Vector2::new(-0.5, 0.0),
            1.2,
        );
        assert!(later.x_m.x < pushed.x_m.x - 0.05, "{later:?} vs {pushed:?}");
    }

    #[test]
    fn a_target_behind_is_turned_to_not_reversed_to() {
        let behind = turn_then_go(Vector2::new(-0.4, 0.01));
        assert_eq!(behind.x, 0.0);
        assert!((behind.y - 0.4).abs() < 1e-3);
        let ahead = turn_then_go(Vector2::new(0.4, 0.0));
        assert_eq!(ahead, Vector2::new(0.4, 0.0));
        let half = turn_then_go(Vector2::new(0.3, 0.3));
        assert!((half - Vector2::new(0.3, 0.3)).norm() < 1e-12);
    }

    #[test]
    fn profiles_by_name() {
        assert_eq!(HumanProfile::by_name("hasty").map(|p| p.cruise_mps), Ok(0.6));
        assert!(HumanProfile::by_name("reckless").is_err());
    }
}
