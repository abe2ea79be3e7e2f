//! The operator's side of a session, pure: builds each command from the
//! stick (GPP, eq 1–2), reads each feedback into link statistics and the
//! force to render (eq 4–5, faded when feedback goes stale), and sums it
//! all up in a report. Times are seconds on the operator's clock, passed in.

use hdrhistogram::Histogram;
use nalgebra::{Isometry2, Vector2};
use serde::Serialize;
use teleop_protocol::operator_to_robot::Command;
use teleop_protocol::robot_to_operator::{Feedback, Pong, Status, Welcome};
use teleop_protocol::{Role, micros};

use crate::delay::{DelayShaping, RttEstimate};
use crate::gpp::{GppGains, setpoint};
use crate::haptics::{Saturation, torque};
use crate::input::{Stick, View};

/// How the robot's force becomes joystick torque, and when it fades.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HapticConfig {
    /// K_b of eq 4 (torque units per N).
    pub k_b: f64,
    /// x_max of eq 5: the largest torque the motors give (1 = full scale).
    pub x_max: f64,
    /// Per axis (eq 5 as printed) or along the force.
    pub saturation: Saturation,
    /// Feedback older than this is stale: the torque starts to fade (s).
    pub stale_after_s: f64,
    /// Time over which a stale force fades to zero (s).
    pub fade_s: f64,
}

impl Default for HapticConfig {
    /// Full scale at 20 N, the force of an obstacle about 1.3 springs deep;
    /// the direction is kept. Stale after 150 ms (seven feedback periods at
    /// 50 Hz, past any jitter a working link has), gone 250 ms later: the
    /// operator never feels a force that no longer exists.
    fn default() -> Self {
        HapticConfig {
            k_b: 0.05,
            x_max: 1.0,
            saturation: Saturation::PreserveDirection,
            stale_after_s: 0.15,
            fade_s: 0.25,
        }
    }
}

/// The torque to render now.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Torque {
    /// τ_b, joystick frame = robot frame (x forward, y left).
    pub tau: [f64; 2],
    /// K_b·F_b was beyond x_max and was saturated.
    pub saturated: bool,
    /// 1 with fresh feedback, falling to 0 as it goes stale.
    pub fade: f64,
}

/// What the status line shows.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkStatus {
    /// Newest network round trip (ms).
    pub rtt_ms: Option<f64>,
    /// Commands that never took effect (fraction).
    pub loss_up: f64,
    /// Feedback that never arrived (fraction).
    pub loss_down: f64,
    /// Age of the command the robot was applying at its newest feedback (ms).
    pub command_age_ms: Option<f64>,
    /// Newest F_b (N).
    pub force_n: f64,
    /// Seconds since the newest feedback.
    pub feedback_age_s: Option<f64>,
    /// Newest status bits.
    pub status: Status,
}

/// The session's numbers, written by `--report`.
#[derive(Debug, Clone, Serialize)]
pub struct DriveReport {
    /// The session id the robot gave.
    pub session_id: String,
    /// The robot's name.
    pub robot_name: String,
    /// Seconds from welcome to the end.
    pub duration_s: f64,
    /// Commands sent.
    pub commands_sent: u64,
    /// Commands the robot applied.
    pub commands_applied: u64,
    /// Commands the robot refused (all sessions).
    pub commands_rejected: u64,
    /// Feedback datagrams received.
    pub feedback_received: u64,
    /// Network round trip Command→Feedback minus the hold at the robot (ms).
    pub rtt_ms: RttSummary,
    /// Uplink loss (fraction of commands sent that were never applied).
    pub loss_up: f64,
    /// Downlink loss (fraction of feedback the robot sent that never arrived).
    pub loss_down: f64,
    /// Time the robot's watchdog was tripped while we were connected (s):
    /// feedback saying so, and silences longer than the command timeout.
    pub watchdog_tripped_s: f64,
    /// Largest |F_b| received (N).
    pub peak_force_n: f64,
    /// Largest |τ_b| rendered.
    pub peak_torque: f64,
    /// Contact onsets the robot reported (the simulator's ground truth).
    pub contacts: u32,
    /// The robot's newest odometry pose: x, y (m), heading (rad).
    pub final_pose: Option<[f64; 3]>,
    /// Undecodable datagrams received.
    pub undecodable: u64,
}

/// Round-trip percentiles (ms).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct RttSummary {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

/// The operator's state of one session.
pub struct Link {
    welcome: Welcome,
    gpp: GppGains,
    haptics: HapticConfig,
    started_s: f64,
    seq: u64,
    sent: u64,
    rtt_us: Histogram<u64>,
    newest_rtt_s: Option<f64>,
    echoed: u64,
    received: u64,
    newest_feedback_seq: u64,
    last: Option<(Feedback, f64)>,
    watchdog_s: f64,
    peak_force: f64,
    peak_torque: f64,
    pongs: std::collections::VecDeque<ClockOffset>,
    undecodable: u64,
    shaping: Option<DelayShaping>,
    rtt: RttEstimate,
}

/// The robot's clock relative to ours from one ping; the estimate in use
/// is the one with the shortest round trip (the least uncertain) of the
/// last [`CLOCK_WINDOW_S`], so drift and a changed path are followed.
#[derive(Debug, Clone, Copy)]
struct ClockOffset {
    robot_minus_operator_s: f64,
    rtt_s: f64,
    at_s: f64,
}

/// How long a ping's clock offset is kept (s).
pub const CLOCK_WINDOW_S: f64 = 60.0;

