//! The servo (T1): turns the DAP's virtual dynamics into the base's
//! translation and turn rate (u, ω) and wheel speeds (eq 6–7), within limits.
//!
//! A differential drive cannot move sideways, so the servo controls the
//! velocity of a point P a distance `b` ahead of the axle, which *can* move
//! in any direction: u = v·h, ω = v·n / b, with h the heading and n its left
//! normal (feedback linearisation of the unicycle). A sideways request turns
//! the robot in place, a backward one reverses it: a robot held still by an
//! obstacle can always turn away or back off.
//!
//! A point ahead of the axle makes the robot turn to face where it is asked
//! to go, so asked to back away it would first turn round on the spot, the
//! slowest way out when something comes at it. While the request points
//! more than 120° off the heading, P moves to a distance `b` *behind* the
//! axle (ω = −v·n / b) and the robot backs away straight, until the request
//! comes within 60° of the heading again.
//!
//! After the limits, the virtual velocity is set to what P actually does, so
//! the impedance never winds up against a limit it cannot see.

use nalgebra::Vector2;

use super::gains::Limits;
use super::guard::SpeedEnvelope;
use super::impedance::VirtualDynamics;

/// What the servo sends to the base for one period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveCommand {
    /// Translation speed u (m/s, positive forward).
    pub u: f64,
    /// Turn rate ω (rad/s, positive counter-clockwise).
    pub omega: f64,
    /// Right wheel speed (m/s).
    pub v_right: f64,
    /// Left wheel speed (m/s).
    pub v_left: f64,
}

/// Eq 6–7 inverted: the wheel speeds that give (u, ω) on a wheel base `l`.
pub fn wheel_speeds(u: f64, omega: f64, wheel_base_m: f64) -> (f64, f64) {
    let half = omega * wheel_base_m / 2.0;
    (u + half, u - half)
}

/// Eq 6–7: u = (v_R + v_L)/2, ω = (v_R − v_L)/l.
pub fn twist(v_right: f64, v_left: f64, wheel_base_m: f64) -> (f64, f64) {
    ((v_right + v_left) / 2.0, (v_right - v_left) / wheel_base_m)
}

/// The servo's state: the virtual velocity ẋ_s of the control point and the
/// last command, for the acceleration limits.
#[derive(Debug, Clone)]
pub struct Servo {
    limits: Limits,
    offset_m: f64,
    wheel_base_m: f64,
    velocity: Vector2<f64>,
    last: DriveCommand,
    reversing: bool,
    envelope: SpeedEnvelope,
}

/// |cos| of the angle between the request and the heading beyond which the
/// control point changes ends: behind when the request is more than 120°
/// off the heading, ahead again when it is less than 60° off.
const REVERSE_COS: f64 = 0.5;

/// Slowest request that moves the control point behind (m/s): a robot
/// pressed against an obstacle sees small requests flip back and forth,
/// and must not flip its turning direction with them.
const REVERSE_MIN_SPEED_MPS: f64 = 0.05;

impl Servo {
    /// A servo for a base with the given limits (see [`Limits::validate`]),
    /// control-point offset `b` and wheel base, starting at rest.
    pub fn new(limits: Limits, offset_m: f64, wheel_base_m: f64) -> Self {
        Servo {
            limits,
            offset_m: offset_m.max(1e-3),
            wheel_base_m,
            velocity: Vector2::zeros(),
            last: DriveCommand::default(),
            reversing: false,
            envelope: SpeedEnvelope::UNLIMITED,
        }
    }

    /// ẋ_s, the control point's velocity as the impedance sees it (world frame).
    pub fn velocity(&self) -> Vector2<f64> {
        self.velocity
    }

    /// Bounds the translation speed from now on (see [`super::guard`]).
    /// The bound is applied after the acceleration limits: approaching an
    /// obstacle, the guard wins.
    pub fn set_envelope(&mut self, envelope: SpeedEnvelope) {
        self.envelope = envelope;
    }

    /// The command of the last step.
    pub fn last(&self) -> DriveCommand {
        self.last
    }

    /// One servo period: integrates the virtual dynamics over `dt` from the
    /// current virtual velocity and drives the base towards it.
    pub fn step(&mut self, dynamics: &VirtualDynamics, heading: f64, dt: f64) -> DriveCommand {
        let dt = usable_period(dt);
        let wanted = dynamics.integrate(self.velocity, dt);
        self.track(wanted, heading, dt)
    }

    /// One servo period that brakes towards standstill at `decel` (m/s²),
    /// whatever the planner asks: the watchdog's and e-stop's path.
    pub fn brake(&mut self, decel: f64, heading: f64, dt: f64) -> DriveCommand {
        let dt = usable_period(dt);
        let speed = self.velocity.norm();
        let slower = (speed - decel * dt).max(0.0);
        let wanted = if speed > 0.0 {
            self.velocity * (slower / speed)
        } else {
            Vector2::zeros()
        };
        self.track(wanted, heading, dt)
    }

