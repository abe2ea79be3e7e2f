//! The CAN backend against the simulated CAN base (`sim_robot::can_base`)
//! over an in-process bus, on a virtual clock: the base steps every
//! millisecond, the real supervisor and the backend every servo period.
//!
//! Protects against: odometry that drifts from the base's motion (encoder
//! wrap, turn source, integration), scans lost or garbled between the
//! sonar module and the planner, a dead bus or module that leaves the
//! drives running, bus errors that are ignored or never clear, a restart
//! that lurches (a stick held through a fault, a brake ramp still running
//! when the fault clears), garbage frames that move the robot, and a
//! SocketCAN path that only works in-process (run on `vcan0` in a fresh
//! network namespace where the kernel has the module; skipped otherwise).

use std::process::Command as Process;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Isometry2;
use robot_daemon::backend::Backend;
use robot_daemon::can::sim::{SimCanBackend, backend_config};
use robot_daemon::can::{CanBackend, HeadingSource, OdometryConfig, SocketCanBus};
use robot_daemon::core::fault::{BaseFault, BaseModule, BusFault};
use robot_daemon::core::profile::Profile;
use robot_daemon::core::servo::{DriveCommand, twist};
use robot_daemon::core::session::SessionId;
use robot_daemon::core::supervisor::{StopReason, Supervisor, SupervisorConfig};
use robot_daemon::serve::config::{BackendChoice, ServeConfig};
use sim_robot::can_base::{CanBaseConfig, SimCanBase};
use sim_robot::scenario::Scenario;
use teleop_protocol::can::{self, BusError, CanBus, CanMessage, DriveState, InProcessBus, RawFrame, ids};
use teleop_protocol::operator_to_robot::Command;
use teleop_protocol::robot_to_operator::Status;
use teleop_protocol::{Role, WIRE_VERSION};

/// A 12 m × 6 m hall, a pillar far ahead: room to drive, echoes on every
/// side. Noise-free sonar and wheels that do not slip, so the scan and the
/// odometry can be compared with the simulator's own numbers.
const HALL: &str = r#"
name = "can-hall"
duration_s = 60.0
seed = 11

[robot]
start = [1.0, 3.0]
heading_deg = 0.0

[operator]
waypoints = [[10.0, 3.0]]

[sonar]
noise_sd_m = 0.0
noise_rel = 0.0
multipath_prob = 0.0
spurious_prob = 0.0

[[obstacle]]
wall = { from = [0.0, 0.0], to = [12.0, 0.0] }
[[obstacle]]
wall = { from = [12.0, 0.0], to = [12.0, 6.0] }
[[obstacle]]
wall = { from = [12.0, 6.0], to = [0.0, 6.0] }
[[obstacle]]
wall = { from = [0.0, 6.0], to = [0.0, 0.0] }
[[obstacle]]
circle = { center = [10.5, 1.0], radius = 0.3 }
"#;

/// The controller's session.
const ALICE: SessionId = 1;
/// The base steps this often (ms).
const BASE_STEP_MS: u64 = 1;
/// The servo period of the fast profile (ms).
const T1_MS: u64 = 10;
/// The GPP period of the fast profile (ms).
const T3_MS: u64 = 50;
/// The drive's silence limit (s).
const DRIVE_LIMIT_S: f64 = 0.05;

fn hall() -> Scenario {
    Scenario::parse(HALL, "can-hall").expect("the test scenario is valid")
}

fn base_config() -> CanBaseConfig {
    CanBaseConfig {
        scan_period_s: 0.05,
        ..CanBaseConfig::default()
    }
}

/// The simulated base and the backend on one bus, stepped by hand.
struct Rig {
    bus: InProcessBus,
    sim: SimCanBase,
    backend: CanBackend,
    sup: Supervisor,
    /// Milliseconds run so far; the next step runs at `ms`.
    ms: u64,
    seq: u64,
}

/// One servo period as the rig saw it.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    stop: Option<StopReason>,
    fault: Option<BaseFault>,
    status: Status,
    /// The supervisor's wheel command.
    command: DriveCommand,
    /// The simulated drive's state and wheel speeds after the period.
    drive: DriveState,
    wheels: (f64, f64),
    truth: Isometry2<f64>,
}

impl Sample {
    fn wheels_still(&self) -> bool {
        self.wheels == (0.0, 0.0)
    }
}

impl Rig {
    fn new(heading: HeadingSource) -> Rig {
        let bus = InProcessBus::new();
        let (master, base) = (bus.attach("master"), bus.attach("base"));
        Rig::on(bus, Box::new(master), Box::new(base), heading)
    }

    fn on(bus: InProcessBus, master: Box<dyn CanBus>, base: Box<dyn CanBus>, heading: HeadingSource) -> Rig {
        let scenario = hall();
        let odometry = OdometryConfig {
            heading,
            ..OdometryConfig::default()
        };
        let config = backend_config(&scenario, &base_config(), odometry);
        let backend = CanBackend::new(config, master).expect("the backend configuration is valid");
        let sim = SimCanBase::new(&scenario, 3, base_config(), base).expect("the base configuration is valid");
        let mut sup = Supervisor::new(SupervisorConfig {
            robot_name: "can-test".into(),
            profile: Profile::fast(),
            method: "collision-vector".into(),
            command_timeout_s: 0.2,
            sonar_timeout_s: 0.25,
            brake_decel_mps2: 1.5,
            feedback_period_s: 0.02,
            wheel_base_m: backend.wheel_base_m(),
            layout: backend.layout(),
            autonomous_avoidance: true,
        })
        .expect("the supervisor configuration is valid");
        sup.join(ALICE, Role::Controller, "alice", WIRE_VERSION)
            .expect("the first controller is accepted");
        Rig {
            bus,
            sim,
            backend,
            sup,
            ms: 0,
            seq: 0,
        }
    }

    fn now(&self) -> f64 {
        self.ms as f64 / 1000.0
    }

