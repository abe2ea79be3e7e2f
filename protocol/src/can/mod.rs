//! The robot's internal CAN bus: frame map, codec and an in-process bus.
//!
//! The robot daemon (master, node 1) talks to four modules over CAN 2.0A
//! (11-bit ids, 500 kbit/s, payloads little-endian): the drive module (2),
//! the sonar module (3), the IMU (4) and the bumpers (5). `deploy/can-frame-map.md`
//! is the same map written for firmware authors.
//!
//! - [`RawFrame`]: one classic data frame, independent of socketcan, so the
//!   codec, the simulator and [`InProcessBus`] need no socket.
//! - [`CanMessage`]: every message of the map, with the one [`CanMessage::encode`]
//!   and the one [`CanMessage::decode`] entry point. Decoding checks the id,
//!   the exact dlc, reserved bytes and bits, and enum values, with a typed
//!   [`FrameError`]: frames come from devices and could be garbage.
//! - [`CanBus`]: a bus as the glue sees it (never blocks), [`BusError`] and
//!   [`BusEvent`]; [`InProcessBus`] connects a simulated base to a backend
//!   in tests.
//!
//! Lower id = higher priority on the bus, so the stop and drive frames have
//! the lowest ids.

mod bus;

pub use bus::{BusError, BusEvent, CanBus, InProcessBus, InProcessPort, RX_QUEUE_FRAMES};

// Arbitration: stop outranks drive, which outranks everything the modules send.
const _: () = assert!(ids::DRIVE_STOP < ids::DRIVE_CMD && ids::DRIVE_CMD < ids::ENCODERS);

/// Largest 11-bit identifier.
pub const MAX_ID: u16 = 0x7FF;

/// Most data bytes of a classic CAN frame.
pub const MAX_DLC: usize = 8;

/// A sonar range meaning "no echo within range" (mm).
pub const NO_ECHO_MM: u16 = 0xFFFF;

/// Sonar banks per scan, four transducers each (16-transducer ring).
pub const SONAR_BANKS: usize = 4;

/// Transducers reported by one sonar bank frame.
pub const SONAR_RANGES_PER_BANK: usize = 4;

/// The drive module's firmware watchdog: no DRIVE_CMD for this long (s) →
/// both wheels stop, state [`DriveState::WatchdogStopped`], until the next
/// DRIVE_CMD with `enable`.
pub const DRIVE_WATCHDOG_S: f64 = 0.1;

/// Wheel speed units per m/s on the wire (1 unit = 1 mm/s, so ±32.767 m/s:
/// far beyond the base, fine enough for the servo).
pub const SPEED_UNITS_PER_MPS: f64 = 1_000.0;

/// Yaw rate units per rad/s on the wire (1 unit = 1e-4 rad/s, so ±3.2767
/// rad/s, about ±188 °/s).
pub const YAW_RATE_UNITS_PER_RPS: f64 = 10_000.0;

/// Heading units per rad on the wire (1 unit = 1e-4 rad).
pub const HEADING_UNITS_PER_RAD: f64 = 10_000.0;

/// Largest heading on the wire (units): 2π rad is 62 831.85 units, and
/// 62 832 would be 2π, which is written as 0.
pub const HEADING_MAX_UNITS: u16 = 62_831;

/// Bit 0 of DRIVE_CMD's flags: the wheels may move (and a latched
/// DRIVE_STOP or watchdog stop is released).
pub const DRIVE_FLAG_ENABLE: u8 = 0x01;

/// Nominal period of ENCODERS frames (s).
pub const ENCODERS_PERIOD_S: f64 = 0.01;
/// Nominal period of DRIVE_STATUS frames (s); also sent on every change.
pub const DRIVE_STATUS_PERIOD_S: f64 = 0.1;
/// Nominal period of GYRO frames (s).
pub const GYRO_PERIOD_S: f64 = 0.01;
/// Nominal period of COMPASS frames (s).
pub const COMPASS_PERIOD_S: f64 = 0.1;
/// Nominal period of BUMPERS frames (s); also sent on every change.
pub const BUMPERS_PERIOD_S: f64 = 0.1;
/// Nominal period of every node's HEARTBEAT (s).
pub const HEARTBEAT_PERIOD_S: f64 = 0.1;

