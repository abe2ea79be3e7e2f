//! The supervisor's safety requirements, on a virtual clock (tick k at
//! k·T1) with the default profile, the sim-robot plant and sonar ring.
//!
//! Protects against a robot that:
//! - keeps driving when the link goes quiet, or brakes harder than its
//!   limits allow (watchdog);
//! - drives blind on a sonar scan that stopped updating (sonar stale);
//! - acts on a command that is malformed, out of range, replayed,
//!   reordered, late, or sent by a session that does not hold the lease;
//! - exceeds its speed, turn-rate or wheel-speed limits when asked to;
//! - moves after an e-stop before the controller resets it and sends a new
//!   command, or lets an observer reset it;
//! - keeps driving after its controller leaves, or hands the lease to a
//!   second controller;
//! - is wedged against a wall it was driven at (cannot back off or turn),
//!   or touches a wall it is pushed at;
//! - keeps moving, or admits sessions, while the daemon shuts down;
//! - stops at the servo's acceleration limit when a gentler brake is
//!   configured.

use nalgebra::{Isometry2, Point2, Vector2};
use robot_daemon::core::fault::{BaseFault, BaseModule};
use robot_daemon::core::profile::Profile;
use robot_daemon::core::servo::DriveCommand;
use robot_daemon::core::session::{Rejection, SessionId};
use robot_daemon::core::supervisor::{Scan, Sensors, StopReason, Supervisor, SupervisorConfig, Tick};
use robot_daemon::simulate::sonar_layout;
use sim_robot::geometry::Shape;
use sim_robot::plant::{DiffDrive, PlantConfig};
use sim_robot::sonar::{SonarConfig, SonarRing};
use sim_robot::world::{Obstacle, World};
use teleop_protocol::operator_to_robot::{Command, SetParams};
use teleop_protocol::robot_to_operator::{Reject, Status};
use teleop_protocol::{Role, WIRE_VERSION};

/// No valid command for this long stops the robot (s).
const COMMAND_TIMEOUT_S: f64 = 0.2;
/// A scan older than this stops the robot translating (s).
const SONAR_TIMEOUT_S: f64 = 0.25;
/// Deceleration of every safety stop (m/s²).
const BRAKE_DECEL_MPS2: f64 = 1.5;
/// The robot's disc radius, as in the simulator's scenarios (m).
const ROBOT_RADIUS_M: f64 = 0.2;

/// The operator's monotonic clock reads this much more than the robot's (s).
const OPERATOR_CLOCK_AHEAD_S: f64 = 1000.0;
/// Every good command's trip through the network (s).
const TRIP_S: f64 = 0.01;

/// Rounding slack for comparisons with a limit.
const TOL: f64 = 1e-9;

/// The controller's session.
const ALICE: SessionId = 1;
/// A second operator's session.
const BOB: SessionId = 2;
/// A session that never said hello.
const STRANGER: SessionId = 77;

/// The configuration the brief asks for: default profile, the seed's method.
fn config() -> SupervisorConfig {
    SupervisorConfig {
        robot_name: "test".into(),
        profile: Profile::fast(),
        method: "collision-vector".into(),
        command_timeout_s: COMMAND_TIMEOUT_S,
        sonar_timeout_s: SONAR_TIMEOUT_S,
        brake_decel_mps2: BRAKE_DECEL_MPS2,
        feedback_period_s: 0.02,
        wheel_base_m: PlantConfig::default().wheel_base_m,
        layout: sonar_layout(&SonarConfig::default()),
        autonomous_avoidance: true,
    }
}

/// Deceleration every safety stop may use: the brake's, bounded by the
/// servo's acceleration limit.
fn stop_decel() -> f64 {
    BRAKE_DECEL_MPS2.min(Profile::fast().limits.max_accel_mps2)
}

/// One servo period as recorded by the rig.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// When the tick ran (s, robot clock).
    t: f64,
    /// What the supervisor commanded.
    tick: Tick,
    /// The feedback's status bits right after the tick.
    status: Status,
    /// The plant's true pose after the period.
    pose: Isometry2<f64>,
}

impl Sample {
    fn still(&self) -> bool {
        self.tick.drive.u == 0.0 && self.tick.drive.omega == 0.0
    }
}

/// A supervisor in closed loop with a noiseless differential drive and an
/// ideal sonar ring that rescans every T2 at the plant's true pose.
struct Rig {
    sup: Supervisor,
    plant: DiffDrive,
    ring: SonarRing,
    world: World,
    scan: Scan,
    /// Scans stop updating: the same `taken_at_s` is handed in each tick.
    scans_frozen: bool,
    /// Ticks run so far; the next runs at k·T1.
    k: u64,
    /// The last seq the controller used.
    seq: u64,
    /// The last command the controller sent, with when it arrived.
    last_sent: Option<(Command, f64)>,
    contacts: u32,
    touching: bool,
    /// What the base reports as its fault each tick.
    fault: Option<BaseFault>,
    t1: f64,
    t3: f64,
    ticks_per_scan: u64,
    ticks_per_command: u64,
}

impl Rig {
    /// A rig in `world` with the robot at the origin facing +x, Alice the
    /// controller and Bob an observer.
    fn new(world: World) -> Rig {
        Rig::with_config(world, config())
    }

    /// As [`Rig::new`] with another configuration.
    fn with_config(world: World, config: SupervisorConfig) -> Rig {
        let t1 = config.profile.servo_period_s;
        let t2 = config.profile.dap_period_s;
        let t3 = config.profile.gpp_period_s;
        let mut sup = Supervisor::new(config).expect("the test configuration is valid");
        let welcome = sup.join(ALICE, Role::Controller, "alice", WIRE_VERSION);
        assert!(welcome.is_ok(), "first controller refused: {welcome:?}");
        let welcome = sup.join(BOB, Role::Observer, "bob", WIRE_VERSION);
        assert!(welcome.is_ok(), "observer refused: {welcome:?}");
        let ring = SonarRing::new(SonarConfig::default(), 7).expect("the default ring is valid");
        let plant = DiffDrive::new(PlantConfig::default(), Isometry2::identity(), 7);
        let ranges = ring.scan_ideal(&world, &plant.pose(), 0.0);
        Rig {
            sup,
            plant,
            ring,
            world,
            scan: Scan {
                ranges,
                taken_at_s: 0.0,
            },
            scans_frozen: false,
            k: 0,
            seq: 0,
            last_sent: None,
            contacts: 0,
            touching: false,
            fault: None,
            t1,
            t3,
            ticks_per_scan: (t2 / t1).round() as u64,
            ticks_per_command: (t3 / t1).round() as u64,
        }
    }

    fn free_space() -> Rig {
        Rig::new(World::default())
    }

