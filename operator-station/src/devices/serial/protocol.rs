//! The serial haptic joystick's wire protocol (`deploy/haptic-joystick-protocol.md`),
//! pure: messages, one [`encode`] and one [`decode`], a streaming
//! [`FrameDecoder`] for bytes as they come off a port, and the mapping from
//! τ_b to PWM duty ([`pwm_duty`]). Nothing here touches a port or a clock.
//!
//! A frame is `type, seq, payload, CRC-16/IBM-3740 (little-endian)`,
//! COBS-encoded and ended by one `0x00`. Every multi-byte field is
//! little-endian. The document in `deploy/` is what a firmware author reads;
//! this module and its golden tests are what keeps the two equal.

use serde::{Deserialize, Serialize};

use crate::link::Torque;

/// The protocol version both ends announce in their Hello; a host refuses
/// a device that announces another (and drives no motor).
pub const PROTOCOL_VERSION: u8 = 1;

/// Longest frame before COBS (type, seq, payload, CRC). The largest message
/// today is 14 bytes; the rest is room for a later version without a new
/// buffer size in the firmware.
pub const MAX_FRAME_LEN: usize = 32;

/// Longest COBS-encoded frame, without its `0x00` delimiter: COBS adds one
/// byte per started 254, so one byte here.
pub const MAX_ENCODED_LEN: usize = MAX_FRAME_LEN + 1;

/// Largest ADC count: the seed's converters are 10-bit.
pub const ADC_MAX: u16 = 1023;

/// Duty of a motor at 100 %: duty is in per mille (0.1 % steps), finer
/// than the 8-bit PWM of the seed's 80C196KC and easy to scale to any timer.
pub const DUTY_FULL: i16 = 1000;

/// The frame check: CRC-16/IBM-3740 (better known as CRC-16/CCITT-FALSE):
/// width 16, poly 0x1021, init 0xFFFF, not reflected, xorout 0x0000, check
/// 0x29B1 over ASCII `123456789`. The 0xFFFF start catches lost leading zero
/// bytes, which XMODEM's 0x0000 start does not.
pub const CRC16: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);

/// Message type codes: the high bit says who sends it (0 device, 1 host).
pub mod kind {
    /// Device → host: protocol and firmware version.
    pub const DEVICE_HELLO: u8 = 0x01;
    /// Device → host: the two potentiometers and the buttons.
    pub const POSITION: u8 = 0x02;
    /// Device → host: the two current-sensor readings.
    pub const HAND_FORCE: u8 = 0x03;
    /// Device → host: state, faults and counters.
    pub const STATUS: u8 = 0x04;
    /// Host → device: protocol version and watchdog period.
    pub const HOST_HELLO: u8 = 0x81;
    /// Host → device: the motors' duty.
    pub const PWM_DUTY: u8 = 0x82;
    /// Host → device: the host is alive; answered with a Status.
    pub const HEARTBEAT: u8 = 0x83;
}

/// A firmware's version.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FirmwareVersion {
    /// Incompatible changes.
    pub major: u8,
    /// Additions.
    pub minor: u8,
    /// Fixes.
    pub patch: u8,
}

impl std::fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// Device → host, at power-up and in reply to every [`HostHello`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceHello {
    /// The protocol the firmware speaks.
    pub protocol: u8,
    /// The firmware's version.
    pub firmware: FirmwareVersion,
}

/// The device's button bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Buttons(pub u8);

impl Buttons {
    /// Bit 0: the deadman (trigger) switch is held.
    pub const DEADMAN: u8 = 0x01;

    /// The deadman is held.
    pub fn deadman(self) -> bool {
        self.0 & Self::DEADMAN != 0
    }
}

/// Device → host, every 10 ms: the potentiometers' raw ADC counts.
///
/// Axis 0 is the fore-aft potentiometer, axis 1 the left-right one. Counts
/// follow the USB HID joystick convention, rising when the stick is pulled
/// back (axis 0) or pushed right (axis 1); the host's calibration turns them
/// into X_m (x forward, y left).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Position {
    /// 0…[`ADC_MAX`] per axis.
    pub raw: [u16; 2],
    /// Bit 0 the deadman; the others are free for more buttons.
    pub buttons: Buttons,
}

/// Device → host, every 10 ms after each [`Position`]: the current-sensor
/// channel of each axis (through the seed's 2 Ω resistor and low-pass
/// filter), raw 10-bit counts. The host shows them; eq 4–5 do not use them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HandForce {
    /// 0…[`ADC_MAX`] per axis.
    pub raw: [u16; 2],
}

impl HandForce {
    /// The sensed current per axis (A), for a converter reference of `vref`
    /// volts: counts → volts across the 2 Ω resistor → amperes.
    pub fn current_a(&self, vref: f64) -> [f64; 2] {
        self.raw.map(|c| f64::from(c) * vref / f64::from(ADC_MAX) / 2.0)
    }
}