    /// `seconds` with the supervisor in the loop and Alice sending `v_d`
    /// with the deadman `held` every GPP period (or nothing).
    fn run(&mut self, seconds: f64, v_d: Option<([f64; 2], bool)>) -> Vec<Sample> {
        let end = self.ms + (seconds * 1000.0).round() as u64;
        let mut samples = Vec::new();
        while self.ms < end {
            let t = self.now();
            if self.ms.is_multiple_of(T1_MS) {
                if let Some((v_d, held)) = v_d
                    && self.ms.is_multiple_of(T3_MS)
                {
                    self.seq += 1;
                    let command = Command {
                        seq: self.seq,
                        sent_at_us: (t * 1e6) as u64 + 1_000_000_000,
                        x_d: [v_d[0] * 0.05, v_d[1] * 0.05],
                        v_d,
                        enable: held,
                    };
                    self.sup
                        .command(ALICE, &command, t)
                        .unwrap_or_else(|e| panic!("command refused at {t:.3} s: {e}"));
                }
                let sensors = self.backend.sense(t);
                let fault = sensors.fault;
                let tick = self.sup.tick(t, &sensors);
                self.backend.actuate(&tick.drive, t);
                self.sim.step(t);
                samples.push(Sample {
                    t,
                    stop: tick.stop,
                    fault,
                    status: self.sup.feedback(t).status,
                    command: tick.drive,
                    drive: self.sim.drive_state(),
                    wheels: self.sim.wheel_speeds(),
                    truth: self.sim.truth(),
                });
            } else {
                self.sim.step(t);
            }
            self.ms += BASE_STEP_MS;
        }
        samples
    }

    /// `seconds` in which the robot's computer does nothing (a stall): the
    /// base runs on, nobody reads the bus or sends to it.
    fn stall(&mut self, seconds: f64) {
        let end = self.ms + (seconds * 1000.0).round() as u64;
        while self.ms < end {
            self.sim.step(self.now());
            self.ms += BASE_STEP_MS;
        }
    }

    /// `seconds` driving the backend directly with fixed wheel speeds, no
    /// supervisor.
    fn wheels(&mut self, seconds: f64, v_right: f64, v_left: f64) {
        let wheel_base = self.backend.wheel_base_m();
        let (u, omega) = twist(v_right, v_left, wheel_base);
        let drive = DriveCommand {
            u,
            omega,
            v_right,
            v_left,
        };
        let end = self.ms + (seconds * 1000.0).round() as u64;
        while self.ms < end {
            let t = self.now();
            if self.ms.is_multiple_of(T1_MS) {
                let _ = self.backend.sense(t);
                self.backend.actuate(&drive, t);
            }
            self.sim.step(t);
            self.ms += BASE_STEP_MS;
        }
    }

    /// Odometry minus truth: position (m) and heading (rad).
    fn odometry_error(&mut self) -> (f64, f64) {
        let t = self.now();
        let odometry = self.backend.sense(t).odometry;
        let truth = self.sim.truth();
        let dp = (odometry.translation.vector - truth.translation.vector).norm();
        let dh = (odometry.rotation.angle() - truth.rotation.angle()).abs();
        (dp, dh)
    }

    /// Drives until the supervisor is driving at speed, and returns the
    /// last sample.
    fn cruise(&mut self) -> Sample {
        // Boot-up heartbeats are a fault until the modules report
        // operational: the deadman must be released once after it.
        self.run(0.3, Some(([0.0, 0.0], false)));
        let cruise = self.run(2.0, Some(([0.6, 0.0], true)));
        let last = *cruise.last().expect("two seconds of samples");
        assert!(
            last.command.u > 0.3 && last.wheels.0 > 0.3 && last.stop.is_none(),
            "not cruising: {last:?}"
        );
        last
    }
}

/// What the test does to the drive module's frames on their way out of
/// the simulated base: the simulator has no way to reset or half-silence
/// its drive, so the test does it on the wire.
#[derive(Debug, Default)]
struct DriveTamper {
    /// ENCODERS frames are not sent.
    drop_encoders: bool,
    /// DRIVE_STATUS frames are not sent.
    drop_status: bool,
    /// ENCODERS frames are sent one byte short (malformed).
    garble_encoders: bool,
    /// GYRO frames are not sent (the IMU's, tampered here all the same).
    drop_gyro: bool,
    /// Subtracted from every count sent: a drive that reset counts from 0.
    offset: (i32, i32),
    /// The counts the base last produced (before the offset).
    last: (i32, i32),
}

impl DriveTamper {
    /// From now on the counts restart from 0, as after a reset.
    fn restart_counts(&mut self) {
        self.offset = self.last;
    }
}

/// The base's port, through a [`DriveTamper`].
struct TamperedPort {
    inner: Box<dyn CanBus>,
    tamper: Arc<Mutex<DriveTamper>>,
}

impl CanBus for TamperedPort {
    fn send(&mut self, frame: &RawFrame) -> Result<(), BusError> {
        let mut t = self.tamper.lock().expect("no test thread panicked holding the tamper");
        match CanMessage::decode(frame) {
            Ok(CanMessage::Encoders { right, left }) => {
                t.last = (right, left);
                if t.drop_encoders {
                    return Ok(());
                }
                if t.garble_encoders {
                    let short = RawFrame::new(ids::ENCODERS, &frame.data()[..7]).expect("7 bytes fit a frame");
                    return self.inner.send(&short);
                }
                let shifted = CanMessage::Encoders {
                    right: right.wrapping_sub(t.offset.0),
                    left: left.wrapping_sub(t.offset.1),
                };
                self.inner.send(&shifted.encode())
            }
            Ok(CanMessage::DriveStatus { .. }) if t.drop_status => Ok(()),
            Ok(CanMessage::Gyro { .. }) if t.drop_gyro => Ok(()),
            _ => self.inner.send(frame),
        }
    }

    fn try_recv(&mut self) -> Option<can::BusEvent> {
        self.inner.try_recv()
    }