impl Link {
    /// A session that the robot welcomed at `now_s`. Full stick asks for the
    /// robot's top speed (K_m = max speed); K_v = 1; T3 as the robot says.
    pub fn new(welcome: Welcome, haptics: HapticConfig, now_s: f64) -> Link {
        let gpp = GppGains {
            k_m: welcome.limits.max_speed_mps,
            k_v: 1.0,
            period_s: welcome.periods.gpp_s,
        };
        Link {
            welcome,
            gpp,
            haptics,
            started_s: now_s,
            seq: 0,
            sent: 0,
            // Bounds 1 µs..60 s at 3 significant figures are valid constants.
            rtt_us: Histogram::new_with_bounds(1, 60_000_000, 3).expect("valid histogram bounds"),
            newest_rtt_s: None,
            echoed: 0,
            received: 0,
            newest_feedback_seq: 0,
            last: None,
            watchdog_s: 0.0,
            peak_force: 0.0,
            peak_torque: 0.0,
            pongs: std::collections::VecDeque::new(),
            undecodable: 0,
            shaping: None,
            rtt: RttEstimate::default(),
        }
    }

    /// This link with the delay-aware remedy ([`DelayShaping`]) on.
    pub fn with_delay_shaping(self, shaping: Option<DelayShaping>) -> Link {
        Link { shaping, ..self }
    }

    /// The round trip the remedy works with at `now_s` (s): the smoothed
    /// round trip, or the age of the newest feedback if that is longer.
    pub fn effective_rtt_s(&self, now_s: f64) -> Option<f64> {
        let age = self.last.as_ref().map(|(_, at)| now_s - at);
        match (self.rtt.get(), age) {
            (Some(rtt), Some(age)) => Some(rtt.max(age)),
            (rtt, _) => rtt,
        }
    }

    /// What the robot said about itself.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// How the force becomes torque.
    pub fn haptics(&self) -> HapticConfig {
        self.haptics
    }

    /// The robot's clock at `now_s` on ours (s), once a pong gave the offset.
    pub fn robot_time_s(&self, now_s: f64) -> Option<f64> {
        self.clock().map(|c| now_s + c.robot_minus_operator_s)
    }

    /// The GPP's gains.
    pub fn gpp(&self) -> GppGains {
        self.gpp
    }

    /// The command for this GPP period (eq 1–2), numbered and stamped.
    pub fn command(&mut self, now_s: f64, stick: &Stick) -> Command {
        let mut x_m = stick.x_m.map(|c| if c.is_finite() { c.clamp(-1.0, 1.0) } else { 0.0 });
        if let (Some(shaping), Some(rtt)) = (self.shaping, self.effective_rtt_s(now_s)) {
            let asked = self.gpp.k_m * x_m.norm();
            let cap = shaping.speed_cap(rtt);
            if asked > cap {
                x_m *= cap / asked;
            }
        }
        let s = setpoint(&self.gpp, x_m);
        self.seq += 1;
        self.sent += 1;
        Command {
            seq: self.seq,
            sent_at_us: micros(now_s),
            x_d: [s.x_d.x, s.x_d.y],
            v_d: [s.v_d.x, s.v_d.y],
            enable: stick.deadman,
        }
    }

    /// A feedback datagram arrived at `now_s`.
    pub fn on_feedback(&mut self, now_s: f64, feedback: Feedback) {
        if feedback.seq <= self.newest_feedback_seq {
            // Reordered or duplicated: count it, keep the newer state.
            self.received += 1;
            return;
        }
        self.received += 1;
        // The echo is the controller's command on the controller's clock:
        // an observer has no round trip or uplink of its own in it.
        if let Some(echo) = feedback.echo
            && self.welcome.role == Role::Controller
            && echo.seq > self.echoed
        {
            self.echoed = echo.seq;
            let rtt = now_s - echo.sent_at_us as f64 * 1e-6 - echo.hold_us as f64 * 1e-6;
            if rtt.is_finite() && rtt >= 0.0 {
                let _ = self.rtt_us.record((rtt * 1e6).max(1.0) as u64);
                self.newest_rtt_s = Some(rtt);
                self.rtt.sample(rtt);
            }
        }
        // A gap longer than the robot's command timeout tripped its
        // watchdog too, though no feedback could say so.
        if let Some((previous, at)) = &self.last
            && self.sent > 0
            && (previous.status.has(Status::WATCHDOG) || now_s - at > self.welcome.periods.command_timeout_s)
        {
            self.watchdog_s += now_s - at;
        }
        let force = Vector2::from(feedback.force).norm();
        if force.is_finite() {
            self.peak_force = self.peak_force.max(force);
        }
        self.newest_feedback_seq = feedback.seq;
        self.last = Some((feedback, now_s));
    }

    /// A datagram that did not decode.
    pub fn on_undecodable(&mut self) {
        self.undecodable += 1;
    }

    /// A pong arrived at `now_s`.
    pub fn on_pong(&mut self, now_s: f64, pong: &Pong) {
        let sent = pong.ping_sent_at_us as f64 * 1e-6;
        let rtt_s = now_s - sent;
        if rtt_s.is_nan() || rtt_s < 0.0 {
            return;
        }
        let offset = pong.robot_time_us as f64 * 1e-6 - (sent + rtt_s / 2.0);
        self.pongs.push_back(ClockOffset {
            robot_minus_operator_s: offset,
            rtt_s,
            at_s: now_s,
        });
        while self.pongs.front().is_some_and(|p| now_s - p.at_s > CLOCK_WINDOW_S) {
            self.pongs.pop_front();
        }
    }

    /// The clock offset in use: the shortest round trip in the window.
    fn clock(&self) -> Option<ClockOffset> {
        self.pongs.iter().copied().min_by(|a, b| a.rtt_s.total_cmp(&b.rtt_s))
    }