/// What the device is doing with its motors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceState {
    /// Since power-up, no matching host Hello: motors off, PwmDuty ignored.
    WaitingForHello = 0,
    /// Hello done, no PwmDuty yet or the watchdog tripped: motors off.
    Idle = 1,
    /// Applying the newest PwmDuty.
    Active = 2,
    /// A fault other than the watchdog holds the motors off.
    Fault = 3,
}

impl DeviceState {
    fn from_u8(v: u8) -> Option<DeviceState> {
        Some(match v {
            0 => DeviceState::WaitingForHello,
            1 => DeviceState::Idle,
            2 => DeviceState::Active,
            3 => DeviceState::Fault,
            _ => return None,
        })
    }
}

/// The device's fault bits; bits this version does not know are kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Faults(pub u8);

impl Faults {
    /// No valid PwmDuty within the watchdog period: motors off until the next.
    pub const WATCHDOG: u8 = 0x01;
    /// Motor current over the firmware's limit: motors off while set.
    pub const OVERCURRENT: u8 = 0x02;
    /// A potentiometer reads at a rail: open or shorted wiring.
    pub const ADC_RANGE: u8 = 0x04;
    /// The motor supply is too low to drive the L298N.
    pub const SUPPLY: u8 = 0x08;

    /// The watchdog has tripped and holds the motors off.
    pub fn watchdog(self) -> bool {
        self.0 & Self::WATCHDOG != 0
    }

    /// The names of the bits that are set, for a status line.
    pub fn names(self) -> Vec<String> {
        let known = [
            (Self::WATCHDOG, "watchdog"),
            (Self::OVERCURRENT, "overcurrent"),
            (Self::ADC_RANGE, "adc-range"),
            (Self::SUPPLY, "supply"),
        ];
        let mut names: Vec<String> = known
            .iter()
            .filter(|(bit, _)| self.0 & bit != 0)
            .map(|(_, name)| (*name).to_owned())
            .collect();
        let unknown = self.0 & !0x0F;
        if unknown != 0 {
            names.push(format!("unknown {unknown:#04x}"));
        }
        names
    }
}

/// Device → host: in reply to every Heartbeat, at power-up, and at once
/// when the state or the faults change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// The firmware's version.
    pub firmware: FirmwareVersion,
    /// What the motors are doing.
    pub state: DeviceState,
    /// Fault bits.
    pub faults: Faults,
    /// Frames from the host the device dropped (COBS, length, CRC, type or
    /// value wrong), wrapping.
    pub bad_frames: u16,
    /// Times the watchdog tripped since power-up, wrapping.
    pub watchdog_trips: u16,
    /// Sequence number of the newest valid host frame.
    pub last_host_seq: u8,
}

/// Host → device, when the port opens and until answered (every 500 ms).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HostHello {
    /// The protocol the host speaks.
    pub protocol: u8,
    /// The motor watchdog period the host asks for (ms); the device clamps
    /// it to 50…1000, and 0 means its default, 250.
    pub watchdog_ms: u16,
}

/// Host → device, every 20 ms and at once when it changes: each motor's
/// duty in per mille, −[`DUTY_FULL`]…[`DUTY_FULL`]. Positive drives the
/// stick towards rising ADC counts on that axis (L298N IN1 high, IN2 low),
/// negative the other way (IN1 low, IN2 high), the magnitude is EN's PWM
/// duty, and 0 lets the motor run free (EN low).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PwmDuty {
    /// Axis 0 (fore-aft) and axis 1 (left-right), per mille.
    pub duty: [i16; 2],
}

impl PwmDuty {
    /// Both motors off.
    pub const ZERO: PwmDuty = PwmDuty { duty: [0, 0] };
}

/// Every message of the protocol, both directions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Message {
    /// Device → host version announcement.
    DeviceHello(DeviceHello),
    /// Device → host stick reading.
    Position(Position),
    /// Device → host current-sensor reading.
    HandForce(HandForce),
    /// Device → host state and counters.
    Status(Status),
    /// Host → device version announcement.
    HostHello(HostHello),
    /// Host → device motor duty.
    PwmDuty(PwmDuty),
    /// Host → device keep-alive, answered with a Status.
    Heartbeat,
}

impl Message {
    /// The type byte.
    pub fn kind(&self) -> u8 {
        match self {
            Message::DeviceHello(_) => kind::DEVICE_HELLO,
            Message::Position(_) => kind::POSITION,
            Message::HandForce(_) => kind::HAND_FORCE,
            Message::Status(_) => kind::STATUS,
            Message::HostHello(_) => kind::HOST_HELLO,
            Message::PwmDuty(_) => kind::PWM_DUTY,
            Message::Heartbeat => kind::HEARTBEAT,
        }
    }

    /// The device sends it (the host sends the others).
    pub fn from_device(&self) -> bool {
        self.kind() & 0x80 == 0
    }
}

/// One frame: the sender's sequence number and a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// The sender's counter, +1 (wrapping) for every frame it sends: gaps
    /// count lost frames.
    pub seq: u8,
    /// The message.
    pub message: Message,
}