    /// One servo period that brakes the translation at `decel` (m/s²) and
    /// turns on the spot at `omega` (rad/s, within the turn limits): what a
    /// robot stopped for stale sonar may still do, since turning sweeps no
    /// new ground.
    pub fn turn_in_place(&mut self, omega: f64, decel: f64, heading: f64, dt: f64) -> DriveCommand {
        let dt = usable_period(dt);
        let heading_ok = if heading.is_finite() { heading } else { 0.0 };
        let h = Vector2::new(heading_ok.cos(), heading_ok.sin());
        let n = Vector2::new(-h.y, h.x);
        let offset = if self.reversing { -self.offset_m } else { self.offset_m };
        let omega = if omega.is_finite() { omega } else { 0.0 };
        let u = step_towards(self.last.u, 0.0, decel.max(0.0) * dt);
        // P moves sideways at ω·b, and along the heading only as u brakes.
        self.track(h * u + n * omega * offset, heading, dt)
    }

    /// Drives the control point towards `wanted` (world frame) within limits.
    fn track(&mut self, wanted: Vector2<f64>, heading: f64, dt: f64) -> DriveCommand {
        let l = &self.limits;
        // Without a heading there is no direction to drive in, and a
        // non-finite request is no request: brake to a stop.
        let lost = !heading.is_finite() || !wanted.iter().all(|c| c.is_finite());
        let heading = if heading.is_finite() { heading } else { 0.0 };
        let h = Vector2::new(heading.cos(), heading.sin());
        let n = Vector2::new(-h.y, h.x);
        let wanted = if lost { Vector2::zeros() } else { wanted };
        let along = wanted.dot(&h);
        let speed = wanted.norm();
        if along < -REVERSE_COS * speed && speed >= REVERSE_MIN_SPEED_MPS {
            self.reversing = true;
        } else if along > REVERSE_COS * speed {
            self.reversing = false;
        }
        let offset = if self.reversing { -self.offset_m } else { self.offset_m };

        let u_max = l.max_speed_mps;
        let w_max = l.max_turn_rate_rps;
        let mut u = along.clamp(-u_max, u_max);
        let mut omega = (wanted.dot(&n) / offset).clamp(-w_max, w_max);
        u = step_towards(self.last.u, u, l.max_accel_mps2 * dt);
        omega = step_towards(self.last.omega, omega, l.max_turn_accel_rps2 * dt);
        u = self.envelope.clamp(u);

        let (mut v_right, mut v_left) = wheel_speeds(u, omega, self.wheel_base_m);
        let fastest = v_right.abs().max(v_left.abs());
        if fastest > l.max_wheel_speed_mps {
            let k = l.max_wheel_speed_mps / fastest;
            (u, omega, v_right, v_left) = (u * k, omega * k, v_right * k, v_left * k);
        }

        self.velocity = u * h + omega * offset * n;
        self.last = DriveCommand {
            u,
            omega,
            v_right,
            v_left,
        };
        self.last
    }
}

/// A servo period that is safe to compute with: a negative, NaN or
/// infinite period (a clock gone wrong) counts as no time at all.
fn usable_period(dt: f64) -> f64 {
    if dt.is_finite() && dt > 0.0 { dt } else { 0.0 }
}