    /// When the next tick runs.
    fn now(&self) -> f64 {
        self.k as f64 * self.t1
    }

    /// Whether the GPP sends a command at the next tick.
    fn command_due(&self) -> bool {
        self.k.is_multiple_of(self.ticks_per_command)
    }

    /// The controller's next command for V_d (X_d = K_v·V_d·T3, K_v = 1),
    /// sent one trip before now.
    fn next_command(&mut self, v_d: [f64; 2], enable: bool) -> Command {
        self.seq += 1;
        Command {
            seq: self.seq,
            sent_at_us: operator_clock_us(self.now() - TRIP_S),
            x_d: [v_d[0] * self.t3, v_d[1] * self.t3],
            v_d,
            enable,
        }
    }

    /// Alice sends her next command now.
    fn send(&mut self, v_d: [f64; 2], enable: bool) -> Result<(), Rejection> {
        let command = self.next_command(v_d, enable);
        let now = self.now();
        self.last_sent = Some((command, now));
        self.sup.command(ALICE, &command, now)
    }

    /// One servo period: rescan if due, tick, move the plant.
    fn advance(&mut self) -> Sample {
        let now = self.now();
        if !self.scans_frozen && self.k.is_multiple_of(self.ticks_per_scan) {
            self.scan = Scan {
                ranges: self.ring.scan_ideal(&self.world, &self.plant.pose(), now),
                taken_at_s: now,
            };
        }
        let tick = self.sup.tick(
            now,
            &Sensors {
                odometry: self.plant.odometry(),
                scan: Some(&self.scan),
                contacts: self.contacts,
                fault: self.fault,
            },
        );
        let status = self.sup.feedback(now).status;
        self.plant.step(tick.drive.v_right, tick.drive.v_left, self.t1);
        let pose = self.plant.pose();
        let touching = self.clearance() <= 0.0;
        if touching && !self.touching {
            self.contacts += 1;
        }
        self.touching = touching;
        self.k += 1;
        Sample {
            t: now,
            tick,
            status,
            pose,
        }
    }

    /// Two GPP periods of Alice's stick pushed with the deadman released:
    /// the robot stays still throughout.
    fn release_deadman(&mut self) {
        for _ in 0..self.ticks_per_command * 2 {
            if self.command_due() {
                assert_eq!(self.send([0.8, 0.0], false), Ok(()));
            }
            assert!(self.advance().still());
        }
    }

    /// One servo period, with Alice sending V_d if a command is due.
    fn step(&mut self, v_d: Option<[f64; 2]>) -> Sample {
        if let Some(v_d) = v_d
            && self.command_due()
        {
            let now = self.now();
            if let Err(e) = self.send(v_d, true) {
                panic!("a valid command was refused at {now:.2} s: {e}");
            }
        }
        self.advance()
    }

    /// `seconds` of servo periods with Alice asking for V_d (or silent).
    fn run(&mut self, seconds: f64, v_d: Option<[f64; 2]>) -> Vec<Sample> {
        let n = (seconds / self.t1).round() as usize;
        (0..n).map(|_| self.step(v_d)).collect()
    }

    /// Clearance between the robot disc and the nearest obstacle (m).
    fn clearance(&self) -> f64 {
        let p = self.plant.pose().translation.vector;
        self.world.clearance(Point2::from(p), ROBOT_RADIUS_M, self.now())
    }
}

/// Operator-clock microseconds for robot-clock time `robot_s`.
fn operator_clock_us(robot_s: f64) -> u64 {
    ((robot_s + OPERATOR_CLOCK_AHEAD_S) * 1e6).round() as u64
}

/// The largest |u| in `samples`.
fn peak_speed(samples: &[Sample]) -> f64 {
    samples.iter().map(|s| s.tick.drive.u.abs()).fold(0.0, f64::max)
}

/// The first sample from which the robot stays still to the end.
fn settled_at(samples: &[Sample]) -> Option<&Sample> {
    let moving = samples.iter().rposition(|s| !s.still());
    match moving {
        None => samples.first(),
        Some(i) => samples.get(i + 1),
    }
}

/// Checks that from `before` (the last sample before a stop) through
/// `samples` |u| never drops by more than `decel`·T1 in one period and
/// never changes sign.
fn assert_brakes_gently(before: &Sample, samples: &[Sample], decel: f64, t1: f64) {
    let mut prev = before;
    for s in samples {
        let (a, b) = (prev.tick.drive.u, s.tick.drive.u);
        let drop = a.abs() - b.abs();
        assert!(
            drop <= decel * t1 + TOL,
            "at {:.2} s |u| fell {:.4} m/s in one period ({a:.4} → {b:.4}): {:.2} m/s² > {decel} m/s²",
            s.t,
            drop,
            drop / t1
        );
        assert!(a * b >= 0.0, "at {:.2} s u changed sign while braking: {a} → {b}", s.t);
        prev = s;
    }
}

/// Checks that the robot is still within `allowed_s` of `from_s`, and
/// reports when it got there.
fn assert_still_by(samples: &[Sample], from_s: f64, allowed_s: f64, what: &str) -> f64 {
    let settled = settled_at(samples).unwrap_or_else(|| panic!("{what}: still moving at the end of the run"));
    assert!(
        settled.t <= from_s + allowed_s + TOL,
        "{what}: still after {:.3} s, allowed {:.3} s",
        settled.t - from_s,
        allowed_s
    );
    settled.t
}

/// Signed heading change between two poses (rad).
fn heading_change(from: &Isometry2<f64>, to: &Isometry2<f64>) -> f64 {
    from.rotation.angle_to(&to.rotation)
}

// 1. Watchdog ---------------------------------------------------------------

