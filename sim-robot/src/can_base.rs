//! The simulated base speaking the CAN frame map ([`teleop_protocol::can`],
//! `deploy/can-frame-map.md`) over any [`CanBus`]: the drive, sonar, IMU and
//! bumper modules of the real robot, on top of the scenario's plant, world
//! and sonar ring.
//!
//! The daemon's CAN backend can then be tested against it with an
//! [`teleop_protocol::can::InProcessBus`], or over a virtual socketcan
//! interface, without hardware. Time is an argument of [`SimCanBase::step`];
//! all noise is seeded.
//!
//! What each module does in a step at `now`:
//! - **drive** (node 2): obeys DRIVE_STOP and DRIVE_CMD, runs its own
//!   100 ms command watchdog, sends ENCODERS at 100 Hz (cumulative counts of
//!   the encoder-measured wheel travel) and DRIVE_STATUS at 10 Hz and
//!   whenever its state or faults change;
//! - **IMU** (node 4): GYRO at 100 Hz (true yaw rate + bias + noise),
//!   COMPASS at 10 Hz (true heading + noise);
//! - **sonar** (node 3): one scan of the ring every scan period, sent as the
//!   four SONAR_BANK frames and then SONAR_SCAN_DONE;
//! - **bumper** (node 5): BUMPERS at 10 Hz and on change;
//! - every module: a boot-up heartbeat in the first step, then HEARTBEAT
//!   (operational) at 10 Hz.

use std::f64::consts::TAU;

use nalgebra::{Isometry2, Point2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use teleop_protocol::can::{
    self, BusEvent, CanBus, CanMessage, DriveState, NO_ECHO_MM, NmtState, SONAR_BANKS, SONAR_RANGES_PER_BANK, node,
};

use crate::plant::{DiffDrive, wrap_angle};
use crate::scenario::Scenario;
use crate::sonar::{InvalidSonarConfig, SonarRing};
use crate::world::{Contacts, World};

/// Parameters of the simulated CAN modules. `Default` is the frame map's
/// nominal rates on the simulated base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanBaseConfig {
    /// Encoder ticks per metre of wheel travel (20 000: the simulated base's
    /// encoders, 0.05 mm per tick; the master must be configured the same).
    pub ticks_per_m: f64,
    /// Standard deviation of the gyro's white noise per sample (rad/s;
    /// 0.002 is a typical MEMS gyro at 100 Hz).
    pub gyro_noise_rps: f64,
    /// Constant gyro bias (rad/s; 0.0005 ≈ 0.03 °/s, a calibrated MEMS gyro),
    /// so that heading integrated from the gyro drifts as on a real robot.
    pub gyro_bias_rps: f64,
    /// Standard deviation of the compass heading per sample (rad; 0.02 ≈
    /// 1°, an indoor magnetometer away from steel).
    pub compass_noise_rad: f64,
    /// Sonar scan period T2 (s; 0.05: the daemon's default profile, what a
    /// 16-transducer ring fired in four groups allows at a 3 m range).
    pub scan_period_s: f64,
    /// ENCODERS period (s; 0.01: the frame map's 100 Hz).
    pub encoder_period_s: f64,
    /// DRIVE_STATUS period (s; 0.1: the frame map's 10 Hz), besides each change.
    pub drive_status_period_s: f64,
    /// GYRO period (s; 0.01: the frame map's 100 Hz).
    pub gyro_period_s: f64,
    /// COMPASS period (s; 0.1: the frame map's 10 Hz).
    pub compass_period_s: f64,
    /// BUMPERS period (s; 0.1: the frame map's 10 Hz), besides each change.
    pub bumper_period_s: f64,
    /// HEARTBEAT period of every module (s; 0.1: the frame map's 10 Hz).
    pub heartbeat_period_s: f64,
    /// The drive's command watchdog (s; 0.1: the frame map's 100 ms).
    pub drive_watchdog_s: f64,
    /// Bumper segments around the rim, 1..=8 (8: one per 45°, bit k centred
    /// k·45° counter-clockwise from straight ahead).
    pub bumper_segments: u8,
}

