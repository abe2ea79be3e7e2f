//! [`CanBackend`]: the [`Backend`] over a CAN bus speaking the frame map of
//! [`teleop_protocol::can`]. Thin glue around the pure parts: it drains the
//! bus, decodes, and feeds [`Odometry`], [`ScanAssembler`] and
//! [`BusWatchdog`]; the bus itself is whatever [`CanBus`] it is given
//! (SocketCAN on the robot, an in-process bus with the simulated base in
//! tests and `sim-can`).
//!
//! **Safety.** While the watchdog reports any fault, `actuate` sends
//! DRIVE_STOP every period, whatever the supervisor asks (which is braking
//! too: the fault reaches it in [`Sensors::fault`]). After a fault clears,
//! the backend keeps sending DRIVE_STOP until the supervisor's wheel
//! command has come to rest, and only then a DRIVE_CMD with `enable`: the
//! drives, braked by DRIVE_STOP, never jump to a speed that a brake ramp
//! still carries. The supervisor in turn needs the deadman released once
//! before it asks for motion again. `halt` sends DRIVE_STOP.
//!
//! A drive that reports it stopped itself (its own command watchdog:
//! DRIVE_CMD frames did not reach it for 100 ms) is such a fault too,
//! [`BaseFault::DriveSelfStopped`], held as a bus error is: otherwise the
//! next DRIVE_CMD would put the speed it had before the stall straight back
//! on braked wheels. A drive that reports "stopped" (DRIVE_STOP latched)
//! without our asking needs no rule of its own: another node's DRIVE_STOP
//! is [`BaseFault::OtherMaster`], and a drive leaving its fault state
//! latches "stopped" after a [`BaseFault::ModuleFault`] that already
//! started the rule above.

use nalgebra::Isometry2;
use teleop_protocol::can::{BusError, BusEvent, CanBus, CanMessage, DriveState, NmtState, RawFrame, node};

use super::odometry::{InvalidOdometryConfig, Odometry, OdometryConfig};
use super::scan::{RANGES, ScanAssembler};
use super::watchdog::{BusWatchdog, ModuleLimits, WatchdogCounts};
use crate::backend::{Backend, BaseHealth};
use crate::core::fault::{BaseFault, BaseModule, BusFault};
use crate::core::servo::DriveCommand;
use crate::core::sonar::SonarLayout;
use crate::core::supervisor::{Scan, Sensors};

/// What the CAN backend needs to know about the base.
#[derive(Debug, Clone, PartialEq)]
pub struct CanBackendConfig {
    /// Encoders, wheel base, heading source.
    pub odometry: OdometryConfig,
    /// The sonar ring (16 transducers: the frame map has four banks of four).
    pub layout: SonarLayout,
    /// How long each module may be silent.
    pub limits: ModuleLimits,
    /// Where the odometry starts.
    pub start_pose: Isometry2<f64>,
}

impl CanBackendConfig {
    /// The seed's ring and the default odometry, scanning every
    /// `scan_period_s`, starting at the origin.
    pub fn with_scan_period(scan_period_s: f64) -> CanBackendConfig {
        CanBackendConfig {
            odometry: OdometryConfig::default(),
            layout: SonarLayout::default(),
            limits: ModuleLimits::for_scan_period(scan_period_s),
            start_pose: Isometry2::identity(),
        }
    }
}