/// CAN identifiers of the frame map.
pub mod ids {
    /// Master → drive: brake both wheels now; latches until a DRIVE_CMD with enable.
    pub const DRIVE_STOP: u16 = 0x010;
    /// Master → drive: wheel speeds, every servo period.
    pub const DRIVE_CMD: u16 = 0x011;
    /// Drive → master: cumulative encoder counts, 100 Hz.
    pub const ENCODERS: u16 = 0x020;
    /// Drive → master: drive state and faults, 10 Hz and on change.
    pub const DRIVE_STATUS: u16 = 0x021;
    /// IMU → master: yaw rate, 100 Hz.
    pub const GYRO: u16 = 0x030;
    /// IMU → master: compass heading, 10 Hz.
    pub const COMPASS: u16 = 0x031;
    /// Sonar → master: bank 0 (transducers 0..4); bank k is `SONAR_BANK_0 + k`.
    pub const SONAR_BANK_0: u16 = 0x040;
    /// Sonar → master: bank 1 (transducers 4..8).
    pub const SONAR_BANK_1: u16 = 0x041;
    /// Sonar → master: bank 2 (transducers 8..12).
    pub const SONAR_BANK_2: u16 = 0x042;
    /// Sonar → master: bank 3 (transducers 12..16).
    pub const SONAR_BANK_3: u16 = 0x043;
    /// Sonar → master: the banks since the previous DONE form one scan.
    pub const SONAR_SCAN_DONE: u16 = 0x044;
    /// Bumper → master: contact bits, 10 Hz and on change.
    pub const BUMPERS: u16 = 0x050;
    /// Every node: heartbeat at `HEARTBEAT_BASE + node`, 10 Hz (CANopen NMT error control).
    pub const HEARTBEAT_BASE: u16 = 0x700;

    /// The frame map's name for `id` (for logs and errors), if it has one.
    pub fn name(id: u16) -> Option<&'static str> {
        Some(match id {
            DRIVE_STOP => "DRIVE_STOP",
            DRIVE_CMD => "DRIVE_CMD",
            ENCODERS => "ENCODERS",
            DRIVE_STATUS => "DRIVE_STATUS",
            GYRO => "GYRO",
            COMPASS => "COMPASS",
            SONAR_BANK_0 => "SONAR_BANK_0",
            SONAR_BANK_1 => "SONAR_BANK_1",
            SONAR_BANK_2 => "SONAR_BANK_2",
            SONAR_BANK_3 => "SONAR_BANK_3",
            SONAR_SCAN_DONE => "SONAR_SCAN_DONE",
            BUMPERS => "BUMPERS",
            0x701..=0x77F => "HEARTBEAT",
            _ => return None,
        })
    }
}

/// Node ids on the bus (CANopen style, 1..=127).
pub mod node {
    /// The robot daemon.
    pub const MASTER: u8 = 1;
    /// Both motor drives and their encoders.
    pub const DRIVE: u8 = 2;
    /// The 16-transducer sonar ring.
    pub const SONAR: u8 = 3;
    /// Gyro and compass.
    pub const IMU: u8 = 4;
    /// Collision perception sensors (bumper segments).
    pub const BUMPER: u8 = 5;
    /// Highest CANopen node id; heartbeats of nodes 1..=MAX use 0x701..=0x77F.
    pub const MAX: u8 = 127;
}

/// Fault bits of DRIVE_STATUS.
pub mod fault {
    /// A motor drew more current than allowed.
    pub const OVER_CURRENT: u8 = 0x01;
    /// An encoder stopped counting or reports impossible steps.
    pub const ENCODER: u8 = 0x02;
    /// A drive is too hot.
    pub const OVER_TEMPERATURE: u8 = 0x04;
    /// Every defined fault bit; the others must be 0.
    pub const ALL: u8 = OVER_CURRENT | ENCODER | OVER_TEMPERATURE;
}