    /// Whether the robot has echoed the last command sent (or none was):
    /// the counts in its newest feedback are then final for a session
    /// that has stopped sending.
    pub fn caught_up(&self) -> bool {
        self.echoed >= self.seq
    }

    /// The newest feedback and when it arrived.
    pub fn last_feedback(&self) -> Option<(&Feedback, f64)> {
        self.last.as_ref().map(|(f, t)| (f, *t))
    }

    /// The robot's newest odometry pose.
    pub fn pose(&self) -> Option<Isometry2<f64>> {
        self.last
            .as_ref()
            .map(|(f, _)| Isometry2::new(Vector2::new(f.pose[0], f.pose[1]), f.pose[2]))
    }

    /// What an input source sees with `torque` on the stick.
    pub fn view(&self, torque: &Torque) -> View {
        let newest = self.last.as_ref().map(|(f, _)| f);
        View {
            pose: self.pose(),
            pose_time_s: newest.map(|f| f.robot_time_us as f64 * 1e-6),
            force: newest.map_or(Vector2::zeros(), |f| Vector2::from(f.force)),
            torque: Vector2::from(torque.tau),
            k_m: self.gpp.k_m,
        }
    }

    /// The torque to render at `now_s` (eq 4–5), faded as feedback ages.
    pub fn torque(&mut self, now_s: f64) -> Torque {
        let Some((feedback, at)) = &self.last else {
            return Torque::default();
        };
        let h = &self.haptics;
        let age = now_s - at;
        let fade = if age <= h.stale_after_s {
            1.0
        } else {
            (1.0 - (age - h.stale_after_s) / h.fade_s.max(1e-9)).clamp(0.0, 1.0)
        };
        let f = Vector2::from(feedback.force);
        let k_b = match (self.shaping, self.rtt.get()) {
            (Some(shaping), Some(rtt)) => h.k_b * shaping.force_scale(rtt),
            _ => h.k_b,
        };
        let raw = k_b * f;
        let tau = torque(f, k_b, h.x_max, h.saturation) * fade;
        self.peak_torque = self.peak_torque.max(tau.norm());
        let saturated = match h.saturation {
            Saturation::PerAxis => raw.iter().any(|c| c.abs() > h.x_max),
            Saturation::PreserveDirection => raw.norm() > h.x_max,
        };
        Torque {
            tau: [tau.x, tau.y],
            saturated,
            fade,
        }
    }

    /// What the status line shows at `now_s`.
    pub fn status(&self, now_s: f64) -> LinkStatus {
        let Some((f, at)) = &self.last else {
            return LinkStatus {
                loss_up: self.loss_up(),
                ..LinkStatus::default()
            };
        };
        let command_age_ms = match (self.clock(), f.echo) {
            (Some(c), Some(echo)) if self.welcome.role == Role::Controller => {
                let robot_now_in_ours = f.robot_time_us as f64 * 1e-6 - c.robot_minus_operator_s;
                Some((robot_now_in_ours - echo.sent_at_us as f64 * 1e-6) * 1e3)
            }
            _ => None,
        };
        LinkStatus {
            rtt_ms: self.newest_rtt_s.map(|s| s * 1e3),
            loss_up: self.loss_up(),
            loss_down: self.loss_down(),
            command_age_ms,
            force_n: Vector2::from(f.force).norm(),
            feedback_age_s: Some(now_s - at),
            status: f.status,
        }
    }

    /// The report at `now_s`.
    pub fn report(&self, now_s: f64) -> DriveReport {
        let ms = |q: f64| self.rtt_us.value_at_quantile(q) as f64 / 1e3;
        let rtt_ms = if self.rtt_us.is_empty() {
            RttSummary::default()
        } else {
            RttSummary {
                count: self.rtt_us.len(),
                p50: ms(0.5),
                p90: ms(0.9),
                p99: ms(0.99),
                max: self.rtt_us.max() as f64 / 1e3,
            }
        };
        let counters = self.last.as_ref().map(|(f, _)| f.counters).unwrap_or_default();
        DriveReport {
            session_id: format!("{:012x}", self.welcome.session_id),
            robot_name: self.welcome.robot_name.clone(),
            duration_s: now_s - self.started_s,
            commands_sent: self.sent,
            commands_applied: counters.commands_applied,
            commands_rejected: counters.commands_rejected,
            feedback_received: self.received,
            rtt_ms,
            loss_up: self.loss_up(),
            loss_down: self.loss_down(),
            watchdog_tripped_s: self.watchdog_s,
            peak_force_n: self.peak_force,
            peak_torque: self.peak_torque,
            contacts: counters.contacts,
            final_pose: self.last.as_ref().map(|(f, _)| f.pose),
            undecodable: self.undecodable,
        }
    }

    /// Commands sent up to the newest echoed one that the robot did not apply.
    fn loss_up(&self) -> f64 {
        let Some((f, _)) = &self.last else { return 0.0 };
        if self.echoed == 0 {
            return 0.0;
        }
        (1.0 - f.counters.commands_applied as f64 / self.echoed as f64).clamp(0.0, 1.0)
    }

    /// Feedback up to the newest one that never arrived.
    fn loss_down(&self) -> f64 {
        if self.newest_feedback_seq == 0 {
            return 0.0;
        }
        (1.0 - self.received as f64 / self.newest_feedback_seq as f64).clamp(0.0, 1.0)
    }
}