#[test]
fn watchdog_brakes_a_fast_robot_to_a_stop_within_the_timeout_and_resumes_with_commands() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let cruise = rig.run(6.0, Some([1.0, 0.0]));
    let last = *cruise.last().expect("six seconds of ticks");
    assert!(
        last.tick.drive.u > 0.95,
        "the robot should cruise near 1 m/s: {:?}",
        last.tick.drive
    );
    let (_, last_command_s) = rig.last_sent.expect("commands were sent");

    // The link goes quiet.
    let quiet = rig.run(2.0, None);
    let speed = peak_speed(&quiet).max(last.tick.drive.u.abs());
    let allowed = COMMAND_TIMEOUT_S + speed / stop_decel() + 2.0 * t1;
    let still_at = assert_still_by(&quiet, last_command_s, allowed, "watchdog stop");
    assert_brakes_gently(&last, &quiet, stop_decel(), t1);
    for s in quiet
        .iter()
        .filter(|s| s.t < last_command_s + COMMAND_TIMEOUT_S - t1 / 2.0)
    {
        assert_eq!(
            s.tick.stop,
            None,
            "watchdog fired {:.3} s after the last command",
            s.t - last_command_s
        );
    }
    for s in quiet.iter().filter(|s| s.t >= still_at) {
        assert_eq!(s.tick.stop, Some(StopReason::Watchdog), "at {:.2} s", s.t);
        assert!(
            s.status.has(Status::WATCHDOG),
            "WATCHDOG bit clear while stopped at {:.2} s",
            s.t
        );
        assert!(
            s.status.has(Status::STOPPED),
            "STOPPED bit clear while stopped at {:.2} s",
            s.t
        );
    }

    // Commands resume: the first one, within a GPP period, clears the
    // watchdog.
    let resumed_at = rig.now();
    let resumed = rig.run(1.0, Some([1.0, 0.0]));
    for s in resumed.iter().filter(|s| s.t >= resumed_at + rig.t3 - TOL) {
        assert_eq!(
            s.tick.stop, None,
            "still stopped at {:.2} s after commands resumed",
            s.t
        );
        assert!(!s.status.has(Status::WATCHDOG), "WATCHDOG bit set at {:.2} s", s.t);
    }
    let end = resumed.last().expect("a second of ticks").tick.drive;
    assert!(end.u > 0.3, "the robot should drive again: {end:?}");
}

// 2. Sonar stale ------------------------------------------------------------

#[test]
fn stale_sonar_stops_translation_but_still_turns_in_place() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let before = rig.run(4.0, Some([0.8, 0.0]));
    let last = *before.last().expect("four seconds of ticks");
    assert!(
        last.tick.drive.u > 0.7,
        "the robot should be driving: {:?}",
        last.tick.drive
    );
    assert!(
        before.iter().all(|s| !s.status.has(Status::SONAR_STALE)),
        "fresh scans flagged stale"
    );

    // The ring stops updating; the operator keeps asking to go forward.
    rig.scans_frozen = true;
    let frozen_at = rig.scan.taken_at_s;
    let stale = rig.run(1.5, Some([0.8, 0.0]));
    let speed = peak_speed(&stale).max(last.tick.drive.u.abs());
    let allowed = SONAR_TIMEOUT_S + speed / stop_decel() + 2.0 * t1;
    assert_still_by(&stale, frozen_at, allowed, "stale-sonar stop");
    assert_brakes_gently(&last, &stale, stop_decel(), t1);
    for s in stale.iter().filter(|s| s.t - frozen_at > SONAR_TIMEOUT_S + TOL) {
        assert!(s.status.has(Status::SONAR_STALE), "SONAR_STALE clear at {:.2} s", s.t);
    }

    // A lateral request while stale turns the robot on the spot.
    let heading_before = rig.plant.pose();
    let turning = rig.run(1.0, Some([0.0, 0.5]));
    for s in &turning {
        assert!(
            s.tick.drive.u.abs() <= 1e-12,
            "translating on stale sonar at {:.2} s: {:?}",
            s.t,
            s.tick.drive
        );
        assert!(s.status.has(Status::SONAR_STALE), "SONAR_STALE clear at {:.2} s", s.t);
    }
    let end = turning.last().expect("a second of ticks");
    assert!(
        end.tick.drive.omega > 0.5,
        "a left request should turn left: {:?}",
        end.tick.drive
    );
    let turned = heading_change(&heading_before, &end.pose);
    assert!(turned > 0.5, "heading changed only {turned:.3} rad");
    let moved = (end.pose.translation.vector - heading_before.translation.vector).norm();
    assert!(moved < 1e-9, "the robot moved {moved} m while turning in place");

    // Scans resume: the robot may translate again.
    rig.scans_frozen = false;
    let fresh = rig.run(1.0, Some([0.8, 0.0]));
    let end = fresh.last().expect("a second of ticks");
    assert!(!end.status.has(Status::SONAR_STALE), "SONAR_STALE set with fresh scans");
    assert!(
        end.tick.drive.u > 0.2,
        "no translation with fresh scans: {:?}",
        end.tick.drive
    );
}

// 3. Rejections -------------------------------------------------------------

/// A command that must be refused, and how.
struct Bad {
    what: &'static str,
    session: SessionId,
    command: Command,
    expect: Expect,
}

/// The refusal expected.
enum Expect {
    Exactly(Rejection),
    /// `Rejection::Stale` with an age near this (s).
    StaleAbout {
        seq: u64,
        age_s: f64,
    },
}

/// Lateness of the stale command beyond the fastest trip (s).
const STALE_BY_S: f64 = 0.5;

/// Every kind of command the gate must refuse, given the last good command
/// Alice sent (`last`, seq ≥ 2) and the time `now`. Whatever is finite
/// asks for something the robot is not doing (reverse and turn), so that
/// applying it would show in the drive.
fn bad_commands(last: &Command, now: f64) -> Vec<Bad> {
    let s = last.seq;
    let next = s + 1;
    let sent_now = operator_clock_us(now - TRIP_S);
    let reverse = Command {
        seq: next,
        sent_at_us: sent_now,
        x_d: [-0.05, 0.04],
        v_d: [-1.0, 0.8],
        enable: true,
    };
    vec![
        Bad {
            what: "NaN x_d with the largest seq",
            session: ALICE,
            command: Command {
                seq: u64::MAX,
                x_d: [f64::NAN, 0.0],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::NotFinite {
                seq: u64::MAX,
                field: "x_d",
            }),
        },
        Bad {
            what: "infinite v_d",
            session: ALICE,
            command: Command {
                v_d: [f64::INFINITY, 0.0],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::NotFinite {
                seq: next,
                field: "v_d",
            }),
        },
        Bad {
            what: "NaN v_d",
            session: ALICE,
            command: Command {
                v_d: [0.0, f64::NAN],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::NotFinite {
                seq: next,
                field: "v_d",
            }),
        },
        Bad {
            what: "-infinite x_d",
            session: ALICE,
            command: Command {
                x_d: [0.0, f64::NEG_INFINITY],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::NotFinite {
                seq: next,
                field: "x_d",
            }),
        },
        Bad {
            what: "|v_d| far over the limit",
            session: ALICE,
            command: Command {
                v_d: [-30.0, 0.0],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::OutOfRange {
                seq: next,
                field: "v_d",
                value: 30.0,
                bound: 2.4,
            }),
        },
        Bad {
            what: "|x_d| far over the bound",
            session: ALICE,
            command: Command {
                x_d: [0.0, -5.0],
                ..reverse
            },
            expect: Expect::Exactly(Rejection::OutOfRange {
                seq: next,
                field: "x_d",
                value: 5.0,
                bound: 1.0,
            }),
        },
        Bad {
            what: "duplicate of the last good command",
            session: ALICE,
            command: *last,
            expect: Expect::Exactly(Rejection::OutOfOrder { seq: s, newest: s }),
        },
        Bad {
            what: "reordered (older seq)",
            session: ALICE,
            command: Command {
                seq: s - 1,
                sent_at_us: last.sent_at_us.saturating_sub(50_000),
                ..reverse
            },
            expect: Expect::Exactly(Rejection::OutOfOrder { seq: s - 1, newest: s }),
        },
        Bad {
            what: "from an observer",
            session: BOB,
            command: reverse,
            expect: Expect::Exactly(Rejection::NotController { seq: next }),
        },
        Bad {
            what: "from a session that never joined",
            session: STRANGER,
            command: reverse,
            expect: Expect::Exactly(Rejection::NotController { seq: next }),
        },
        Bad {
            what: "stale (delayed far beyond the fastest trip)",
            session: ALICE,
            command: Command {
                sent_at_us: operator_clock_us(now - TRIP_S - STALE_BY_S),
                ..reverse
            },
            expect: Expect::StaleAbout {
                seq: next,
                age_s: STALE_BY_S,
            },
        },
    ]
}