/// One classic CAN data frame: an 11-bit id and 0..=8 data bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RawFrame {
    id: u16,
    len: u8,
    data: [u8; MAX_DLC],
}

impl RawFrame {
    /// A frame with `id` (≤ 0x7FF) and `data` (≤ 8 bytes).
    pub fn new(id: u16, data: &[u8]) -> Result<RawFrame, FrameError> {
        if id > MAX_ID {
            return Err(FrameError::IdOutOfRange { id });
        }
        if data.len() > MAX_DLC {
            return Err(FrameError::TooLong { len: data.len() });
        }
        let mut bytes = [0; MAX_DLC];
        bytes[..data.len()].copy_from_slice(data);
        Ok(RawFrame {
            id,
            len: data.len() as u8, // ≤ 8, checked above
            data: bytes,
        })
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes (as many as the dlc says).
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The data length code (0..=8).
    pub fn dlc(&self) -> u8 {
        self.len
    }
}

impl std::fmt::Display for RawFrame {
    /// candump style: `021#01000700`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:03X}#", self.id)?;
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

/// A node's CANopen NMT state, as its heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtState {
    /// Just powered up (0x00); sent once before the first normal heartbeat.
    BootUp,
    /// Stopped (0x04): alive but not doing its job.
    Stopped,
    /// Operational (0x05): sending and obeying its frames.
    Operational,
    /// Pre-operational (0x7F): alive, not yet started.
    PreOperational,
}

impl NmtState {
    /// The byte on the wire.
    pub fn code(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// The state for a wire byte, if it is one.
    pub fn from_code(code: u8) -> Option<NmtState> {
        Some(match code {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }
}

/// What the drive module is doing, as DRIVE_STATUS reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// Wheels still, nothing latched (0): no DRIVE_CMD with enable since
    /// power-up, or the last command had enable clear.
    Idle,
    /// Following DRIVE_CMD speeds (1).
    Running,
    /// Stopped by its own command watchdog (2): no DRIVE_CMD for 100 ms.
    WatchdogStopped,
    /// Stopped by DRIVE_STOP (3); latched until a DRIVE_CMD with enable (one
    /// without enable keeps it stopped).
    Stopped,
    /// A fault stopped the wheels (4); see the fault bits. Commands are
    /// refused until the faults clear, which leaves the drive `Stopped`.
    Fault,
}

impl DriveState {
    /// The byte on the wire.
    pub fn code(self) -> u8 {
        match self {
            DriveState::Idle => 0,
            DriveState::Running => 1,
            DriveState::WatchdogStopped => 2,
            DriveState::Stopped => 3,
            DriveState::Fault => 4,
        }
    }

    /// The state for a wire byte, if it is one.
    pub fn from_code(code: u8) -> Option<DriveState> {
        Some(match code {
            0 => DriveState::Idle,
            1 => DriveState::Running,
            2 => DriveState::WatchdogStopped,
            3 => DriveState::Stopped,
            4 => DriveState::Fault,
            _ => return None,
        })
    }
}

/// Every message of the frame map, in SI units where the wire has scaled
/// integers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CanMessage {
    /// 0x010, master → drive, on demand, dlc 0: brake both wheels now and
    /// latch until a DRIVE_CMD with `enable`.
    DriveStop,
    /// 0x011, master → drive, every servo period, dlc 6.
    DriveCommand {
        /// Right wheel speed (m/s); 1 mm/s resolution, clamped to ±32.767.
        v_right_mps: f64,
        /// Left wheel speed (m/s); 1 mm/s resolution, clamped to ±32.767.
        v_left_mps: f64,
        /// Wrapping sequence number, echoed in DRIVE_STATUS.
        seq: u8,
        /// The wheels may move; also releases a latched stop.
        enable: bool,
    },
    /// 0x020, drive → master, 100 Hz, dlc 8: cumulative, wrapping counts.
    Encoders {
        /// Right wheel count (ticks, forward positive).
        right: i32,
        /// Left wheel count (ticks, forward positive).
        left: i32,
    },
    /// 0x021, drive → master, 10 Hz and on change, dlc 4.
    DriveStatus {
        /// What the drive is doing.
        state: DriveState,
        /// Fault bits ([`fault`]).
        faults: u8,
        /// Sequence number of the last DRIVE_CMD received.
        last_seq: u8,
    },
    /// 0x030, IMU → master, 100 Hz, dlc 4.
    Gyro {
        /// Yaw rate (rad/s, counter-clockwise positive); 1e-4 resolution,
        /// saturating at ±3.2767.
        yaw_rate_rps: f64,
        /// Wrapping sequence number (a gap is a lost frame).
        seq: u8,
    },
    /// 0x031, IMU → master, 10 Hz, dlc 3.
    Compass {
        /// Heading (rad), 0 = +x (east), counter-clockwise, in [0, 2π);
        /// 1e-4 resolution.
        heading_rad: f64,
        /// Whether the heading can be trusted (no magnetic disturbance).
        valid: bool,
    },
    /// 0x040 + bank, sonar → master, once per scan, dlc 8.
    SonarBank {
        /// Which bank (0..4): transducers 4·bank … 4·bank+3.
        bank: u8,
        /// Ranges (mm); [`NO_ECHO_MM`] = no echo within range.
        ranges_mm: [u16; SONAR_RANGES_PER_BANK],
    },
    /// 0x044, sonar → master, after the four banks of a scan, dlc 2.
    SonarScanDone {
        /// Wrapping scan sequence number.
        seq: u16,
    },
    /// 0x050, bumper → master, 10 Hz and on change, dlc 1.
    Bumpers {
        /// One bit per bumper segment, set = contact.
        contacts: u8,
    },
    /// 0x700 + node, every node, 10 Hz, dlc 1.
    Heartbeat {
        /// The sending node (1..=127).
        node: u8,
        /// Its NMT state.
        state: NmtState,
    },
}

impl CanMessage {
    /// This message's CAN id. A bank ≥ 4 or a node outside 1..=127 gives
    /// an id that means something else or nothing; [`CanMessage::try_encode`]
    /// refuses those.
    pub fn id(&self) -> u16 {
        match *self {
            CanMessage::DriveStop => ids::DRIVE_STOP,
            CanMessage::DriveCommand { .. } => ids::DRIVE_CMD,
            CanMessage::Encoders { .. } => ids::ENCODERS,
            CanMessage::DriveStatus { .. } => ids::DRIVE_STATUS,
            CanMessage::Gyro { .. } => ids::GYRO,
            CanMessage::Compass { .. } => ids::COMPASS,
            CanMessage::SonarBank { bank, .. } => ids::SONAR_BANK_0 + u16::from(bank),
            CanMessage::SonarScanDone { .. } => ids::SONAR_SCAN_DONE,
            CanMessage::Bumpers { .. } => ids::BUMPERS,
            CanMessage::Heartbeat { node, .. } => ids::HEARTBEAT_BASE + u16::from(node),
        }
    }