impl Default for CanBaseConfig {
    fn default() -> Self {
        CanBaseConfig {
            ticks_per_m: 20_000.0,
            gyro_noise_rps: 0.002,
            gyro_bias_rps: 0.0005,
            compass_noise_rad: 0.02,
            scan_period_s: 0.05,
            encoder_period_s: can::ENCODERS_PERIOD_S,
            drive_status_period_s: can::DRIVE_STATUS_PERIOD_S,
            gyro_period_s: can::GYRO_PERIOD_S,
            compass_period_s: can::COMPASS_PERIOD_S,
            bumper_period_s: can::BUMPERS_PERIOD_S,
            heartbeat_period_s: can::HEARTBEAT_PERIOD_S,
            drive_watchdog_s: can::DRIVE_WATCHDOG_S,
            bumper_segments: 8,
        }
    }
}

impl CanBaseConfig {
    /// Checks that every value is usable. Errors name the field as
    /// `can_base.<field>`.
    pub fn validate(&self) -> Result<(), InvalidSonarConfig> {
        let bad = |field: &'static str, message: &str| {
            Err(InvalidSonarConfig {
                field,
                message: message.to_owned(),
            })
        };
        let positive = [
            ("can_base.ticks_per_m", self.ticks_per_m),
            ("can_base.scan_period_s", self.scan_period_s),
            ("can_base.encoder_period_s", self.encoder_period_s),
            ("can_base.drive_status_period_s", self.drive_status_period_s),
            ("can_base.gyro_period_s", self.gyro_period_s),
            ("can_base.compass_period_s", self.compass_period_s),
            ("can_base.bumper_period_s", self.bumper_period_s),
            ("can_base.heartbeat_period_s", self.heartbeat_period_s),
            ("can_base.drive_watchdog_s", self.drive_watchdog_s),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, "must be a finite number > 0");
            }
        }
        for (field, v) in [
            ("can_base.gyro_noise_rps", self.gyro_noise_rps),
            ("can_base.compass_noise_rad", self.compass_noise_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, "must be a finite number >= 0");
            }
        }
        if !self.gyro_bias_rps.is_finite() {
            return bad("can_base.gyro_bias_rps", "must be a finite number");
        }
        if !(1..=8).contains(&self.bumper_segments) {
            return bad("can_base.bumper_segments", "must be between 1 and 8 (one bit each)");
        }
        Ok(())
    }
}

/// What the base counted, for tests and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CanBaseCounters {
    /// Frames put on the bus.
    pub frames_sent: u64,
    /// Sends the bus refused (the frame is lost, as on a full controller).
    pub send_errors: u64,
    /// Frames received and decoded (for any node).
    pub frames_received: u64,
    /// Frames received that did not decode.
    pub decode_errors: u64,
    /// Error events the bus reported.
    pub bus_errors: u64,
    /// DRIVE_CMD frames received.
    pub drive_commands: u64,
    /// Times the drive's command watchdog stopped the wheels.
    pub watchdog_stops: u64,
}

/// sim-robot speaking the frame map over any [`CanBus`]: the drive, sonar,
/// IMU and bumper modules.
pub struct SimCanBase {
    config: CanBaseConfig,
    bus: Box<dyn CanBus>,
    world: World,
    plant: DiffDrive,
    sonar: SonarRing,
    radius_m: f64,
    /// IMU noise, its own stream so the plant's and the ring's stay as in
    /// the other backends for the same seed.
    imu_rng: ChaCha8Rng,
    drive: DriveModule,
    last_s: Option<f64>,
    silent: bool,
    encoders: Ticker,
    status: Ticker,
    gyro: Ticker,
    compass: Ticker,
    scan: Ticker,
    bumper: Ticker,
    heartbeat: Ticker,
    gyro_seq: u8,
    scan_seq: u16,
    /// (state, faults) last put in a DRIVE_STATUS, to send on change.
    reported_status: Option<(DriveState, u8)>,
    bumper_bits: u8,
    reported_bumpers: Option<u8>,
    contacts: Contacts,
    counters: CanBaseCounters,
}

/// Longest step the plant integrates at once (s).
const MAX_STEP_S: f64 = 0.01;

