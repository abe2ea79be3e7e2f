//! The host's half of the joystick protocol as a state machine, pure in the
//! quinn-proto way: the port's bytes and `now` come in as arguments
//! ([`Host::receive`], [`Host::connected`], [`Host::disconnected`]), frames
//! to write come out of [`Host::poll_transmit`], and the stick and status
//! are read with the time they are read at. The I/O thread in the parent
//! module only moves bytes and reads the clock.
//!
//! What it decides: the Hello handshake (and a new one when the device
//! restarts), when the device counts as silent, the deadman gate (after any
//! interruption the stick counts only from a released → pressed edge), the
//! PWM duty to send (zero on release, on stale feedback, and when the GPP
//! has stopped rendering), and when to send PwmDuty and Heartbeat.

use std::time::{Duration, Instant};

use nalgebra::Vector2;

use super::SerialJoystickConfig;
use super::protocol::{
    DeviceHello, DeviceState, Frame, FrameDecoder, HandForce, HostHello, Message, PROTOCOL_VERSION, Position,
    ProtocolError, PwmDuty, Status, pwm_duty,
};
use crate::input::Stick;
use crate::link::Torque;

/// Where the link to the device is.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkState {
    /// The port is not open: not yet, or it failed and is retried.
    Closed {
        /// Why, if it was open or failed to open.
        reason: Option<String>,
    },
    /// The port is open and no matching Hello has come back yet.
    AwaitingHello,
    /// The device speaks another protocol version: no motor is driven and
    /// the stick does not count.
    VersionMismatch {
        /// The version it announced.
        device: u8,
    },
    /// No Position within the silence timeout.
    Silent {
        /// Seconds since the newest Position, if there was one.
        for_s: Option<f64>,
    },
    /// The device is live, but after an interruption the deadman must be
    /// released and pressed again before the stick counts.
    WaitingForDeadman,
    /// The stick counts.
    Live,
}

impl std::fmt::Display for LinkState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkState::Closed { reason: None } => write!(f, "not open"),
            LinkState::Closed { reason: Some(r) } => write!(f, "disconnected ({r}), reopening"),
            LinkState::AwaitingHello => write!(
                f,
                "waiting for the device's Hello (is it the haptic joystick firmware?)"
            ),
            LinkState::VersionMismatch { device } => write!(
                f,
                "device speaks protocol {device}, this host {PROTOCOL_VERSION}: update the firmware or the host; motors off"
            ),
            LinkState::Silent { for_s: None } => write!(f, "silent: no position yet, deadman released"),
            LinkState::Silent { for_s: Some(s) } => write!(f, "silent for {s:.2} s, deadman released"),
            LinkState::WaitingForDeadman => write!(f, "live, release and press the deadman to drive"),
            LinkState::Live => write!(f, "live"),
        }
    }
}

/// What the host has counted since it was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Valid frames from the device.
    pub frames_received: u64,
    /// Device frames dropped as corrupt (COBS, oversize, CRC, type, length, value).
    pub corrupt_frames: u64,
    /// Device frames missing from the sequence numbers (corrupt ones included).
    pub lost_frames: u64,
    /// Host → device messages that came from the device (an echoing line).
    pub unexpected_frames: u64,
    /// Frames handed out to be written.
    pub frames_sent: u64,
    /// Frames the port did not take in time.
    pub frames_unsent: u64,
    /// Times the port was opened.
    pub opens: u64,
    /// Times it was lost.
    pub disconnects: u64,
}

/// A snapshot for status lines and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct JoystickStatus {
    /// Where the link is.
    pub state: LinkState,
    /// The device's newest Hello.
    pub device: Option<DeviceHello>,
    /// Its newest Status.
    pub device_status: Option<Status>,
    /// Its newest Position.
    pub position: Option<Position>,
    /// Its newest HandForce.
    pub hand_force: Option<HandForce>,
    /// The newest duty sent.
    pub duty: Option<PwmDuty>,
    /// Counters.
    pub counters: Counters,
    /// The newest decoding error.
    pub last_error: Option<ProtocolError>,
}