/// Sends every bad command to `rig` and checks each refusal; returns how
/// many were sent.
fn inject_bad(rig: &mut Rig) -> u64 {
    let Some((last, _)) = rig.last_sent else { return 0 };
    if last.seq < 2 {
        return 0;
    }
    let now = rig.now();
    let mut sent = 0;
    for bad in bad_commands(&last, now) {
        let got = rig.sup.command(bad.session, &bad.command, now);
        sent += 1;
        match (&bad.expect, got) {
            (Expect::Exactly(want), got) => assert_eq!(got, Err(*want), "{} at {now:.2} s", bad.what),
            (
                &Expect::StaleAbout { seq, age_s },
                Err(Rejection::Stale {
                    seq: got_seq,
                    age_s: got_age,
                }),
            ) => {
                assert_eq!(got_seq, seq, "{}", bad.what);
                assert!(
                    (got_age - age_s).abs() < 1e-3,
                    "{}: age {got_age} s, expected about {age_s} s",
                    bad.what
                );
            }
            (Expect::StaleAbout { .. }, got) => panic!("{} at {now:.2} s: expected Stale, got {got:?}", bad.what),
        }
    }
    sent
}

#[test]
fn bad_commands_are_refused_counted_and_change_nothing() {
    let mut clean = Rig::free_space();
    let mut dirty = Rig::free_space();
    let drive_s = 3.0;
    let total_s = 4.5;
    let n = (total_s / clean.t1).round() as usize;
    let mut injected = 0;
    let mut last_clean = None;
    for _ in 0..n {
        let driving = clean.now() < drive_s;
        let v_d = driving.then_some([0.6, 0.1]);
        // Bad commands just before the good one of the period, and between
        // periods; after `drive_s` only bad ones arrive, which must not
        // keep the robot alive.
        let offset = dirty.k % dirty.ticks_per_command;
        if offset == 0 || offset == 2 {
            injected += inject_bad(&mut dirty);
        }
        let a = clean.step(v_d);
        let b = dirty.step(v_d);
        assert_eq!(a.tick, b.tick, "bad commands changed the drive at {:.2} s", a.t);
        let (mut fa, mut fb) = (clean.sup.feedback(a.t), dirty.sup.feedback(b.t));
        (fa.counters, fb.counters) = (Default::default(), Default::default());
        assert_eq!(fa, fb, "bad commands changed the feedback at {:.2} s", a.t);
        last_clean = Some(a);
    }
    assert!(injected > 500, "only {injected} bad commands were sent");
    let (c, d) = (clean.sup.counters(), dirty.sup.counters());
    assert_eq!(c.commands_rejected, 0);
    assert_eq!(d.commands_rejected, injected, "every refusal is counted");
    assert_eq!(c.commands_applied, d.commands_applied, "the good commands all applied");
    assert_eq!(c.commands_applied, (drive_s / clean.t3).round() as u64);
    // The run is meaningful: the robot drove, then the watchdog stopped it
    // although bad commands kept arriving.
    let end = last_clean.expect("ticks ran");
    assert_eq!(end.tick.stop, Some(StopReason::Watchdog));
    assert!(
        end.still(),
        "the robot should be still at the end: {:?}",
        end.tick.drive
    );
}

// 4. Limits -----------------------------------------------------------------

#[test]
fn a_request_over_the_top_speed_stays_within_every_limit() {
    let limits = Profile::fast().limits;
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let request = 2.3;
    assert!(request < 2.0 * limits.max_speed_mps, "the gate must accept the request");
    let mut samples = Vec::new();
    for deg in [0.0f64, 45.0, 90.0, 180.0, -135.0, -90.0, 10.0] {
        let a = deg.to_radians();
        samples.extend(rig.run(3.0, Some([request * a.cos(), request * a.sin()])));
    }
    let peak_u = peak_speed(&samples);
    // On stale sonar a sideways request turns on the spot at V_d·y / b,
    // here 11.5 rad/s before the clamp.
    rig.scans_frozen = true;
    samples.extend(rig.run(1.0, Some([0.0, request])));
    samples.extend(rig.run(1.0, Some([0.0, -request])));
    assert_eq!(rig.sup.counters().commands_rejected, 0, "a 2.3 m/s request is valid");
    let mut prev = DriveCommand::default();
    for s in &samples {
        let d = s.tick.drive;
        let at = s.t;
        assert_eq!(s.tick.stop, None, "stopped at {at:.2} s");
        assert!(
            d.u.abs() <= limits.max_speed_mps + TOL,
            "|u| over the limit at {at:.2} s: {d:?}"
        );
        assert!(
            d.omega.abs() <= limits.max_turn_rate_rps + TOL,
            "|ω| over the limit at {at:.2} s: {d:?}"
        );
        let wheel = d.v_right.abs().max(d.v_left.abs());
        assert!(
            wheel <= limits.max_wheel_speed_mps + TOL,
            "wheel at {wheel} m/s at {at:.2} s: {d:?}"
        );
        let du = (d.u - prev.u).abs();
        assert!(
            du <= limits.max_accel_mps2 * t1 + TOL,
            "Δu = {du} in one period at {at:.2} s"
        );
        let dw = (d.omega - prev.omega).abs();
        assert!(
            dw <= limits.max_turn_accel_rps2 * t1 + TOL,
            "Δω = {dw} in one period at {at:.2} s"
        );
        prev = d;
    }
    // The requests pushed against the speed and turn-rate clamps, so both
    // were exercised. (The wheel clamp binds only with |u| and |ω| both near
    // their limits, which these requests do not reach.)
    assert!(peak_u > limits.max_speed_mps - 0.01, "peak |u| {peak_u}");
    let peak_turn = samples.iter().map(|s| s.tick.drive.omega.abs()).fold(0.0, f64::max);
    assert!(peak_turn > limits.max_turn_rate_rps - TOL, "peak |ω| {peak_turn}");
}