/// Slack on time comparisons (in periods for tickers, seconds for the
/// watchdog), so that 0.1 s built from ten 0.01 s steps counts as 0.1 s.
const TIME_EPS: f64 = 1e-6;

impl SimCanBase {
    /// The scenario's world, robot and ring (seeded as `SimBackend` seeds
    /// them, so the same seed gives the same plant and ring noise), talking
    /// over `bus`. Refused when the ring is not a valid 16-transducer ring or
    /// `config` is not valid ([`CanBaseConfig::validate`]).
    pub fn new(
        scenario: &Scenario,
        seed: u64,
        config: CanBaseConfig,
        bus: Box<dyn CanBus>,
    ) -> Result<SimCanBase, InvalidSonarConfig> {
        config.validate()?;
        let transducers = SONAR_BANKS * SONAR_RANGES_PER_BANK;
        if scenario.sonar.count != transducers {
            return Err(InvalidSonarConfig {
                field: "count",
                message: format!("the CAN sonar module carries {transducers} transducers (4 banks of 4)"),
            });
        }
        Ok(SimCanBase {
            bus,
            world: scenario.world(),
            plant: DiffDrive::new(scenario.plant_config(), scenario.start_pose(), seed),
            sonar: SonarRing::new(scenario.sonar.clone(), seed.wrapping_add(0x5eed))?,
            radius_m: scenario.robot.radius_m,
            imu_rng: ChaCha8Rng::seed_from_u64(seed.wrapping_add(0x1a0)),
            drive: DriveModule::new(config.drive_watchdog_s),
            last_s: None,
            silent: false,
            encoders: Ticker::new(config.encoder_period_s),
            status: Ticker::new(config.drive_status_period_s),
            gyro: Ticker::new(config.gyro_period_s),
            compass: Ticker::new(config.compass_period_s),
            scan: Ticker::new(config.scan_period_s),
            bumper: Ticker::new(config.bumper_period_s),
            heartbeat: Ticker::new(config.heartbeat_period_s),
            gyro_seq: 0,
            scan_seq: 0,
            reported_status: None,
            bumper_bits: 0,
            reported_bumpers: None,
            contacts: Contacts::default(),
            counters: CanBaseCounters::default(),
            config,
        })
    }

    /// Advances the base to `now_s`: integrates the plant from the previous
    /// step with the wheel speeds the drive held (in sub-steps of at most
    /// 10 ms, stopping the wheels at the watchdog's deadline if it falls
    /// inside), then reads every pending frame (commands take effect from
    /// `now_s` on), updates the bumpers, and sends whatever frames are due at
    /// `now_s`. The first call only sets the clock's origin and sends the
    /// boot-up heartbeats and a first frame of every kind. A `now_s` earlier
    /// than the previous one is treated as no time passing.
    pub fn step(&mut self, now_s: f64) {
        let first = self.last_s.is_none();
        let now = match self.last_s {
            Some(last) if now_s.is_finite() => now_s.max(last),
            Some(last) => last,
            None => now_s,
        };
        if let Some(last) = self.last_s {
            self.integrate(last, now);
        }
        self.last_s = Some(now);
        self.receive(now);
        self.sense_contacts(now);
        self.transmit(now, first);
    }

    /// The true pose (for tests).
    pub fn truth(&self) -> Isometry2<f64> {
        self.plant.pose()
    }

    /// What the drive module is doing.
    pub fn drive_state(&self) -> DriveState {
        self.drive.state
    }

    /// Contacts so far: how many times the robot went from free to touching
    /// an obstacle (counted as `SimBackend` counts them).
    pub fn contacts(&self) -> u32 {
        self.contacts.count
    }