/// The configuration cannot drive a CAN base.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CanConfigError {
    /// The odometry parameters.
    #[error(transparent)]
    Odometry(#[from] InvalidOdometryConfig),
    /// The ring does not have the frame map's 16 transducers.
    #[error("the CAN frame map carries {RANGES} sonar ranges, the layout has {0} transducers")]
    SonarCount(usize),
    /// A silence limit or the hold time is not a positive, finite time.
    #[error("CAN watchdog: `{name}` = {value} s must be a positive, finite time")]
    Limit {
        /// Which limit.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// What the backend has counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct CanCounters {
    /// Frames read from the bus.
    pub frames_received: u64,
    /// Frames sent.
    pub frames_sent: u64,
    /// Sends the bus refused.
    pub send_failures: u64,
    /// Frames that did not decode (unknown id, wrong length, reserved bits).
    pub decode_errors: u64,
    /// Valid frames not meant for the master (a heartbeat of an unknown node).
    pub unexpected_frames: u64,
    /// Scans accepted.
    pub scans: u64,
    /// Scans dropped because a bank was missing.
    pub incomplete_scans: u64,
    /// DRIVE_STOP frames sent.
    pub drive_stops: u64,
    /// Times the drive reported that its own command watchdog stopped it.
    pub drive_watchdog_stops: u64,
    /// Times the odometry forgot the encoder counts (the drive booted, or
    /// came back from a silence) instead of integrating across.
    pub encoder_rebaselines: u64,
    /// Drains that stopped at [`MAX_EVENTS_PER_SENSE`] with events left.
    pub drains_capped: u64,
    /// The bus watchdog's counts.
    pub watchdog: WatchdogCounts,
}

/// Most bus events one `sense` reads: a babbling node cannot stretch a
/// servo period (500 kbit/s is at most about 4 500 frames/s, so a normal
/// period holds a few hundred at most). The rest wait for the next period.
pub const MAX_EVENTS_PER_SENSE: usize = 2048;

/// Wheel speeds below this count as at rest (m/s).
const STILL_MPS: f64 = 1e-3;

/// Period of the master's own heartbeat (s).
const HEARTBEAT_PERIOD_S: f64 = teleop_protocol::can::HEARTBEAT_PERIOD_S;

/// The first this many problems of a kind are logged, then one every
/// [`LOG_EVERY_S`] with the running count.
const LOG_FIRST: u64 = 5;
const LOG_EVERY_S: f64 = 10.0;

/// The base over CAN.
pub struct CanBackend {
    bus: Box<dyn CanBus>,
    config: CanBackendConfig,
    odometry: Odometry,
    scans: ScanAssembler,
    scan: Option<Scan>,
    watchdog: BusWatchdog,
    faults: Vec<BaseFault>,
    /// Per module: (status says fault, heartbeat says not operational).
    module_state: [(bool, bool); 4],
    drive_state: Option<DriveState>,
    bumpers: u8,
    contacts: u32,
    seq: u8,
    rearm: bool,
    next_heartbeat_s: Option<f64>,
    counters: CanCounters,
    decode_log: LogLimit,
    bus_log: LogLimit,
    jump_log: LogLimit,
}

impl CanBackend {
    /// A backend on `bus`. Nothing is sent until the first `actuate`.
    pub fn new(config: CanBackendConfig, bus: Box<dyn CanBus>) -> Result<CanBackend, CanConfigError> {
        if config.layout.count != RANGES {
            return Err(CanConfigError::SonarCount(config.layout.count));
        }
        let l = &config.limits;
        for (name, value) in [
            ("drive_s", l.drive_s),
            ("imu_s", l.imu_s),
            ("sonar_s", l.sonar_s),
            ("bumper_s", l.bumper_s),
            ("error_hold_s", l.error_hold_s),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CanConfigError::Limit { name, value });
            }
        }
        Ok(CanBackend {
            odometry: Odometry::new(config.odometry, config.start_pose)?,
            scans: ScanAssembler::new(config.layout.max_range_m),
            watchdog: BusWatchdog::new(config.limits),
            bus,
            config,
            scan: None,
            faults: Vec::new(),
            module_state: [(false, false); 4],
            drive_state: None,
            bumpers: 0,
            contacts: 0,
            seq: 0,
            rearm: true,
            next_heartbeat_s: None,
            counters: CanCounters::default(),
            decode_log: LogLimit::default(),
            bus_log: LogLimit::default(),
            jump_log: LogLimit::default(),
        })
    }

    /// The faults as of the last `sense` or `actuate`, most important first.
    pub fn faults(&self) -> &[BaseFault] {
        &self.faults
    }

    /// What it has counted.
    pub fn counters(&self) -> CanCounters {
        let (scans, incomplete) = self.scans.counts();
        CanCounters {
            scans,
            incomplete_scans: incomplete,
            watchdog: self.watchdog.counts(),
            encoder_rebaselines: self.odometry.rebaselines(),
            ..self.counters
        }
    }

    /// The odometry (its pose and which source turned it).
    pub fn odometry(&self) -> &Odometry {
        &self.odometry
    }

    /// The drive's state as it last reported it.
    pub fn drive_state(&self) -> Option<DriveState> {
        self.drive_state
    }

    fn handle(&mut self, event: BusEvent, now_s: f64) {
        match event {
            BusEvent::Frame(frame) => {
                self.counters.frames_received += 1;
                match CanMessage::decode(&frame) {
                    Ok(message) => self.message(message, now_s),
                    Err(e) => {
                        self.counters.decode_errors += 1;
                        if self.decode_log.allow(now_s) {
                            tracing::warn!(%frame, error = %e, count = self.counters.decode_errors, "CAN frame refused");
                        }
                    }
                }
            }
            BusEvent::Error(e) => self.bus_error(&e, now_s),
        }
    }

    fn message(&mut self, message: CanMessage, now_s: f64) {
        use BaseModule::*;
        match message {
            CanMessage::Encoders { right, left } => {
                if self.watchdog.is_silent(Drive) {
                    // The first counts after a silence are not trusted as
                    // one increment (a drive that reset without its boot-up
                    // reaching us counts from 0): they only set the
                    // reference.
                    self.odometry.rebaseline();
                }
                self.watchdog.heard(Drive, now_s);
                if let Err(jump) = self.odometry.encoders(right, left, now_s) {
                    self.watchdog.event(BaseFault::EncoderJump, now_s);
                    if self.jump_log.allow(now_s) {
                        tracing::warn!(error = %jump, "encoder increment refused");
                    }
                }
            }
            CanMessage::DriveStatus { state, faults, .. } => {
                // Not a sign of life: the drive is judged by its ENCODERS
                // alone (see the watchdog), as a 10 Hz status would keep a
                // drive whose encoders stopped alive half the time.
                if state == DriveState::WatchdogStopped {
                    // Its wheels are braked and the next enabled DRIVE_CMD
                    // would put the old speed back on them at once: a fault,
                    // so DRIVE_STOP goes out until the supervisor's command
                    // is at rest, and the operator restarts on purpose.
                    self.watchdog.event(BaseFault::DriveSelfStopped, now_s);
                    if self.drive_state != Some(state) {
                        self.counters.drive_watchdog_stops += 1;
                        tracing::warn!(
                            "the drive stopped by its own command watchdog: DRIVE_CMD frames are not reaching it"
                        );
                    }
                }
                self.drive_state = Some(state);
                self.set_status_fault(Drive, state == DriveState::Fault || faults != 0);
            }
            CanMessage::Gyro { yaw_rate_rps, seq } => {
                self.watchdog.heard(Imu, now_s);
                self.odometry.gyro(yaw_rate_rps, seq, now_s);
            }
            CanMessage::Compass { heading_rad, valid } => {
                // 10 Hz against the IMU's 50 ms limit: the GYRO alone says
                // whether it is alive, as ENCODERS do for the drive.
                self.odometry.compass(heading_rad, valid);
            }
            CanMessage::SonarBank { bank, ranges_mm } => match self.scans.bank(bank, ranges_mm) {
                Ok(()) => self.watchdog.heard(Sonar, now_s),
                Err(e) => {
                    // The codec refuses such banks; counted all the same,
                    // and, like any refused frame, not a sign of life.
                    self.counters.decode_errors += 1;
                    tracing::warn!(error = %e, "sonar bank refused");
                }
            },
            CanMessage::SonarScanDone { seq } => {
                self.watchdog.heard(Sonar, now_s);
                match self.scans.done(seq, now_s) {
                    Ok(scan) => self.scan = Some(scan),
                    Err(e) => tracing::debug!(error = %e, "sonar scan dropped"),
                }
            }
            CanMessage::Bumpers { contacts } => {
                self.watchdog.heard(Bumper, now_s);
                if contacts != 0 && self.bumpers == 0 {
                    self.contacts += 1;
                }
                self.bumpers = contacts;
            }
            CanMessage::Heartbeat { node: n, state } => match module_of(n) {
                Some(m) => {
                    if state == NmtState::BootUp {
                        // The node reset: its counters and seqs restarted
                        // from 0 (the frame map's re-baselining rule).
                        match m {
                            Drive => self.odometry.rebaseline(),
                            Imu => self.odometry.gyro_restarted(),
                            Sonar | Bumper => {}
                        }
                    }
                    self.set_nmt_fault(m, state != NmtState::Operational)
                }
                None if n == node::MASTER => self.watchdog.event(BaseFault::OtherMaster, now_s),
                None => self.counters.unexpected_frames += 1,
            },
            // Only the master sends these: another one is on the bus.
            CanMessage::DriveStop | CanMessage::DriveCommand { .. } => {
                self.watchdog.event(BaseFault::OtherMaster, now_s)
            }
        }
    }

    fn set_status_fault(&mut self, module: BaseModule, fault: bool) {
        let i = module_index(module);
        self.module_state[i].0 = fault;
        let (s, n) = self.module_state[i];
        self.watchdog.module_ok(module, !(s || n));
    }

    fn set_nmt_fault(&mut self, module: BaseModule, fault: bool) {
        let i = module_index(module);
        self.module_state[i].1 = fault;
        let (s, n) = self.module_state[i];
        self.watchdog.module_ok(module, !(s || n));
    }

    fn bus_error(&mut self, error: &BusError, now_s: f64) {
        self.watchdog.event(BaseFault::Bus(bus_fault(error)), now_s);
        if self.bus_log.allow(now_s) {
            tracing::warn!(bus = %self.bus.describe(), %error, "CAN bus error");
        }
    }

    /// The watchdog's verdict at `now_s`; logs what started and what ended.
    fn refresh_faults(&mut self, now_s: f64) {
        let faults = self.watchdog.faults(now_s);
        for f in faults.iter().filter(|f| !self.faults.contains(f)) {
            tracing::warn!(fault = %f, "base fault: the drives are stopped");
        }
        for f in self.faults.iter().filter(|f| !faults.contains(f)) {
            tracing::info!(fault = %f, "base fault cleared");
        }
        self.faults = faults;
    }

    fn send(&mut self, message: CanMessage, now_s: f64) {
        let frame = match message.try_encode() {
            Ok(f) => f,
            Err(e) => {
                // Only a bad bank or node number fails, which the master
                // never sends; counted all the same.
                self.counters.send_failures += 1;
                tracing::error!(?message, error = %e, "cannot encode a CAN frame");
                return;
            }
        };
        self.send_frame(&frame, now_s);
    }

    fn send_frame(&mut self, frame: &RawFrame, now_s: f64) {
        match self.bus.send(frame) {
            Ok(()) => self.counters.frames_sent += 1,
            Err(e) => {
                self.counters.send_failures += 1;
                self.bus_error(&e, now_s);
            }
        }
    }

    fn stop_drives(&mut self, now_s: f64) {
        self.rearm = true;
        self.counters.drive_stops += 1;
        self.send(CanMessage::DriveStop, now_s);
    }

    fn heartbeat(&mut self, now_s: f64) {
        if self.next_heartbeat_s.is_none_or(|due| now_s >= due) {
            self.next_heartbeat_s = Some(now_s + HEARTBEAT_PERIOD_S);
            self.send(
                CanMessage::Heartbeat {
                    node: node::MASTER,
                    state: NmtState::Operational,
                },
                now_s,
            );
        }
    }
}