// 5. E-stop -----------------------------------------------------------------

#[test]
fn estop_latches_until_the_controller_resets_and_a_new_command_arrives() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let cruise = rig.run(3.0, Some([0.8, 0.0]));
    let last = *cruise.last().expect("three seconds of ticks");
    assert!(
        last.tick.drive.u > 0.5,
        "the robot should be driving: {:?}",
        last.tick.drive
    );

    rig.sup.estop();
    let pressed_at = rig.now();
    // The operator keeps sending valid commands: none moves the robot.
    let latched = rig.run(3.0, Some([0.8, 0.0]));
    let allowed = peak_speed(&latched).max(last.tick.drive.u) / stop_decel() + 2.0 * t1;
    assert_still_by(&latched, pressed_at, allowed, "e-stop");
    assert_brakes_gently(&last, &latched, stop_decel(), t1);
    for s in &latched {
        assert_eq!(s.tick.stop, Some(StopReason::EStop), "at {:.2} s", s.t);
        assert!(s.status.has(Status::ESTOP), "ESTOP bit clear at {:.2} s", s.t);
    }

    // Only the controller may reset.
    assert!(rig.sup.reset_estop(BOB).is_err(), "an observer reset the e-stop");
    assert!(rig.sup.reset_estop(STRANGER).is_err(), "a stranger reset the e-stop");
    let after_refused = rig.run(0.5, Some([0.8, 0.0]));
    assert!(after_refused.iter().all(|s| s.still() && s.status.has(Status::ESTOP)));

    assert_eq!(rig.sup.reset_estop(ALICE), Ok(()));
    // Reset, but no new command yet: still.
    let waiting = rig.run(0.5, None);
    for s in &waiting {
        assert!(s.still(), "moved after the reset without a new command at {:.2} s", s.t);
        assert!(s.tick.stop.is_some(), "no stop reason after the reset at {:.2} s", s.t);
        assert!(
            !s.status.has(Status::ESTOP),
            "ESTOP bit set after the reset at {:.2} s",
            s.t
        );
    }
    // A new command with the deadman released: still.
    let mut released = Vec::new();
    for _ in 0..rig.ticks_per_command * 4 {
        if rig.command_due() {
            assert_eq!(rig.send([0.8, 0.0], false), Ok(()));
        }
        released.push(rig.advance());
    }
    for s in &released {
        assert!(s.still(), "moved with the deadman released at {:.2} s", s.t);
        assert_eq!(s.tick.stop, Some(StopReason::Deadman));
    }
    // A new command with the deadman held: it drives.
    let moving = rig.run(1.0, Some([0.8, 0.0]));
    let end = moving.last().expect("a second of ticks").tick;
    assert_eq!(end.stop, None);
    assert!(
        end.drive.u > 0.3,
        "the robot should drive after the reset: {:?}",
        end.drive
    );
}

/// A base fault (a CAN module gone silent, say) brakes whatever the
/// operator asks, shows in the status, and when it clears the robot stays
/// still until the deadman has been released once: a stick held through
/// the fault does not restart the robot.
#[test]
fn a_base_fault_brakes_and_needs_the_deadman_released_once_it_clears() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let cruise = rig.run(3.0, Some([0.8, 0.0]));
    let last = *cruise.last().expect("three seconds of ticks");
    assert!(last.tick.drive.u > 0.5, "not driving: {:?}", last.tick.drive);

    rig.fault = Some(BaseFault::Silent(BaseModule::Drive));
    let from = rig.now();
    let faulted = rig.run(2.0, Some([0.8, 0.0]));
    let allowed = last.tick.drive.u / stop_decel() + 2.0 * t1;
    assert_still_by(&faulted, from, allowed, "base fault");
    assert_brakes_gently(&last, &faulted, stop_decel(), t1);
    for s in &faulted {
        assert_eq!(s.tick.stop, Some(StopReason::BaseFault), "at {:.2} s", s.t);
        assert!(s.status.has(Status::BASE_FAULT), "BASE_FAULT bit clear at {:.2} s", s.t);
    }

    // The fault clears; the operator still holds the stick.
    rig.fault = None;
    let held = rig.run(1.0, Some([0.8, 0.0]));
    for s in &held {
        assert!(s.still(), "moved under a held stick after the fault at {:.2} s", s.t);
        assert_eq!(s.tick.stop, Some(StopReason::Deadman), "at {:.2} s", s.t);
        assert!(!s.status.has(Status::BASE_FAULT), "BASE_FAULT bit set at {:.2} s", s.t);
    }
    // Released once, then held: it drives.
    rig.release_deadman();
    let moving = rig.run(1.0, Some([0.8, 0.0]));
    let end = moving.last().expect("a second of ticks").tick;
    assert_eq!(end.stop, None);
    assert!(end.drive.u > 0.3, "should drive after the fault: {:?}", end.drive);
}

/// Review finding: a deadman released *during* a base fault re-armed the
/// robot (only the tick the fault appeared disarmed it), so an operator
/// who let go and grabbed the stick again during a bus-off drove the
/// moment the fault cleared. The release must come after the fault has
/// cleared, as after an e-stop reset.
#[test]
fn a_deadman_released_during_a_base_fault_does_not_rearm_the_robot() {
    let mut rig = Rig::free_space();
    let cruise = rig.run(2.0, Some([0.8, 0.0]));
    assert!(cruise.last().is_some_and(|s| s.tick.drive.u > 0.5), "not driving");

    rig.fault = Some(BaseFault::Bus(robot_daemon::core::fault::BusFault::BusOff));
    rig.run(1.0, Some([0.8, 0.0]));
    // Still in the fault: the operator lets go, then grabs the stick again.
    let mut released = 0;
    for _ in 0..rig.ticks_per_command * 3 {
        if rig.command_due() {
            assert_eq!(rig.send([0.8, 0.0], false), Ok(()));
            released += 1;
        }
        let s = rig.advance();
        assert_eq!(s.tick.stop, Some(StopReason::BaseFault), "at {:.2} s", s.t);
    }
    assert!(released >= 2, "{released} released commands during the fault");
    let regrabbed = rig.run(0.5, Some([0.8, 0.0]));
    assert!(regrabbed.iter().all(Sample::still));

    // The fault clears with the stick held: still, for want of a release.
    rig.fault = None;
    let held = rig.run(1.0, Some([0.8, 0.0]));
    for s in &held {
        assert!(s.still(), "drove on a release made during the fault at {:.2} s", s.t);
        assert_eq!(s.tick.stop, Some(StopReason::Deadman), "at {:.2} s", s.t);
    }
    // Released after the fault, then held: it drives.
    rig.release_deadman();
    let moving = rig.run(1.0, Some([0.8, 0.0]));
    let end = moving.last().expect("a second of ticks").tick;
    assert_eq!(end.stop, None);
    assert!(end.drive.u > 0.3, "should drive after a fresh release: {:?}", end.drive);
}