    fn describe(&self) -> String {
        format!("tampered {}", self.inner.describe())
    }
}

impl Rig {
    /// A rig whose drive module's frames pass through the returned tamper.
    fn tampered(heading: HeadingSource) -> (Rig, Arc<Mutex<DriveTamper>>) {
        let bus = InProcessBus::new();
        let tamper = Arc::new(Mutex::new(DriveTamper::default()));
        let base = TamperedPort {
            inner: Box::new(bus.attach("base")),
            tamper: Arc::clone(&tamper),
        };
        let master = bus.attach("master");
        (Rig::on(bus, Box::new(master), Box::new(base), heading), tamper)
    }
}

fn tamper(t: &Arc<Mutex<DriveTamper>>) -> std::sync::MutexGuard<'_, DriveTamper> {
    t.lock().expect("no test thread panicked holding the tamper")
}

/// The distance between two poses (m).
fn moved(a: &Isometry2<f64>, b: &Isometry2<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

fn drive_course(rig: &mut Rig) {
    rig.wheels(0.3, 0.0, 0.0);
    rig.wheels(4.0, 0.5, 0.5);
    rig.wheels(3.0, 0.4, 0.2);
    rig.wheels(2.0, 0.2, -0.2);
    rig.wheels(0.5, 0.0, 0.0);
}

#[test]
fn odometry_follows_the_simulators_truth_over_a_few_metres() {
    for (heading, position_m, heading_rad) in [
        (HeadingSource::Encoders, 0.005, 0.002),
        (HeadingSource::Gyro, 0.03, 0.02),
    ] {
        let mut rig = Rig::new(heading);
        let start = rig.sim.truth();
        drive_course(&mut rig);
        let travelled = moved(&start, &rig.sim.truth());
        assert!(travelled > 2.5, "the course is too short: {travelled:.2} m");
        let (dp, dh) = rig.odometry_error();
        eprintln!(
            "{heading:?}: {travelled:.2} m from the start, odometry off by {:.1} mm and {:.2} mrad; turns from (gyro, encoders) = {:?}",
            dp * 1e3,
            dh * 1e3,
            rig.backend.odometry().turn_sources()
        );
        assert!(dp < position_m, "{heading:?}: position off by {dp:.4} m");
        assert!(dh < heading_rad, "{heading:?}: heading off by {dh:.4} rad");
        let (gyro, encoders) = rig.backend.odometry().turn_sources();
        match heading {
            HeadingSource::Gyro => assert!(gyro > 10 * encoders.max(1), "{gyro} {encoders}"),
            HeadingSource::Encoders => assert_eq!(gyro, 0),
        }
        let c = rig.backend.counters();
        assert_eq!((c.decode_errors, c.watchdog.encoder_jumps), (0, 0), "{c:?}");
    }
}

#[test]
fn drive_commands_carry_a_wrapping_seq_and_the_master_beats_at_10_hz() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    let mut sniffer = rig.bus.attach("sniffer");
    let mut events = Vec::new();
    // As `cruise`, read every 100 ms (the port's queue is bounded).
    for k in 0..33 {
        rig.run(0.1, Some(([0.6, 0.0], k >= 3)));
        events.extend(std::iter::from_fn(|| sniffer.try_recv()));
    }
    let mut seqs = Vec::new();
    let (mut stops, mut beats) = (0, 0);
    for event in events {
        let can::BusEvent::Frame(frame) = event else {
            panic!("the sniffer saw {event:?}")
        };
        match CanMessage::decode(&frame) {
            Ok(CanMessage::DriveCommand { seq, enable, .. }) => {
                assert!(enable);
                seqs.push(seq);
            }
            Ok(CanMessage::DriveStop) => stops += 1,
            Ok(CanMessage::Heartbeat { node: 1, state }) => {
                assert_eq!(state, can::NmtState::Operational);
                beats += 1;
            }
            Ok(_) => {}
            Err(e) => panic!("the master sent a frame that does not decode: {e}"),
        }
    }
    // 3.3 s: the boot-up fault sent DRIVE_STOP for ~100 ms, DRIVE_CMD every
    // 10 ms since, numbered without a gap and wrapping past 255.
    assert!(seqs.len() > 300, "{}", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] == w[0].wrapping_add(1)), "{seqs:?}");
    assert!(seqs.windows(2).any(|w| w == [255, 0]));
    assert!((5..=15).contains(&stops), "{stops} DRIVE_STOP frames at boot");
    assert!((32..=34).contains(&beats), "{beats} heartbeats in 3.3 s");
}

#[test]
fn a_scan_arrives_and_matches_the_simulators_ring() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    let samples = rig.run(0.3, None);
    assert!(samples.iter().all(|s| s.wheels_still()));
    let t = rig.now();
    let scan = rig.backend.sense(t).scan.cloned().expect("a scan within 300 ms");
    let scenario = hall();
    let ring = sim_robot::sonar::SonarRing::new(scenario.sonar.clone(), 0).expect("the ring is valid");
    let expected = ring.scan_ideal(&scenario.world(), &scenario.start_pose(), scan.taken_at_s);
    assert_eq!(scan.ranges.len(), 16);
    for (k, (got, want)) in scan.ranges.iter().zip(&expected).enumerate() {
        assert!(
            (got - want).abs() <= 0.0005 + 1e-12,
            "transducer {k}: {got} m, the ring says {want} m"
        );
    }
    // Walls at 1 m behind and 3 m either side, square to the transducers;
    // transducer 1 (22.5° left) sees only the side wall, too obliquely to
    // echo: "no echo" on the wire, the layout's range in the scan.
    let layout = rig.backend.layout();
    for (k, wall_m) in [(8, 1.0), (4, 3.0), (12, 3.0)] {
        let want = wall_m - layout.mount_radius_m;
        assert!((scan.ranges[k] - want).abs() < 0.002, "{k}: {:?}", scan.ranges);
    }
    assert_eq!(scan.ranges[1], layout.max_range_m);
    let c = rig.backend.counters();
    assert!(c.scans >= 5 && c.incomplete_scans == 0, "{c:?}");
}