    /// The frame for this message. Speeds and yaw rates saturate at the
    /// wire's range (never wrap); NaN speeds are sent as 0.
    ///
    /// # Panics
    /// If a `SonarBank` has `bank ≥ 4` or a `Heartbeat` a node outside
    /// 1..=127: values only a programming error produces (they would put the
    /// frame on another message's id). Use [`CanMessage::try_encode`] for
    /// values that come from elsewhere.
    pub fn encode(&self) -> RawFrame {
        match self.try_encode() {
            Ok(frame) => frame,
            Err(e) => panic!("cannot encode {self:?}: {e}"),
        }
    }

    /// The frame for this message, or [`FrameError::BadBank`] /
    /// [`FrameError::BadNode`] for a message that has no frame.
    pub fn try_encode(&self) -> Result<RawFrame, FrameError> {
        let mut b = [0u8; MAX_DLC];
        let len = match *self {
            CanMessage::DriveStop => 0,
            CanMessage::DriveCommand {
                v_right_mps,
                v_left_mps,
                seq,
                enable,
            } => {
                b[0..2].copy_from_slice(&scale_i16(v_right_mps, SPEED_UNITS_PER_MPS).to_le_bytes());
                b[2..4].copy_from_slice(&scale_i16(v_left_mps, SPEED_UNITS_PER_MPS).to_le_bytes());
                b[4] = seq;
                b[5] = if enable { DRIVE_FLAG_ENABLE } else { 0 };
                6
            }
            CanMessage::Encoders { right, left } => {
                b[0..4].copy_from_slice(&right.to_le_bytes());
                b[4..8].copy_from_slice(&left.to_le_bytes());
                8
            }
            CanMessage::DriveStatus {
                state,
                faults,
                last_seq,
            } => {
                b[0] = state.code();
                b[1] = faults;
                b[2] = last_seq;
                4
            }
            CanMessage::Gyro { yaw_rate_rps, seq } => {
                b[0..2].copy_from_slice(&scale_i16(yaw_rate_rps, YAW_RATE_UNITS_PER_RPS).to_le_bytes());
                b[2] = seq;
                4
            }
            CanMessage::Compass { heading_rad, valid } => {
                b[0..2].copy_from_slice(&heading_units(heading_rad).to_le_bytes());
                b[2] = u8::from(valid);
                3
            }
            CanMessage::SonarBank { bank, ranges_mm } => {
                if usize::from(bank) >= SONAR_BANKS {
                    return Err(FrameError::BadBank { bank });
                }
                for (chunk, r) in b.chunks_exact_mut(2).zip(ranges_mm) {
                    chunk.copy_from_slice(&r.to_le_bytes());
                }
                8
            }
            CanMessage::SonarScanDone { seq } => {
                b[0..2].copy_from_slice(&seq.to_le_bytes());
                2
            }
            CanMessage::Bumpers { contacts } => {
                b[0] = contacts;
                1
            }
            CanMessage::Heartbeat { node, state } => {
                if node == 0 || node > node::MAX {
                    return Err(FrameError::BadNode { node });
                }
                b[0] = state.code();
                1
            }
        };
        RawFrame::new(self.id(), &b[..len])
    }