/// The modules boot (a base fault) before any controller is connected: no
/// stick was held through that, so the controller who joins afterwards
/// drives without first releasing the deadman. Found in `demo --backend
/// sim-can`, where the route follower, holding the deadman from its first
/// command, never moved the robot.
#[test]
fn a_base_fault_with_no_controller_asks_nothing_of_the_next_one() {
    let mut rig = Rig::free_space();
    rig.sup.leave(ALICE);
    rig.fault = Some(BaseFault::Bus(robot_daemon::core::fault::BusFault::BusOff));
    for _ in 0..rig.ticks_per_command * 4 {
        assert!(rig.advance().still());
    }
    rig.fault = None;
    rig.advance();
    assert!(rig.sup.join(ALICE, Role::Controller, "alice", WIRE_VERSION).is_ok());
    let moving = rig.run(1.0, Some([0.8, 0.0]));
    let end = moving.last().expect("a second of ticks").tick;
    assert_eq!(end.stop, None);
    assert!(
        end.drive.u > 0.3,
        "a fault before the session disarmed it: {:?}",
        end.drive
    );
}

// 6. Leaving and the lease --------------------------------------------------

#[test]
fn controller_leaving_brakes_at_once_and_frees_the_lease() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    // A second controller is refused, naming the holder; Bob is already an
    // observer and Carol may join as one.
    let carol: SessionId = 3;
    assert_eq!(
        rig.sup.join(BOB, Role::Controller, "bob", WIRE_VERSION).err(),
        Some(Reject::LeaseHeld { holder: "alice".into() })
    );
    let observer = rig.sup.join(carol, Role::Observer, "carol", WIRE_VERSION);
    assert_eq!(observer.map(|w| w.role), Ok(Role::Observer));

    let cruise = rig.run(3.0, Some([0.8, 0.0]));
    let last = *cruise.last().expect("three seconds of ticks");
    assert!(
        last.tick.drive.u > 0.5,
        "the robot should be driving: {:?}",
        last.tick.drive
    );
    assert!(last.status.has(Status::CONTROLLED));

    rig.sup.leave(ALICE);
    let left_at = rig.now();
    let stopping = rig.run(1.5, None);
    // Braking starts on the very next tick, at the brake rate.
    let first = stopping.first().expect("ticks ran");
    assert_eq!(first.tick.stop, Some(StopReason::NoController));
    let drop = last.tick.drive.u - first.tick.drive.u;
    assert!(
        (drop - stop_decel() * t1).abs() < 1e-6,
        "first tick after leaving: u {} → {}, expected a drop of {}",
        last.tick.drive.u,
        first.tick.drive.u,
        stop_decel() * t1
    );
    assert!(
        !first.status.has(Status::CONTROLLED),
        "CONTROLLED bit set after the controller left"
    );
    let allowed = last.tick.drive.u / stop_decel() + 2.0 * t1;
    assert_still_by(&stopping, left_at, allowed, "controller left");
    assert_brakes_gently(&last, &stopping, stop_decel(), t1);

    // Alice's commands no longer count.
    let stale_alice = rig.next_command([0.8, 0.0], true);
    assert_eq!(
        rig.sup.command(ALICE, &stale_alice, rig.now()),
        Err(Rejection::NotController { seq: stale_alice.seq })
    );

    // The lease is free: Bob takes it, and his own seq numbering (from 1)
    // is accepted although Alice's was far higher.
    let welcome = rig.sup.join(BOB, Role::Controller, "bob", WIRE_VERSION);
    assert_eq!(welcome.map(|w| w.role), Ok(Role::Controller));
    assert_eq!(
        rig.sup.join(carol, Role::Controller, "carol", WIRE_VERSION).err(),
        Some(Reject::LeaseHeld { holder: "bob".into() })
    );
    let mut bob_seq = 0;
    let mut driving = Vec::new();
    for _ in 0..100 {
        if rig.command_due() {
            bob_seq += 1;
            let command = Command {
                seq: bob_seq,
                sent_at_us: operator_clock_us(rig.now() - TRIP_S),
                x_d: [0.8 * rig.t3, 0.0],
                v_d: [0.8, 0.0],
                enable: true,
            };
            assert_eq!(
                rig.sup.command(BOB, &command, rig.now()),
                Ok(()),
                "Bob's command {bob_seq}"
            );
        }
        driving.push(rig.advance());
    }
    let end = driving.last().expect("ticks ran");
    assert!(end.status.has(Status::CONTROLLED));
    assert!(end.tick.drive.u > 0.3, "Bob should drive: {:?}", end.tick.drive);
}

// 7. Not wedged -------------------------------------------------------------

/// Distance from the robot centre to the wall in front of it (m).
const WALL_AHEAD_M: f64 = 0.45;

/// A long wall `WALL_AHEAD_M` in front of a robot at the origin facing +x.
fn wall_ahead() -> World {
    World::new(vec![Obstacle::fixed(Shape::Segment {
        a: Point2::new(WALL_AHEAD_M, -5.0),
        b: Point2::new(WALL_AHEAD_M, 5.0),
    })])
}

/// How hard the operator pushes towards the wall (m/s). The avoidance's
/// stand-off d = ρ_o − D_r·V_d/K_o must stay outside the front transducers'
/// blanking zone (centre 0.35 m from the wall), so V_d < 0.225 m/s; see
/// [`pushing_at_a_wall_never_touches_it`] for harder pushes.
const PUSH_MPS: f64 = 0.2;

/// A rig whose robot was driven at the wall until the avoidance held it
/// still; checks that it did.
fn held_at_wall() -> Rig {
    let mut rig = Rig::new(wall_ahead());
    let pushing = rig.run(5.0, Some([PUSH_MPS, 0.0]));
    let min_clearance = pushing
        .iter()
        .map(|s| WALL_AHEAD_M - s.pose.translation.x - ROBOT_RADIUS_M)
        .fold(f64::INFINITY, f64::min);
    assert!(
        min_clearance > 0.0,
        "the robot hit the wall: clearance {min_clearance:.3} m"
    );
    let last_second = &pushing[pushing.len() - 100..];
    for s in last_second {
        assert_eq!(
            s.tick.stop, None,
            "held by a stop, not by the avoidance, at {:.2} s",
            s.t
        );
        assert!(
            s.tick.drive.u.abs() < 0.01,
            "not held still near the wall at {:.2} s: {:?}",
            s.t,
            s.tick.drive
        );
    }
    let drift = last_second[last_second.len() - 1].pose.translation.x - last_second[0].pose.translation.x;
    assert!(
        drift.abs() < 0.01,
        "crept {drift:.4} m towards the wall in the last second"
    );
    assert_eq!(rig.sup.counters().contacts, 0);
    rig
}