/// Moves `from` towards `to` by at most `max_step`.
fn step_towards(from: f64, to: f64, max_step: f64) -> f64 {
    from + (to - from).clamp(-max_step, max_step)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Limits {
        Limits {
            max_speed_mps: 1.0,
            max_accel_mps2: 100.0,
            max_turn_rate_rps: 2.0,
            max_turn_accel_rps2: 100.0,
            max_wheel_speed_mps: 10.0,
        }
    }

    fn pull(v: Vector2<f64>) -> VirtualDynamics {
        // Strong damping towards v: settles within one step.
        VirtualDynamics {
            drive: v * 1e6,
            damping: 1e6,
            mass: 1.0,
        }
    }

    #[test]
    fn eq6_7_round_trip_with_hand_numbers() {
        let (r, l) = wheel_speeds(0.5, 1.0, 0.4);
        assert_eq!((r, l), (0.7, 0.3));
        let (u, w) = twist(0.7, 0.3, 0.4);
        assert!((u - 0.5).abs() < 1e-12 && (w - 1.0).abs() < 1e-12);
    }

    #[test]
    fn forward_request_drives_straight() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        let c = s.step(&pull(Vector2::new(0.5, 0.0)), 0.0, 0.01);
        assert!((c.u - 0.5).abs() < 1e-9 && c.omega.abs() < 1e-9);
    }

    #[test]
    fn sideways_request_turns_in_place_and_backwards_reverses() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        let c = s.step(&pull(Vector2::new(0.0, 0.2)), 0.0, 0.01);
        assert!(c.u.abs() < 1e-9);
        assert!((c.omega - 1.0).abs() < 1e-9, "0.2 m/s at b = 0.2 m is 1 rad/s");
        let mut s = Servo::new(limits(), 0.2, 0.35);
        let c = s.step(&pull(Vector2::new(-0.3, 0.0)), 0.0, 0.01);
        assert!((c.u + 0.3).abs() < 1e-9);
    }

    #[test]
    fn asked_to_back_away_it_reverses_straight_instead_of_turning_round() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        // Away and a little to the left: a front control point would turn
        // the robot left towards the request; a rear one turns it right so
        // the back faces the request.
        let c = s.step(&pull(Vector2::new(-0.3, 0.05)), 0.0, 0.01);
        assert!(c.u < -0.29, "{c:?}");
        assert!(c.omega < 0.0, "the tail swings towards the request: {c:?}");
        // It keeps reversing while the request stays behind.
        let mut heading = 0.0;
        for _ in 0..200 {
            let c = s.step(&pull(Vector2::new(-0.3, 0.05)), heading, 0.01);
            heading += c.omega * 0.01;
        }
        assert!(s.last().u < 0.0);
        assert!(heading.abs() < 0.5, "no turning round: heading {heading}");
    }

    #[test]
    fn limits_hold_whatever_is_asked_and_the_velocity_does_not_wind_up() {
        let mut l = limits();
        l.max_accel_mps2 = 1.0;
        l.max_wheel_speed_mps = 0.8;
        let mut s = Servo::new(l, 0.2, 0.35);
        for _ in 0..500 {
            let c = s.step(&pull(Vector2::new(50.0, 80.0)), 0.3, 0.01);
            assert!(c.u.abs() <= 1.0 + 1e-12 && c.omega.abs() <= 2.0 + 1e-12);
            assert!(c.v_right.abs() <= 0.8 + 1e-12 && c.v_left.abs() <= 0.8 + 1e-12);
        }
        // The virtual velocity is what the base can do, not the request.
        assert!(s.velocity().norm() < 1.0);
        let mut s = Servo::new(l, 0.2, 0.35);
        let c = s.step(&pull(Vector2::new(1.0, 0.0)), 0.0, 0.1);
        assert!((c.u - 0.1).abs() < 1e-12, "1 m/s² for 0.1 s");
    }

    /// A servo driving at 0.5 m/s with an acceleration limit of 1 m/s².
    fn moving() -> Servo {
        let mut l = limits();
        l.max_accel_mps2 = 1.0;
        let mut s = Servo::new(l, 0.2, 0.35);
        for _ in 0..100 {
            s.step(&pull(Vector2::new(0.5, 0.0)), 0.0, 0.01);
        }
        assert!((s.last().u - 0.5).abs() < 1e-9);
        s
    }

    #[test]
    fn a_lost_heading_brakes_the_base_to_a_stop() {
        let mut s = moving();
        let c = s.step(&pull(Vector2::new(0.5, 0.2)), f64::NAN, 0.01);
        assert!((c.u - 0.49).abs() < 1e-9, "braking at the 1 m/s² limit: {c:?}");
        for _ in 0..60 {
            s.step(&pull(Vector2::new(0.5, 0.2)), f64::NAN, 0.01);
        }
        assert_eq!((s.last().u, s.last().omega), (0.0, 0.0));
    }

    #[test]
    fn a_clock_gone_wrong_changes_nothing_and_does_not_panic() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        let moving = s.step(&pull(Vector2::new(0.5, 0.0)), 0.0, 0.01);
        for dt in [-0.01, f64::NAN, f64::INFINITY, 0.0] {
            let c = s.step(&pull(Vector2::new(-1.0, 0.0)), 0.0, dt);
            assert_eq!(c.u, moving.u, "dt = {dt}");
        }
    }

    #[test]
    fn non_finite_dynamics_brake_the_base_to_a_stop() {
        let mut s = moving();
        let bad = VirtualDynamics {
            drive: Vector2::new(f64::NAN, 0.0),
            damping: 1.0,
            mass: 1.0,
        };
        let c = s.step(&bad, 0.0, 0.01);
        assert!((c.u - 0.49).abs() < 1e-9, "braking at the 1 m/s² limit: {c:?}");
        for _ in 0..60 {
            s.step(&bad, 0.0, 0.01);
        }
        assert_eq!(s.last().u, 0.0);
    }

    #[test]
    fn brake_decelerates_at_the_given_rate_to_a_stop() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        s.step(&pull(Vector2::new(1.0, 0.0)), 0.0, 0.01);
        let c = s.brake(2.0, 0.0, 0.1);
        assert!((c.u - 0.8).abs() < 1e-9);
        for _ in 0..10 {
            s.brake(2.0, 0.0, 0.1);
        }
        assert_eq!(s.last().u, 0.0);
    }

    #[test]
    fn turn_in_place_stops_translating_and_turns_within_limits() {
        let mut s = Servo::new(limits(), 0.2, 0.35);
        s.step(&pull(Vector2::new(0.5, 0.0)), 0.0, 0.01);
        assert!(s.last().u > 0.4);
        for _ in 0..20 {
            s.turn_in_place(5.0, 100.0, 0.0, 0.01);
        }
        let c = s.last();
        assert_eq!(c.u, 0.0, "no translation: {c:?}");
        assert_eq!(c.omega, 2.0, "clamped to the turn limit: {c:?}");
        assert!((c.v_right + c.v_left).abs() < 1e-12);
        let c = s.turn_in_place(f64::NAN, 100.0, 0.0, 0.01);
        assert!(c.omega < 2.0, "a NaN request slows the turn: {c:?}");
    }
}