/// A frame that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// More bytes than a frame can have before a `0x00` delimiter.
    #[error("{len} bytes without a 0x00 delimiter, more than a frame's {MAX_ENCODED_LEN}")]
    Oversize {
        /// How many (at least).
        len: usize,
    },
    /// The COBS encoding is broken (a code byte points past the frame, or a
    /// `0x00` inside it).
    #[error("broken COBS encoding")]
    Cobs,
    /// Fewer bytes than type, sequence and CRC.
    #[error("frame of {0} bytes is shorter than type, sequence and CRC (4)")]
    TooShort(usize),
    /// The CRC does not match the bytes.
    #[error("CRC mismatch: the frame says {got:#06x}, its bytes give {computed:#06x}")]
    BadCrc {
        /// The CRC in the frame.
        got: u16,
        /// The CRC of its bytes.
        computed: u16,
    },
    /// A type byte this version does not know.
    #[error("unknown message type {0:#04x}")]
    UnknownType(u8),
    /// A payload of the wrong length for its type.
    #[error("{kind} payload is {got} bytes, expected {expected}")]
    BadLength {
        /// The message.
        kind: &'static str,
        /// Its length.
        got: usize,
        /// The protocol's.
        expected: usize,
    },
    /// A field outside its range.
    #[error("{field} = {value} is out of range")]
    BadValue {
        /// Which field.
        field: &'static str,
        /// Its value.
        value: i64,
    },
}

/// The frame as bytes on the wire: COBS-encoded, then the `0x00` delimiter.
pub fn encode(frame: &Frame) -> Vec<u8> {
    let mut raw = Vec::with_capacity(MAX_FRAME_LEN);
    raw.push(frame.message.kind());
    raw.push(frame.seq);
    match &frame.message {
        Message::DeviceHello(h) => {
            raw.extend([h.protocol, h.firmware.major, h.firmware.minor, h.firmware.patch]);
        }
        Message::Position(p) => {
            raw.extend(p.raw[0].to_le_bytes());
            raw.extend(p.raw[1].to_le_bytes());
            raw.push(p.buttons.0);
        }
        Message::HandForce(h) => {
            raw.extend(h.raw[0].to_le_bytes());
            raw.extend(h.raw[1].to_le_bytes());
        }
        Message::Status(s) => {
            raw.extend([
                s.firmware.major,
                s.firmware.minor,
                s.firmware.patch,
                s.state as u8,
                s.faults.0,
            ]);
            raw.extend(s.bad_frames.to_le_bytes());
            raw.extend(s.watchdog_trips.to_le_bytes());
            raw.push(s.last_host_seq);
        }
        Message::HostHello(h) => {
            raw.push(h.protocol);
            raw.extend(h.watchdog_ms.to_le_bytes());
        }
        Message::PwmDuty(d) => {
            raw.extend(d.duty[0].to_le_bytes());
            raw.extend(d.duty[1].to_le_bytes());
        }
        Message::Heartbeat => {}
    }
    let crc = CRC16.checksum(&raw);
    raw.extend(crc.to_le_bytes());
    let mut wire = cobs::encode_vec(&raw);
    wire.push(0x00);
    wire
}

/// One frame from the bytes between two `0x00` delimiters (the delimiter
/// itself not included). Anything but exactly one valid frame is an error.
pub fn decode(encoded: &[u8]) -> Result<Frame, ProtocolError> {
    if encoded.len() > MAX_ENCODED_LEN {
        return Err(ProtocolError::Oversize { len: encoded.len() });
    }
    if encoded.contains(&0x00) {
        // `cobs::decode` would stop at the zero and ignore the rest.
        return Err(ProtocolError::Cobs);
    }
    let mut raw = [0u8; MAX_ENCODED_LEN];
    let n = cobs::decode(encoded, &mut raw).map_err(|_| ProtocolError::Cobs)?;
    let raw = raw.get(..n).ok_or(ProtocolError::Cobs)?;
    let [body @ .., crc_lo, crc_hi] = raw else {
        return Err(ProtocolError::TooShort(n));
    };
    let [kind_byte, seq, payload @ ..] = body else {
        return Err(ProtocolError::TooShort(n));
    };
    let got = u16::from_le_bytes([*crc_lo, *crc_hi]);
    let computed = CRC16.checksum(body);
    if got != computed {
        return Err(ProtocolError::BadCrc { got, computed });
    }
    let message = decode_payload(*kind_byte, payload)?;
    Ok(Frame { seq: *seq, message })
}