    /// Stops (`true`) or resumes all sending, as a module that died would;
    /// the plant, the watchdog and the receiving side keep running. Periodic
    /// frames missed while silent are not sent later.
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }

    /// Sets the drive's fault bits ([`teleop_protocol::can::fault`]): any
    /// bit stops the wheels in state `Fault`; clearing them all leaves the
    /// drive `Stopped` until a DRIVE_CMD with enable.
    pub fn set_drive_faults(&mut self, faults: u8) {
        self.drive.set_faults(faults & can::fault::ALL);
    }

    /// The wheel speeds (right, left) the drive is applying now (m/s).
    pub fn wheel_speeds(&self) -> (f64, f64) {
        self.drive.wheels()
    }

    /// The plant (odometry, encoder travel, velocity).
    pub fn plant(&self) -> &DiffDrive {
        &self.plant
    }

    /// The current bumper contact bits.
    pub fn bumper_bits(&self) -> u8 {
        self.bumper_bits
    }

    /// What was counted so far.
    pub fn counters(&self) -> CanBaseCounters {
        self.counters
    }

    /// The parameters.
    pub fn config(&self) -> &CanBaseConfig {
        &self.config
    }

    fn integrate(&mut self, from: f64, to: f64) {
        let mut t = from;
        while t < to {
            let mut end = (t + MAX_STEP_S).min(to);
            if let Some(deadline) = self.drive.deadline()
                && deadline > t
                && deadline < end
            {
                end = deadline;
            }
            let (vr, vl) = self.drive.wheels();
            self.plant.step(vr, vl, end - t);
            t = end;
            if self.drive.expire(t) {
                self.counters.watchdog_stops += 1;
            }
        }
        if self.drive.expire(to) {
            self.counters.watchdog_stops += 1;
        }
    }

    fn receive(&mut self, now: f64) {
        while let Some(event) = self.bus.try_recv() {
            match event {
                BusEvent::Frame(frame) => match CanMessage::decode(&frame) {
                    Ok(message) => {
                        self.counters.frames_received += 1;
                        if matches!(message, CanMessage::DriveCommand { .. }) {
                            self.counters.drive_commands += 1;
                        }
                        self.drive.handle(&message, now);
                    }
                    Err(_) => self.counters.decode_errors += 1,
                },
                BusEvent::Error(_) => self.counters.bus_errors += 1,
            }
        }
    }

    /// Touching as [`Contacts`] decides it (as `SimBackend` does), plus
    /// which segments: the one facing each touching obstacle.
    fn sense_contacts(&mut self, now: f64) {
        let pose = self.plant.pose();
        let centre = Point2::from(pose.translation.vector);
        let touching = self.contacts.sense(&self.world, centre, self.radius_m, now);
        self.bumper_bits = if touching {
            contact_bits(&self.world, &pose, self.radius_m, now, self.config.bumper_segments)
        } else {
            0
        };
    }

    fn transmit(&mut self, now: f64, first: bool) {
        let mut out: Vec<CanMessage> = Vec::new();
        if self.encoders.due(now) {
            let (right_m, left_m) = self.plant.encoder_travel_m();
            out.push(CanMessage::Encoders {
                right: counts(right_m, self.config.ticks_per_m),
                left: counts(left_m, self.config.ticks_per_m),
            });
        }
        let status = (self.drive.state, self.drive.faults);
        if self.status.due(now) || self.reported_status != Some(status) {
            self.reported_status = Some(status);
            out.push(CanMessage::DriveStatus {
                state: status.0,
                faults: status.1,
                last_seq: self.drive.last_seq,
            });
        }
        let ticks = self.gyro.due_ticks(now);
        if ticks > 0 {
            // A sample per tick: the ticks a stall skipped are samples the
            // master never gets, so their seq numbers are skipped too and it
            // sees the loss (the rate is a rate, not a count: a missing
            // sample is a missing turn).
            let seq = self.gyro_seq.wrapping_add((ticks - 1) as u8);
            let noise = gaussian(&mut self.imu_rng, self.config.gyro_noise_rps);
            out.push(CanMessage::Gyro {
                yaw_rate_rps: self.plant.velocity().1 + self.config.gyro_bias_rps + noise,
                seq,
            });
            self.gyro_seq = seq.wrapping_add(1);
        }
        if self.compass.due(now) {
            let noise = gaussian(&mut self.imu_rng, self.config.compass_noise_rad);
            out.push(CanMessage::Compass {
                heading_rad: (self.plant.pose().rotation.angle() + noise).rem_euclid(TAU),
                valid: true,
            });
        }
        if self.scan.due(now) {
            let ranges = self.sonar.scan(&self.world, &self.plant.pose(), now);
            let max = self.sonar.config().max_range_m;
            for (bank, chunk) in ranges.chunks(SONAR_RANGES_PER_BANK).take(SONAR_BANKS).enumerate() {
                let mut ranges_mm = [NO_ECHO_MM; SONAR_RANGES_PER_BANK];
                for (mm, &r) in ranges_mm.iter_mut().zip(chunk) {
                    *mm = range_mm(r, max);
                }
                out.push(CanMessage::SonarBank {
                    bank: bank as u8, // < SONAR_BANKS = 4
                    ranges_mm,
                });
            }
            out.push(CanMessage::SonarScanDone { seq: self.scan_seq });
            self.scan_seq = self.scan_seq.wrapping_add(1);
        }
        if self.bumper.due(now) || self.reported_bumpers != Some(self.bumper_bits) {
            self.reported_bumpers = Some(self.bumper_bits);
            out.push(CanMessage::Bumpers {
                contacts: self.bumper_bits,
            });
        }
        if self.heartbeat.due(now) {
            let state = if first { NmtState::BootUp } else { NmtState::Operational };
            for node in [node::DRIVE, node::SONAR, node::IMU, node::BUMPER] {
                out.push(CanMessage::Heartbeat { node, state });
            }
        }
        if self.silent {
            return;
        }
        for message in out {
            // Every message above has a frame: banks < 4, nodes 2..=5.
            match self.bus.send(&message.encode()) {
                Ok(()) => self.counters.frames_sent += 1,
                Err(_) => self.counters.send_errors += 1,
            }
        }
    }
}