#[test]
fn a_robot_held_at_a_wall_backs_away_when_asked() {
    let mut rig = held_at_wall();
    let start = rig.plant.pose();
    let backing = rig.run(2.0, Some([-0.4, 0.0]));
    let end = backing.last().expect("two seconds of ticks").pose;
    let gained = start.translation.x - end.translation.x;
    assert!(gained > 0.3, "backed away only {gained:.3} m from the wall");
    let turned = heading_change(&start, &end).abs();
    assert!(turned < 0.1, "turned {turned:.3} rad instead of backing straight");
    assert!(backing.iter().all(|s| s.tick.stop.is_none()));
    assert_eq!(rig.sup.counters().contacts, 0);
}

#[test]
fn a_robot_held_at_a_wall_turns_when_asked_sideways() {
    let mut rig = held_at_wall();
    let start = rig.plant.pose();
    let turning = rig.run(2.0, Some([0.0, 0.4]));
    // Summed tick by tick: more than half a turn in 2 s wraps the net change.
    let turned: f64 = std::iter::once(start)
        .chain(turning.iter().map(|s| s.pose))
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| heading_change(&w[0], &w[1]))
        .sum();
    assert!(turned > 0.3, "a left request turned the robot only {turned:.3} rad");
    assert!(turning.iter().all(|s| s.tick.stop.is_none()));
    assert_eq!(rig.sup.counters().contacts, 0, "turning hit the wall");
}

/// Found by this test: pushed at a wall with V_d ≥ 0.4 m/s the robot used
/// to touch it. Once the wall is inside the front transducers' 0.15 m
/// blanking distance they read max range, the repulsion stops growing
/// (K_o·(ρ − 0.35) ≈ 2.3 N at rest against the operator's pull D_r·V_d, 4 N
/// at 0.4 m/s) and the robot kept closing. The approach guard
/// (`core::guard`) now bounds the approach speed so the robot halts outside
/// the blind zone.
#[test]
fn pushing_at_a_wall_never_touches_it() {
    let mut contacts = Vec::new();
    for start_m in [WALL_AHEAD_M, 2.0] {
        for push in [0.2, 0.3, 0.4, 0.8, 1.2] {
            let world = World::new(vec![Obstacle::fixed(Shape::Segment {
                a: Point2::new(start_m, -5.0),
                b: Point2::new(start_m, 5.0),
            })]);
            let mut rig = Rig::new(world);
            for _ in 0..1200 {
                let s = rig.step(Some([push, 0.0]));
                if rig.clearance() <= 0.0 {
                    contacts.push(format!(
                        "wall {start_m} m, V_d {push} m/s: contact at {:.2} s, u {:.2} m/s",
                        s.t, s.tick.drive.u
                    ));
                    break;
                }
            }
        }
    }
    assert!(contacts.is_empty(), "the robot hit the wall:\n{}", contacts.join("\n"));
}

/// The research setting for the seed's Fig. 18: with autonomous avoidance
/// off the operator still feels the wall (F_b in every feedback) but the
/// robot does what it is told, into the wall; with it on, the same push
/// never touches it. Protects both halves: the switch must not leak into
/// the default, and "off" must really be off.
#[test]
fn without_autonomous_avoidance_the_wall_is_felt_but_not_avoided() {
    let mut felt = 0.0f64;
    let mut rig = Rig::with_config(
        wall_ahead(),
        SupervisorConfig {
            autonomous_avoidance: false,
            ..config()
        },
    );
    let mut touched = false;
    for _ in 0..300 {
        rig.step(Some([0.3, 0.0]));
        felt = felt.max(Vector2::from(rig.sup.feedback(rig.now()).force).norm());
        touched |= rig.clearance() <= 0.0;
    }
    assert!(touched, "with avoidance off the robot still kept off the wall");
    assert!(felt > 1.0, "the wall was not fed back: peak |F_b| {felt:.2} N");

    let mut rig = Rig::new(wall_ahead());
    for _ in 0..300 {
        rig.step(Some([0.3, 0.0]));
        assert!(rig.clearance() > 0.0, "with avoidance on the robot touched the wall");
    }
}

// 8. Shutdown ---------------------------------------------------------------

#[test]
fn shutdown_brakes_to_still_and_refuses_new_sessions() {
    let mut rig = Rig::free_space();
    let t1 = rig.t1;
    let cruise = rig.run(3.0, Some([0.8, 0.0]));
    let last = *cruise.last().expect("three seconds of ticks");
    assert!(
        last.tick.drive.u > 0.5,
        "the robot should be driving: {:?}",
        last.tick.drive
    );

    rig.sup.shutdown();
    let began = rig.now();
    let stopping = rig.run(1.5, Some([0.8, 0.0]));
    let allowed = peak_speed(&stopping).max(last.tick.drive.u) / stop_decel() + 2.0 * t1;
    assert_still_by(&stopping, began, allowed, "shutdown");
    assert_brakes_gently(&last, &stopping, stop_decel(), t1);
    for s in &stopping {
        assert_eq!(s.tick.stop, Some(StopReason::ShuttingDown), "at {:.2} s", s.t);
        assert!(
            s.status.has(Status::SHUTTING_DOWN),
            "SHUTTING_DOWN bit clear at {:.2} s",
            s.t
        );
    }
    for (session, role) in [(10, Role::Controller), (11, Role::Observer), (ALICE, Role::Controller)] {
        assert_eq!(
            rig.sup.join(session, role, "late", WIRE_VERSION).err(),
            Some(Reject::ShuttingDown),
            "{role} join during shutdown"
        );
    }
}

// 9. Brake rate of every stop ----------------------------------------------

/// A brake gentler than the servo's acceleration limit (m/s²).
const GENTLE_BRAKE_MPS2: f64 = 0.75;