#[test]
fn cutting_the_bus_stops_the_drives_and_recovery_needs_the_modules_and_a_fresh_deadman() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    rig.cruise();
    let cut_at = rig.now();
    rig.bus.set_cut(true);
    let cut = rig.run(1.0, Some(([0.6, 0.0], true)));

    // The daemon knows within the drive's silence limit and a servo period.
    let first = cut
        .iter()
        .find(|s| s.fault.is_some())
        .expect("the cut was never reported");
    assert!(
        first.t <= cut_at + DRIVE_LIMIT_S + 0.011,
        "fault after {:.3} s",
        first.t - cut_at
    );
    assert!(matches!(first.fault, Some(BaseFault::Silent(_))), "{:?}", first.fault);
    for s in cut.iter().filter(|s| s.t >= first.t) {
        assert_eq!(s.stop, Some(StopReason::BaseFault), "at {:.3} s", s.t);
        assert!(s.status.has(Status::BASE_FAULT), "BASE_FAULT clear at {:.3} s", s.t);
    }
    // The drives, hearing nothing, stop by their own watchdog.
    let stopped = cut.iter().find(|s| s.wheels_still()).expect("the drives never stopped");
    assert!(
        stopped.t <= cut_at + can::DRIVE_WATCHDOG_S + 0.011,
        "wheels turned for {:.3} s",
        stopped.t - cut_at
    );
    assert_eq!(stopped.drive, DriveState::WatchdogStopped);
    let parked = cut.last().expect("a second of samples").truth;
    assert!(moved(&stopped.truth, &parked) < 1e-9, "moved after the drives stopped");
    let health = rig.backend.health().expect("the CAN backend reports its health");
    assert!(
        BaseModule::ALL
            .iter()
            .all(|&m| health.faults.contains(&BaseFault::Silent(m))),
        "{:?}",
        health.faults
    );

    // The bus is back; the operator still holds the stick.
    rig.bus.set_cut(false);
    let back_at = rig.now();
    let back = rig.run(1.0, Some(([0.6, 0.0], true)));
    let clear = back
        .iter()
        .find(|s| s.fault.is_none())
        .expect("the fault never cleared");
    // Every module must be heard again: the bumpers at 10 Hz take longest.
    assert!(clear.t - back_at <= 0.2, "cleared after {:.3} s", clear.t - back_at);
    for s in &back {
        assert!(s.wheels_still(), "the wheels moved under a held stick at {:.3} s", s.t);
    }
    let end = back.last().expect("a second of samples");
    assert_eq!(end.stop, Some(StopReason::Deadman));
    assert!(moved(&parked, &end.truth) < 1e-9);
    // DRIVE_STOP reached the drive; once the command was at rest the
    // backend sent an enabling DRIVE_CMD at zero.
    assert_eq!(end.drive, DriveState::Running);

    // Released once, held again: it drives.
    rig.run(0.2, Some(([0.6, 0.0], false)));
    let again = rig.run(1.0, Some(([0.6, 0.0], true)));
    let end = again.last().expect("a second of samples");
    assert!(end.stop.is_none() && end.wheels.0 > 0.2, "{end:?}");
    assert!(moved(&parked, &end.truth) > 0.1);
}

#[test]
fn a_short_dropout_keeps_the_drives_stopped_until_the_brake_ramp_ends() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    let last = rig.cruise();
    // The base stops talking for 80 ms (the drive still listens).
    rig.sim.set_silent(true);
    let dropout = rig.run(0.08, Some(([0.6, 0.0], true)));
    rig.sim.set_silent(false);
    let after = rig.run(1.0, Some(([0.6, 0.0], true)));
    let faulted: Vec<&Sample> = dropout.iter().chain(&after).filter(|s| s.fault.is_some()).collect();
    let (on, off) = (
        faulted.first().expect("the dropout was noticed").t,
        faulted.last().expect("the dropout was noticed").t,
    );
    // The supervisor's ramp takes u / decel, far longer than the fault.
    assert!(off - on < 0.1, "fault from {on:.3} to {off:.3} s");
    let ramp_s = last.command.u / 1.5;
    assert!(ramp_s > 0.2, "{ramp_s}");
    let mid_ramp: Vec<&Sample> = after.iter().filter(|s| s.t > off && s.command.u > 0.05).collect();
    assert!(
        !mid_ramp.is_empty(),
        "the command came to rest before the fault cleared: nothing tested"
    );
    for s in dropout.iter().chain(&after).filter(|s| s.t >= on + 0.011) {
        assert!(
            s.wheels_still(),
            "the drives turned at {:.3} s (command {:.2} m/s)",
            s.t,
            s.command.u
        );
    }
}

#[test]
fn an_injected_bus_off_stops_the_drives_is_reported_and_clears_after_its_hold() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    rig.cruise();
    let at = rig.now();
    rig.bus.inject_error(BusError::BusOff);
    let samples = rig.run(1.0, Some(([0.6, 0.0], true)));
    let first = &samples[0];
    assert_eq!(first.fault, Some(BaseFault::Bus(BusFault::BusOff)));
    assert_eq!(first.stop, Some(StopReason::BaseFault));
    assert!(first.status.has(Status::BASE_FAULT));
    // DRIVE_STOP went out in the same period.
    assert!(first.wheels_still(), "{first:?}");
    assert_eq!(first.drive, DriveState::Stopped);
    let clear = samples
        .iter()
        .find(|s| s.fault.is_none())
        .expect("the bus-off never cleared");
    assert!(
        clear.t - at >= 0.5 && clear.t - at <= 0.5 + 0.011,
        "cleared after {:.3} s",
        clear.t - at
    );
    assert!(samples.iter().all(Sample::wheels_still));
    let c = rig.backend.counters();
    assert_eq!((c.watchdog.bus_errors, c.watchdog.bus_off), (1, 1), "{c:?}");
    assert!(c.drive_stops >= 50, "{c:?}");
}

