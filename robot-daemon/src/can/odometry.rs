//! Odometry from the drive module's encoders and the IMU's gyro (seed eq
//! 6–9), stepped with each frame and the time it was read: no clock, no bus.
//!
//! Each ENCODERS frame gives the cumulative, wrapping i32 count of each
//! wheel. The increment since the previous frame (`wrapping_sub`, so the
//! counters may wrap at ±2³¹ any number of times) gives each wheel's
//! travel, Δs_R and Δs_L; eq 6 makes the centre's travel Δs = (Δs_R + Δs_L)/2
//! and eq 7 the turn Δθ = (Δs_R − Δs_L)/l. Eq 8–9 are integrated with the
//! exact arc of a constant (u, ω) over the increment
//! ([`sim_robot::plant::advance_pose`], the plant's own integrator).
//!
//! **Heading.** The seed computes ω "using each encoder data of wheel and
//! gyro sensor". Here the turn of each increment is the gyro's, integrated
//! over the GYRO frames since the previous ENCODERS frame, whenever the
//! gyro is fresh (a sample within [`OdometryConfig::gyro_timeout_s`]) and
//! none of its samples were lost in between; otherwise, and with
//! [`HeadingSource::Encoders`], the encoders' eq 7. The gyro does not see
//! wheel slip, which is what turns encoder headings away from the truth on
//! a real floor; the encoders do not drift while the robot stands. So an
//! increment in which neither wheel moved a single tick turns nothing,
//! whatever the gyro says: its bias does not rotate a robot at rest.
//! Optionally a compass sample pulls the heading towards the compass by a
//! fraction [`OdometryConfig::compass_gain`] of the difference (a slow
//! complementary filter, off by default: it is right only where the
//! odometry frame's x axis points east and no steel bends the field).
//!
//! **Absurd increments.** An increment that would need a wheel faster than
//! [`OdometryConfig::max_speed_mps`] over the time since the previous frame
//! is a fault: a corrupted frame, a reset module or counters that jumped.
//! It is not integrated, the new counts become the reference, and the
//! caller is told ([`EncoderJump`]). That time is taken as at least one
//! encoder period (frames read in one drain share a read time) and at most
//! [`JUMP_SPAN_PERIODS`]: the drive sends every period and skips the ones
//! it missed, so a longer gap is lost frames or a silent drive, not more
//! time in which the wheels could honestly have travelled. Judged over the
//! whole gap, a drive that browned out after 3 m, was silent for 1 s and
//! came back counting from 0 passed as 3 m of motion backwards (5 m/s ×
//! 1 s allows 5 m).
//!
//! **Re-baselining.** [`Odometry::rebaseline`] forgets the last counts, so
//! the next frame only sets the reference: the caller does it when the
//! drive module boots (its counters restarted) and on the first frame
//! after the drive was silent (whatever the wheels did meanwhile is not to
//! be trusted to one increment; the pose loses it, at most the braking
//! distance of a base that a silence fault stops). [`Odometry::gyro_restarted`]
//! does the same for the gyro's sequence when the IMU boots.

use nalgebra::Isometry2;
use serde::Deserialize;
use sim_robot::plant::{advance_pose, wrap_angle};

/// Where each increment's turn comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HeadingSource {
    /// The gyro while it is fresh, the encoders otherwise (the seed's).
    #[default]
    Gyro,
    /// The encoders only (eq 7).
    Encoders,
}