/// The drive module's firmware: state, held wheel speeds, watchdog.
#[derive(Debug, Clone)]
struct DriveModule {
    state: DriveState,
    faults: u8,
    wheels: (f64, f64),
    last_seq: u8,
    last_command_s: Option<f64>,
    watchdog_s: f64,
}

impl DriveModule {
    fn new(watchdog_s: f64) -> Self {
        DriveModule {
            state: DriveState::Idle,
            faults: 0,
            wheels: (0.0, 0.0),
            last_seq: 0,
            last_command_s: None,
            watchdog_s,
        }
    }

    /// The speeds the motors get: zero in every state but `Running`.
    fn wheels(&self) -> (f64, f64) {
        if self.state == DriveState::Running {
            self.wheels
        } else {
            (0.0, 0.0)
        }
    }

    fn handle(&mut self, message: &CanMessage, now: f64) {
        match *message {
            CanMessage::DriveStop => {
                if self.state != DriveState::Fault {
                    self.state = DriveState::Stopped;
                }
                self.wheels = (0.0, 0.0);
            }
            CanMessage::DriveCommand {
                v_right_mps,
                v_left_mps,
                seq,
                enable,
            } => {
                self.last_seq = seq;
                self.last_command_s = Some(now);
                if self.state == DriveState::Fault {
                    self.wheels = (0.0, 0.0);
                } else if enable {
                    self.state = DriveState::Running;
                    self.wheels = (v_right_mps, v_left_mps);
                } else {
                    // Wheels still; a latched stop stays latched.
                    self.wheels = (0.0, 0.0);
                    if self.state == DriveState::Running {
                        self.state = DriveState::Idle;
                    }
                }
            }
            _ => {}
        }
    }

    /// When the watchdog stops a running drive if no command comes.
    fn deadline(&self) -> Option<f64> {
        match (self.state, self.last_command_s) {
            (DriveState::Running, Some(last)) => Some(last + self.watchdog_s),
            _ => None,
        }
    }

    /// Applies the watchdog at `t`; whether it fired just now.
    fn expire(&mut self, t: f64) -> bool {
        match self.deadline() {
            Some(deadline) if t >= deadline - TIME_EPS => {
                self.state = DriveState::WatchdogStopped;
                self.wheels = (0.0, 0.0);
                true
            }
            _ => false,
        }
    }

    fn set_faults(&mut self, faults: u8) {
        if faults != 0 {
            self.state = DriveState::Fault;
            self.wheels = (0.0, 0.0);
        } else if self.state == DriveState::Fault {
            self.state = DriveState::Stopped;
        }
        self.faults = faults;
    }
}