/// The backend's own rule, without the supervisor: a fault stops the
/// drives whatever the wheel command, and they start again only after a
/// command at rest.
#[test]
fn the_backend_stops_the_drives_on_a_fault_whatever_it_is_asked() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    rig.wheels(0.3, 0.0, 0.0);
    rig.wheels(0.5, 0.4, 0.4);
    assert_eq!(rig.sim.wheel_speeds(), (0.4, 0.4));
    rig.bus.inject_error(BusError::BusOff);
    rig.wheels(0.011, 0.4, 0.4);
    assert_eq!(
        (rig.sim.drive_state(), rig.sim.wheel_speeds()),
        (DriveState::Stopped, (0.0, 0.0))
    );
    // Long after the fault has cleared, a command still asking for speed
    // does not restart them.
    rig.wheels(1.0, 0.4, 0.4);
    assert!(rig.backend.faults().is_empty(), "{:?}", rig.backend.faults());
    assert_eq!(
        (rig.sim.drive_state(), rig.sim.wheel_speeds()),
        (DriveState::Stopped, (0.0, 0.0))
    );
    rig.wheels(0.011, 0.0, 0.0);
    assert_eq!(rig.sim.drive_state(), DriveState::Running);
    rig.wheels(0.1, 0.4, 0.4);
    assert_eq!(rig.sim.wheel_speeds(), (0.4, 0.4));
    // Non-finite speeds are a stop too.
    rig.wheels(0.011, f64::NAN, 0.4);
    assert_eq!(rig.sim.drive_state(), DriveState::Stopped);
}

#[test]
fn a_drive_in_fault_stops_the_robot_until_it_reports_well() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    rig.cruise();
    rig.sim.set_drive_faults(can::fault::OVER_CURRENT);
    let faulted = rig.run(0.5, Some(([0.6, 0.0], true)));
    let first = faulted.iter().find(|s| s.fault.is_some()).expect("not reported");
    assert_eq!(first.fault, Some(BaseFault::ModuleFault(BaseModule::Drive)));
    assert!(first.t - faulted[0].t <= 0.011);
    rig.sim.set_drive_faults(0);
    let healed = rig.run(0.5, Some(([0.6, 0.0], true)));
    assert!(
        healed
            .last()
            .is_some_and(|s| s.fault.is_none() && s.stop == Some(StopReason::Deadman))
    );
    assert!(healed.iter().all(Sample::wheels_still));
    // Boot-up (the heartbeat before operational), then the over-current.
    assert_eq!(rig.backend.counters().watchdog.module_faults[0], 2);
}

/// Review finding: a drive that stopped itself (its own 100 ms command
/// watchdog, here after the robot's computer stalled) got cruise speed
/// back on its braked wheels with the very next DRIVE_CMD: the backend
/// only logged it. It is now a base fault like the others: DRIVE_STOP
/// until the supervisor's command is at rest, and the deadman released
/// once after it clears.
#[test]
fn a_drive_that_stopped_itself_does_not_get_its_speed_back_at_once() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    rig.cruise();
    rig.stall(0.15);
    assert_eq!(
        (rig.sim.drive_state(), rig.sim.wheel_speeds()),
        (DriveState::WatchdogStopped, (0.0, 0.0))
    );
    let at = rig.now();
    let after = rig.run(1.0, Some(([0.6, 0.0], true)));
    assert_eq!(after[0].fault, Some(BaseFault::DriveSelfStopped));
    assert_eq!(after[0].stop, Some(StopReason::BaseFault));
    assert!(after[0].status.has(Status::BASE_FAULT));
    for s in &after {
        assert!(s.wheels_still(), "the wheels turned at {:.3} s: {s:?}", s.t);
    }
    // Held as an event, then the deadman: the stick still held.
    let clear = after
        .iter()
        .find(|s| s.fault.is_none())
        .expect("the fault never cleared");
    assert!(
        clear.t - at >= 0.5 && clear.t - at <= 0.5 + 0.011,
        "cleared after {:.3} s",
        clear.t - at
    );
    let end = after.last().expect("a second of samples");
    assert_eq!(end.stop, Some(StopReason::Deadman));
    assert_eq!(rig.backend.counters().drive_watchdog_stops, 1);

    // Released once, held again: it drives.
    rig.run(0.2, Some(([0.6, 0.0], false)));
    let again = rig.run(1.0, Some(([0.6, 0.0], true)));
    let end = again.last().expect("a second of samples");
    assert!(end.stop.is_none() && end.wheels.0 > 0.2, "{end:?}");
}

/// Malformed frames of every kind a module or an intruder could send, as
/// the frame map's "frames a receiver must reject" and a few more.
fn garbage_frames() -> Vec<RawFrame> {
    let raw = |id, data: &[u8]| RawFrame::new(id, data).expect("a valid raw frame");
    vec![
        // ENCODERS one byte short: a decoder that read it anyway would
        // move the odometry.
        raw(ids::ENCODERS, &[0x20, 0x4E, 0, 0, 0x20, 0x4E, 0]),
        // A DRIVE_CMD at full speed with an undefined flag bit: the drive
        // must not run it, the master must not take it for another master.
        raw(ids::DRIVE_CMD, &[0xFF, 0x7F, 0xFF, 0x7F, 0, 0x03]),
        // DRIVE_STATUS state 5 does not exist; a reserved byte set.
        raw(ids::DRIVE_STATUS, &[5, 0, 0, 0]),
        raw(ids::DRIVE_STATUS, &[1, 0, 7, 9]),
        // GYRO with its reserved byte set (and a large rate).
        raw(ids::GYRO, &[0x10, 0x27, 0, 9]),
        // A sonar bank one byte short, all at 300 mm.
        raw(ids::SONAR_BANK_0, &[0x2C, 0x01, 0x2C, 0x01, 0x2C, 0x01, 0x2C]),
        // A heartbeat in an NMT state that does not exist; an unknown id.
        raw(0x702, &[0x01]),
        raw(0x123, &[1, 2, 3]),
    ]
}