/// Odometry parameters: the base's geometry and what counts as absurd.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryConfig {
    /// Encoder ticks per metre of wheel travel (20 000 on the simulated base).
    pub ticks_per_m: f64,
    /// Distance between the wheels, l in eq 7 (m).
    pub wheel_base_m: f64,
    /// A wheel increment faster than this is a fault, not motion (m/s):
    /// 5 m/s is several times what any teleoperated indoor base reaches.
    pub max_speed_mps: f64,
    /// Nominal time between ENCODERS frames (s), 10 ms in the frame map:
    /// the shortest time an increment is judged over, since frames read in
    /// one drain all carry the same read time.
    pub encoder_period_s: f64,
    /// Nominal time between GYRO frames (s), 10 ms in the frame map: each
    /// sample's rate is integrated over one period.
    pub gyro_period_s: f64,
    /// The gyro is fresh if its newest sample was read at most this long
    /// ago (s).
    pub gyro_timeout_s: f64,
    /// Where the turn comes from.
    pub heading: HeadingSource,
    /// Fraction of the compass-minus-odometry heading difference applied
    /// per valid compass sample, in [0, 1]; 0 (the default) ignores the
    /// compass.
    pub compass_gain: f64,
}

impl Default for OdometryConfig {
    /// The simulated base: 20 000 ticks/m, the seed's 0.35 m wheel base,
    /// 100 Hz encoders and gyro, the gyro for the heading, no compass.
    fn default() -> Self {
        OdometryConfig {
            ticks_per_m: 20_000.0,
            wheel_base_m: 0.35,
            max_speed_mps: 5.0,
            encoder_period_s: 0.01,
            gyro_period_s: 0.01,
            gyro_timeout_s: 0.05,
            heading: HeadingSource::Gyro,
            compass_gain: 0.0,
        }
    }
}

/// The odometry parameters cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("odometry: `{name}` = {value} {why}")]
pub struct InvalidOdometryConfig {
    /// The parameter.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// What it must be.
    pub why: &'static str,
}

impl OdometryConfig {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), InvalidOdometryConfig> {
        for (name, value) in [
            ("ticks_per_m", self.ticks_per_m),
            ("wheel_base_m", self.wheel_base_m),
            ("max_speed_mps", self.max_speed_mps),
            ("encoder_period_s", self.encoder_period_s),
            ("gyro_period_s", self.gyro_period_s),
            ("gyro_timeout_s", self.gyro_timeout_s),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(InvalidOdometryConfig {
                    name,
                    value,
                    why: "must be positive and finite",
                });
            }
        }
        if !(0.0..=1.0).contains(&self.compass_gain) {
            return Err(InvalidOdometryConfig {
                name: "compass_gain",
                value: self.compass_gain,
                why: "must be in [0, 1]",
            });
        }
        Ok(())
    }
}

/// An encoder increment the base cannot have made; not integrated.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error(
    "encoder jump: right {right_m:.3} m, left {left_m:.3} m in one frame, over the {limit_m:.3} m the base can travel"
)]
pub struct EncoderJump {
    /// Right wheel increment (m).
    pub right_m: f64,
    /// Left wheel increment (m).
    pub left_m: f64,
    /// The most either wheel could have travelled (m).
    pub limit_m: f64,
}

/// The pose integrated from encoder and gyro frames.
#[derive(Debug, Clone)]
pub struct Odometry {
    config: OdometryConfig,
    pose: Isometry2<f64>,
    last: Option<Counts>,
    gyro: GyroState,
    gyro_turns: u64,
    encoder_turns: u64,
    rebaselines: u64,
}

#[derive(Debug, Clone, Copy)]
struct Counts {
    right: i32,
    left: i32,
    read_s: f64,
}

/// The gyro's turn since the previous encoder increment.
#[derive(Debug, Clone, Copy, Default)]
struct GyroState {
    last_seq: Option<u8>,
    last_read_s: Option<f64>,
    turn_rad: f64,
    /// A sample was lost (or the gyro was stale) since the previous
    /// increment: `turn_rad` does not cover it all.
    partial: bool,
}

/// More lost GYRO samples than this in a row and the gap is not filled in.
const MAX_GYRO_GAP: u8 = 5;

/// An encoder increment is judged over at most this many encoder periods
/// (see the module's doc): 3 periods at 5 m/s is 15 cm, more than a 1.5 m/s
/// base covers in the 5 periods the drive may be silent before the backend
/// re-baselines instead.
pub const JUMP_SPAN_PERIODS: f64 = 3.0;