/// A periodic frame: due at origin + k·period (origin = the first step),
/// sent at most once per step; ticks missed in a long gap are skipped, not
/// sent in a burst.
#[derive(Debug, Clone)]
struct Ticker {
    period: f64,
    origin: Option<f64>,
    next: u64,
}

impl Ticker {
    fn new(period: f64) -> Self {
        Ticker {
            period,
            origin: None,
            next: 0,
        }
    }

    fn due(&mut self, now: f64) -> bool {
        self.due_ticks(now) > 0
    }

    /// How many ticks have come since the last one that fired: 0 if none is
    /// due, 1 on time, more after a stall (the skipped ticks are not sent).
    fn due_ticks(&mut self, now: f64) -> u64 {
        let origin = *self.origin.get_or_insert(now);
        let k = (now - origin) / self.period + TIME_EPS;
        if k < self.next as f64 {
            return 0;
        }
        // k ≥ 0 here; the cast saturates for absurd times.
        let next = k.floor() as u64 + 1;
        let ticks = next - self.next;
        self.next = next;
        ticks
    }
}

/// Cumulative wrapping encoder count for `travel_m` metres.
fn counts(travel_m: f64, ticks_per_m: f64) -> i32 {
    // f64 → i64 saturates; i64 → i32 keeps the low 32 bits: a wrapping
    // counter, as the frame map says.
    (travel_m * ticks_per_m).round() as i64 as i32
}

/// A ring reading (m) on the wire (mm): the ring's max range means no echo.
fn range_mm(r: f64, max_range_m: f64) -> u16 {
    if r.is_nan() || r >= max_range_m {
        return NO_ECHO_MM;
    }
    (r * 1000.0).round().clamp(0.0, f64::from(NO_ECHO_MM - 1)) as u16
}

/// sd·N(0, 1), with no draw when sd is 0 (so noiseless runs are exact).
fn gaussian(rng: &mut ChaCha8Rng, sd: f64) -> f64 {
    if sd > 0.0 {
        let n: f64 = StandardNormal.sample(rng);
        sd * n
    } else {
        0.0
    }
}