/// Cruises at 0.8 m/s with a gentle brake configured, triggers a stop and
/// describes each way it failed to brake at that rate: decelerating harder
/// in one period, or not still by speed/brake after `delay_s`.
/// `commanding` keeps valid commands coming during the stop.
fn gentle_stop_failures(what: &str, trigger: fn(&mut Rig), delay_s: f64, commanding: bool) -> Vec<String> {
    let mut rig = Rig::with_config(
        World::default(),
        SupervisorConfig {
            brake_decel_mps2: GENTLE_BRAKE_MPS2,
            ..config()
        },
    );
    let t1 = rig.t1;
    let cruise = rig.run(4.0, Some([0.8, 0.0]));
    let last = *cruise.last().expect("four seconds of ticks");
    trigger(&mut rig);
    let began = rig.now();
    let stopping = rig.run(2.0, commanding.then_some([0.8, 0.0]));
    let mut failures = Vec::new();
    let mut prev = last;
    for s in &stopping {
        let drop = prev.tick.drive.u.abs() - s.tick.drive.u.abs();
        if drop > GENTLE_BRAKE_MPS2 * t1 + TOL {
            failures.push(format!(
                "{what}: |u| fell at {:.2} m/s² {:.3} s after the trigger; the brake is {GENTLE_BRAKE_MPS2} m/s²",
                drop / t1,
                s.t - began
            ));
            break;
        }
        prev = *s;
    }
    let allowed = delay_s + last.tick.drive.u / GENTLE_BRAKE_MPS2 + 2.0 * t1;
    if settled_at(&stopping).is_none_or(|s| s.t > began + allowed + TOL) {
        failures.push(format!("{what}: not still {allowed:.2} s after the trigger"));
    }
    failures
}

/// A stop that brakes at the servo's acceleration limit instead of the
/// configured brake rate passes the tests above, where the two are equal:
/// with a gentler brake, the braking stops must use it.
#[test]
fn braking_stops_use_the_configured_rate_when_gentler_than_the_servo_limit() {
    let mut failures = Vec::new();
    // The watchdog needs silence, and a controller that left sends
    // nothing; the other stops must hold against valid commands. The last
    // command (or scan) came up to one period before the trigger.
    failures.extend(gentle_stop_failures(
        "watchdog",
        |_| {},
        COMMAND_TIMEOUT_S + 0.05,
        false,
    ));
    failures.extend(gentle_stop_failures("e-stop", |rig| rig.sup.estop(), 0.0, true));
    failures.extend(gentle_stop_failures(
        "controller left",
        |rig| rig.sup.leave(ALICE),
        0.0,
        false,
    ));
    failures.extend(gentle_stop_failures("shutdown", |rig| rig.sup.shutdown(), 0.0, true));
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Found by this test: on stale sonar the translation used to brake at the
/// servo's acceleration limit instead of `brake_decel_mps2`.
#[test]
fn a_stale_sonar_stop_uses_the_configured_brake_rate() {
    let failures = gentle_stop_failures(
        "stale sonar",
        |rig| rig.scans_frozen = true,
        SONAR_TIMEOUT_S + 0.05,
        true,
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

// 10. Command latency ------------------------------------------------------

/// A command that arrives between two DAP cycles must reach the wheels in
/// the next servo period, not at the next scan up to T2 later (the issue's
/// goal: arrival to wheel command within one servo period).
#[test]
fn a_command_between_dap_cycles_reaches_the_wheels_in_the_next_servo_period() {
    let mut rig = Rig::free_space();
    let cruise = rig.run(2.0, Some([0.6, 0.0]));
    let before = cruise.last().expect("ticks").tick.drive;
    assert!(before.u > 0.5, "not cruising: {before:?}");
    // Step to a tick that is not a DAP tick, then send a turn request.
    while rig.k.is_multiple_of(rig.ticks_per_scan) {
        rig.advance();
    }
    rig.send([0.6, 0.6], true).expect("valid");
    let next = rig.advance();
    assert_eq!(next.tick.first_applied_at_s, Some(next.t));
    assert!(
        next.tick.drive.omega > before.omega + 0.01,
        "the turn request did not change the wheels this period: {:?} then {:?}",
        before,
        next.tick.drive
    );
}

// 11. Sessions and parameters from the network ------------------------------

/// A flood of sessions, a name full of terminal escapes, and gain changes
/// that would switch avoidance off or blow it up, all from authenticated
/// peers: refused, and the robot is still driven by its controller.
#[test]
fn sessions_are_capped_names_made_printable_and_remote_gains_bounded() {
    let mut rig = Rig::free_space();
    // Alice and Bob hold two of the places.
    let mut open = 2;
    for id in 100..200 {
        match rig.sup.join(id, Role::Observer, "crowd", WIRE_VERSION) {
            Ok(_) => open += 1,
            Err(Reject::Busy { limit }) => {
                assert_eq!(usize::from(limit), open);
                break;
            }
            Err(other) => panic!("unexpected refusal {other:?}"),
        }
    }
    assert_eq!(open, robot_daemon::core::supervisor::MAX_SESSIONS);
    rig.sup.leave(100);
    let evil = format!("\u{1b}]0;pwned\u{7}{}", "x".repeat(500));
    assert!(rig.sup.join(300, Role::Controller, &evil, WIRE_VERSION).is_err());
    rig.sup.leave(ALICE);
    rig.sup
        .join(300, Role::Controller, &evil, WIRE_VERSION)
        .expect("a free place and a free lease");
    match rig.sup.join(301, Role::Controller, "next", WIRE_VERSION) {
        Err(Reject::LeaseHeld { holder }) => {
            assert!(!holder.chars().any(char::is_control), "{holder:?}");
            assert!(holder.chars().count() <= teleop_protocol::MAX_NAME_CHARS);
        }
        other => panic!("expected LeaseHeld, got {other:?}"),
    }

    let set = |rig: &mut Rig, name: &str, value: f64| {
        rig.sup.set_params(
            300,
            &SetParams {
                method: None,
                gains: vec![(name.into(), value)],
            },
        )
    };
    for (name, value) in [("k_o", 0.0), ("rho_o", 0.0), ("k_o", 1e6), ("d_o", 1e9)] {
        let e = set(&mut rig, name, value).expect_err("must be refused");
        assert!(e.to_string().contains(name), "{e}");
    }
    let (_, gains) = set(&mut rig, "k_o", 30.0).expect("a reasonable change");
    assert!(gains.contains(&("k_o".to_string(), 30.0)));
}

/// A peer speaking another wire version is told which versions differ and
/// gets no role.
#[test]
fn another_wire_version_is_refused_naming_both() {
    let mut rig = Rig::free_space();
    match rig.sup.join(400, Role::Observer, "old", WIRE_VERSION + 1) {
        Err(Reject::VersionMismatch { robot, operator }) => {
            assert_eq!((robot, operator), (WIRE_VERSION, WIRE_VERSION + 1))
        }
        other => panic!("expected VersionMismatch, got {other:?}"),
    }
}