fn decode_payload(kind_byte: u8, p: &[u8]) -> Result<Message, ProtocolError> {
    let expect = |name: &'static str, len: usize| {
        if p.len() == len {
            Ok(())
        } else {
            Err(ProtocolError::BadLength {
                kind: name,
                got: p.len(),
                expected: len,
            })
        }
    };
    // Lengths are checked before any field is read, so the indexing below
    // stays inside `p`.
    let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
    let i16_at = |i: usize| i16::from_le_bytes([p[i], p[i + 1]]);
    let adc = |field: &'static str, v: u16| {
        if v <= ADC_MAX {
            Ok(v)
        } else {
            Err(ProtocolError::BadValue {
                field,
                value: i64::from(v),
            })
        }
    };
    let firmware = |i: usize| FirmwareVersion {
        major: p[i],
        minor: p[i + 1],
        patch: p[i + 2],
    };
    Ok(match kind_byte {
        kind::DEVICE_HELLO => {
            expect("DeviceHello", 4)?;
            Message::DeviceHello(DeviceHello {
                protocol: p[0],
                firmware: firmware(1),
            })
        }
        kind::POSITION => {
            expect("Position", 5)?;
            Message::Position(Position {
                raw: [adc("Position axis 0", u16_at(0))?, adc("Position axis 1", u16_at(2))?],
                buttons: Buttons(p[4]),
            })
        }
        kind::HAND_FORCE => {
            expect("HandForce", 4)?;
            Message::HandForce(HandForce {
                raw: [adc("HandForce axis 0", u16_at(0))?, adc("HandForce axis 1", u16_at(2))?],
            })
        }
        kind::STATUS => {
            expect("Status", 10)?;
            let state = DeviceState::from_u8(p[3]).ok_or(ProtocolError::BadValue {
                field: "Status state",
                value: i64::from(p[3]),
            })?;
            Message::Status(Status {
                firmware: firmware(0),
                state,
                faults: Faults(p[4]),
                bad_frames: u16_at(5),
                watchdog_trips: u16_at(7),
                last_host_seq: p[9],
            })
        }
        kind::HOST_HELLO => {
            expect("HostHello", 3)?;
            Message::HostHello(HostHello {
                protocol: p[0],
                watchdog_ms: u16_at(1),
            })
        }
        kind::PWM_DUTY => {
            expect("PwmDuty", 4)?;
            let duty = |field: &'static str, v: i16| {
                if (-DUTY_FULL..=DUTY_FULL).contains(&v) {
                    Ok(v)
                } else {
                    Err(ProtocolError::BadValue {
                        field,
                        value: i64::from(v),
                    })
                }
            };
            Message::PwmDuty(PwmDuty {
                duty: [duty("PwmDuty axis 0", i16_at(0))?, duty("PwmDuty axis 1", i16_at(2))?],
            })
        }
        kind::HEARTBEAT => {
            expect("Heartbeat", 0)?;
            Message::Heartbeat
        }
        other => return Err(ProtocolError::UnknownType(other)),
    })
}

/// Frames out of a byte stream cut anywhere: bytes go in as they come off
/// the port, a frame or an error comes out at every `0x00`. Garbage between
/// frames costs at most the frame it runs into; memory is one frame's
/// buffer whatever arrives.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_ENCODED_LEN],
    len: usize,
    /// An oversize run was reported: drop bytes until the next delimiter.
    discarding: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        FrameDecoder::new()
    }
}

impl FrameDecoder {
    /// Empty, at a frame boundary.
    pub fn new() -> FrameDecoder {
        FrameDecoder {
            buf: [0; MAX_ENCODED_LEN],
            len: 0,
            discarding: false,
        }
    }

    /// One byte; a result when it completes a frame or overflows one. Empty
    /// frames (two delimiters in a row) are no frames and yield nothing.
    pub fn push_byte(&mut self, byte: u8) -> Option<Result<Frame, ProtocolError>> {
        if byte == 0x00 {
            let len = std::mem::take(&mut self.len);
            if std::mem::take(&mut self.discarding) || len == 0 {
                return None;
            }
            return Some(decode(&self.buf[..len]));
        }
        if self.discarding {
            return None;
        }
        if self.len == MAX_ENCODED_LEN {
            // Reported once, now, so that a stream with no delimiter at all is
            // still counted; the rest up to the next delimiter is dropped.
            self.len = 0;
            self.discarding = true;
            return Some(Err(ProtocolError::Oversize {
                len: MAX_ENCODED_LEN + 1,
            }));
        }
        self.buf[self.len] = byte;
        self.len += 1;
        None
    }

    /// Every frame and error that `bytes` complete, in order.
    pub fn push<'a>(&'a mut self, bytes: &'a [u8]) -> impl Iterator<Item = Result<Frame, ProtocolError>> + 'a {
        bytes.iter().filter_map(move |&b| self.push_byte(b))
    }

    /// Bytes held for an unfinished frame (at most [`MAX_ENCODED_LEN`]).
    pub fn buffered(&self) -> usize {
        self.len
    }

    /// Forgets an unfinished frame: after the port reopens, its first bytes
    /// belong to no earlier frame.
    pub fn reset(&mut self) {
        self.len = 0;
        self.discarding = false;
    }
}