/// The bumper segments facing each obstacle the robot's disc overlaps: the
/// direction from the centre to the obstacle's nearest surface point, in
/// the robot frame, rounded to the nearest of `segments` segments (bit k
/// centred k·360°/segments counter-clockwise from ahead). A centre inside
/// an obstacle presses every segment.
fn contact_bits(world: &World, pose: &Isometry2<f64>, radius: f64, t: f64, segments: u8) -> u8 {
    let centre = Point2::from(pose.translation.vector);
    let all = if segments >= 8 { u8::MAX } else { (1u8 << segments) - 1 };
    let width = TAU / f64::from(segments);
    let mut bits = 0u8;
    for obstacle in world.obstacles() {
        let local = centre - obstacle.displacement_at(t);
        let distance = obstacle.shape.signed_distance(local);
        if distance >= radius {
            continue;
        }
        let towards = obstacle.shape.closest_point(local) - local;
        if distance <= 0.0 || towards.norm() < 1e-9 {
            return all;
        }
        let bearing = wrap_angle(towards.y.atan2(towards.x) - pose.rotation.angle());
        let k = (bearing / width).round().rem_euclid(f64::from(segments)) as u8; // < segments ≤ 8
        bits |= 1 << k;
    }
    bits
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tickers_fire_once_per_period_despite_float_steps() {
        let mut t = Ticker::new(0.01);
        let fired = (0..1000).filter(|&ms| t.due(ms as f64 * 0.001)).count();
        assert_eq!(fired, 100);
        // A stall skips the missed ticks instead of bursting.
        let mut t = Ticker::new(0.1);
        assert!(t.due(0.0));
        assert!(t.due(0.55));
        assert!(!t.due(0.59));
        assert!(t.due(0.6));
        // How many ticks a stall spanned: the gyro skips that many seq numbers.
        let mut t = Ticker::new(0.01);
        assert_eq!(t.due_ticks(0.0), 1);
        assert_eq!(t.due_ticks(0.005), 0);
        assert_eq!(t.due_ticks(0.01), 1);
        assert_eq!(t.due_ticks(0.045), 3);
        assert_eq!(t.due_ticks(0.05), 1);
    }

    /// Found in `demo --backend sim-can`: with the base stepped by a control
    /// loop that ran late, one GYRO frame stood for several periods with no
    /// gap in its seq, and the master's heading lost the turns in between.
    #[test]
    fn a_stalled_imu_skips_the_seq_of_the_samples_it_missed() {
        let scenario = Scenario::parse(
            "name = \"open\"\nduration_s = 10.0\n[robot]\nstart = [0.0, 0.0]\n[operator]\nwaypoints = [[5.0, 0.0]]\n",
            "open.toml",
        )
        .expect("a valid scenario");
        let bus = teleop_protocol::can::InProcessBus::new();
        let mut master = bus.attach("master");
        let mut base = SimCanBase::new(&scenario, 1, CanBaseConfig::default(), Box::new(bus.attach("base")))
            .expect("the base starts");
        let mut seqs = Vec::new();
        for now in [0.0, 0.01, 0.045] {
            base.step(now);
            while let Some(event) = master.try_recv() {
                if let teleop_protocol::can::BusEvent::Frame(f) = event
                    && let Ok(CanMessage::Gyro { seq, .. }) = CanMessage::decode(&f)
                {
                    seqs.push(seq);
                }
            }
        }
        assert_eq!(seqs, [0, 1, 4]);
    }

    #[test]
    fn ranges_on_the_wire() {
        assert_eq!(range_mm(1.8, 10.7), 1800);
        assert_eq!(range_mm(10.7, 10.7), NO_ECHO_MM);
        assert_eq!(range_mm(f64::NAN, 10.7), NO_ECHO_MM);
        assert_eq!(range_mm(70.0, 100.0), NO_ECHO_MM - 1);
    }

    #[test]
    fn counts_round_and_wrap() {
        assert_eq!(counts(1.0, 20_000.0), 20_000);
        assert_eq!(counts(-0.00004, 20_000.0), -1);
        // 2^31 ticks wrap to i32::MIN, as a 32-bit hardware counter does.
        assert_eq!(counts(2_147_483_648.0 / 20_000.0, 20_000.0), i32::MIN);
    }

    #[test]
    fn drive_latches_stops_and_refuses_commands_in_fault() {
        let mut d = DriveModule::new(0.1);
        let cmd = |enable| CanMessage::DriveCommand {
            v_right_mps: 0.2,
            v_left_mps: 0.1,
            seq: 1,
            enable,
        };
        d.handle(&cmd(true), 0.0);
        assert_eq!((d.state, d.wheels()), (DriveState::Running, (0.2, 0.1)));
        d.handle(&CanMessage::DriveStop, 0.01);
        d.handle(&cmd(false), 0.02);
        assert_eq!((d.state, d.wheels()), (DriveState::Stopped, (0.0, 0.0)));
        d.set_faults(can::fault::ENCODER);
        d.handle(&cmd(true), 0.03);
        assert_eq!((d.state, d.wheels()), (DriveState::Fault, (0.0, 0.0)));
        d.set_faults(0);
        assert_eq!(d.state, DriveState::Stopped);
        d.handle(&cmd(true), 0.04);
        assert_eq!(d.state, DriveState::Running);
        assert!(!d.expire(0.139));
        assert!(d.expire(0.14));
        assert_eq!((d.state, d.wheels()), (DriveState::WatchdogStopped, (0.0, 0.0)));
    }

    #[test]
    fn config_refuses_unusable_values() {
        assert_eq!(CanBaseConfig::default().validate(), Ok(()));
        let bad = CanBaseConfig {
            scan_period_s: 0.0,
            ..CanBaseConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "can_base.scan_period_s");
        let bad = CanBaseConfig {
            bumper_segments: 9,
            ..CanBaseConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().field, "can_base.bumper_segments");
        let parsed: CanBaseConfig = toml::from_str("ticks_per_m = 1000.0").unwrap();
        assert_eq!(parsed.ticks_per_m, 1000.0);
        assert_eq!(parsed.scan_period_s, 0.05);
        assert!(toml::from_str::<CanBaseConfig>("tick_per_m = 1.0").is_err());
    }
}