    /// The message in `frame`: the id must be in the map, the dlc exact,
    /// reserved bytes and undefined bits 0 and enum values known.
    pub fn decode(frame: &RawFrame) -> Result<CanMessage, FrameError> {
        let id = frame.id();
        let name = ids::name(id).ok_or(FrameError::UnknownId { id })?;
        let d = frame.data();
        let want = |expected: u8| -> Result<(), FrameError> {
            if frame.dlc() == expected {
                Ok(())
            } else {
                Err(FrameError::WrongDlc {
                    id,
                    name,
                    expected,
                    got: frame.dlc(),
                })
            }
        };
        let reserved = |index: usize| -> Result<(), FrameError> {
            match d.get(index) {
                Some(&0) | None => Ok(()),
                Some(&value) => Err(FrameError::ReservedByte {
                    id,
                    name,
                    index: index as u8, // < 8
                    value,
                }),
            }
        };
        // Every access below follows a `want(n)` that makes `d` exactly n
        // bytes long, so the fixed-size reads cannot fail; `le` still
        // returns an error rather than panicking if that ever changed.
        let le = |at: usize| -> Result<[u8; 2], FrameError> { bytes_at(d, at, id, name) };
        Ok(match id {
            ids::DRIVE_STOP => {
                want(0)?;
                CanMessage::DriveStop
            }
            ids::DRIVE_CMD => {
                want(6)?;
                let flags = d[5];
                if flags & !DRIVE_FLAG_ENABLE != 0 {
                    return Err(FrameError::ReservedBits {
                        id,
                        name,
                        field: "flags",
                        bits: flags & !DRIVE_FLAG_ENABLE,
                    });
                }
                CanMessage::DriveCommand {
                    v_right_mps: f64::from(i16::from_le_bytes(le(0)?)) / SPEED_UNITS_PER_MPS,
                    v_left_mps: f64::from(i16::from_le_bytes(le(2)?)) / SPEED_UNITS_PER_MPS,
                    seq: d[4],
                    enable: flags & DRIVE_FLAG_ENABLE != 0,
                }
            }
            ids::ENCODERS => {
                want(8)?;
                let (r, l) = (bytes_at::<4>(d, 0, id, name)?, bytes_at::<4>(d, 4, id, name)?);
                CanMessage::Encoders {
                    right: i32::from_le_bytes(r),
                    left: i32::from_le_bytes(l),
                }
            }
            ids::DRIVE_STATUS => {
                want(4)?;
                reserved(3)?;
                let state = DriveState::from_code(d[0]).ok_or(FrameError::BadEnum {
                    id,
                    name,
                    field: "drive state",
                    value: d[0],
                })?;
                if d[1] & !fault::ALL != 0 {
                    return Err(FrameError::ReservedBits {
                        id,
                        name,
                        field: "fault",
                        bits: d[1] & !fault::ALL,
                    });
                }
                CanMessage::DriveStatus {
                    state,
                    faults: d[1],
                    last_seq: d[2],
                }
            }
            ids::GYRO => {
                want(4)?;
                reserved(3)?;
                CanMessage::Gyro {
                    yaw_rate_rps: f64::from(i16::from_le_bytes(le(0)?)) / YAW_RATE_UNITS_PER_RPS,
                    seq: d[2],
                }
            }
            ids::COMPASS => {
                want(3)?;
                let units = u16::from_le_bytes(le(0)?);
                if units > HEADING_MAX_UNITS {
                    return Err(FrameError::OutOfRange {
                        id,
                        name,
                        field: "heading",
                        value: units,
                        max: HEADING_MAX_UNITS,
                    });
                }
                let valid = match d[2] {
                    0 => false,
                    1 => true,
                    value => {
                        return Err(FrameError::BadEnum {
                            id,
                            name,
                            field: "valid flag",
                            value,
                        });
                    }
                };
                CanMessage::Compass {
                    heading_rad: f64::from(units) / HEADING_UNITS_PER_RAD,
                    valid,
                }
            }
            ids::SONAR_BANK_0..=ids::SONAR_BANK_3 => {
                want(8)?;
                let mut ranges_mm = [0u16; SONAR_RANGES_PER_BANK];
                for (k, r) in ranges_mm.iter_mut().enumerate() {
                    *r = u16::from_le_bytes(le(2 * k)?);
                }
                CanMessage::SonarBank {
                    bank: (id - ids::SONAR_BANK_0) as u8, // 0..=3 by the match arm
                    ranges_mm,
                }
            }
            ids::SONAR_SCAN_DONE => {
                want(2)?;
                CanMessage::SonarScanDone {
                    seq: u16::from_le_bytes(le(0)?),
                }
            }
            ids::BUMPERS => {
                want(1)?;
                CanMessage::Bumpers { contacts: d[0] }
            }
            _ => {
                // `ids::name` knows no other id than the heartbeats 0x701..=0x77F.
                want(1)?;
                let state = NmtState::from_code(d[0]).ok_or(FrameError::BadEnum {
                    id,
                    name,
                    field: "NMT state",
                    value: d[0],
                })?;
                CanMessage::Heartbeat {
                    node: (id - ids::HEARTBEAT_BASE) as u8, // 1..=127 by `ids::name`
                    state,
                }
            }
        })
    }
}

/// A frame could not be built, encoded or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// An identifier that does not fit in 11 bits.
    #[error("CAN id 0x{id:X} does not fit in 11 bits (max 0x7FF)")]
    IdOutOfRange {
        /// The identifier.
        id: u16,
    },
    /// More data than a classic CAN frame holds.
    #[error("{len} data bytes do not fit in a classic CAN frame (max 8)")]
    TooLong {
        /// How many bytes were given.
        len: usize,
    },
    /// An id that is not in the frame map (another device on the bus, or a
    /// module with newer firmware).
    #[error("CAN id 0x{id:03X} is not in the frame map")]
    UnknownId {
        /// The identifier.
        id: u16,
    },
    /// The data length differs from the map's (dlc is checked exactly).
    #[error("frame 0x{id:03X} ({name}) has {got} data bytes, the frame map says {expected}")]
    WrongDlc {
        /// The identifier.
        id: u16,
        /// Its name in the map.
        name: &'static str,
        /// The map's dlc.
        expected: u8,
        /// The frame's dlc.
        got: u8,
    },
    /// A reserved byte is not 0.
    #[error("byte {index} of frame 0x{id:03X} ({name}) is reserved and must be 0, got 0x{value:02X}")]
    ReservedByte {
        /// The identifier.
        id: u16,
        /// Its name in the map.
        name: &'static str,
        /// Which data byte (0-based).
        index: u8,
        /// What it held.
        value: u8,
    },
    /// Bits the map does not define are set in a flags byte.
    #[error("frame 0x{id:03X} ({name}) sets undefined bits 0x{bits:02X} in its {field} byte")]
    ReservedBits {
        /// The identifier.
        id: u16,
        /// Its name in the map.
        name: &'static str,
        /// Which byte.
        field: &'static str,
        /// The undefined bits that were set.
        bits: u8,
    },
    /// A byte that must be one of a few values is none of them.
    #[error("frame 0x{id:03X} ({name}): 0x{value:02X} is not a valid {field}")]
    BadEnum {
        /// The identifier.
        id: u16,
        /// Its name in the map.
        name: &'static str,
        /// Which field.
        field: &'static str,
        /// What it held.
        value: u8,
    },
    /// A number beyond its field's range.
    #[error("frame 0x{id:03X} ({name}): {field} {value} is beyond its maximum {max}")]
    OutOfRange {
        /// The identifier.
        id: u16,
        /// Its name in the map.
        name: &'static str,
        /// Which field.
        field: &'static str,
        /// What it held.
        value: u16,
        /// The largest valid value.
        max: u16,
    },
    /// A sonar bank that does not exist (encode only: on the wire the id is the bank).
    #[error("sonar bank {bank} does not exist (banks are 0..=3)")]
    BadBank {
        /// The bank.
        bank: u8,
    },
    /// A heartbeat from a node id CANopen does not have.
    #[error("node {node} cannot send a heartbeat (node ids are 1..=127)")]
    BadNode {
        /// The node.
        node: u8,
    },
}

/// `value · units_per`, rounded and saturated to i16 (never wrapped); NaN → 0.
fn scale_i16(value: f64, units_per: f64) -> i16 {
    // `as` from f64 saturates and maps NaN to 0, which is what the wire wants.
    (value * units_per).round() as i16
}

/// A heading (rad, any value) as wire units in 0..=HEADING_MAX_UNITS; NaN → 0.
fn heading_units(heading_rad: f64) -> u16 {
    let units = (heading_rad.rem_euclid(std::f64::consts::TAU) * HEADING_UNITS_PER_RAD).round();
    // 2π rounds to 62 832, which is the same direction as 0. NaN casts to 0.
    if units > f64::from(HEADING_MAX_UNITS) {
        0
    } else {
        units as u16
    }
}

/// `N` bytes of `d` from `at`, or a dlc error (never a panic).
fn bytes_at<const N: usize>(d: &[u8], at: usize, id: u16, name: &'static str) -> Result<[u8; N], FrameError> {
    d.get(at..at + N)
        .and_then(|s| <[u8; N]>::try_from(s).ok())
        .ok_or(FrameError::WrongDlc {
            id,
            name,
            expected: (at + N) as u8, // ≤ 8 at every call site
            got: d.len() as u8,       // ≤ 8 by RawFrame
        })
}

#[cfg(test)]
mod tests;