/// How τ_b becomes motor duty.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PwmLimits {
    /// Duty at full-scale torque (0…1). Half by default: the seed's motors
    /// only need to be felt, the hand must always win, and a first power-up
    /// should not slam the stick; raise it on the bench.
    pub max_duty: f64,
    /// Duty that just overcomes the motor's and gearing's friction (0…max):
    /// any torque beyond the dead band gets at least this, so small forces
    /// are felt at all. 0 by default: measure it per stick.
    pub min_duty: f64,
    /// τ_b per axis (stick units) that gets `max_duty`; larger is clipped.
    /// 1 matches the default x_max, to which τ_b is already saturated.
    pub full_scale: f64,
    /// Fraction of `full_scale` below which the motor is off, so that
    /// `min_duty` does not buzz around zero force.
    pub deadband: f64,
    /// The axis-0 motor is wired against the protocol's convention
    /// (positive duty towards rising counts).
    pub reverse_x: bool,
    /// The same for axis 1.
    pub reverse_y: bool,
}

impl Default for PwmLimits {
    fn default() -> Self {
        PwmLimits {
            max_duty: 0.5,
            min_duty: 0.0,
            full_scale: 1.0,
            deadband: 0.01,
            reverse_x: false,
            reverse_y: false,
        }
    }
}

impl PwmLimits {
    /// What is wrong with these numbers, naming the field.
    pub fn check(&self) -> Result<(), String> {
        let in01 = |v: f64| (0.0..=1.0).contains(&v);
        if !in01(self.max_duty) {
            return Err(format!("pwm.max_duty = {} is outside 0…1", self.max_duty));
        }
        if !(0.0..=self.max_duty).contains(&self.min_duty) {
            return Err(format!(
                "pwm.min_duty = {} is outside 0…max_duty ({})",
                self.min_duty, self.max_duty
            ));
        }
        if !(self.full_scale.is_finite() && self.full_scale > 0.0) {
            return Err(format!(
                "pwm.full_scale = {} must be a positive torque",
                self.full_scale
            ));
        }
        if !(0.0..1.0).contains(&self.deadband) {
            return Err(format!("pwm.deadband = {} is outside 0…1 (exclusive)", self.deadband));
        }
        Ok(())
    }
}