/// Review finding: this test ran with the deadman released, so "nothing
/// moves" held whatever the garbage did. Now two identical rigs are armed
/// (released, then held) and drive the same stick; one also gets a burst
/// of malformed frames every servo period. Garbage could move the
/// odometry, stop the robot (a fault), alter a scan or drive the wheels
/// (a command the drive takes): any of it would make the two runs differ.
#[test]
fn garbage_frames_are_counted_and_do_not_move_the_robot() {
    let garbage = garbage_frames();
    let run = |with_garbage: bool| {
        let mut rig = Rig::new(HeadingSource::Gyro);
        let mut intruder = rig.bus.attach("intruder");
        rig.run(0.3, Some(([0.0, 0.0], false)));
        let mut samples = Vec::new();
        for _ in 0..150 {
            if with_garbage {
                for f in &garbage {
                    intruder.send(f).expect("the in-process bus takes every frame");
                }
            }
            samples.extend(rig.run(0.01, Some(([0.6, 0.0], true))));
            while intruder.try_recv().is_some() {}
        }
        (rig, samples)
    };
    let (mut clean, clean_samples) = run(false);
    let (mut dirty, dirty_samples) = run(true);

    // The stick moved the robot: "nothing else moved it" means something.
    let end = dirty_samples.last().expect("1.5 s of samples");
    assert!(end.stop.is_none() && end.wheels.0 > 0.3, "not driving: {end:?}");
    assert!(moved(&hall().start_pose(), &end.truth) > 0.3);
    // Every garbage frame counted by the master, none acted on.
    let c = dirty.backend.counters();
    assert_eq!(c.decode_errors, 150 * garbage.len() as u64, "{c:?}");
    assert_eq!(clean.backend.counters().decode_errors, 0);
    assert_eq!(c.watchdog.other_master, 0, "{c:?}");
    assert!(
        dirty_samples.iter().all(|s| s.fault.is_none()),
        "a decode error is not a fault"
    );
    // The drive refused the malformed commands as well.
    assert_eq!(dirty.sim.counters().drive_commands, clean.sim.counters().drive_commands);
    assert!(dirty.sim.counters().decode_errors >= 150 * garbage.len() as u64);
    // And the runs are the same, period for period, to the last bit.
    assert_eq!(clean_samples.len(), dirty_samples.len());
    for (a, b) in clean_samples.iter().zip(&dirty_samples) {
        assert_eq!(
            (a.stop, a.command, a.wheels, a.truth, a.drive),
            (b.stop, b.command, b.wheels, b.truth, b.drive),
            "at {:.3} s",
            a.t
        );
    }
    let t = clean.now();
    let (a, b) = (clean.backend.sense(t), dirty.backend.sense(t));
    assert_eq!(a.odometry, b.odometry);
    assert_eq!(a.scan, b.scan);
}

/// Well-formed frames that no genuine module sends: an encoder count 100 m
/// away and drive commands from another node. At rest, so that any change
/// of the odometry could only come from the forged frame.
#[test]
fn forged_frames_are_faults_not_motion() {
    let mut rig = Rig::new(HeadingSource::Gyro);
    let mut intruder = rig.bus.attach("intruder");
    rig.run(0.5, Some(([0.0, 0.0], false)));
    let odometry = rig.backend.sense(rig.now()).odometry;

    // A well-formed ENCODERS frame 100 m away is refused as a jump: a
    // fault, not motion.
    let jump = CanMessage::Encoders {
        right: 2_000_000,
        left: 2_000_000,
    }
    .encode();
    intruder.send(&jump).expect("the in-process bus takes every frame");
    let samples = rig.run(0.6, Some(([0.6, 0.0], false)));
    assert_eq!(samples[0].fault, Some(BaseFault::EncoderJump));
    assert!(moved(&odometry, &rig.backend.sense(rig.now()).odometry) < 1e-9);
    assert!(samples.last().is_some_and(|s| s.fault.is_none()));
    // The genuine frame after it is a jump back, refused too.
    assert_eq!(rig.backend.counters().watchdog.encoder_jumps, 2);

    // Drive commands from another node: two masters on one bus.
    let other = CanMessage::DriveCommand {
        v_right_mps: 0.1,
        v_left_mps: 0.1,
        seq: 0,
        enable: true,
    }
    .encode();
    intruder.send(&other).expect("the in-process bus takes every frame");
    let samples = rig.run(0.02, Some(([0.6, 0.0], false)));
    assert_eq!(samples[0].fault, Some(BaseFault::OtherMaster));
}

/// Review finding: a drive that reset was marked as a module fault but its
/// counts were not re-baselined, so the restart from 0 was read as a jump
/// (or, judged over a long silence, integrated as motion). The boot-up
/// heartbeat now re-baselines: no jump, and the odometry stays with the
/// truth.
#[test]
fn a_drive_that_boots_again_is_rebaselined_not_a_jump() {
    let (mut rig, t) = Rig::tampered(HeadingSource::Encoders);
    rig.wheels(0.3, 0.0, 0.0);
    rig.wheels(4.0, 0.5, 0.5);
    assert!(rig.backend.odometry().pose().translation.x > 2.5);
    let before = rig.backend.counters();
    // A quick reset: 30 ms without drive frames (under the silence limit),
    // its boot-up, then counts from 0.
    tamper(&t).drop_encoders = true;
    rig.wheels(0.03, 0.5, 0.5);
    let mut node = rig.bus.attach("rebooted drive");
    let boot_up = CanMessage::Heartbeat {
        node: can::node::DRIVE,
        state: can::NmtState::BootUp,
    };
    node.send(&boot_up.encode())
        .expect("the in-process bus takes every frame");
    {
        let mut t = tamper(&t);
        t.restart_counts();
        t.drop_encoders = false;
    }
    rig.wheels(0.5, 0.5, 0.5);
    let c = rig.backend.counters();
    assert_eq!(c.watchdog.encoder_jumps, 0, "{c:?}");
    assert_eq!(c.encoder_rebaselines, before.encoder_rebaselines + 1, "{c:?}");
    assert_eq!(c.watchdog.silences, before.watchdog.silences, "not a silence: {c:?}");
    // The boot-up is a module fault until the drive says operational: the
    // wheels stopped. What the odometry missed is the 30 ms without frames
    // and one increment at 0.5 m/s, under 3 cm.
    assert_eq!(rig.sim.wheel_speeds(), (0.0, 0.0));
    let (dp, dh) = rig.odometry_error();
    assert!(dp < 0.03 && dh < 1e-3, "odometry off by {dp:.4} m, {dh:.5} rad");
}