impl Odometry {
    /// Odometry at `start`, with no encoder reading yet (the first frame
    /// only sets the reference counts).
    pub fn new(config: OdometryConfig, start: Isometry2<f64>) -> Result<Odometry, InvalidOdometryConfig> {
        config.validate()?;
        Ok(Odometry {
            config,
            pose: start,
            last: None,
            gyro: GyroState::default(),
            gyro_turns: 0,
            encoder_turns: 0,
            rebaselines: 0,
        })
    }

    /// The parameters.
    pub fn config(&self) -> &OdometryConfig {
        &self.config
    }

    /// The pose now.
    pub fn pose(&self) -> Isometry2<f64> {
        self.pose
    }

    /// Increments whose turn came from the gyro and from the encoders.
    pub fn turn_sources(&self) -> (u64, u64) {
        (self.gyro_turns, self.encoder_turns)
    }

    /// Times [`Odometry::rebaseline`] forgot counts it had.
    pub fn rebaselines(&self) -> u64 {
        self.rebaselines
    }

    /// Forgets the last encoder counts: the next ENCODERS frame only sets
    /// the reference and moves nothing. For a drive that booted (its
    /// counters restarted from 0) or came back from a silence.
    pub fn rebaseline(&mut self) {
        if self.last.take().is_some() {
            self.rebaselines += 1;
        }
    }

    /// The IMU booted: its GYRO seq restarted, so the next sample starts a
    /// new sequence (a gap across the reset is neither filled in nor
    /// trusted), and the next increment's turn is the encoders'.
    pub fn gyro_restarted(&mut self) {
        self.gyro.last_seq = None;
        self.gyro.partial = true;
    }

    /// An ENCODERS frame read at `now_s`: integrates the increment since
    /// the previous one, or refuses it as absurd.
    pub fn encoders(&mut self, right: i32, left: i32, now_s: f64) -> Result<(), EncoderJump> {
        let counts = Counts {
            right,
            left,
            read_s: now_s,
        };
        let Some(last) = self.last.replace(counts) else {
            self.take_gyro_turn(now_s);
            return Ok(());
        };
        let ticks = |now: i32, then: i32| f64::from(now.wrapping_sub(then));
        let right_m = ticks(right, last.right) / self.config.ticks_per_m;
        let left_m = ticks(left, last.left) / self.config.ticks_per_m;
        let period = self.config.encoder_period_s;
        // `max` first: a NaN gap is judged over one period.
        let span_s = (now_s - last.read_s).max(period).min(JUMP_SPAN_PERIODS * period);
        let limit_m = self.config.max_speed_mps * span_s;
        let gyro_turn = self.take_gyro_turn(now_s);
        if right_m.abs() > limit_m || left_m.abs() > limit_m {
            return Err(EncoderJump {
                right_m,
                left_m,
                limit_m,
            });
        }
        let travel = (right_m + left_m) / 2.0;
        let turn = if right == last.right && left == last.left {
            0.0
        } else if let Some(g) = gyro_turn {
            self.gyro_turns += 1;
            g
        } else {
            self.encoder_turns += 1;
            (right_m - left_m) / self.config.wheel_base_m
        };
        self.pose = advance_pose(&self.pose, travel, turn, 1.0);
        Ok(())
    }

    /// A GYRO frame read at `now_s`: its rate over one gyro period joins
    /// the turn of the next encoder increment. Lost samples (a gap in
    /// `seq`) up to five (`MAX_GYRO_GAP`) are filled in with this one's rate; a
    /// longer gap, or a repeated `seq`, leaves the next increment to the
    /// encoders. Non-finite rates are ignored.
    pub fn gyro(&mut self, yaw_rate_rps: f64, seq: u8, now_s: f64) {
        if !yaw_rate_rps.is_finite() {
            self.gyro.partial = true;
            return;
        }
        let g = &mut self.gyro;
        let stale = g.last_read_s.is_none_or(|t| now_s - t > self.config.gyro_timeout_s);
        let samples = match g.last_seq {
            Some(last) if !stale => match seq.wrapping_sub(last) {
                0 => {
                    // A repeat: nothing new, but the sequence is suspect.
                    g.partial = true;
                    return;
                }
                n if n <= MAX_GYRO_GAP => n,
                _ => {
                    g.partial = true;
                    1
                }
            },
            _ => {
                g.partial = true;
                1
            }
        };
        g.last_seq = Some(seq);
        g.last_read_s = Some(now_s);
        g.turn_rad += yaw_rate_rps * self.config.gyro_period_s * f64::from(samples);
    }