#[derive(Debug, Clone, PartialEq)]
enum Port {
    Closed { reason: Option<String> },
    Open,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Handshake {
    Pending,
    Done,
    Mismatch { device: u8 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum HelloState {
    /// Ours goes out at this time.
    Due(Instant),
    /// Ours went out then; the reply completes the handshake.
    Sent(Instant),
    /// None needed.
    Idle,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Gate {
    /// The stick does not count; it will once the deadman is seen released
    /// and then pressed.
    Disarmed {
        seen_released: bool,
    },
    Armed,
}

/// The host side of one serial joystick.
#[derive(Debug, Clone)]
pub struct Host {
    config: SerialJoystickConfig,
    decoder: FrameDecoder,
    seq: u8,
    port: Port,
    handshake: Handshake,
    hello: HelloState,
    device: Option<DeviceHello>,
    device_status: Option<Status>,
    position: Option<(Position, Instant)>,
    hand_force: Option<HandForce>,
    gate: Gate,
    requested: PwmDuty,
    rendered_at: Option<Instant>,
    released: bool,
    urgent: bool,
    sent_duty: Option<PwmDuty>,
    next_pwm: Instant,
    next_heartbeat: Instant,
    last_device_seq: Option<u8>,
    last_error: Option<ProtocolError>,
    counters: Counters,
}

impl Host {
    /// A host with a closed port. `config` must have passed
    /// [`SerialJoystickConfig::validate`].
    pub fn new(config: &SerialJoystickConfig, now: Instant) -> Host {
        Host {
            config: config.clone(),
            decoder: FrameDecoder::new(),
            seq: 0,
            port: Port::Closed { reason: None },
            handshake: Handshake::Pending,
            hello: HelloState::Idle,
            device: None,
            device_status: None,
            position: None,
            hand_force: None,
            gate: Gate::Disarmed { seen_released: false },
            requested: PwmDuty::ZERO,
            rendered_at: None,
            released: false,
            urgent: false,
            sent_duty: None,
            next_pwm: now,
            next_heartbeat: now,
            last_device_seq: None,
            last_error: None,
            counters: Counters::default(),
        }
    }

    /// The port has been opened (first time or again): start the handshake.
    pub fn connected(&mut self, now: Instant) {
        self.port = Port::Open;
        self.decoder.reset();
        self.handshake = Handshake::Pending;
        self.hello = HelloState::Due(now);
        self.position = None;
        self.last_device_seq = None;
        self.sent_duty = None;
        self.disarm();
        self.next_pwm = now;
        self.next_heartbeat = now;
        self.counters.opens += 1;
    }

    /// The port is gone (read or write error, end of file).
    pub fn disconnected(&mut self, reason: String) {
        if self.port == Port::Open {
            self.counters.disconnects += 1;
        }
        self.port = Port::Closed { reason: Some(reason) };
        self.handshake = Handshake::Pending;
        self.hello = HelloState::Idle;
        self.position = None;
        self.disarm();
    }

    /// Opening (or reopening) the port failed.
    pub fn open_failed(&mut self, reason: String) {
        self.port = Port::Closed { reason: Some(reason) };
    }

    /// Bytes read from the port at `now`.
    pub fn receive(&mut self, now: Instant, bytes: &[u8]) {
        for &b in bytes {
            match self.decoder.push_byte(b) {
                None => {}
                Some(Ok(frame)) => self.on_frame(now, frame),
                Some(Err(e)) => {
                    self.counters.corrupt_frames += 1;
                    self.last_error = Some(e);
                }
            }
        }
    }

    /// Takes this period's τ_b (from the GPP thread's render).
    pub fn set_torque(&mut self, now: Instant, torque: &Torque) {
        let inverted = [self.config.x.invert, self.config.y.invert];
        self.requested = pwm_duty(torque, &self.config.pwm, inverted);
        self.rendered_at = Some(now);
        self.released = false;
        if self.sent_duty != Some(self.requested) {
            self.urgent = true;
        }
    }

    /// No force: a zero PwmDuty goes out with the next poll, and zero is
    /// sent until the next render.
    pub fn release(&mut self) {
        self.requested = PwmDuty::ZERO;
        self.released = true;
        self.urgent = true;
    }

    /// The duty the motors should have at `now`: zero once released, and
    /// when no render came within the hold time (the GPP loop has stopped,
    /// and the device's watchdog would not notice, since this thread keeps
    /// sending).
    pub fn duty(&self, now: Instant) -> PwmDuty {
        let hold = Duration::from_millis(self.config.hold_duty_ms);
        match self.rendered_at {
            Some(at) if !self.released && now.saturating_duration_since(at) <= hold => self.requested,
            _ => PwmDuty::ZERO,
        }
    }

    /// The next frame to write at `now`, if any is due; call until `None`.
    pub fn poll_transmit(&mut self, now: Instant) -> Option<Frame> {
        if self.port != Port::Open {
            return None;
        }
        let retry = Duration::from_millis(self.config.hello_retry_ms);
        let hello_due = match self.hello {
            HelloState::Due(at) => now >= at,
            HelloState::Sent(at) => now >= at + retry,
            HelloState::Idle => false,
        };
        if hello_due {
            self.hello = HelloState::Sent(now);
            return Some(self.frame(Message::HostHello(HostHello {
                protocol: PROTOCOL_VERSION,
                watchdog_ms: self.config.watchdog_ms,
            })));
        }
        if self.handshake == Handshake::Done && (self.urgent || now >= self.next_pwm) {
            let period = Duration::from_millis(self.config.pwm_period_ms);
            // A change goes out at once and restarts the steady refresh.
            self.next_pwm = if self.urgent {
                now + period
            } else {
                advance(self.next_pwm, period, now)
            };
            self.urgent = false;
            let duty = self.duty(now);
            self.sent_duty = Some(duty);
            return Some(self.frame(Message::PwmDuty(duty)));
        }
        if now >= self.next_heartbeat {
            self.next_heartbeat = advance(
                self.next_heartbeat,
                Duration::from_millis(self.config.heartbeat_period_ms),
                now,
            );
            return Some(self.frame(Message::Heartbeat));
        }
        None
    }

    /// When [`poll_transmit`](Self::poll_transmit) next has something, if
    /// the port is open; an urgent duty is due at once.
    pub fn poll_timeout(&self) -> Option<Instant> {
        if self.port != Port::Open {
            return None;
        }
        let retry = Duration::from_millis(self.config.hello_retry_ms);
        let mut t = self.next_heartbeat;
        match self.hello {
            HelloState::Due(at) => t = t.min(at),
            HelloState::Sent(at) => t = t.min(at + retry),
            HelloState::Idle => {}
        }
        if self.handshake == Handshake::Done {
            t = t.min(self.next_pwm);
        }
        Some(t)
    }

    /// The zero duty to write when the handle goes away, whatever the
    /// handshake: a device that ignores it was not driving anyway.
    pub fn farewell(&mut self) -> Frame {
        self.sent_duty = Some(PwmDuty::ZERO);
        self.frame(Message::PwmDuty(PwmDuty::ZERO))
    }

    /// The port did not take a frame in time.
    pub fn write_failed(&mut self) {
        self.counters.frames_unsent += 1;
    }

    /// The stick at `now`: zero with the deadman released unless the device
    /// is live and the deadman gate is armed.
    pub fn stick(&mut self, now: Instant) -> Stick {
        if !self.live(now) {
            self.disarm();
            return Stick::default();
        }
        match (self.gate, self.position) {
            (Gate::Armed, Some((p, _))) => Stick {
                x_m: Vector2::new(
                    self.config.x.normalize(i32::from(p.raw[0])),
                    self.config.y.normalize(i32::from(p.raw[1])),
                ),
                deadman: p.buttons.deadman(),
            },
            _ => Stick::default(),
        }
    }

    /// Where the link is at `now`, with what the device last said.
    pub fn status(&self, now: Instant) -> JoystickStatus {
        let state = match (&self.port, self.handshake) {
            (Port::Closed { reason }, _) => LinkState::Closed { reason: reason.clone() },
            (Port::Open, Handshake::Pending) => LinkState::AwaitingHello,
            (Port::Open, Handshake::Mismatch { device }) => LinkState::VersionMismatch { device },
            (Port::Open, Handshake::Done) if !self.live(now) => LinkState::Silent {
                for_s: self
                    .position
                    .map(|(_, at)| now.saturating_duration_since(at).as_secs_f64()),
            },
            (Port::Open, Handshake::Done) => match self.gate {
                Gate::Armed => LinkState::Live,
                Gate::Disarmed { .. } => LinkState::WaitingForDeadman,
            },
        };
        JoystickStatus {
            state,
            device: self.device,
            device_status: self.device_status,
            position: self.position.map(|(p, _)| p),
            hand_force: self.hand_force,
            duty: self.sent_duty,
            counters: self.counters,
            last_error: self.last_error.clone(),
        }
    }

    fn live(&self, now: Instant) -> bool {
        let silent = Duration::from_millis(self.config.silent_after_ms);
        self.port == Port::Open
            && self.handshake == Handshake::Done
            && self
                .position
                .is_some_and(|(_, at)| now.saturating_duration_since(at) <= silent)
    }

    fn disarm(&mut self) {
        self.gate = Gate::Disarmed { seen_released: false };
    }

    fn frame(&mut self, message: Message) -> Frame {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        self.counters.frames_sent += 1;
        Frame { seq, message }
    }

    fn on_frame(&mut self, now: Instant, frame: Frame) {
        if !frame.message.from_device() {
            self.counters.unexpected_frames += 1;
            return;
        }
        self.counters.frames_received += 1;
        if let Some(prev) = self.last_device_seq {
            self.counters.lost_frames += u64::from(frame.seq.wrapping_sub(prev).wrapping_sub(1));
        }
        self.last_device_seq = Some(frame.seq);
        match frame.message {
            Message::DeviceHello(h) => self.on_hello(now, h),
            Message::Position(p) => self.on_position(now, p),
            Message::HandForce(h) => self.hand_force = Some(h),
            Message::Status(s) => {
                self.device_status = Some(s);
                // A device that restarted without our seeing its Hello (it
                // crossed ours) says so here: greet it again.
                if s.state == DeviceState::WaitingForHello
                    && self.handshake == Handshake::Done
                    && self.hello == HelloState::Idle
                {
                    self.restart_handshake(now);
                }
            }
            // `from_device` above.
            Message::HostHello(_) | Message::PwmDuty(_) | Message::Heartbeat => {}
        }
    }

    fn on_hello(&mut self, now: Instant, hello: DeviceHello) {
        self.device = Some(hello);
        if hello.protocol != PROTOCOL_VERSION {
            self.handshake = Handshake::Mismatch { device: hello.protocol };
            self.hello = HelloState::Idle;
            self.disarm();
            return;
        }
        match self.hello {
            HelloState::Sent(_) => {
                self.handshake = Handshake::Done;
                self.hello = HelloState::Idle;
            }
            // Ours is about to go out; its answer completes the handshake.
            HelloState::Due(_) => {}
            // Unasked: the device has restarted and waits for our Hello.
            HelloState::Idle => self.restart_handshake(now),
        }
    }

    fn restart_handshake(&mut self, now: Instant) {
        self.handshake = Handshake::Pending;
        self.hello = HelloState::Due(now);
        self.disarm();
    }

    fn on_position(&mut self, now: Instant, p: Position) {
        if self.handshake != Handshake::Done {
            return;
        }
        let silent = Duration::from_millis(self.config.silent_after_ms);
        if self
            .position
            .is_some_and(|(_, at)| now.saturating_duration_since(at) > silent)
        {
            self.disarm();
        }
        self.position = Some((p, now));
        // The gate follows every Position, not only the GPP's samples, so a
        // quick release and press between two samples still arms it.
        let pressed = p.buttons.deadman();
        self.gate = match self.gate {
            Gate::Armed => Gate::Armed,
            Gate::Disarmed { .. } if !pressed => Gate::Disarmed { seen_released: true },
            Gate::Disarmed { seen_released: true } => Gate::Armed,
            g @ Gate::Disarmed { seen_released: false } => g,
        };
    }
}

/// The next deadline of a steady rate: one period on, or a period from now
/// if the loop fell behind (no burst of catch-up frames).
fn advance(next: Instant, period: Duration, now: Instant) -> Instant {
    let n = next + period;
    if n <= now { now + period } else { n }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devices::serial::protocol::{Buttons, FirmwareVersion, encode};

    fn ms(t0: Instant, m: u64) -> Instant {
        t0 + Duration::from_millis(m)
    }

    fn device(seq: u8, message: Message) -> Vec<u8> {
        encode(&Frame { seq, message })
    }

    fn hello(protocol: u8) -> Message {
        Message::DeviceHello(DeviceHello {
            protocol,
            firmware: FirmwareVersion {
                major: 1,
                minor: 0,
                patch: 0,
            },
        })
    }

    fn pos(x: u16, y: u16, deadman: bool) -> Message {
        Message::Position(Position {
            raw: [x, y],
            buttons: Buttons(u8::from(deadman)),
        })
    }

    fn drain(h: &mut Host, now: Instant) -> Vec<Message> {
        std::iter::from_fn(|| h.poll_transmit(now)).map(|f| f.message).collect()
    }

    /// A host whose port is open and handshake done at t0.
    fn ready(t0: Instant) -> Host {
        let mut h = Host::new(&SerialJoystickConfig::default(), t0);
        h.connected(t0);
        let sent = drain(&mut h, t0);
        assert!(matches!(
            sent[0],
            Message::HostHello(HostHello {
                protocol: 1,
                watchdog_ms: 250
            })
        ));
        h.receive(t0, &device(0, hello(PROTOCOL_VERSION)));
        h
    }

    #[test]
    fn the_handshake_comes_first_and_is_retried_until_answered() {
        let t0 = Instant::now();
        let mut h = Host::new(&SerialJoystickConfig::default(), t0);
        assert_eq!(h.poll_transmit(t0), None, "nothing while closed");
        h.connected(t0);
        let sent = drain(&mut h, t0);
        assert!(
            matches!(sent[..], [Message::HostHello(_), Message::Heartbeat]),
            "{sent:?}"
        );
        assert_eq!(h.status(t0).state, LinkState::AwaitingHello);
        // No PwmDuty before the handshake, even after a render.
        h.set_torque(
            t0,
            &Torque {
                tau: [0.5, 0.0],
                saturated: false,
                fade: 1.0,
            },
        );
        assert!(
            drain(&mut h, ms(t0, 499))
                .iter()
                .all(|m| !matches!(m, Message::PwmDuty(_)))
        );
        assert!(
            matches!(drain(&mut h, ms(t0, 500))[0], Message::HostHello(_)),
            "retried"
        );
        h.receive(ms(t0, 510), &device(0, hello(PROTOCOL_VERSION)));
        let sent = drain(&mut h, ms(t0, 510));
        assert_eq!(sent, vec![Message::PwmDuty(PwmDuty { duty: [-250, 0] })]);
    }

    #[test]
    fn a_device_of_another_version_drives_nothing() {
        let t0 = Instant::now();
        let mut h = Host::new(&SerialJoystickConfig::default(), t0);
        h.connected(t0);
        drain(&mut h, t0);
        h.receive(t0, &device(0, hello(9)));
        h.set_torque(
            t0,
            &Torque {
                tau: [0.5, 0.0],
                saturated: false,
                fade: 1.0,
            },
        );
        h.receive(ms(t0, 5), &device(1, pos(0, 0, false)));
        h.receive(ms(t0, 10), &device(2, pos(0, 0, true)));
        assert!(drain(&mut h, ms(t0, 1000)).iter().all(|m| *m == Message::Heartbeat));
        assert_eq!(h.stick(ms(t0, 10)), Stick::default());
        let s = h.status(ms(t0, 10)).state;
        assert_eq!(s, LinkState::VersionMismatch { device: 9 });
        assert!(s.to_string().contains("protocol 9"), "{s}");
    }

    #[test]
    fn the_stick_counts_only_after_a_released_to_pressed_edge() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        // Held from the start (a stuck button or a hand already on it): no.
        h.receive(ms(t0, 10), &device(1, pos(0, 1023, true)));
        assert_eq!(h.stick(ms(t0, 10)), Stick::default());
        assert_eq!(h.status(ms(t0, 10)).state, LinkState::WaitingForDeadman);
        h.receive(ms(t0, 20), &device(2, pos(0, 1023, false)));
        assert_eq!(h.stick(ms(t0, 20)), Stick::default());
        h.receive(ms(t0, 30), &device(3, pos(0, 1023, true)));
        // Default calibration inverts both: count 0 is full forward, 1023 full right.
        let s = h.stick(ms(t0, 30));
        assert_eq!((s.x_m, s.deadman), (Vector2::new(1.0, -1.0), true));
        assert_eq!(h.status(ms(t0, 30)).state, LinkState::Live);
        // Once armed, letting go just reads released.
        h.receive(ms(t0, 40), &device(4, pos(511, 511, false)));
        assert_eq!(
            h.stick(ms(t0, 40)),
            Stick {
                x_m: Vector2::zeros(),
                deadman: false
            }
        );
    }

    #[test]
    fn an_edge_between_two_samples_still_arms() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        h.receive(ms(t0, 10), &device(1, pos(511, 511, false)));
        h.receive(ms(t0, 20), &device(2, pos(511, 511, true)));
        assert!(h.stick(ms(t0, 20)).deadman);
    }

    #[test]
    fn silence_releases_the_deadman_and_needs_a_new_edge() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        h.receive(ms(t0, 10), &device(1, pos(511, 511, false)));
        h.receive(ms(t0, 20), &device(2, pos(0, 511, true)));
        assert!(h.stick(ms(t0, 120)).deadman, "100 ms is not yet silent");
        assert_eq!(h.stick(ms(t0, 121)), Stick::default());
        assert!(matches!(h.status(ms(t0, 121)).state, LinkState::Silent { for_s: Some(s) } if s > 0.1));
        // It speaks again with the deadman held: not until a new edge.
        h.receive(ms(t0, 300), &device(3, pos(0, 511, true)));
        assert_eq!(h.stick(ms(t0, 300)), Stick::default());
        h.receive(ms(t0, 310), &device(4, pos(0, 511, false)));
        h.receive(ms(t0, 320), &device(5, pos(0, 511, true)));
        assert!(h.stick(ms(t0, 320)).deadman);
    }

    #[test]
    fn silence_between_samples_is_caught_on_the_next_position() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        h.receive(ms(t0, 10), &device(1, pos(511, 511, false)));
        h.receive(ms(t0, 20), &device(2, pos(511, 511, true)));
        // The GPP samples at 20 ms and at 400 ms; the gap was at 20…300 ms.
        assert!(h.stick(ms(t0, 20)).deadman);
        h.receive(ms(t0, 300), &device(3, pos(511, 511, true)));
        assert_eq!(h.stick(ms(t0, 400)), Stick::default());
    }

