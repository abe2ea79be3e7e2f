//! The robot daemon's decisions, stepped every servo period with explicit
//! time: who drives (the lease), which commands apply (the gate), when to
//! stop (watchdog, deadman, e-stop, stale sonar, shutdown), the DAP on each
//! new scan (at most every T2) and the servo every T1, and what the feedback
//! says. The loop glue around
//! it reads the clock and the backend and moves bytes; nothing here does.
//!
//! Whatever the planner asks, the approach guard ([`super::guard`]) keeps
//! the speed towards any echo low enough to stop outside the sonar's blind
//! zone. A stopped robot is never wedged: the watchdog and deadman stops end with
//! the next valid command, and a robot stopped for stale sonar may still
//! turn on the spot. A robot held still by the avoidance can always back
//! off or turn away (see [`super::servo`]). Only the e-stop holds it still
//! until a controller resets it and lets go of the deadman once, and a base
//! fault (see [`super::fault`]) until the base reports none and the
//! controller has let go of the deadman once since (a release during the
//! fault does not count).

use std::collections::HashSet;

use nalgebra::{Isometry2, Vector2};
use teleop_protocol::operator_to_robot::{Command, SetParams};
use teleop_protocol::robot_to_operator::{
    CommandEcho, Counters, Feedback, LimitsInfo, Periods, Reject, SonarInfo, Status, Welcome,
};
use teleop_protocol::{MAX_RANGES, MAX_VECTORS, Role, WIRE_VERSION, micros};

use super::avoidance::{self, UnknownMethod};
use super::dap::{Dap, DapInput, DapOutput, OperatorCommand};
use super::fault::BaseFault;
use super::gains::GainChangeError;
use super::guard::{ApproachGuard, SpeedEnvelope};
use super::impedance::{VirtualDynamics, attraction_dynamics};
use super::profile::Profile;
use super::reference::reference;
use super::servo::{DriveCommand, Servo};
use super::session::{CommandBounds, CommandGate, Lease, Rejection, SessionId, Watchdog};
use super::sonar::SonarLayout;

/// What the supervisor is set up with.
#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    /// The robot's name, sent in the welcome.
    pub robot_name: String,
    /// Loop periods, gains and limits.
    pub profile: Profile,
    /// Avoidance method name.
    pub method: String,
    /// No valid command for this long stops the robot (s).
    pub command_timeout_s: f64,
    /// A scan older than this stops the robot (s).
    pub sonar_timeout_s: f64,
    /// Deceleration of every safety stop (m/s²); the servo's acceleration
    /// limit bounds it too.
    pub brake_decel_mps2: f64,
    /// Feedback period (s).
    pub feedback_period_s: f64,
    /// The base's wheel base (m).
    pub wheel_base_m: f64,
    /// The sonar ring.
    pub layout: SonarLayout,
    /// Whether the obstacles push the robot (the DAP's avoidance and the
    /// approach guard). `false` leaves F_b for the operator and nothing
    /// else: the seed's Fig. 18 conditions without autonomous avoidance, for
    /// experiments only. A remote `SetParams` cannot change it.
    pub autonomous_avoidance: bool,
}