impl Backend for CanBackend {
    fn describe(&self) -> String {
        format!("CAN base on {}", self.bus.describe())
    }

    fn layout(&self) -> SonarLayout {
        self.config.layout
    }

    fn wheel_base_m(&self) -> f64 {
        self.config.odometry.wheel_base_m
    }

    fn sense(&mut self, now_s: f64) -> Sensors<'_> {
        let mut read = 0;
        while read < MAX_EVENTS_PER_SENSE {
            let Some(event) = self.bus.try_recv() else { break };
            self.handle(event, now_s);
            read += 1;
        }
        if read == MAX_EVENTS_PER_SENSE {
            self.counters.drains_capped += 1;
        }
        self.refresh_faults(now_s);
        Sensors {
            odometry: self.odometry.pose(),
            scan: self.scan.as_ref(),
            contacts: self.contacts,
            fault: self.faults.first().copied(),
        }
    }

    fn actuate(&mut self, drive: &DriveCommand, now_s: f64) {
        self.refresh_faults(now_s);
        let (v_right, v_left) = (drive.v_right, drive.v_left);
        let finite = v_right.is_finite() && v_left.is_finite();
        let at_rest = finite && v_right.abs() < STILL_MPS && v_left.abs() < STILL_MPS;
        if !self.faults.is_empty() || !finite || (self.rearm && !at_rest) {
            self.stop_drives(now_s);
        } else {
            self.rearm = false;
            let seq = self.seq;
            self.seq = seq.wrapping_add(1);
            self.send(
                CanMessage::DriveCommand {
                    v_right_mps: v_right,
                    v_left_mps: v_left,
                    seq,
                    enable: true,
                },
                now_s,
            );
        }
        self.heartbeat(now_s);
    }

    fn halt(&mut self, now_s: f64) {
        self.stop_drives(now_s);
    }

    fn health(&self) -> Option<BaseHealth> {
        Some(BaseHealth {
            faults: self.faults.clone(),
            counters: self.counters(),
        })
    }
}