    #[test]
    fn a_reconnect_needs_a_new_edge_and_a_new_handshake() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        h.receive(ms(t0, 10), &device(1, pos(511, 511, false)));
        h.receive(ms(t0, 20), &device(2, pos(511, 511, true)));
        assert!(h.stick(ms(t0, 20)).deadman);
        h.disconnected("read: broken pipe".into());
        assert_eq!(h.stick(ms(t0, 21)), Stick::default());
        assert!(h.status(ms(t0, 21)).state.to_string().contains("broken pipe"));
        assert_eq!(h.poll_transmit(ms(t0, 30)), None);
        h.connected(ms(t0, 600));
        assert!(matches!(drain(&mut h, ms(t0, 600))[0], Message::HostHello(_)));
        h.receive(ms(t0, 610), &device(0, hello(PROTOCOL_VERSION)));
        h.receive(ms(t0, 620), &device(1, pos(511, 511, true)));
        assert_eq!(h.stick(ms(t0, 620)), Stick::default());
        h.receive(ms(t0, 630), &device(2, pos(511, 511, false)));
        h.receive(ms(t0, 640), &device(3, pos(511, 511, true)));
        assert!(h.stick(ms(t0, 640)).deadman);
        assert_eq!((h.status(t0).counters.opens, h.status(t0).counters.disconnects), (2, 1));
    }

    #[test]
    fn a_device_restart_is_greeted_again_and_disarms() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        h.receive(ms(t0, 10), &device(1, pos(511, 511, false)));
        h.receive(ms(t0, 20), &device(2, pos(511, 511, true)));
        drain(&mut h, ms(t0, 20));
        // Its power-up Hello, unasked.
        h.receive(ms(t0, 30), &device(0, hello(PROTOCOL_VERSION)));
        assert_eq!(h.stick(ms(t0, 30)), Stick::default());
        assert!(matches!(drain(&mut h, ms(t0, 30))[0], Message::HostHello(_)));
        // Its reply completes the new handshake, without another Hello from us.
        h.receive(ms(t0, 35), &device(1, hello(PROTOCOL_VERSION)));
        assert!(
            drain(&mut h, ms(t0, 36))
                .iter()
                .all(|m| !matches!(m, Message::HostHello(_)))
        );
        assert_eq!(h.status(ms(t0, 35)).state, LinkState::WaitingForDeadman);
    }

    #[test]
    fn a_status_waiting_for_hello_gets_a_hello() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        drain(&mut h, t0);
        let status = Message::Status(Status {
            firmware: FirmwareVersion::default(),
            state: DeviceState::WaitingForHello,
            faults: Default::default(),
            bad_frames: 0,
            watchdog_trips: 0,
            last_host_seq: 0,
        });
        h.receive(ms(t0, 5), &device(1, status));
        assert!(matches!(drain(&mut h, ms(t0, 5))[0], Message::HostHello(_)));
    }

    #[test]
    fn pwm_goes_out_on_change_and_steadily_and_zero_when_released_or_unrendered() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        let torque = Torque {
            tau: [0.5, -0.25],
            saturated: false,
            fade: 1.0,
        };
        h.set_torque(t0, &torque);
        let d = Message::PwmDuty(PwmDuty { duty: [-250, 125] });
        assert_eq!(drain(&mut h, t0), vec![d], "at once on change");
        assert_eq!(drain(&mut h, ms(t0, 19)), vec![]);
        // The steady 20 ms refresh.
        assert_eq!(drain(&mut h, ms(t0, 20)), vec![d]);
        h.set_torque(ms(t0, 25), &torque);
        assert_eq!(drain(&mut h, ms(t0, 25)), vec![], "no change, no extra frame");
        h.release();
        assert_eq!(drain(&mut h, ms(t0, 26)), vec![Message::PwmDuty(PwmDuty::ZERO)]);
        assert_eq!(drain(&mut h, ms(t0, 45)), vec![]);
        assert_eq!(drain(&mut h, ms(t0, 46)), vec![Message::PwmDuty(PwmDuty::ZERO)]);
        h.set_torque(ms(t0, 50), &torque);
        assert_eq!(drain(&mut h, ms(t0, 50)), vec![d]);
        // The GPP stops rendering: zero after the hold time (750 ms).
        assert_eq!(h.duty(ms(t0, 800)), PwmDuty { duty: [-250, 125] });
        assert_eq!(h.duty(ms(t0, 801)), PwmDuty::ZERO);
        let stale = Torque { fade: 0.0, ..torque };
        h.set_torque(ms(t0, 900), &stale);
        assert_eq!(h.duty(ms(t0, 900)), PwmDuty::ZERO);
    }

    #[test]
    fn heartbeats_keep_their_rate_without_bursting_after_a_stall() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        let beats = |h: &mut Host, t| drain(h, t).into_iter().filter(|m| *m == Message::Heartbeat).count();
        assert_eq!(beats(&mut h, ms(t0, 99)), 0);
        assert_eq!(beats(&mut h, ms(t0, 100)), 1);
        assert_eq!(beats(&mut h, ms(t0, 150)), 0);
        assert_eq!(beats(&mut h, ms(t0, 1000)), 1, "one after a stall, not nine");
        assert_eq!(beats(&mut h, ms(t0, 1099)), 0);
        assert_eq!(beats(&mut h, ms(t0, 1100)), 1);
        assert!(h.poll_timeout().is_some_and(|t| t <= ms(t0, 1200)));
    }

    #[test]
    fn corrupt_lost_and_echoed_frames_are_counted() {
        let t0 = Instant::now();
        let mut h = ready(t0);
        let mut bad = device(1, pos(1, 2, false));
        bad[3] ^= 0x40;
        h.receive(t0, &bad);
        h.receive(t0, &device(2, pos(1, 2, false)));
        h.receive(t0, &device(7, pos(1, 2, false)));
        h.receive(
            t0,
            &encode(&Frame {
                seq: 3,
                message: Message::Heartbeat,
            }),
        );
        let c = h.status(t0).counters;
        assert_eq!(c.corrupt_frames, 1);
        assert_eq!(c.lost_frames, 1 + 4, "seq 1 and seq 3…6");
        assert_eq!(c.unexpected_frames, 1);
        assert_eq!(c.frames_received, 3, "hello and two positions");
        assert!(matches!(h.status(t0).last_error, Some(ProtocolError::BadCrc { .. })));
    }
}