/// The configuration cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// Unknown avoidance method.
    #[error(transparent)]
    Method(#[from] UnknownMethod),
    /// A gain is invalid.
    #[error(transparent)]
    Gain(#[from] super::gains::InvalidGain),
    /// A limit is invalid.
    #[error(transparent)]
    Limit(#[from] super::gains::InvalidLimit),
    /// A period or timeout is not a positive finite time.
    #[error("`{name}` = {value} s must be a positive, finite time")]
    Time {
        /// Which setting.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// A control request the supervisor refused; its text goes to the operator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    /// Only the lease holder may do this.
    #[error("only the controller may {0}")]
    NotController(&'static str),
    /// A gain name or value is not valid.
    #[error(transparent)]
    Gain(#[from] GainChangeError),
    /// The method name is unknown.
    #[error(transparent)]
    Method(#[from] UnknownMethod),
    /// The change would switch avoidance off.
    #[error("`{0}` cannot be set to zero remotely: it would switch avoidance off")]
    AvoidanceOff(String),
    /// The value is far beyond the configured one.
    #[error("`{name}` = {value} is over {ceiling}, {GAIN_CEILING}× the configured value")]
    GainTooHigh {
        /// The gain.
        name: String,
        /// The value asked for.
        value: f64,
        /// The ceiling.
        ceiling: f64,
    },
}

/// One scan from the sonar ring.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// One range per transducer (m).
    pub ranges: Vec<f64>,
    /// When it was taken (s, robot clock).
    pub taken_at_s: f64,
}

/// What the backend reports each servo period.
#[derive(Debug, Clone, Copy)]
pub struct Sensors<'a> {
    /// Odometry pose.
    pub odometry: Isometry2<f64>,
    /// The newest scan, if any.
    pub scan: Option<&'a Scan>,
    /// Contact onsets so far (bumpers; the simulator's ground truth).
    pub contacts: u32,
    /// Why the base cannot be trusted to move, if it cannot (the most
    /// important of its faults; the backend keeps the full list). While one
    /// is reported the robot brakes, and when it clears the operator must
    /// release the deadman once (after it has cleared) before the robot
    /// moves again.
    pub fault: Option<BaseFault>,
}

/// Why the robot is stopping, most important first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The daemon is exiting.
    ShuttingDown,
    /// E-stop latched.
    EStop,
    /// The base reports a fault (a silent module, a bus error, a module in
    /// fault): whatever the operator asks, the robot brakes.
    BaseFault,
    /// No controller holds the lease.
    NoController,
    /// No valid command within `command_timeout`.
    Watchdog,
    /// The controller released the deadman, or has not released it once
    /// since the e-stop was reset.
    Deadman,
}

/// One servo period's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// What to send to the base.
    pub drive: DriveCommand,
    /// Arrival time of a command this period applied for the first time:
    /// the glue measures arrival-to-wheel latency with it.
    pub first_applied_at_s: Option<f64>,
    /// Why the robot is braking, if it is.
    pub stop: Option<StopReason>,
    /// A DAP cycle ran this period: [`Supervisor::last_plan`] is new.
    pub planned: bool,
}

/// The newest DAP cycle with the state it planned from, kept for the
/// recorder (it costs no copy: the cycle's output is kept instead of dropped).
#[derive(Debug, Clone)]
pub struct PlannedCycle {
    /// When it ran (s, robot clock).
    pub at_s: f64,
    /// The robot's pose it planned from.
    pub pose: Isometry2<f64>,
    /// ẋ_s it planned from, world frame.
    pub velocity: Vector2<f64>,
    /// What it decided.
    pub output: DapOutput,
}

/// A command that passed the gate, with when it arrived.
#[derive(Debug, Clone, Copy)]
struct Applied {
    command: Command,
    arrived_s: f64,
}

/// Longest period one tick integrates (s).
const MAX_TICK_S: f64 = 0.1;

/// Sessions served at once: one controller and observers.
pub const MAX_SESSIONS: usize = 8;

/// Gains a remote `SetParams` may not set to zero: without them nothing
/// repels.
const REQUIRED_GAINS: [&str; 2] = ["k_o", "rho_o"];

/// A remote `SetParams` may set a gain to at most this many times its
/// configured value (or 1 where that is smaller).
const GAIN_CEILING: f64 = 20.0;

/// Speeds below these count as standing still (m/s, rad/s).
const STILL_MPS: f64 = 1e-3;
const STILL_RPS: f64 = 1e-3;

/// The supervisor.
pub struct Supervisor {
    config: SupervisorConfig,
    dap: Dap,
    servo: Servo,
    guard: ApproachGuard,
    lease: Lease,
    sessions: HashSet<SessionId>,
    gate: CommandGate,
    watchdog: Watchdog,
    applied: Option<Applied>,
    pending_effect: Option<f64>,
    estop: bool,
    armed: bool,
    shutting_down: bool,
    counters: Counters,
    dynamics: VirtualDynamics,
    repulsion: (Vector2<f64>, f64),
    force: Vector2<f64>,
    vectors: Vec<[f32; 2]>,
    dap_fault: bool,
    scan: Option<Scan>,
    pose: Isometry2<f64>,
    last_tick_s: Option<f64>,
    last_dap_s: Option<f64>,
    planned_scan_s: Option<f64>,
    last_stop: Option<StopReason>,
    sonar_stale: bool,
    base_fault: Option<BaseFault>,
    last_plan: Option<PlannedCycle>,
}

impl Supervisor {
    /// A supervisor at rest, with no controller.
    pub fn new(config: SupervisorConfig) -> Result<Supervisor, SupervisorError> {
        let p = &config.profile;
        p.gains.validate()?;
        p.limits.validate()?;
        for (name, value) in [
            ("command_timeout", config.command_timeout_s),
            ("sonar_timeout", config.sonar_timeout_s),
            ("brake_decel", config.brake_decel_mps2),
            ("feedback_period", config.feedback_period_s),
            ("wheel_base", config.wheel_base_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SupervisorError::Time { name, value });
            }
        }
        let mut dap = Dap::new(avoidance::by_name(&config.method)?, p.gains, config.layout);
        dap.set_autonomous(config.autonomous_avoidance);
        let servo = Servo::new(p.limits, p.control_offset_m, config.wheel_base_m);
        let bounds = CommandBounds {
            max_v_d: 2.0 * p.limits.max_speed_mps,
            max_x_d: 1.0,
            max_age_s: config.command_timeout_s,
        };
        // A scan is planned with one DAP period late at most, and the median
        // filter delays a new obstacle by one more scan.
        let guard = ApproachGuard::for_ring(
            &config.layout,
            config.brake_decel_mps2.min(p.limits.max_accel_mps2),
            2.0 * p.dap_period_s,
        );
        Ok(Supervisor {
            guard,
            dynamics: VirtualDynamics::coast(p.gains.m_s),
            repulsion: (Vector2::zeros(), 0.0),
            dap,
            servo,
            lease: Lease::default(),
            sessions: HashSet::new(),
            gate: CommandGate::new(bounds),
            watchdog: Watchdog::new(config.command_timeout_s),
            applied: None,
            pending_effect: None,
            estop: false,
            armed: true,
            shutting_down: false,
            counters: Counters::default(),
            force: Vector2::zeros(),
            vectors: Vec::new(),
            dap_fault: false,
            scan: None,
            pose: Isometry2::identity(),
            last_tick_s: None,
            last_dap_s: None,
            planned_scan_s: None,
            last_stop: Some(StopReason::NoController),
            sonar_stale: true,
            base_fault: None,
            last_plan: None,
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SupervisorConfig {
        &self.config
    }

    /// A session said hello: grants the role or says why not. `name` is
    /// the one its certificate carries.
    pub fn join(&mut self, session: SessionId, role: Role, name: &str, version: u16) -> Result<Welcome, Reject> {
        if !teleop_protocol::compatible(version) {
            return Err(Reject::VersionMismatch {
                robot: WIRE_VERSION,
                operator: version,
            });
        }
        if self.shutting_down {
            return Err(Reject::ShuttingDown);
        }
        if self.sessions.len() >= MAX_SESSIONS && !self.sessions.contains(&session) {
            return Err(Reject::Busy {
                limit: MAX_SESSIONS as u16,
            });
        }
        let name = teleop_protocol::printable_name(name);
        if name == self.config.robot_name {
            return Err(Reject::NotAnOperator { name });
        }
        if role == Role::Controller {
            self.lease
                .acquire(session, &name)
                .map_err(|holder| Reject::LeaseHeld { holder })?;
            self.gate.reset();
            self.watchdog.trip();
            self.applied = None;
            self.counters.commands_applied = 0;
        }
        self.sessions.insert(session);
        Ok(self.welcome(session, role))
    }

    /// A session ended. If it was the controller the robot stops at once.
    pub fn leave(&mut self, session: SessionId) {
        self.sessions.remove(&session);
        if self.lease.release(session) {
            self.watchdog.trip();
            self.applied = None;
        }
    }

    /// A command datagram from `session`, arrived at `arrived_s`.
    pub fn command(&mut self, session: SessionId, command: &Command, arrived_s: f64) -> Result<(), Rejection> {
        let result = if self.lease.holds(session) {
            self.gate.admit(command, arrived_s)
        } else {
            Err(Rejection::NotController { seq: command.seq })
        };
        match result {
            Ok(()) => {
                self.counters.commands_applied += 1;
                // A release counts only once the base is well: one made
                // during a fault must not arm a stick grabbed again
                // before the fault clears.
                if !command.enable && self.base_fault.is_none() {
                    self.armed = true;
                }
                self.watchdog.feed(arrived_s);
                self.applied = Some(Applied {
                    command: *command,
                    arrived_s,
                });
                self.pending_effect = Some(arrived_s);
            }
            Err(_) => self.counters.commands_rejected += 1,
        }
        result
    }

    /// A datagram or control message that did not decode.
    pub fn undecodable(&mut self) {
        self.counters.undecodable += 1;
    }

    /// What the network edge counted: datagrams dropped before the loop and
    /// refused handshakes, both since the daemon started.
    pub fn edge_counts(&mut self, dropped: u64, refused_handshakes: u64) {
        self.counters.dropped = dropped;
        self.counters.refused_handshakes = refused_handshakes;
    }

    /// A servo period that started more than a period late.
    pub fn overrun(&mut self) {
        self.counters.overruns += 1;
    }

    /// Changes the method or gains (controller only), all or nothing; the
    /// values now in use.
    pub fn set_params(
        &mut self,
        session: SessionId,
        params: &SetParams,
    ) -> Result<(String, Vec<(String, f64)>), Refusal> {
        if !self.lease.holds(session) {
            return Err(Refusal::NotController("change parameters"));
        }
        let mut gains = *self.dap.gains();
        let configured = self.config.profile.gains;
        for (name, value) in &params.gains {
            gains = gains.with_named(name, *value)?;
            if REQUIRED_GAINS.contains(&name.as_str()) && *value <= 0.0 {
                return Err(Refusal::AvoidanceOff(name.clone()));
            }
            let ceiling = GAIN_CEILING
                * configured
                    .named()
                    .iter()
                    .find(|(n, _)| n == name)
                    .map_or(1.0, |&(_, v)| v.max(1.0));
            if *value > ceiling {
                return Err(Refusal::GainTooHigh {
                    name: name.clone(),
                    value: *value,
                    ceiling,
                });
            }
        }
        let method = match &params.method {
            Some(m) => Some(avoidance::by_name(m)?),
            None => None,
        };
        if let Some(m) = method {
            self.dap.set_method(m);
        }
        self.dap.set_gains(gains);
        Ok((self.dap.method().to_owned(), named(&gains)))
    }

    /// Any session may e-stop; it latches.
    pub fn estop(&mut self) {
        self.estop = true;
    }

    /// Releases the e-stop (controller only). The robot stays still until
    /// the operator has released the deadman once (a command with `enable`
    /// false) and holds it again: a stick left pushed while the e-stop was
    /// on does not move the robot the moment it is reset.
    pub fn reset_estop(&mut self, session: SessionId) -> Result<(), Refusal> {
        if !self.lease.holds(session) {
            return Err(Refusal::NotController("reset the e-stop"));
        }
        self.estop = false;
        self.armed = false;
        self.watchdog.trip();
        self.applied = None;
        Ok(())
    }

    /// The daemon is exiting: brake to a stop and refuse new sessions.
    pub fn shutdown(&mut self) {
        self.shutting_down = true;
    }

    /// Whether the base is commanded still.
    pub fn is_still(&self) -> bool {
        let d = self.servo.last();
        d.u.abs() < STILL_MPS && d.omega.abs() < STILL_RPS
    }

    /// One servo period at `now_s`.
    pub fn tick(&mut self, now_s: f64, sensors: &Sensors<'_>) -> Tick {
        let p = self.config.profile.clone();
        let dt = match self.last_tick_s {
            // After a stall the servo brakes for the time that passed, up
            // to 0.1 s (the integration stays exact; the limits bound it).
            Some(last) => (now_s - last).clamp(0.0, MAX_TICK_S.max(p.servo_period_s)),
            None => p.servo_period_s,
        };
        self.last_tick_s = Some(now_s);
        self.pose = sensors.odometry;
        self.counters.contacts = sensors.contacts;
        if sensors.fault.is_some() && self.lease.is_held() {
            // When the fault clears the stick may still be held: the robot
            // stays still until the deadman has been released once *after*
            // it, as after an e-stop reset. Disarmed on every faulted tick,
            // not only the first: a release during the fault (which arrives
            // between ticks) must not count. A fault with no controller (the
            // modules booting before anyone connects) had no stick held
            // through it, and asks nothing of the one who comes later.
            self.armed = false;
        }
        self.base_fault = sensors.fault;
        if let Some(scan) = sensors.scan
            && self.scan.as_ref().is_none_or(|s| s.taken_at_s != scan.taken_at_s)
        {
            self.scan = Some(scan.clone());
        }
        self.sonar_stale = self
            .scan
            .as_ref()
            .is_none_or(|s| now_s - s.taken_at_s > self.config.sonar_timeout_s);
        let stop = self.stop_reason(now_s);
        self.last_stop = stop;

        let command = match (stop, self.applied) {
            (None, Some(a)) => OperatorCommand {
                x_d: Vector2::from(a.command.x_d),
                v_d: Vector2::from(a.command.v_d),
            },
            // The reference collapses onto the robot.
            _ => OperatorCommand::default(),
        };
        // Every T2, on a scan the DAP has not seen: its filters and rates
        // must see each scan once.
        let new_scan = self.scan.as_ref().map(|s| s.taken_at_s) != self.planned_scan_s;
        let dap_due = new_scan
            && self
                .last_dap_s
                .is_none_or(|last| now_s - last >= p.dap_period_s - p.servo_period_s / 2.0);
        let planned = dap_due && !self.sonar_stale;
        if planned {
            self.planned_scan_s = self.scan.as_ref().map(|s| s.taken_at_s);
            let dap_dt = self.last_dap_s.map_or(p.dap_period_s, |last| now_s - last);
            self.last_dap_s = Some(now_s);
            self.plan(command, now_s, dap_dt);
        } else if self.sonar_stale {
            self.force = Vector2::zeros();
            self.vectors.clear();
            self.last_dap_s = None;
            // Turning only; the guard has nothing current to say.
            self.servo.set_envelope(SpeedEnvelope::UNLIMITED);
        } else if self.pending_effect.is_some() && !self.dap_fault {
            // A new command between DAP cycles takes effect now: the
            // operator's pull (eq 10-13) follows it at once, the obstacles'
            // forces stay those of the last scan.
            self.retarget(command);
        }

        let heading = sensors.odometry.rotation.angle();
        let drive = match stop {
            Some(_) => self.servo.brake(self.config.brake_decel_mps2, heading, dt),
            None if self.sonar_stale => {
                let omega = command.v_d.y / p.control_offset_m;
                self.servo
                    .turn_in_place(omega, self.config.brake_decel_mps2, heading, dt)
            }
            None => self.servo.step(&self.dynamics, heading, dt),
        };
        let first_applied_at_s = if stop.is_none() {
            self.pending_effect.take()
        } else {
            None
        };
        Tick {
            drive,
            first_applied_at_s,
            stop,
            planned,
        }
    }

    /// The newest DAP cycle, if one has run.
    pub fn last_plan(&self) -> Option<&PlannedCycle> {
        self.last_plan.as_ref()
    }

    /// The feedback as of `now_s`, with `seq` 0: the glue numbers it per session.
    pub fn feedback(&self, now_s: f64) -> Feedback {
        let d = self.servo.last();
        let echo = self.applied.map(|a| CommandEcho {
            seq: a.command.seq,
            sent_at_us: a.command.sent_at_us,
            hold_us: micros(now_s - a.arrived_s),
        });
        Feedback {
            seq: 0,
            robot_time_us: micros(now_s),
            echo,
            force: [self.force.x, self.force.y],
            pose: [
                self.pose.translation.x,
                self.pose.translation.y,
                self.pose.rotation.angle(),
            ],
            twist: [d.u, d.omega],
            ranges: self
                .scan
                .as_ref()
                .map(|s| s.ranges.iter().take(MAX_RANGES).map(|&r| r as f32).collect())
                .unwrap_or_default(),
            collision_vectors: self.vectors.clone(),
            status: self.status(),
            counters: self.counters,
        }
    }

    /// The status bits now.
    pub fn status(&self) -> Status {
        let stop = self.last_stop;
        Status::default()
            .with(Status::WATCHDOG, stop == Some(StopReason::Watchdog))
            .with(Status::ESTOP, self.estop)
            .with(Status::SONAR_STALE, self.sonar_stale)
            .with(Status::DEADMAN_RELEASED, stop == Some(StopReason::Deadman))
            .with(Status::CONTROLLED, self.lease.is_held())
            .with(Status::DAP_FAULT, self.dap_fault)
            .with(Status::SHUTTING_DOWN, self.shutting_down)
            .with(Status::STOPPED, self.is_still())
            .with(Status::BASE_FAULT, self.base_fault.is_some())
    }

    /// The counters now.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    fn stop_reason(&self, now_s: f64) -> Option<StopReason> {
        if self.shutting_down {
            Some(StopReason::ShuttingDown)
        } else if self.estop {
            Some(StopReason::EStop)
        } else if self.base_fault.is_some() {
            Some(StopReason::BaseFault)
        } else if !self.lease.is_held() {
            Some(StopReason::NoController)
        } else if self.watchdog.tripped(now_s) {
            Some(StopReason::Watchdog)
        } else if !self.armed || self.applied.is_none_or(|a| !a.command.enable) {
            Some(StopReason::Deadman)
        } else {
            None
        }
    }

    fn retarget(&mut self, command: OperatorCommand) {
        let gains = self.dap.gains();
        let r = reference(&self.pose, command.x_d, command.v_d);
        let position = self.pose.translation.vector.into();
        let (drive, damping) = self.repulsion;
        self.dynamics = attraction_dynamics(gains, position, &r).plus(drive, damping);
    }

    fn plan(&mut self, command: OperatorCommand, now_s: f64, dt: f64) {
        // `plan` runs only with a fresh scan.
        let Some(scan) = self.scan.as_ref() else { return };
        let velocity = self.servo.velocity();
        let out = self.dap.step(&DapInput {
            pose: self.pose,
            velocity,
            command,
            ranges: &scan.ranges,
            dt,
        });
        self.dynamics = out.dynamics;
        self.repulsion = out
            .repulsions
            .iter()
            .filter(|_| self.dap.is_autonomous())
            .fold((Vector2::zeros(), 0.0), |(drive, damping), r| {
                (drive + self.pose.rotation * r.push, damping + r.damping)
            });
        self.force = out.feedback_force;
        if out.fault.is_none() && self.dap.is_autonomous() {
            self.servo
                .set_envelope(self.guard.envelope(&self.config.layout, &out.ranges));
        }
        self.dap_fault = out.fault.is_some();
        let mut along: Vec<Vector2<f64>> = out.repulsions.iter().map(|r| r.along).collect();
        along.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
        self.vectors = along
            .iter()
            .take(MAX_VECTORS)
            .map(|v| [v.x as f32, v.y as f32])
            .collect();
        self.last_plan = Some(PlannedCycle {
            at_s: now_s,
            pose: self.pose,
            velocity,
            output: out,
        });
    }

    fn welcome(&self, session: SessionId, role: Role) -> Welcome {
        let p = &self.config.profile;
        let l = &self.config.layout;
        Welcome {
            version: WIRE_VERSION,
            session_id: session,
            robot_name: self.config.robot_name.clone(),
            role,
            limits: LimitsInfo {
                max_speed_mps: p.limits.max_speed_mps,
                max_accel_mps2: p.limits.max_accel_mps2,
                max_turn_rate_rps: p.limits.max_turn_rate_rps,
                brake_decel_mps2: self.config.brake_decel_mps2.min(p.limits.max_accel_mps2),
            },
            sonar: SonarInfo {
                count: l.count.min(u16::MAX as usize) as u16,
                mount_radius_m: l.mount_radius_m,
                min_range_m: l.min_range_m,
                max_range_m: l.max_range_m,
            },
            periods: Periods {
                servo_s: p.servo_period_s,
                dap_s: p.dap_period_s,
                gpp_s: p.gpp_period_s,
                feedback_s: self.config.feedback_period_s,
                command_timeout_s: self.config.command_timeout_s,
            },
            method: self.dap.method().to_owned(),
            gains: named(self.dap.gains()),
        }
    }
}

fn named(gains: &super::gains::Gains) -> Vec<(String, f64)> {
    gains.named().iter().map(|&(n, v)| (n.to_owned(), v)).collect()
}