    /// A COMPASS frame: with a non-zero gain, a valid heading pulls the
    /// odometry's heading towards it (shortest way round).
    pub fn compass(&mut self, heading_rad: f64, valid: bool) {
        if !(valid && heading_rad.is_finite()) || self.config.compass_gain == 0.0 {
            return;
        }
        let theta = self.pose.rotation.angle();
        let pull = self.config.compass_gain * wrap_angle(heading_rad - theta);
        self.pose = Isometry2::new(self.pose.translation.vector, wrap_angle(theta + pull));
    }

    /// The gyro's turn since the previous increment, if it may be used for
    /// this one, and a fresh start for the next.
    fn take_gyro_turn(&mut self, now_s: f64) -> Option<f64> {
        let g = self.gyro;
        self.gyro.turn_rad = 0.0;
        self.gyro.partial = false;
        let fresh = g.last_read_s.is_some_and(|t| now_s - t <= self.config.gyro_timeout_s);
        (self.config.heading == HeadingSource::Gyro && fresh && !g.partial).then_some(g.turn_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    /// 10 000 ticks/m and a 0.5 m wheel base make the hand numbers round.
    fn config(heading: HeadingSource) -> OdometryConfig {
        OdometryConfig {
            ticks_per_m: 10_000.0,
            wheel_base_m: 0.5,
            heading,
            ..OdometryConfig::default()
        }
    }

    fn odometry(heading: HeadingSource) -> Odometry {
        Odometry::new(config(heading), Isometry2::identity()).unwrap()
    }

    /// Feeds `frames` encoder frames 10 ms apart, each adding `(dr, dl)`
    /// ticks, starting from `(r0, l0)` at `t0`; returns the last counts.
    fn drive(o: &mut Odometry, start: (i32, i32), step: (i32, i32), frames: usize, t0: f64) -> (i32, i32) {
        let (mut r, mut l) = start;
        for k in 0..frames {
            r = r.wrapping_add(step.0);
            l = l.wrapping_add(step.1);
            o.encoders(r, l, t0 + 0.01 * (k + 1) as f64).unwrap();
        }
        (r, l)
    }

    fn xyt(o: &Odometry) -> (f64, f64, f64) {
        let p = o.pose();
        (p.translation.x, p.translation.y, p.rotation.angle())
    }

    #[test]
    fn straight_line_is_eq_6() {
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(0, 0, 0.0).unwrap();
        // 100 ticks = 1 cm per frame on each wheel, 50 frames: 0.5 m.
        drive(&mut o, (0, 0), (100, 100), 50, 0.0);
        let (x, y, t) = xyt(&o);
        assert!(
            (x - 0.5).abs() < 1e-12 && y.abs() < 1e-12 && t.abs() < 1e-12,
            "{x} {y} {t}"
        );
    }

    #[test]
    fn pure_rotation_is_eq_7_and_stays_in_place() {
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(0, 0, 0.0).unwrap();
        // ±100 ticks = ±1 cm: Δθ = 0.02 m / 0.5 m = 0.04 rad per frame.
        drive(&mut o, (0, 0), (100, -100), 10, 0.0);
        let (x, y, t) = xyt(&o);
        assert!(x.abs() < 1e-12 && y.abs() < 1e-12, "{x} {y}");
        assert!((t - 0.4).abs() < 1e-12, "{t}");
    }

    #[test]
    fn an_arc_lies_on_its_circle() {
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(0, 0, 0.0).unwrap();
        // Right 1.2 cm, left 0.8 cm per frame: Δs = 1 cm, Δθ = 0.004 m /
        // 0.5 m = 0.008 rad, radius Δs/Δθ = 1.25 m. After 100 frames θ = 0.8
        // and the robot is at (R sin θ, R (1 − cos θ)).
        drive(&mut o, (0, 0), (120, 80), 100, 0.0);
        let (x, y, t) = xyt(&o);
        let r = 1.25;
        assert!((t - 0.8).abs() < 1e-12, "{t}");
        assert!((x - r * 0.8f64.sin()).abs() < 1e-12, "{x}");
        assert!((y - r * (1.0 - 0.8f64.cos())).abs() < 1e-12, "{y}");
    }

    #[test]
    fn counters_wrap_around_i32() {
        let mut o = odometry(HeadingSource::Encoders);
        let start = (i32::MAX - 49, i32::MIN + 49);
        o.encoders(start.0, start.1, 0.0).unwrap();
        // Right counts up through +2³¹, left down through −2³¹.
        drive(&mut o, start, (100, -100), 1, 0.0);
        let (x, y, t) = xyt(&o);
        assert!(
            x.abs() < 1e-12 && y.abs() < 1e-12 && (t - 0.04).abs() < 1e-12,
            "{x} {y} {t}"
        );
        // And straight ahead across the wrap.
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(i32::MAX, i32::MAX, 0.0).unwrap();
        o.encoders(i32::MIN + 99, i32::MIN + 99, 0.01).unwrap();
        let (x, _, _) = xyt(&o);
        assert!((x - 0.01).abs() < 1e-12, "{x}");
    }

    #[test]
    fn the_heading_follows_a_fresh_gyro_and_falls_back_to_the_encoders() {
        let mut o = odometry(HeadingSource::Gyro);
        o.encoders(0, 0, 0.0).unwrap();
        // The wheels say straight (slip on one side, say), the gyro says
        // 1 rad/s: each 10 ms increment turns 0.01 rad.
        let (mut r, mut l) = (0, 0);
        for k in 1..=10 {
            let t = 0.01 * k as f64;
            o.gyro(1.0, k as u8, t - 0.005);
            r += 100;
            l += 100;
            o.encoders(r, l, t).unwrap();
        }
        let (_, _, t) = xyt(&o);
        // The first sample starts the sequence (partial): nine increments
        // took the gyro's turn, the first the encoders' (none).
        assert!((t - 0.09).abs() < 1e-12, "{t}");
        assert_eq!(o.turn_sources(), (9, 1));
        // The gyro goes silent: after its timeout the encoders decide, and
        // they say straight on.
        drive(&mut o, (r, l), (100, 100), 20, 0.10);
        let (_, _, t2) = xyt(&o);
        assert!((t2 - 0.09).abs() < 1e-12, "{t2}");
        // Four more increments within the gyro's 50 ms (no new samples: no
        // turn), then sixteen from the encoders.
        assert_eq!(o.turn_sources(), (9 + 4, 1 + 16));

        // The same wheels with the encoders chosen ignore the gyro.
        let mut e = odometry(HeadingSource::Encoders);
        e.encoders(0, 0, 0.0).unwrap();
        e.gyro(1.0, 0, 0.005);
        e.encoders(100, 100, 0.01).unwrap();
        assert!(xyt(&e).2.abs() < 1e-15);
    }

    #[test]
    fn lost_gyro_samples_are_filled_in_and_a_standing_robot_does_not_turn() {
        let mut o = odometry(HeadingSource::Gyro);
        o.encoders(0, 0, 0.0).unwrap();
        o.gyro(0.5, 10, 0.001);
        o.encoders(0, 0, 0.01).unwrap();
        // At rest, a biased gyro turns nothing.
        for k in 1..=5u8 {
            o.gyro(0.5, 10 + k, 0.01 * f64::from(k) + 0.001);
            o.encoders(0, 0, 0.01 * f64::from(k) + 0.01).unwrap();
        }
        assert_eq!(xyt(&o).2, 0.0);
        // Moving, with seq 16 then 18 (17 lost): 0.5 rad/s over three
        // periods.
        o.gyro(0.5, 16, 0.061);
        o.gyro(0.5, 18, 0.065);
        o.encoders(100, 100, 0.07).unwrap();
        assert!((xyt(&o).2 - 0.015).abs() < 1e-12, "{}", xyt(&o).2);
    }

    #[test]
    fn an_absurd_jump_is_refused_and_the_next_increment_counts() {
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(1_000, 1_000, 0.0).unwrap();
        // 60 000 ticks = 6 m in 10 ms: 600 m/s.
        let e = o.encoders(61_000, 1_000, 0.01).unwrap_err();
        assert!(
            (e.right_m - 6.0).abs() < 1e-12 && (e.limit_m - 0.05).abs() < 1e-12,
            "{e:?}"
        );
        assert_eq!(o.pose(), Isometry2::identity());
        // The new counts are the reference: the next 1 cm integrates.
        o.encoders(61_100, 1_100, 0.02).unwrap();
        assert!((xyt(&o).0 - 0.01).abs() < 1e-12);
        // 4 cm in 10 ms is 4 m/s: allowed.
        o.encoders(61_500, 1_500, 0.03).unwrap();
        assert!((xyt(&o).0 - 0.05).abs() < 1e-12, "{}", xyt(&o).0);
        // 12 cm in 20 ms is 6 m/s; judged over the two periods: refused.
        let e = o.encoders(62_700, 2_700, 0.05).unwrap_err();
        assert!((e.limit_m - 0.10).abs() < 1e-12, "{e:?}");
        // 12 cm over 30 ms is 4 m/s: allowed.
        o.encoders(63_900, 3_900, 0.08).unwrap();
        assert!((xyt(&o).0 - 0.17).abs() < 1e-12, "{}", xyt(&o).0);
    }

    /// Review finding: the jump limit grew with the silence before a frame
    /// (5 m/s × the gap), so a drive that browned out after 3 m, was silent
    /// for 1 s and came back counting from 0 was integrated as 3 m of
    /// motion backwards. The gap counts for at most three encoder periods.
    #[test]
    fn a_long_silence_does_not_widen_the_jump_limit() {
        let mut o = odometry(HeadingSource::Encoders);
        o.encoders(0, 0, 0.0).unwrap();
        // 3 m at 1 m/s: 100 ticks (1 cm) every 10 ms for 3 s.
        drive(&mut o, (0, 0), (100, 100), 300, 0.0);
        assert!((xyt(&o).0 - 3.0).abs() < 1e-9, "{}", xyt(&o).0);
        // Silent for 1 s, back at 0: −3 m against 5 m/s × 30 ms = 0.15 m.
        let e = o.encoders(0, 0, 4.0).unwrap_err();
        assert!(
            (e.right_m + 3.0).abs() < 1e-12 && (e.limit_m - 0.15).abs() < 1e-12,
            "{e:?}"
        );
        assert!((xyt(&o).0 - 3.0).abs() < 1e-9, "{}", xyt(&o).0);
        // The counts from 0 are the reference now: 1 cm more is 3.01 m.
        o.encoders(100, 100, 4.01).unwrap();
        assert!((xyt(&o).0 - 3.01).abs() < 1e-9, "{}", xyt(&o).0);
        // 16 cm after a 1 s silence: refused (0.15 m), where the whole gap
        // would have allowed 5 m.
        assert!(o.encoders(1_700, 1_700, 5.01).is_err());
        assert!((xyt(&o).0 - 3.01).abs() < 1e-9, "{}", xyt(&o).0);
    }

    #[test]
    fn a_rebaseline_makes_the_next_frame_the_reference() {
        let mut o = odometry(HeadingSource::Encoders);
        // Nothing to forget yet.
        o.rebaseline();
        assert_eq!(o.rebaselines(), 0);
        o.encoders(0, 0, 0.0).unwrap();
        drive(&mut o, (0, 0), (100, 100), 300, 0.0);
        // The drive booted: its counters restart from 0, and the next
        // frame (even 10 ms later, which would be an absurd −3 m) moves
        // nothing, and is no fault.
        o.rebaseline();
        assert_eq!(o.rebaselines(), 1);
        o.encoders(0, 0, 3.01).unwrap();
        assert!((xyt(&o).0 - 3.0).abs() < 1e-9, "{}", xyt(&o).0);
        // Then it counts from there: 2 cm forward and a 0.04 rad turn
        // (right +2 cm, left 0: Δs = 1 cm, Δθ = 0.02 m / 0.5 m).
        o.encoders(200, 0, 3.02).unwrap();
        let (x, y, t) = xyt(&o);
        assert!((t - 0.04).abs() < 1e-12, "{t}");
        assert!((x - 3.0 - 0.25 * 0.04f64.sin()).abs() < 1e-9, "{x}");
        assert!((y - 0.25 * (1.0 - 0.04f64.cos())).abs() < 1e-9, "{y}");
    }

    #[test]
    fn a_gyro_restart_starts_a_new_sequence() {
        let mut o = odometry(HeadingSource::Gyro);
        o.encoders(0, 0, 0.0).unwrap();
        o.gyro(1.0, 250, 0.001);
        o.encoders(100, 100, 0.01).unwrap();
        o.gyro(1.0, 251, 0.011);
        o.encoders(200, 200, 0.02).unwrap();
        // One increment from the gyro (0.01 rad), the first the encoders'.
        assert_eq!(o.turn_sources(), (1, 1));
        // Without the restart, seq 0 after 251 reads as four lost samples
        // and is filled in: 0.05 rad for one 10 ms increment.
        let mut filled = o.clone();
        filled.gyro(1.0, 0, 0.021);
        filled.encoders(300, 300, 0.03).unwrap();
        assert!((xyt(&filled).2 - 0.06).abs() < 1e-12, "{}", xyt(&filled).2);
        // The IMU booted: seq 0 starts a sequence, this increment's turn is
        // the encoders' (none), the next the gyro's again.
        o.gyro_restarted();
        o.gyro(1.0, 0, 0.021);
        o.encoders(300, 300, 0.03).unwrap();
        assert!((xyt(&o).2 - 0.01).abs() < 1e-12, "{}", xyt(&o).2);
        o.gyro(1.0, 1, 0.031);
        o.encoders(400, 400, 0.04).unwrap();
        assert!((xyt(&o).2 - 0.02).abs() < 1e-12, "{}", xyt(&o).2);
        assert_eq!(o.turn_sources(), (2, 2));
    }

    #[test]
    fn the_compass_pulls_only_when_asked() {
        let mut o = odometry(HeadingSource::Encoders);
        o.compass(1.0, true);
        assert_eq!(xyt(&o).2, 0.0);
        let mut c = Odometry::new(
            OdometryConfig {
                compass_gain: 0.1,
                ..config(HeadingSource::Encoders)
            },
            Isometry2::new(Vector2::new(1.0, 2.0), 3.0),
        )
        .unwrap();
        // From 3.0 to −3.0 the short way is +0.283 rad through ±π.
        c.compass(-3.0, true);
        let (x, y, t) = xyt(&c);
        let short = std::f64::consts::TAU - 6.0;
        assert!(
            (x, y) == (1.0, 2.0) && (t - wrap_angle(3.0 + 0.1 * short)).abs() < 1e-12,
            "{t}"
        );
        c.compass(0.0, false);
        assert!((xyt(&c).2 - t).abs() < 1e-15);
        assert!(
            Odometry::new(
                OdometryConfig {
                    compass_gain: 2.0,
                    ..config(HeadingSource::Gyro)
                },
                Isometry2::identity()
            )
            .is_err()
        );
    }
}