/// Review finding: the jump limit grew with the silence (5 m/s × the
/// gap), so a drive that browned out after 2 m, was silent 1 s and came
/// back counting from 0, its boot-up lost, was integrated as 2 m of motion
/// backwards. The first counts after a silence now only set the
/// reference.
#[test]
fn the_first_counts_after_a_drive_silence_are_not_integrated() {
    let (mut rig, t) = Rig::tampered(HeadingSource::Encoders);
    rig.wheels(0.3, 0.0, 0.0);
    rig.wheels(4.0, 0.5, 0.5);
    let before = rig.backend.counters();
    {
        let mut t = tamper(&t);
        t.drop_encoders = true;
        t.drop_status = true;
    }
    rig.wheels(1.0, 0.5, 0.5);
    assert!(
        rig.backend.faults().contains(&BaseFault::Silent(BaseModule::Drive)),
        "{:?}",
        rig.backend.faults()
    );
    {
        let mut t = tamper(&t);
        t.restart_counts();
        t.drop_encoders = false;
        t.drop_status = false;
    }
    rig.wheels(0.5, 0.5, 0.5);
    let c = rig.backend.counters();
    assert_eq!(c.watchdog.encoder_jumps, 0, "{c:?}");
    assert_eq!(c.encoder_rebaselines, before.encoder_rebaselines + 1, "{c:?}");
    // The silence stopped the drives within 50 ms and a period; the
    // odometry missed that much travel at 0.5 m/s, not 2 m.
    assert_eq!(rig.sim.wheel_speeds(), (0.0, 0.0));
    let (dp, dh) = rig.odometry_error();
    assert!(dp < 0.04 && dh < 1e-3, "odometry off by {dp:.4} m, {dh:.5} rad");
}

/// Review finding: DRIVE_STATUS (10 Hz) kept the drive alive against a
/// 50 ms silence limit, so with ENCODERS gone the fault toggled every
/// 100 ms (and the odometry froze). The drive is judged by its encoders
/// alone, and a malformed frame is never heard.
#[test]
fn a_drive_that_sends_only_its_status_stays_silent() {
    let (mut rig, t) = Rig::tampered(HeadingSource::Gyro);
    rig.cruise();
    let from = rig.now();
    tamper(&t).drop_encoders = true;
    let only_status = rig.run(1.0, Some(([0.6, 0.0], true)));
    {
        let mut t = tamper(&t);
        t.drop_encoders = false;
        t.garble_encoders = true;
    }
    let decode_errors = rig.backend.counters().decode_errors;
    let garbled = rig.run(1.0, Some(([0.6, 0.0], true)));
    let onset = from + DRIVE_LIMIT_S + 0.011;
    for s in only_status.iter().chain(&garbled).filter(|s| s.t >= onset) {
        assert_eq!(s.fault, Some(BaseFault::Silent(BaseModule::Drive)), "at {:.3} s", s.t);
        assert_eq!(s.stop, Some(StopReason::BaseFault), "at {:.3} s", s.t);
    }
    assert!(
        only_status
            .iter()
            .chain(&garbled)
            .filter(|s| s.t >= onset + 0.1)
            .all(Sample::wheels_still)
    );
    assert_eq!(rig.backend.counters().watchdog.silences[0], 1);
    // The status frames still arrived and were read.
    assert_eq!(rig.backend.drive_state(), Some(DriveState::Stopped));
    // A hundred malformed ENCODERS a second: each counted, none heard.
    let garbage = rig.backend.counters().decode_errors - decode_errors;
    assert!((95..=105).contains(&garbage), "{garbage} decode errors in 1 s");
}

/// As for the drive: the IMU's COMPASS (10 Hz) does not keep it alive
/// against its 50 ms limit once the GYRO has stopped.
#[test]
fn an_imu_that_sends_only_its_compass_stays_silent() {
    let (mut rig, t) = Rig::tampered(HeadingSource::Gyro);
    rig.cruise();
    let from = rig.now();
    tamper(&t).drop_gyro = true;
    let samples = rig.run(1.0, Some(([0.6, 0.0], true)));
    for s in samples.iter().filter(|s| s.t >= from + 0.05 + 0.011) {
        assert_eq!(s.fault, Some(BaseFault::Silent(BaseModule::Imu)), "at {:.3} s", s.t);
    }
    assert_eq!(rig.backend.counters().watchdog.silences[2], 1);
}