/// The duty per motor for τ_b. `inverted` are the axes' calibration
/// inversions: on an inverted axis +X_m is towards falling counts, so a
/// positive torque is a negative duty. Torque that has faded to nothing
/// (stale feedback), or is not a number, is no duty.
pub fn pwm_duty(torque: &Torque, limits: &PwmLimits, inverted: [bool; 2]) -> PwmDuty {
    // Written as positive comparisons so that a NaN anywhere is unusable.
    let usable = torque.fade > 0.0 && torque.tau.iter().all(|t| t.is_finite()) && limits.full_scale > 0.0;
    if !usable {
        return PwmDuty::ZERO;
    }
    let reverse = [limits.reverse_x, limits.reverse_y];
    let mut duty = [0i16; 2];
    for (i, d) in duty.iter_mut().enumerate() {
        let u = (torque.tau[i] / limits.full_scale).clamp(-1.0, 1.0);
        if u.abs() <= limits.deadband {
            continue;
        }
        let magnitude = (limits.min_duty + (limits.max_duty - limits.min_duty) * u.abs()).clamp(0.0, 1.0);
        let flip = inverted[i] != reverse[i];
        let signed = if (u < 0.0) != flip { -magnitude } else { magnitude };
        // |signed| ≤ 1, so the product is within ±1000 and fits an i16.
        *d = (signed * f64::from(DUTY_FULL)).round() as i16;
    }
    PwmDuty { duty }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn fw() -> FirmwareVersion {
        FirmwareVersion {
            major: 1,
            minor: 2,
            patch: 3,
        }
    }

    /// One example of every message, with the bytes it must be on the wire.
    /// These are the worked examples in `deploy/haptic-joystick-protocol.md`:
    /// change one only on purpose, and the document with it.
    fn goldens() -> Vec<(Frame, Vec<u8>)> {
        let f = |seq, message| Frame { seq, message };
        vec![
            (
                f(
                    0,
                    Message::DeviceHello(DeviceHello {
                        protocol: 1,
                        firmware: fw(),
                    }),
                ),
                vec![0x02, 0x01, 0x07, 0x01, 0x01, 0x02, 0x03, 0x35, 0x5C, 0x00],
            ),
            (
                f(
                    7,
                    Message::Position(Position {
                        raw: [512, 1023],
                        buttons: Buttons(Buttons::DEADMAN),
                    }),
                ),
                vec![0x03, 0x02, 0x07, 0x07, 0x02, 0xFF, 0x03, 0x01, 0x15, 0x3E, 0x00],
            ),
            (
                f(8, Message::HandForce(HandForce { raw: [100, 0] })),
                vec![0x04, 0x03, 0x08, 0x64, 0x01, 0x01, 0x03, 0xFE, 0x51, 0x00],
            ),
            (
                f(
                    9,
                    Message::Status(Status {
                        firmware: fw(),
                        state: DeviceState::Idle,
                        faults: Faults(Faults::WATCHDOG),
                        bad_frames: 2,
                        watchdog_trips: 1,
                        last_host_seq: 0x2A,
                    }),
                ),
                vec![
                    0x09, 0x04, 0x09, 0x01, 0x02, 0x03, 0x01, 0x01, 0x02, 0x02, 0x01, 0x04, 0x2A, 0xE7, 0x99, 0x00,
                ],
            ),
            (
                f(
                    0,
                    Message::HostHello(HostHello {
                        protocol: 1,
                        watchdog_ms: 250,
                    }),
                ),
                vec![0x02, 0x81, 0x03, 0x01, 0xFA, 0x03, 0xB7, 0x52, 0x00],
            ),
            (
                f(5, Message::PwmDuty(PwmDuty { duty: [-250, 125] })),
                vec![0x06, 0x82, 0x05, 0x06, 0xFF, 0x7D, 0x03, 0xD8, 0xE4, 0x00],
            ),
            (f(6, Message::Heartbeat), vec![0x05, 0x83, 0x06, 0x02, 0x33, 0x00]),
        ]
    }

    /// The firmware author's document shows every golden frame, before
    /// and after COBS: it cannot drift from the code.
    #[test]
    fn the_protocol_document_shows_every_golden_frame() {
        let doc = include_str!("../../../../deploy/haptic-joystick-protocol.md");
        let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02X}")).collect::<Vec<_>>().join(" ");
        for (frame, wire) in goldens() {
            let on_wire = format!("`{}`", hex(&wire));
            assert!(doc.contains(&on_wire), "{frame:?}: the document lacks {on_wire}");
            let raw = cobs::decode_vec(&wire[..wire.len() - 1]).unwrap();
            let before = format!("`{}`", hex(&raw));
            assert!(doc.contains(&before), "{frame:?}: the document lacks {before}");
        }
        assert!(doc.contains("0x29B1") && doc.contains("CRC-16/IBM-3740"));
    }

    #[test]
    fn crc_is_ibm_3740_with_its_check_value() {
        assert_eq!(CRC16.checksum(b"123456789"), 0x29B1);
    }

    #[test]
    fn golden_bytes_for_every_message() {
        for (frame, wire) in goldens() {
            let got = encode(&frame);
            assert_eq!(got, wire, "{frame:?}: got {got:02X?}");
            let body = &wire[..wire.len() - 1];
            assert_eq!(decode(body), Ok(frame));
        }
        let kinds: std::collections::BTreeSet<u8> = goldens().iter().map(|(f, _)| f.message.kind()).collect();
        assert_eq!(kinds.len(), 7, "one golden per message type");
    }

    #[test]
    fn decode_rejects_what_is_not_exactly_one_valid_frame() {
        let wire = encode(&Frame {
            seq: 1,
            message: Message::Heartbeat,
        });
        let body = &wire[..wire.len() - 1];
        // A flipped payload bit is a CRC error, whichever byte it is in.
        for i in 0..body.len() {
            let mut bad = body.to_vec();
            bad[i] ^= 0x10;
            let e = decode(&bad).unwrap_err();
            assert!(
                matches!(
                    e,
                    ProtocolError::BadCrc { .. } | ProtocolError::Cobs | ProtocolError::TooShort(_)
                ),
                "byte {i}: {e:?}"
            );
        }
        assert_eq!(decode(&[0x01]), Err(ProtocolError::TooShort(0)));
        assert_eq!(decode(&[0x03, 0x83, 0x06]), Err(ProtocolError::TooShort(2)));
        let mut with_zero = body.to_vec();
        with_zero.insert(1, 0x00);
        assert_eq!(decode(&with_zero), Err(ProtocolError::Cobs));
        assert_eq!(
            decode(&[0x05, 0x01]),
            Err(ProtocolError::Cobs),
            "code byte past the end"
        );
        assert!(matches!(decode(&[0x11; 40]), Err(ProtocolError::Oversize { len: 40 })));
    }

    /// Builds a frame body with a valid CRC around any bytes, as a
    /// misbehaving but correctly framing peer would.
    fn framed(raw_without_crc: &[u8]) -> Vec<u8> {
        let mut raw = raw_without_crc.to_vec();
        raw.extend(CRC16.checksum(raw_without_crc).to_le_bytes());
        cobs::encode_vec(&raw)
    }

    #[test]
    fn decode_checks_type_length_and_ranges_after_the_crc() {
        assert_eq!(decode(&framed(&[0x42, 0])), Err(ProtocolError::UnknownType(0x42)));
        assert_eq!(
            decode(&framed(&[kind::HEARTBEAT, 0, 0xAA])),
            Err(ProtocolError::BadLength {
                kind: "Heartbeat",
                got: 1,
                expected: 0
            })
        );
        assert!(matches!(
            decode(&framed(&[kind::POSITION, 0, 0x00, 0x04, 0, 0, 0])),
            Err(ProtocolError::BadValue { value: 1024, .. })
        ));
        let over = 1001i16.to_le_bytes();
        assert!(matches!(
            decode(&framed(&[kind::PWM_DUTY, 0, 0, 0, over[0], over[1]])),
            Err(ProtocolError::BadValue { value: 1001, .. })
        ));
        assert!(matches!(
            decode(&framed(&[kind::STATUS, 0, 1, 2, 3, 9, 0, 0, 0, 0, 0, 0])),
            Err(ProtocolError::BadValue {
                field: "Status state",
                ..
            })
        ));
    }

    fn all_frames() -> Vec<u8> {
        goldens().into_iter().flat_map(|(_, w)| w).collect()
    }

    #[test]
    fn a_stream_split_at_every_byte_boundary_decodes_the_same() {
        let stream = all_frames();
        let want: Vec<Frame> = goldens().into_iter().map(|(f, _)| f).collect();
        for cut in 0..=stream.len() {
            let mut d = FrameDecoder::new();
            let (a, b) = stream.split_at(cut);
            let mut got: Vec<_> = d.push(a).collect();
            got.extend(d.push(b));
            let got: Vec<Frame> = got.into_iter().map(|r| r.unwrap()).collect();
            assert_eq!(got, want, "cut at {cut}");
        }
        // And one byte at a time.
        let mut d = FrameDecoder::new();
        let got: Vec<Frame> = stream
            .iter()
            .filter_map(|&b| d.push_byte(b))
            .map(|r| r.unwrap())
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn a_corrupt_frame_is_an_error_and_the_next_one_decodes() {
        let mut stream = all_frames();
        // Corrupt a byte inside the second frame (the Position).
        let first_len = goldens()[0].1.len();
        stream[first_len + 4] ^= 0x01;
        let mut d = FrameDecoder::new();
        let got: Vec<_> = d.push(&stream).collect();
        assert_eq!(got.len(), 7);
        assert!(matches!(got[1], Err(ProtocolError::BadCrc { .. })), "{:?}", got[1]);
        assert_eq!(got[2], Ok(goldens()[2].0));
        assert!(got.iter().enumerate().all(|(i, r)| i == 1 || r.is_ok()));
    }

    #[test]
    fn garbage_between_frames_costs_at_most_the_frame_it_runs_into() {
        let (f1, w1) = goldens()[1].clone();
        let (f2, w2) = goldens()[2].clone();
        let mut stream = w1.clone();
        stream.extend([0x13, 0x37, 0x00, 0x00, 0xFF]);
        stream.extend(&w2);
        stream.extend(&w1);
        let mut d = FrameDecoder::new();
        let got: Vec<_> = d.push(&stream).collect();
        assert_eq!(got[0], Ok(f1));
        // `13 37` before a delimiter is a bad frame; `FF` glued to the
        // front of w2 spoils it; the frame after decodes again.
        assert!(got[1].is_err() && got[2].is_err(), "{got:?}");
        assert_eq!(got.last(), Some(&Ok(f1)));
        assert!(!got.contains(&Ok(f2)));
    }

    #[test]
    fn endless_garbage_without_a_delimiter_is_reported_and_holds_bounded_memory() {
        let mut d = FrameDecoder::new();
        let garbage = vec![0x55u8; 1 << 20];
        let errors: Vec<_> = d.push(&garbage).collect();
        assert_eq!(errors.len(), 1, "reported once, when the frame's buffer is full");
        assert!(matches!(errors[0], Err(ProtocolError::Oversize { .. })));
        assert!(d.buffered() <= MAX_ENCODED_LEN);
        // The delimiter ends the garbage; the next frame decodes.
        let (f, w) = goldens()[5].clone();
        let mut tail = vec![0x00];
        tail.extend(&w);
        let got: Vec<_> = d.push(&tail).collect();
        assert_eq!(got, vec![Ok(f)]);
    }

    fn torque(x: f64, y: f64) -> Torque {
        Torque {
            tau: [x, y],
            saturated: false,
            fade: 1.0,
        }
    }

    #[test]
    fn pwm_hand_numbers() {
        let l = PwmLimits::default();
        // Default calibration inverts both axes: +x forward is falling counts.
        let d = pwm_duty(&torque(0.5, -0.25), &l, [true, true]);
        assert_eq!(d.duty, [-250, 125]);
        let d = pwm_duty(&torque(0.5, -0.25), &l, [false, false]);
        assert_eq!(d.duty, [250, -125]);
        let rev = PwmLimits { reverse_x: true, ..l };
        assert_eq!(pwm_duty(&torque(0.5, 0.0), &rev, [true, true]).duty, [250, 0]);
        // Beyond full scale is clipped at max_duty.
        assert_eq!(pwm_duty(&torque(3.0, -3.0), &l, [false, false]).duty, [500, -500]);
        // The friction offset lifts small torques; the dead band keeps zero at zero.
        let f = PwmLimits { min_duty: 0.1, ..l };
        assert_eq!(pwm_duty(&torque(0.02, 0.005), &f, [false, false]).duty, [108, 0]);
        assert_eq!(pwm_duty(&torque(0.0, 0.0), &f, [false, false]).duty, [0, 0]);
    }

    #[test]
    fn stale_or_nonsense_torque_is_no_duty() {
        let l = PwmLimits::default();
        let stale = Torque {
            fade: 0.0,
            ..torque(0.8, 0.8)
        };
        assert_eq!(pwm_duty(&stale, &l, [false, false]), PwmDuty::ZERO);
        let nan = Torque {
            fade: f64::NAN,
            ..torque(0.8, 0.8)
        };
        assert_eq!(pwm_duty(&nan, &l, [false, false]), PwmDuty::ZERO);
        assert_eq!(pwm_duty(&torque(f64::NAN, 0.8), &l, [false, false]), PwmDuty::ZERO);
        assert_eq!(pwm_duty(&torque(f64::INFINITY, 0.0), &l, [false, false]), PwmDuty::ZERO);
    }

    #[test]
    fn pwm_limits_are_checked() {
        assert!(PwmLimits::default().check().is_ok());
        let e = PwmLimits {
            max_duty: 1.5,
            ..PwmLimits::default()
        };
        assert!(e.check().unwrap_err().contains("pwm.max_duty"));
        let e = PwmLimits {
            min_duty: 0.6,
            ..PwmLimits::default()
        };
        assert!(e.check().unwrap_err().contains("pwm.min_duty"));
        let e = PwmLimits {
            full_scale: 0.0,
            ..PwmLimits::default()
        };
        assert!(e.check().unwrap_err().contains("pwm.full_scale"));
    }

    fn any_message() -> impl Strategy<Value = Message> {
        let fwv = (any::<u8>(), any::<u8>(), any::<u8>()).prop_map(|(major, minor, patch)| FirmwareVersion {
            major,
            minor,
            patch,
        });
        let adc = 0..=ADC_MAX;
        let duty = -DUTY_FULL..=DUTY_FULL;
        prop_oneof![
            (any::<u8>(), fwv.clone())
                .prop_map(|(protocol, firmware)| Message::DeviceHello(DeviceHello { protocol, firmware })),
            (adc.clone(), adc.clone(), any::<u8>()).prop_map(|(a, b, buttons)| Message::Position(Position {
                raw: [a, b],
                buttons: Buttons(buttons)
            })),
            (adc.clone(), adc).prop_map(|(a, b)| Message::HandForce(HandForce { raw: [a, b] })),
            (fwv, 0u8..4, any::<u8>(), any::<u16>(), any::<u16>(), any::<u8>()).prop_map(
                |(firmware, state, faults, bad_frames, watchdog_trips, last_host_seq)| Message::Status(Status {
                    firmware,
                    // 0…3 are all states.
                    state: DeviceState::from_u8(state).unwrap_or(DeviceState::Fault),
                    faults: Faults(faults),
                    bad_frames,
                    watchdog_trips,
                    last_host_seq,
                })
            ),
            (any::<u8>(), any::<u16>())
                .prop_map(|(protocol, watchdog_ms)| Message::HostHello(HostHello { protocol, watchdog_ms })),
            (duty.clone(), duty).prop_map(|(a, b)| Message::PwmDuty(PwmDuty { duty: [a, b] })),
            Just(Message::Heartbeat),
        ]
    }

    proptest! {
        #[test]
        fn every_frame_round_trips(seq in any::<u8>(), message in any_message()) {
            let frame = Frame { seq, message };
            let wire = encode(&frame);
            prop_assert!(wire.len() <= MAX_ENCODED_LEN + 1);
            prop_assert_eq!(wire.iter().position(|&b| b == 0), Some(wire.len() - 1));
            prop_assert_eq!(decode(&wire[..wire.len() - 1]), Ok(frame));
        }

        #[test]
        fn streams_round_trip_however_they_are_chunked(
            frames in proptest::collection::vec((any::<u8>(), any_message()), 1..12),
            cuts in proptest::collection::vec(1usize..20, 1..40),
        ) {
            let frames: Vec<Frame> = frames.into_iter().map(|(seq, message)| Frame { seq, message }).collect();
            let stream: Vec<u8> = frames.iter().flat_map(encode).collect();
            let mut d = FrameDecoder::new();
            let mut got = Vec::new();
            let mut rest = &stream[..];
            for cut in cuts.iter().cycle() {
                if rest.is_empty() {
                    break;
                }
                let (a, b) = rest.split_at((*cut).min(rest.len()));
                got.extend(d.push(a));
                rest = b;
            }
            let got: Vec<Frame> = got.into_iter().collect::<Result<_, _>>().map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(got, frames);
        }

        #[test]
        fn random_bytes_never_panic_and_never_outgrow_a_frame(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let mut d = FrameDecoder::new();
            // Whatever decodes re-encodes to a frame that decodes the same.
            for f in d.push(&bytes).collect::<Vec<_>>().into_iter().flatten() {
                let w = encode(&f);
                prop_assert_eq!(decode(&w[..w.len() - 1]), Ok(f));
            }
            prop_assert!(d.buffered() <= MAX_ENCODED_LEN);
        }
    }
}