/// The operator's bookkeeping, by hand numbers on an explicit clock.
/// Protects against commands that ask for the wrong speed or move with a
/// broken stick, link statistics (RTT, loss, watchdog time, clock offset)
/// that lie, stale or reordered feedback that overwrites the newest state,
/// and a torque that is felt after the force it renders is gone.
#[cfg(test)]
pub(crate) mod tests {
    use teleop_protocol::Role;
    use teleop_protocol::robot_to_operator::{CommandEcho, Counters, LimitsInfo, Periods, SonarInfo};

    use super::*;

    /// The default profile's numbers: K_m = 1.2 m/s, T3 = 50 ms; 16
    /// sonars. The dashboard's tests start from it too.
    pub(crate) fn welcome() -> Welcome {
        Welcome {
            version: teleop_protocol::WIRE_VERSION,
            session_id: 0xabc,
            robot_name: "robot".into(),
            role: Role::Controller,
            limits: LimitsInfo {
                max_speed_mps: 1.2,
                max_accel_mps2: 1.5,
                max_turn_rate_rps: 2.0,
                brake_decel_mps2: 1.5,
            },
            sonar: SonarInfo {
                count: 16,
                mount_radius_m: 0.2,
                min_range_m: 0.05,
                max_range_m: 5.0,
            },
            periods: Periods {
                servo_s: 0.01,
                dap_s: 0.05,
                gpp_s: 0.05,
                feedback_s: 0.02,
                command_timeout_s: 0.15,
            },
            method: "collision-vector".into(),
            gains: vec![("k_o".into(), 15.0)],
        }
    }

    fn link() -> Link {
        Link::new(welcome(), HapticConfig::default(), 0.0)
    }

    /// A feedback with nothing in it but its seq.
    fn feedback(seq: u64) -> Feedback {
        Feedback {
            seq,
            robot_time_us: 0,
            echo: None,
            force: [0.0; 2],
            pose: [0.0; 3],
            twist: [0.0; 2],
            ranges: Vec::new(),
            collision_vectors: Vec::new(),
            status: Status::default(),
            counters: Counters::default(),
        }
    }

    fn echo(seq: u64, sent_at_us: u64, hold_us: u64) -> Option<CommandEcho> {
        Some(CommandEcho {
            seq,
            sent_at_us,
            hold_us,
        })
    }

    fn with_force(seq: u64, force: [f64; 2]) -> Feedback {
        Feedback { force, ..feedback(seq) }
    }