/// The bus's error as the supervisor's fault.
pub fn bus_fault(error: &BusError) -> BusFault {
    match error {
        BusError::BusOff => BusFault::BusOff,
        BusError::ErrorPassive => BusFault::ErrorPassive,
        BusError::ErrorWarning => BusFault::ErrorWarning,
        BusError::NoAck => BusFault::NoAck,
        BusError::RxOverflow => BusFault::RxOverflow,
        BusError::TxFull => BusFault::TxFull,
        BusError::Other(_) => BusFault::Other,
        BusError::Closed => BusFault::Closed,
    }
}

fn module_of(n: u8) -> Option<BaseModule> {
    match n {
        node::DRIVE => Some(BaseModule::Drive),
        node::SONAR => Some(BaseModule::Sonar),
        node::IMU => Some(BaseModule::Imu),
        node::BUMPER => Some(BaseModule::Bumper),
        _ => None,
    }
}

fn module_index(module: BaseModule) -> usize {
    module.index()
}

/// Logs the first [`LOG_FIRST`] of a kind of problem, then one every
/// [`LOG_EVERY_S`]: a babbling node must not flood the log.
#[derive(Debug, Default)]
struct LogLimit {
    seen: u64,
    next_s: Option<f64>,
}

impl LogLimit {
    fn allow(&mut self, now_s: f64) -> bool {
        self.seen += 1;
        if self.seen <= LOG_FIRST {
            return true;
        }
        if self.next_s.is_none_or(|next| now_s >= next) {
            self.next_s = Some(now_s + LOG_EVERY_S);
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_log_limit_lets_the_first_few_through_then_one_per_period() {
        let mut l = LogLimit::default();
        let first: Vec<bool> = (0..8).map(|_| l.allow(0.0)).collect();
        assert_eq!(first, [true, true, true, true, true, true, false, false]);
        assert!(!l.allow(9.9));
        assert!(l.allow(10.0));
        assert!(!l.allow(10.1));
    }
}
