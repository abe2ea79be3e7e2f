//! The operator's side of a session, pure: builds each command from the
//! stick (GPP, eq 1–2), reads each feedback into link statistics and the
//! force to render (eq 4–5, faded when feedback goes stale), and sums it
//! all up in a report. Times are seconds on the operator's clock, passed in.

use hdrhistogram::Histogram;
use nalgebra::{Isometry2, Vector2};
use serde::Serialize;
use teleop_protocol::micros;
use teleop_protocol::operator_to_robot::Command;
use teleop_protocol::robot_to_operator::{Feedback, Pong, Status, Welcome};

use crate::gpp::{GppGains, setpoint};
use crate::haptics::{Saturation, torque};
use crate::input::Stick;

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
    /// Time the robot's watchdog was tripped while we were connected (s).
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
    clock: Option<ClockOffset>,
    undecodable: u64,
}

/// The robot's clock relative to ours, from the ping with the shortest
/// round trip (the least uncertain).
#[derive(Debug, Clone, Copy)]
struct ClockOffset {
    robot_minus_operator_s: f64,
    rtt_s: f64,
}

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
            clock: None,
            undecodable: 0,
        }
    }

    /// What the robot said about itself.
    pub fn welcome(&self) -> &Welcome {
        &self.welcome
    }

    /// The GPP's gains.
    pub fn gpp(&self) -> GppGains {
        self.gpp
    }

    /// The command for this GPP period (eq 1–2), numbered and stamped.
    pub fn command(&mut self, now_s: f64, stick: &Stick) -> Command {
        let x_m = stick.x_m.map(|c| if c.is_finite() { c.clamp(-1.0, 1.0) } else { 0.0 });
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
        if let Some(echo) = feedback.echo
            && echo.seq > self.echoed
        {
            self.echoed = echo.seq;
            let rtt = now_s - echo.sent_at_us as f64 * 1e-6 - echo.hold_us as f64 * 1e-6;
            if rtt.is_finite() && rtt >= 0.0 {
                let _ = self.rtt_us.record((rtt * 1e6).max(1.0) as u64);
                self.newest_rtt_s = Some(rtt);
            }
        }
        if let Some((previous, at)) = &self.last
            && previous.status.has(Status::WATCHDOG)
            && self.sent > 0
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
        if self.clock.is_none_or(|c| rtt_s <= c.rtt_s) {
            self.clock = Some(ClockOffset {
                robot_minus_operator_s: offset,
                rtt_s,
            });
        }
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
        let raw = h.k_b * f;
        let tau = torque(f, h.k_b, h.x_max, h.saturation) * fade;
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
        let command_age_ms = match (self.clock, f.echo) {
            (Some(c), Some(echo)) => {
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