    fn stick(x: f64, y: f64, deadman: bool) -> Stick {
        Stick {
            x_m: Vector2::new(x, y),
            deadman,
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn commands_are_numbered_from_one_and_stamped_with_the_microsecond_of_now() {
        let mut l = link();
        let a = l.command(2.5, &stick(0.0, 0.0, true));
        let b = l.command(2.75, &stick(0.0, 0.0, true));
        let c = l.command(3.0, &stick(0.0, 0.0, true));
        assert_eq!((a.seq, b.seq, c.seq), (1, 2, 3));
        assert_eq!(
            (a.sent_at_us, b.sent_at_us, c.sent_at_us),
            (2_500_000, 2_750_000, 3_000_000)
        );
        assert_eq!(l.report(3.0).commands_sent, 3);
    }

    #[test]
    fn the_setpoint_is_eq_1_2_with_the_robots_top_speed_and_gpp_period() {
        let mut l = link();
        assert_eq!(
            l.gpp(),
            GppGains {
                k_m: 1.2,
                k_v: 1.0,
                period_s: 0.05
            }
        );
        // V_d = K_m·X_m = 1.2·(0.5, −0.25); X_d = V_d·T3 = 0.05·V_d.
        let c = l.command(1.0, &stick(0.5, -0.25, true));
        assert!(close(c.v_d[0], 0.6, 1e-12) && close(c.v_d[1], -0.3, 1e-12), "{c:?}");
        assert!(close(c.x_d[0], 0.03, 1e-12) && close(c.x_d[1], -0.015, 1e-12), "{c:?}");
    }

    #[test]
    fn the_stick_is_clamped_to_one_and_a_broken_axis_asks_for_nothing() {
        let mut l = link();
        let c = l.command(1.0, &stick(3.0, -2.0, true));
        assert!(close(c.v_d[0], 1.2, 1e-12) && close(c.v_d[1], -1.2, 1e-12), "{c:?}");
        assert!(close(c.x_d[0], 0.06, 1e-12) && close(c.x_d[1], -0.06, 1e-12), "{c:?}");

        let c = l.command(1.05, &stick(f64::NAN, 0.5, true));
        assert_eq!(c.v_d[0], 0.0, "{c:?}");
        assert_eq!(c.x_d[0], 0.0, "{c:?}");
        assert!(close(c.v_d[1], 0.6, 1e-12), "the good axis is kept: {c:?}");

        let c = l.command(1.1, &stick(f64::INFINITY, f64::NEG_INFINITY, true));
        assert_eq!((c.v_d, c.x_d), ([0.0; 2], [0.0; 2]), "{c:?}");
        assert!(c.v_d.iter().chain(&c.x_d).all(|v| v.is_finite()));
    }

    #[test]
    fn enable_follows_the_deadman() {
        let mut l = link();
        assert!(l.command(1.0, &stick(1.0, 0.0, true)).enable);
        assert!(!l.command(1.05, &stick(1.0, 0.0, false)).enable);
        assert!(l.command(1.1, &stick(0.0, 0.0, true)).enable);
    }

    #[test]
    fn rtt_is_arrival_minus_send_minus_hold_once_per_echoed_command() {
        let mut l = link();
        assert_eq!(l.status(1.0).rtt_ms, None);
        // Sent at 2.5 s, held 20 ms at the robot, back at 2.6 s: 80 ms.
        l.on_feedback(
            2.6,
            Feedback {
                echo: echo(1, 2_500_000, 20_000),
                ..feedback(1)
            },
        );
        let rtt = l.status(2.6).rtt_ms.expect("an rtt");
        assert!(close(rtt, 80.0, 1e-6), "{rtt}");
        assert_eq!(l.report(2.6).rtt_ms.count, 1);

        // The same command echoed again, held longer: no new sample.
        l.on_feedback(
            2.62,
            Feedback {
                echo: echo(1, 2_500_000, 40_000),
                ..feedback(2)
            },
        );
        assert!(close(l.status(2.62).rtt_ms.unwrap(), 80.0, 1e-6));
        assert_eq!(l.report(2.62).rtt_ms.count, 1);

        // The next command: sent 2.55 s, held 30 ms, back at 2.64 s: 60 ms.
        l.on_feedback(
            2.64,
            Feedback {
                echo: echo(2, 2_550_000, 30_000),
                ..feedback(3)
            },
        );
        assert!(close(l.status(2.64).rtt_ms.unwrap(), 60.0, 1e-6));
        assert_eq!(l.report(2.64).rtt_ms.count, 2);
    }

    #[test]
    fn reordered_or_duplicated_feedback_does_not_replace_the_newest() {
        let mut l = link();
        let newest = Feedback {
            echo: echo(7, 1_000_000, 10_000),
            force: [3.0, 4.0],
            pose: [1.0, 2.0, 0.5],
            status: Status(Status::CONTROLLED),
            ..feedback(5)
        };
        l.on_feedback(1.1, newest.clone());
        let rtt = l.status(1.1).rtt_ms;
        // An older one arrives late, then the newest again.
        let older = Feedback {
            echo: echo(6, 950_000, 0),
            force: [30.0, 0.0],
            pose: [9.0, 9.0, 3.0],
            status: Status(Status::WATCHDOG | Status::ESTOP),
            ..feedback(3)
        };
        l.on_feedback(1.2, older);
        l.on_feedback(
            1.3,
            Feedback {
                pose: [7.0, 7.0, 0.0],
                ..newest.clone()
            },
        );

        let (f, at) = l.last_feedback().expect("feedback");
        assert_eq!((f, at), (&newest, 1.1));
        assert_eq!(l.pose().unwrap().translation.vector, Vector2::new(1.0, 2.0));
        let s = l.status(1.3);
        assert_eq!(s.status, Status(Status::CONTROLLED));
        assert_eq!(s.force_n, 5.0);
        assert_eq!(s.rtt_ms, rtt);
        assert!(close(s.feedback_age_s.unwrap(), 0.2, 1e-12));
        let r = l.report(1.3);
        assert_eq!(r.rtt_ms.count, 1);
        assert_eq!(r.feedback_received, 3, "every arrival is counted");
        assert_eq!(r.peak_force_n, 5.0, "the stale 30 N was never current");
        // The torque renders the newest force, aged from its arrival.
        let t = l.torque(1.1);
        assert!(close(t.tau[0], 0.15, 1e-12) && close(t.tau[1], 0.2, 1e-12), "{t:?}");
    }

    #[test]
    fn downlink_loss_is_the_seq_gaps_and_a_late_arrival_is_not_lost() {
        let mut l = link();
        assert_eq!(l.status(0.0).loss_down, 0.0);
        // 8 sent, 1 2 4 5 8 arrive: 3 of 8 lost.
        for (i, seq) in [1, 2, 4, 5, 8].into_iter().enumerate() {
            l.on_feedback(1.0 + i as f64 * 0.02, feedback(seq));
        }
        assert!(close(l.status(1.1).loss_down, 3.0 / 8.0, 1e-12));
        // 6 turns up late: 2 of 8 lost.
        l.on_feedback(1.2, feedback(6));
        assert!(close(l.status(1.2).loss_down, 2.0 / 8.0, 1e-12));
        assert!(close(l.report(1.2).loss_down, 2.0 / 8.0, 1e-12));
        assert_eq!(l.last_feedback().unwrap().0.seq, 8);
    }

    #[test]
    fn uplink_loss_is_commands_applied_against_the_newest_echoed_seq() {
        let mut l = link();
        for i in 0..12 {
            l.command(1.0 + i as f64 * 0.05, &stick(0.5, 0.0, true));
        }
        assert_eq!(l.status(1.6).loss_up, 0.0, "nothing echoed yet");
        // The robot applied 8 of the first 10; 11 and 12 are still in flight.
        l.on_feedback(
            1.6,
            Feedback {
                echo: echo(10, 1_450_000, 5_000),
                counters: Counters {
                    commands_applied: 8,
                    commands_rejected: 1,
                    ..Counters::default()
                },
                ..feedback(1)
            },
        );
        assert!(close(l.status(1.6).loss_up, 0.2, 1e-12));
        let r = l.report(1.6);
        assert!(close(r.loss_up, 0.2, 1e-12));
        assert_eq!((r.commands_sent, r.commands_applied, r.commands_rejected), (12, 8, 1));

        // The next feedback: 12 echoed, 10 applied of 12.
        l.on_feedback(
            1.62,
            Feedback {
                echo: echo(12, 1_550_000, 5_000),
                counters: Counters {
                    commands_applied: 10,
                    ..Counters::default()
                },
                ..feedback(2)
            },
        );
        assert!(close(l.status(1.62).loss_up, 2.0 / 12.0, 1e-12));
    }

    #[test]
    fn caught_up_once_the_last_command_is_echoed() {
        let mut l = link();
        assert!(l.caught_up(), "nothing sent");
        let first = l.command(0.0, &stick(0.5, 0.0, true));
        let second = l.command(0.02, &stick(0.5, 0.0, true));
        l.on_feedback(
            0.03,
            Feedback {
                echo: echo(first.seq, first.sent_at_us, 0),
                ..feedback(1)
            },
        );
        assert!(!l.caught_up(), "the second command is not echoed yet");
        l.on_feedback(
            0.05,
            Feedback {
                echo: echo(second.seq, second.sent_at_us, 0),
                ..feedback(2)
            },
        );
        assert!(l.caught_up());
    }

    #[test]
    fn watchdog_time_counts_tripped_intervals_and_silences_over_the_timeout() {
        let mut l = link();
        let at = |l: &mut Link, seq: u64, now_s: f64, watchdog: bool| {
            l.on_feedback(
                now_s,
                Feedback {
                    status: Status::default().with(Status::WATCHDOG, watchdog),
                    ..feedback(seq)
                },
            )
        };
        // Before the first command the watchdog is tripped by design: not counted.
        at(&mut l, 1, 0.5, true);
        at(&mut l, 2, 0.55, true);
        assert_eq!(l.report(0.55).watchdog_tripped_s, 0.0);
        l.command(0.55, &stick(0.5, 0.0, true));
        // Feedback every 50 ms (under the 150 ms command timeout):
        // [0.55, 0.60] began tripped; [0.60, 0.65] clear; then tripped over
        // [0.65, 0.70] and [0.70, 0.80]; [0.80, 0.90] clear: 0.05 + 0.05 + 0.1.
        at(&mut l, 3, 0.60, false);
        at(&mut l, 4, 0.65, true);
        at(&mut l, 5, 0.70, true);
        at(&mut l, 6, 0.80, false);
        at(&mut l, 7, 0.90, false);
        let tripped = l.report(0.9).watchdog_tripped_s;
        assert!(close(tripped, 0.2, 1e-9), "{tripped}");
        // A late tripped feedback adds nothing.
        at(&mut l, 5, 0.95, true);
        at(&mut l, 8, 1.0, false);
        assert!(close(l.report(1.0).watchdog_tripped_s, 0.2, 1e-9));
        // No feedback for longer than the command timeout: the robot's
        // watchdog tripped although no feedback could say so.
        at(&mut l, 9, 1.5, false);
        let tripped = l.report(1.5).watchdog_tripped_s;
        assert!(close(tripped, 0.7, 1e-9), "{tripped}");
    }

    #[test]
    fn torque_is_kb_times_force_saturated_along_the_force() {
        let mut l = link();
        assert_eq!(l.torque(0.0), Torque::default(), "no feedback, no force");
        // K_b = 0.05 per N: 10 N along (0.8, −0.6) is 0.5, under x_max = 1.
        l.on_feedback(1.0, with_force(1, [8.0, -6.0]));
        let t = l.torque(1.0);
        assert!(close(t.tau[0], 0.4, 1e-12) && close(t.tau[1], -0.3, 1e-12), "{t:?}");
        assert!(!t.saturated);
        assert_eq!(t.fade, 1.0);
        // 50 N along (0.8, 0.6) is 2.5: cut to length 1, direction kept.
        l.on_feedback(1.02, with_force(2, [40.0, 30.0]));
        let t = l.torque(1.02);
        assert!(close(t.tau[0], 0.8, 1e-12) && close(t.tau[1], 0.6, 1e-12), "{t:?}");
        assert!(t.saturated);
        assert!(close(l.report(1.02).peak_torque, 1.0, 1e-12));
        assert_eq!(l.report(1.02).peak_force_n, 50.0);
        // Exactly at x_max is not saturated.
        l.on_feedback(1.04, with_force(3, [0.0, 20.0]));
        let t = l.torque(1.04);
        assert_eq!((t.tau, t.saturated), ([0.0, 1.0], false));
    }

    #[test]
    fn per_axis_saturation_flags_either_axis() {
        let haptics = HapticConfig {
            saturation: Saturation::PerAxis,
            ..HapticConfig::default()
        };
        let mut l = Link::new(welcome(), haptics, 0.0);
        l.on_feedback(1.0, with_force(1, [40.0, 10.0]));
        let t = l.torque(1.0);
        assert_eq!(t.tau, [1.0, 0.5]);
        assert!(t.saturated);
    }

    #[test]
    fn a_stale_force_fades_linearly_to_exactly_zero_and_stays_there() {
        // Times that are exact in binary, so the edges are exact too.
        let haptics = HapticConfig {
            stale_after_s: 0.125,
            fade_s: 0.25,
            ..HapticConfig::default()
        };
        let mut l = Link::new(welcome(), haptics, 0.0);
        l.on_feedback(4.0, with_force(1, [8.0, -6.0]));
        let at = |l: &mut Link, now_s: f64| l.torque(now_s);
        for now_s in [4.0, 4.0625, 4.125] {
            let t = at(&mut l, now_s);
            assert_eq!(t.fade, 1.0, "at {now_s}: {t:?}");
            assert!(
                close(t.tau[0], 0.4, 1e-12) && close(t.tau[1], -0.3, 1e-12),
                "at {now_s}: {t:?}"
            );
        }
        let t = at(&mut l, 4.1875);
        assert_eq!(t.fade, 0.75);
        assert!(close(t.tau[0], 0.3, 1e-12) && close(t.tau[1], -0.225, 1e-12), "{t:?}");
        let t = at(&mut l, 4.25);
        assert_eq!(t.fade, 0.5);
        assert!(close(t.tau[0], 0.2, 1e-12) && close(t.tau[1], -0.15, 1e-12), "{t:?}");
        for now_s in [4.375, 4.5, 5.0, 60.0] {
            let t = at(&mut l, now_s);
            assert_eq!((t.fade, t.tau), (0.0, [0.0, 0.0]), "felt at {now_s}: {t:?}");
        }
        // A fresh feedback restores full strength.
        l.on_feedback(61.0, with_force(2, [8.0, -6.0]));
        assert_eq!(at(&mut l, 61.0).fade, 1.0);
    }

    #[test]
    fn the_default_fade_ends_at_400_ms_whenever_the_feedback_came() {
        let mut l = link();
        for (seq, at) in [0.1, 0.3, 0.7, 1.1, 3.3, 12.345, 100.01, 1234.567]
            .into_iter()
            .enumerate()
        {
            l.on_feedback(at, with_force(seq as u64 + 1, [8.0, -6.0]));
            // Edges in decimal are an ulp either way in f64: the exact
            // edges are the test above; here, on either side of them.
            assert_eq!(l.torque(at + 0.149).fade, 1.0, "fading early after {at}");
            let half = l.torque(at + 0.275).fade;
            assert!(close(half, 0.5, 1e-9), "after {at}: {half}");
            // At 0.4 s itself the age may come out an ulp short, and the
            // fade 1e-16; anything later is exactly nothing.
            let edge = l.torque(at + 0.4);
            assert!(
                edge.fade < 1e-12 && Vector2::from(edge.tau).norm() < 1e-12,
                "after {at}: {edge:?}"
            );
            for late in [0.401, 0.41, 1.0, 10.0] {
                let t = l.torque(at + late);
                assert_eq!(t.tau, [0.0, 0.0], "felt {late} s after {at}: {t:?}");
            }
        }
    }

    #[test]
    fn a_force_that_is_not_a_number_renders_nothing() {
        let mut l = link();
        l.on_feedback(1.0, with_force(1, [f64::NAN, 1.0]));
        assert_eq!(l.torque(1.0).tau, [0.0, 0.0]);
        l.on_feedback(1.02, with_force(2, [f64::INFINITY, 0.0]));
        assert_eq!(l.torque(1.02).tau, [0.0, 0.0]);
        let r = l.report(1.02);
        assert_eq!((r.peak_force_n, r.peak_torque), (0.0, 0.0), "{r:?}");
    }

    #[test]
    fn the_clock_offset_comes_from_the_shortest_ping_and_ages_the_command() {
        let mut l = link();
        // The robot's clock reads 90 s more than ours. The feedback left at
        // robot 105.0 s (our 15.0 s) echoing a command we sent at 14.93 s.
        let fb = Feedback {
            robot_time_us: 105_000_000,
            echo: echo(1, 14_930_000, 20_000),
            ..feedback(1)
        };
        l.on_feedback(15.05, fb);
        assert_eq!(l.status(15.05).command_age_ms, None, "no clock offset yet");

        // A slow ping, answered 40 ms late on the way back: offset 90.05 s.
        l.on_pong(
            10.2,
            &Pong {
                id: 1,
                ping_sent_at_us: 10_000_000,
                robot_time_us: 100_150_000,
            },
        );
        let age = l.status(15.05).command_age_ms.unwrap();
        assert!(close(age, 20.0, 1e-6), "{age}");
        // A fast one, 20 ms each way: offset 90.0 s, which it replaces.
        l.on_pong(
            11.04,
            &Pong {
                id: 2,
                ping_sent_at_us: 11_000_000,
                robot_time_us: 101_020_000,
            },
        );
        let age = l.status(15.05).command_age_ms.unwrap();
        assert!(close(age, 70.0, 1e-6), "{age}");
        // A slower one later (offset 90.05 s again) does not.
        l.on_pong(
            12.5,
            &Pong {
                id: 3,
                ping_sent_at_us: 12_000_000,
                robot_time_us: 102_300_000,
            },
        );
        // Nor one that came back before it left.
        l.on_pong(
            12.9,
            &Pong {
                id: 4,
                ping_sent_at_us: 13_000_000,
                robot_time_us: 103_000_000,
            },
        );
        let age = l.status(15.05).command_age_ms.unwrap();
        assert!(close(age, 70.0, 1e-6), "{age}");
    }

    /// The robot sends every session the same feedback, so an observer's
    /// echoes are the controller's commands, stamped on the controller's
    /// clock: they say nothing about the observer's own link.
    #[test]
    fn an_observer_takes_no_rtt_or_uplink_loss_from_the_controllers_echoes() {
        let mut l = Link::new(
            Welcome {
                role: Role::Observer,
                ..welcome()
            },
            HapticConfig::default(),
            0.0,
        );
        // The controller's process started 4 s after ours; it sent its
        // command 40 at its 1.0 s and the robot applied 30 of its 40.
        l.on_feedback(
            5.0,
            Feedback {
                echo: echo(40, 1_000_000, 5_000),
                counters: Counters {
                    commands_applied: 30,
                    ..Counters::default()
                },
                ..feedback(1)
            },
        );
        let r = l.report(5.0);
        assert_eq!(r.commands_sent, 0);
        assert_eq!(r.rtt_ms.count, 0, "an RTT of {} ms from another clock", r.rtt_ms.max);
        assert_eq!(l.status(5.0).rtt_ms, None);
        assert_eq!(r.loss_up, 0.0, "uplink loss of commands it never sent");
    }

    #[test]
    fn the_report_sums_up_the_session() {
        let mut l = Link::new(welcome(), HapticConfig::default(), 2.0);
        // Ten commands, each sent at k s and back (k·10 + 5 ms) later after a
        // 5 ms hold: round trips of 10, 20, … 100 ms.
        for k in 1..=10u64 {
            let c = l.command(k as f64, &stick(0.5, 0.0, true));
            let rtt_s = k as f64 * 0.01;
            let force = match k {
                3 => [0.0, 12.0],
                7 => [6.0, 8.0],
                _ => [3.0, 4.0],
            };
            l.on_feedback(
                k as f64 + rtt_s + 0.005,
                Feedback {
                    echo: echo(c.seq, c.sent_at_us, 5_000),
                    force,
                    pose: [k as f64 * 0.1, -0.5, 0.25],
                    counters: Counters {
                        commands_applied: k,
                        contacts: if k > 5 { 2 } else { 0 },
                        ..Counters::default()
                    },
                    ..feedback(k)
                },
            );
        }
        l.torque(10.2);
        l.on_undecodable();
        let r = l.report(12.5);
        assert_eq!(r.session_id, "000000000abc");
        assert_eq!(r.robot_name, "robot");
        assert!(close(r.duration_s, 10.5, 1e-12));
        assert_eq!((r.commands_sent, r.commands_applied, r.feedback_received), (10, 10, 10));
        assert_eq!(r.rtt_ms.count, 10);
        // The histogram keeps 3 significant figures.
        let ms = |got: f64, want: f64| close(got, want, want * 2e-3);
        assert!(ms(r.rtt_ms.p50, 50.0), "{:?}", r.rtt_ms);
        assert!(ms(r.rtt_ms.p90, 90.0), "{:?}", r.rtt_ms);
        assert!(ms(r.rtt_ms.p99, 100.0), "{:?}", r.rtt_ms);
        assert!(ms(r.rtt_ms.max, 100.0), "{:?}", r.rtt_ms);
        assert_eq!((r.loss_up, r.loss_down), (0.0, 0.0));
        assert_eq!(r.peak_force_n, 12.0);
        assert!(close(r.peak_torque, 0.25, 1e-12), "5 N rendered last: {r:?}");
        assert_eq!(r.contacts, 2);
        assert_eq!(r.final_pose, Some([1.0, -0.5, 0.25]));
        assert_eq!(r.undecodable, 1);
        // Commands a second apart: the robot's watchdog trips between any
        // two, from the first feedback (1.015 s) to the last (10.105 s).
        assert!(close(r.watchdog_tripped_s, 9.09, 1e-9), "{}", r.watchdog_tripped_s);
    }

    #[test]
    fn the_clock_offset_follows_a_path_that_changed_a_minute_ago() {
        let mut l = link();
        let pong = |id, sent_s: f64, robot_s: f64| Pong {
            id,
            ping_sent_at_us: (sent_s * 1e6) as u64,
            robot_time_us: (robot_s * 1e6) as u64,
        };
        // Fast at first (10 ms), offset 90 s.
        l.on_pong(1.01, &pong(1, 1.0, 91.005));
        // The robot moved networks: every trip is now 100 ms and its clock
        // reads 90.5 s ahead. Within the minute the fast old ping still wins.
        l.on_pong(30.1, &pong(2, 30.0, 120.55));
        assert!(close(l.clock().unwrap().robot_minus_operator_s, 90.0, 1e-6));
        // A minute later it has aged out.
        l.on_pong(62.1, &pong(3, 62.0, 152.55));
        assert!(close(l.clock().unwrap().robot_minus_operator_s, 90.5, 1e-6));
    }

    #[test]
    fn delay_shaping_caps_speed_and_softens_force_only_on_a_slow_link() {
        let shaped = |rtt_s: f64| {
            let mut l = link().with_delay_shaping(Some(DelayShaping::default()));
            let c = l.command(0.0, &stick(1.0, 0.0, true));
            let arrive = rtt_s;
            l.on_feedback(
                arrive,
                Feedback {
                    echo: echo(c.seq, c.sent_at_us, 0),
                    ..with_force(1, [-20.0, 0.0])
                },
            );
            let next = l.command(arrive, &stick(1.0, 0.0, true));
            (next.v_d[0], l.torque(arrive).tau[0])
        };
        // 20 ms: as without the remedy (full stick = 1.2 m/s, K_b·F_b = −1).
        let (v, tau) = shaped(0.02);
        assert!(close(v, 1.2, 1e-9) && close(tau, -1.0, 1e-9), "{v} {tau}");
        // 400 ms: 0.1 m per round trip = 0.25 m/s, K_b × 0.15/0.4.
        let (v, tau) = shaped(0.4);
        assert!(close(v, 0.25, 1e-9), "{v}");
        assert!(close(tau, -0.375, 1e-9), "{tau}");
        // Off: untouched at 400 ms.
        let mut l = link();
        let c = l.command(0.0, &stick(1.0, 0.0, true));
        l.on_feedback(
            0.4,
            Feedback {
                echo: echo(c.seq, c.sent_at_us, 0),
                ..feedback(1)
            },
        );
        assert!(close(l.command(0.4, &stick(1.0, 0.0, true)).v_d[0], 1.2, 1e-9));
    }

    #[test]
    fn a_silent_link_counts_as_a_long_round_trip() {
        let mut l = link().with_delay_shaping(Some(DelayShaping::default()));
        let c = l.command(0.0, &stick(1.0, 0.0, true));
        l.on_feedback(
            0.02,
            Feedback {
                echo: echo(c.seq, c.sent_at_us, 0),
                ..feedback(1)
            },
        );
        // Nothing for a second: 0.1 m/s.
        assert!(close(l.command(1.02, &stick(1.0, 0.0, true)).v_d[0], 0.1, 1e-9));
    }
}