#[test]
fn sim_can_steps_the_base_with_the_loop_on_the_real_clock() {
    let scenario = hall();
    // A stall of this thread on a loaded machine must not stop the drive
    // by its own command watchdog: that is the hand-stepped rig's to test.
    let base = CanBaseConfig {
        drive_watchdog_s: 1.0,
        ..base_config()
    };
    let mut backend =
        SimCanBackend::new(&scenario, 5, base, OdometryConfig::default()).expect("the simulated base starts");
    let start = backend.truth().expect("the simulator knows the truth");
    let clock = Instant::now();
    let period = Duration::from_millis(10);
    let mut due = clock;
    let forward = DriveCommand {
        u: 0.3,
        omega: 0.0,
        v_right: 0.3,
        v_left: 0.3,
    };
    loop {
        let t = clock.elapsed().as_secs_f64();
        if t > 2.2 {
            break;
        }
        let _ = backend.sense(t);
        let drive = if (0.4..1.4).contains(&t) {
            forward
        } else {
            DriveCommand::default()
        };
        backend.actuate(&drive, t);
        due += period;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let t = clock.elapsed().as_secs_f64();
    let odometry = backend.sense(t).odometry;
    let truth = backend.truth().expect("the simulator knows the truth");
    let health = backend.health().expect("the CAN backend reports its health");
    assert!(moved(&start, &truth) > 0.1, "moved {:.3} m", moved(&start, &truth));
    assert!(moved(&odometry, &truth) < 0.02, "odometry {odometry:?} truth {truth:?}");
    assert!(health.faults.is_empty(), "{:?}", health.faults);
    assert!(backend.describe().contains("in-process CAN port"));
}

#[test]
fn the_can_backends_are_configured_and_a_missing_interface_says_what_to_do() {
    let can: ServeConfig =
        toml::from_str("backend = \"can\"\ncan_interface = \"nosuchcan3\"\ncan_ticks_per_m = 4096.0\n")
            .expect("valid TOML for the config");
    let settings = can.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(!settings.backend.is_simulated());
    match &settings.backend {
        BackendChoice::Can { interface, config } => {
            assert_eq!(interface, "nosuchcan3");
            assert_eq!(config.odometry.ticks_per_m, 4096.0);
        }
        other => panic!("not a CAN backend: {other:?}"),
    }
    let e = robot_daemon::serve::backend(&settings)
        .err()
        .expect("no such interface")
        .to_string();
    assert!(
        e.contains("`nosuchcan3`") && e.contains("ip link set nosuchcan3 up type can bitrate 500000"),
        "{e}"
    );

    let sim_can: ServeConfig =
        toml::from_str("backend = \"sim-can\"\ncan_heading = \"encoders\"\n").expect("valid TOML");
    let settings = sim_can.settle().unwrap_or_else(|e| panic!("{e}"));
    assert!(settings.backend.is_simulated());
    assert!(matches!(
        settings.backend,
        BackendChoice::SimCan { odometry, .. } if odometry.heading == HeadingSource::Encoders
    ));
    let backend = robot_daemon::serve::backend(&settings).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(backend.layout().count, 16);

    for (text, field) in [
        ("can_interface = \"can0\"\n", "can_interface"),
        ("backend = \"sim-can\"\ncan_wheel_base_m = 0.4\n", "can_wheel_base_m"),
        ("backend = \"can\"\ncan_heading = \"compass\"\n", "can_heading"),
        ("backend = \"can\"\ncan_compass_gain = 1.5\n", "can_compass_gain"),
        ("backend = \"can\"\nseed = 3\n", "scenario"),
        (
            "backend = \"can\"\nautonomous_avoidance = false\n",
            "autonomous_avoidance",
        ),
    ] {
        let config: ServeConfig = toml::from_str(text).expect("valid TOML");
        let e = config
            .settle()
            .err()
            .unwrap_or_else(|| panic!("accepted: {text}"))
            .to_string();
        assert!(e.contains(field), "{text}: {e}");
    }
}

/// The same backend against the same simulated base, both over real
/// SocketCAN on `vcan0`, in a network namespace of its own. Where the
/// kernel has no vcan module (this machine, many CI kernels) it says why
/// and passes without running.
#[test]
fn over_socketcan_on_vcan_where_the_kernel_has_it() {
    let probe = Process::new("unshare")
        .args(["-n", "sh", "-c", "ip link add dev vcan0 type vcan"])
        .output();
    match probe {
        Err(e) => {
            eprintln!("SKIPPED: cannot run `unshare`: {e}");
            return;
        }
        Ok(out) if !out.status.success() => {
            eprintln!(
                "SKIPPED: no vcan0 in a fresh network namespace: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            );
            return;
        }
        Ok(_) => {}
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    let out = Process::new("unshare")
        .args([
            "-n",
            "sh",
            "-c",
            "ip link add dev vcan0 type vcan && ip link set vcan0 up && exec \"$0\" --exact vcan_inner --ignored --nocapture",
        ])
        .arg(&exe)
        .env("TELEOP_VCAN_INNER", "1")
        .output()
        .expect("unshare ran a moment ago");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "the vcan run failed:\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("1 passed"),
        "the vcan test did not run:\n{stdout}\n{stderr}"
    );
}

/// Run by [`over_socketcan_on_vcan_where_the_kernel_has_it`] inside its
/// namespace, where `vcan0` exists; does nothing elsewhere.
#[test]
#[ignore = "run inside a network namespace with vcan0 by over_socketcan_on_vcan_where_the_kernel_has_it"]
fn vcan_inner() {
    if std::env::var_os("TELEOP_VCAN_INNER").is_none() {
        eprintln!("vcan_inner only runs inside the namespace its outer test makes");
        return;
    }
    let master = SocketCanBus::open("vcan0").unwrap_or_else(|e| panic!("{e}"));
    let base = SocketCanBus::open("vcan0").unwrap_or_else(|e| panic!("{e}"));
    // The in-process bus is there only to satisfy the rig; nothing uses it.
    let mut rig = Rig::on(
        InProcessBus::new(),
        Box::new(master),
        Box::new(base),
        HeadingSource::Gyro,
    );
    drive_course(&mut rig);
    let (dp, dh) = rig.odometry_error();
    eprintln!("vcan0: odometry off by {:.1} mm and {:.2} mrad", dp * 1e3, dh * 1e3);
    assert!(dp < 0.03 && dh < 0.02, "{dp} {dh}");
    let c = rig.backend.counters();
    assert!(c.frames_received > 1000 && c.decode_errors == 0, "{c:?}");
    let samples = rig.run(0.2, None);
    assert!(samples.iter().all(|s| s.fault.is_none()), "{:?}", rig.backend.faults());
}
