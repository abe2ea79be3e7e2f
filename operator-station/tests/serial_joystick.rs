//! The serial haptic joystick's host side against a fake firmware on the
//! other end of a pseudo-terminal: what reaches the motors, what the stick
//! reads when the device misbehaves, goes silent or is unplugged.
//!
//! The fake is written from `deploy/haptic-joystick-protocol.md`, with its
//! own COBS, CRC and frame layout (none of the host's encoder or decoder),
//! so a bug shared by both ends of the host's code cannot hide here; the
//! greeting test compares raw bytes with the document's literal ones.
//! Waits are deadlines for a condition, generous for a loaded 2-core machine.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use operator_station::devices::serial::host::LinkState;
use operator_station::devices::serial::{SerialHaptics, SerialInput, SerialJoystick, SerialJoystickConfig};
use operator_station::haptics::HapticSink;
use operator_station::input::{InputSource, Stick, View};
use operator_station::link::Torque;
use serialport::{SerialPort, TTYPort};

// ---- The protocol, from the document ---------------------------------------

const DEVICE_HELLO: u8 = 0x01;
const POSITION: u8 = 0x02;
const HAND_FORCE: u8 = 0x03;
const STATUS: u8 = 0x04;
const HOST_HELLO: u8 = 0x81;
const PWM_DUTY: u8 = 0x82;
const HEARTBEAT: u8 = 0x83;

/// CRC-16/IBM-3740, bit by bit: poly 0x1021, init 0xFFFF, no reflection.
fn crc16(data: &[u8]) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in data {
        crc ^= u16::from(b) << 8;
        for _ in 0..8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x1021
            } else {
                crc << 1
            };
        }
    }
    crc
}

fn cobs_encode(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    for &b in raw {
        if b == 0 {
            out[code_at] = (out.len() - code_at) as u8;
            code_at = out.len();
            out.push(0);
        } else {
            out.push(b);
            if out.len() - code_at == 0xFF {
                out[code_at] = 0xFF;
                code_at = out.len();
                out.push(0);
            }
        }
    }
    out[code_at] = (out.len() - code_at) as u8;
    out
}

fn cobs_decode(enc: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < enc.len() {
        let code = usize::from(enc[i]);
        if code == 0 || i + code > enc.len() {
            return None;
        }
        out.extend_from_slice(&enc[i + 1..i + code]);
        i += code;
        if code < 0xFF && i < enc.len() {
            out.push(0);
        }
    }
    Some(out)
}

/// A frame as the document lays it out: type, seq, payload, CRC (LE), COBS, 0x00.
fn wire(kind: u8, seq: u8, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![kind, seq];
    raw.extend_from_slice(payload);
    let crc = crc16(&raw);
    raw.extend(crc.to_le_bytes());
    let mut w = cobs_encode(&raw);
    w.push(0);
    w
}

/// A frame the fake received from the host.
#[derive(Debug, Clone)]
struct Received {
    at: Instant,
    kind: u8,
    seq: u8,
    payload: Vec<u8>,
    /// Its bytes on the wire, delimiter included.
    wire: Vec<u8>,
}

impl Received {
    fn duty(&self) -> Option<[i16; 2]> {
        (self.kind == PWM_DUTY && self.payload.len() == 4).then(|| {
            [
                i16::from_le_bytes([self.payload[0], self.payload[1]]),
                i16::from_le_bytes([self.payload[2], self.payload[3]]),
            ]
        })
    }
}

// ---- The fake firmware -------------------------------------------------------

const WRITE_WAIT: Duration = Duration::from_millis(500);

#[derive(Debug)]
struct FakeState {
    raw: [u16; 2],
    buttons: u8,
    /// Positions and HandForce every 5 ms.
    talking: bool,
    /// Bytes to send as they are, between two frames.
    inject: Vec<Vec<u8>>,
    received: Vec<Received>,
    rx_bytes: Vec<u8>,
    bad_frames: u16,
    hello_done: bool,
    /// How late each HostHello is answered.
    hello_delay: Duration,
}

/// Firmware 0.9.0 speaking protocol 1 on the master end of a pty; the host
/// opens `path` (the slave, or a symlink to it).
struct FakeDevice {
    state: Arc<Mutex<FakeState>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    pts: PathBuf,
    // Held so that the pty lives while the host reopens it.
    _slave: TTYPort,
}

impl FakeDevice {
    fn start() -> FakeDevice {
        let (master, slave) = TTYPort::pair().expect("a pseudo-terminal pair");
        let pts = PathBuf::from(slave.name().expect("the slave's path"));
        let state = Arc::new(Mutex::new(FakeState {
            raw: [511, 511],
            buttons: 0,
            talking: true,
            inject: Vec::new(),
            received: Vec::new(),
            rx_bytes: Vec::new(),
            bad_frames: 0,
            hello_done: false,
            hello_delay: Duration::ZERO,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (powered, powered_up) = std::sync::mpsc::channel();
        let thread = {
            let (state, stop) = (Arc::clone(&state), Arc::clone(&stop));
            std::thread::spawn(move || firmware(master, &state, &stop, &powered))
        };
        // Its power-up Hello is on the line before any host opens it, as a
        // device plugged in earlier would have it.
        let _ = powered_up.recv();
        FakeDevice {
            state,
            stop,
            thread: Some(thread),
            pts,
            _slave: slave,
        }
    }

    fn set(&self, raw: [u16; 2], deadman: bool) {
        let mut s = self.state.lock().unwrap();
        s.raw = raw;
        s.buttons = u8::from(deadman);
    }

    fn answer_hellos_after(&self, delay: Duration) {
        self.state.lock().unwrap().hello_delay = delay;
    }

    fn talking(&self, on: bool) {
        self.state.lock().unwrap().talking = on;
    }

    fn inject(&self, bytes: Vec<u8>) {
        self.state.lock().unwrap().inject.push(bytes);
    }

    fn received(&self) -> Vec<Received> {
        self.state.lock().unwrap().received.clone()
    }

    fn rx_bytes(&self) -> Vec<u8> {
        self.state.lock().unwrap().rx_bytes.clone()
    }
}

impl Drop for FakeDevice {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn firmware(mut port: TTYPort, state: &Mutex<FakeState>, stop: &AtomicBool, powered: &std::sync::mpsc::Sender<()>) {
    let mut seq: u8 = 0;
    let mut pending: Vec<u8> = Vec::new();
    let mut next_position = Instant::now();
    let mut buf = [0u8; 256];
    let mut hello_answers: Vec<Instant> = Vec::new();
    let mut send = |port: &mut TTYPort, kind: u8, payload: &[u8]| {
        // Writes wait long enough that a slow reader does not cut a frame;
        // a full pty buffer (nobody reading) only loses it.
        let _ = port.set_timeout(WRITE_WAIT);
        let _ = port.write_all(&wire(kind, seq, payload));
        seq = seq.wrapping_add(1);
    };
    // Power-up: Hello, unasked.
    send(&mut port, DEVICE_HELLO, &[1, 0, 9, 0]);
    let _ = powered.send(());
    while !stop.load(Ordering::Acquire) {
        let _ = port.set_timeout(Duration::from_millis(1));
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let mut replies: Vec<(u8, Vec<u8>)> = Vec::new();
        {
            let mut s = state.lock().unwrap();
            s.rx_bytes.extend_from_slice(&buf[..n]);
            for &b in &buf[..n] {
                if b != 0 {
                    pending.push(b);
                    continue;
                }
                let enc = std::mem::take(&mut pending);
                if enc.is_empty() {
                    continue;
                }
                let Some(raw) = cobs_decode(&enc).filter(|r| r.len() >= 4) else {
                    s.bad_frames = s.bad_frames.wrapping_add(1);
                    continue;
                };
                let (body, crc) = raw.split_at(raw.len() - 2);
                if crc16(body) != u16::from_le_bytes([crc[0], crc[1]]) {
                    s.bad_frames = s.bad_frames.wrapping_add(1);
                    continue;
                }
                let mut w = enc.clone();
                w.push(0);
                let r = Received {
                    at: Instant::now(),
                    kind: body[0],
                    seq: body[1],
                    payload: body[2..].to_vec(),
                    wire: w,
                };
                match r.kind {
                    HOST_HELLO => {
                        s.hello_done = r.payload.first() == Some(&1);
                        hello_answers.push(Instant::now() + s.hello_delay);
                    }
                    HEARTBEAT => {
                        let state = u8::from(s.hello_done);
                        let mut p = vec![0, 9, 0, state, 0];
                        p.extend(s.bad_frames.to_le_bytes());
                        p.extend([0, 0, r.seq]);
                        replies.push((STATUS, p));
                    }
                    _ => {}
                }
                s.received.push(r);
            }
        }
        let now = Instant::now();
        for _ in hello_answers.extract_if(.., |due| *due <= now) {
            replies.push((DEVICE_HELLO, vec![1, 0, 9, 0]));
        }
        for (kind, payload) in replies {
            send(&mut port, kind, &payload);
        }
        let (talking, raw, buttons, inject) = {
            let mut s = state.lock().unwrap();
            (s.talking, s.raw, s.buttons, std::mem::take(&mut s.inject))
        };
        for bytes in inject {
            let _ = port.set_timeout(WRITE_WAIT);
            let _ = port.write_all(&bytes);
        }
        if Instant::now() >= next_position {
            next_position += Duration::from_millis(5);
            if next_position < Instant::now() {
                next_position = Instant::now() + Duration::from_millis(5);
            }
            if talking {
                let mut p = Vec::new();
                p.extend(raw[0].to_le_bytes());
                p.extend(raw[1].to_le_bytes());
                p.push(buttons);
                send(&mut port, POSITION, &p);
                send(&mut port, HAND_FORCE, &[0x10, 0x00, 0x20, 0x00]);
            }
        }
    }
}

// ---- Helpers -----------------------------------------------------------------

const DEADLINE: Duration = Duration::from_secs(10);

fn wait_for<T>(what: &str, mut check: impl FnMut() -> Option<T>) -> T {
    let until = Instant::now() + DEADLINE;
    loop {
        if let Some(v) = check() {
            return v;
        }
        assert!(Instant::now() < until, "waited {DEADLINE:?} for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Silence only after 250 ms (a loaded machine may stall the fake's 5 ms
/// Positions for a while), and a render held for 10 s, so that a zero duty
/// within the tests' waits comes from release or drop, not from the hold.
fn config() -> SerialJoystickConfig {
    SerialJoystickConfig {
        silent_after_ms: 250,
        hold_duty_ms: 10_000,
        ..SerialJoystickConfig::default()
    }
}

fn view() -> View {
    View {
        pose: None,
        pose_time_s: None,
        force: Default::default(),
        torque: Default::default(),
        k_m: 1.0,
    }
}

fn push(x: f64, y: f64) -> Torque {
    Torque {
        tau: [x, y],
        saturated: false,
        fade: 1.0,
    }
}

/// Released, then pressed with the stick full forward: the stick counts.
fn arm(fake: &FakeDevice, input: &mut SerialInput) {
    fake.set([511, 511], false);
    wait_for("the host to see the deadman released", || {
        let s = input.status();
        (s.state == LinkState::WaitingForDeadman && s.position.is_some_and(|p| !p.buttons.deadman())).then_some(())
    });
    fake.set([0, 511], true);
    wait_for("the stick to count", || {
        let s = input.sample(0.0, &view()).stick;
        (s.deadman && s.x_m.x == 1.0).then_some(())
    });
}

// ---- Tests -------------------------------------------------------------------

/// The first bytes on the line after opening are the document's: a 0x00
/// to end any partial frame, the Hello with sequence 0 (protocol 1,
/// watchdog 250 ms), the first Heartbeat with sequence 1.
#[test]
fn the_host_greets_with_the_documented_bytes() {
    let fake = FakeDevice::start();
    let joystick = SerialJoystick::open(&fake.pts, &config()).unwrap();
    let want: [u8; 16] = [
        0x00, // resync
        0x02, 0x81, 0x03, 0x01, 0xFA, 0x03, 0xB7, 0x52, 0x00, // HostHello seq 0
        0x05, 0x83, 0x01, 0xE5, 0x43, 0x00, // Heartbeat seq 1
    ];
    let got = wait_for("the greeting", || {
        let b = fake.rx_bytes();
        (b.len() >= want.len()).then(|| b[..want.len()].to_vec())
    });
    assert_eq!(got, want, "{got:02X?}");
    drop(joystick);
}

/// A torque becomes exactly the PwmDuty frame the document specifies: with
/// the default (inverted) calibration and half duty at full scale, τ_b =
/// (0.5, −0.25) is −250 ‰ on axis 0 and +125 ‰ on axis 1.
#[test]
fn a_torque_reaches_the_motors_as_the_documented_bytes() {
    let fake = FakeDevice::start();
    let (_input, mut haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    wait_for("the handshake", || {
        fake.received().iter().any(|r| r.kind == PWM_DUTY).then_some(())
    });
    haptics.render(&push(0.5, -0.25));
    let frame = wait_for("the duty", || {
        fake.received().into_iter().find(|r| r.duty() == Some([-250, 125]))
    });
    assert_eq!(frame.payload, [0x06, 0xFF, 0x7D, 0x00]);
    // Byte for byte on the wire, with whatever sequence number it had.
    assert_eq!(frame.wire, wire(PWM_DUTY, frame.seq, &[0x06, 0xFF, 0x7D, 0x00]));
    assert_eq!(haptics.status().duty.map(|d| d.duty), Some([-250, 125]));
    assert_eq!(
        fake.state.lock().unwrap().bad_frames,
        0,
        "the device rejected nothing the host sent"
    );
}

#[test]
fn corrupt_frames_from_the_device_are_counted_and_ignored() {
    let fake = FakeDevice::start();
    let joystick = SerialJoystick::open(&fake.pts, &config()).unwrap();
    wait_for("positions", || joystick.status().position.map(|_| ()));
    assert_eq!(joystick.status().counters.corrupt_frames, 0);
    // A Position full forward with the deadman held, its CRC spoiled…
    let mut bad = wire(POSITION, 200, &[0x00, 0x00, 0xFF, 0x03, 0x01]);
    let n = bad.len();
    bad[n - 2] ^= 0x5A;
    fake.inject(bad);
    // …and a run of garbage longer than any frame, then a delimiter.
    let mut garbage = vec![0x55u8; 100];
    garbage.push(0x00);
    fake.inject(garbage);
    let status = wait_for("both to be counted", || {
        let s = joystick.status();
        (s.counters.corrupt_frames >= 2).then_some(s)
    });
    assert_eq!(status.counters.corrupt_frames, 2, "one bad CRC, one oversize run");
    // Frames keep coming after them, and the spoiled one never counted.
    let after = status.counters.frames_received;
    let status = wait_for("more frames", || {
        let s = joystick.status();
        (s.counters.frames_received > after + 10).then_some(s)
    });
    assert_eq!(status.position.map(|p| p.raw), Some([511, 511]));
    assert_eq!(status.counters.corrupt_frames, 2);
    let (input, _haptics) = joystick.split();
    assert!(input.describe().contains("2 corrupt frames"), "{}", input.describe());
}

#[test]
fn a_silent_device_releases_the_deadman_and_zeros_the_stick() {
    let fake = FakeDevice::start();
    let (mut input, _haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    arm(&fake, &mut input);
    fake.talking(false);
    let quiet_from = Instant::now();
    wait_for("the deadman to be released", || {
        let s = input.sample(0.0, &view()).stick;
        (s == Stick::default()).then_some(())
    });
    let took = quiet_from.elapsed();
    // Released because the newest Position is older than the timeout, by
    // the host's own clock, and promptly (with a loaded machine's margin).
    let state = input.status().state;
    assert!(
        matches!(state, LinkState::Silent { for_s: Some(s) } if s >= 0.25),
        "{state:?}"
    );
    assert!(took < Duration::from_secs(3), "released only after {took:?}");
    assert!(input.describe().contains("silent"), "{}", input.describe());
    // Talking again with the deadman still held does not count by itself.
    fake.talking(true);
    let before = input.status().counters.frames_received;
    wait_for("positions again", || {
        (input.status().counters.frames_received > before + 20).then_some(())
    });
    let s = input.sample(0.0, &view()).stick;
    assert!(s == Stick::default(), "{s:?}");
    assert_eq!(input.status().state, LinkState::WaitingForDeadman);
}

/// The newest PwmDuty the fake received after `since`, and how many.
fn duties_after(fake: &FakeDevice, since: Instant) -> Vec<[i16; 2]> {
    fake.received()
        .iter()
        .filter(|r| r.at >= since)
        .filter_map(Received::duty)
        .collect()
}

fn driving(fake: &FakeDevice, haptics: &mut SerialHaptics) {
    wait_for("the handshake", || {
        fake.received().iter().any(|r| r.kind == PWM_DUTY).then_some(())
    });
    haptics.render(&push(0.5, -0.25));
    wait_for("the motors to be driven", || {
        fake.received()
            .iter()
            .any(|r| r.duty() == Some([-250, 125]))
            .then_some(())
    });
}

#[test]
fn release_sends_a_zero_pwm_frame_and_zero_after_it() {
    let fake = FakeDevice::start();
    let (_input, mut haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    driving(&fake, &mut haptics);
    let released_at = Instant::now();
    haptics.release();
    let after = wait_for("three duties after the release", || {
        let d = duties_after(&fake, released_at);
        (d.len() >= 3).then_some(d)
    });
    // Frames already on the line may still carry the old duty; then only zero.
    let first_zero = after.iter().position(|d| *d == [0, 0]).expect("a zero duty");
    assert!(after[first_zero..].iter().all(|d| *d == [0, 0]), "{after:?}");
    let zero_at = fake
        .received()
        .iter()
        .find(|r| r.at >= released_at && r.duty() == Some([0, 0]))
        .map(|r| r.at)
        .expect("the zero frame");
    // Well inside the 10 s hold: the release sent it, not the hold timeout.
    assert!(zero_at - released_at < Duration::from_secs(5));
}

#[test]
fn stale_feedback_sends_zero_pwm() {
    let fake = FakeDevice::start();
    let (_input, mut haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    driving(&fake, &mut haptics);
    let stale_at = Instant::now();
    haptics.render(&Torque {
        fade: 0.0,
        ..push(0.5, -0.25)
    });
    wait_for("a zero duty", || {
        duties_after(&fake, stale_at).contains(&[0, 0]).then_some(())
    });
}

#[test]
fn dropping_the_sink_sends_zero_pwm_and_dropping_both_stops_the_thread() {
    let fake = FakeDevice::start();
    let (input, mut haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    driving(&fake, &mut haptics);
    let dropped_at = Instant::now();
    drop(haptics);
    wait_for("a zero duty after the drop", || {
        let d = duties_after(&fake, dropped_at);
        (d.len() >= 2 && d.last() == Some(&[0, 0])).then_some(())
    });
    // The input half keeps the thread alive: heartbeats go on.
    let beats = |since| {
        fake.received()
            .iter()
            .filter(|r| r.at >= since && r.kind == HEARTBEAT)
            .count()
    };
    wait_for("heartbeats after the sink is gone", || {
        (beats(dropped_at) >= 2).then_some(())
    });
    // Dropping the last half ends the thread (the drop joins it) after a
    // final zero duty. Absence can only be seen over a window: 300 ms is
    // three heartbeat periods, in which a live thread would send some.
    drop(input);
    let gone_at = Instant::now();
    wait_for("300 ms", || {
        (gone_at.elapsed() >= Duration::from_millis(300)).then_some(())
    });
    let received = fake.received();
    let last = received.last().cloned().expect("frames");
    assert_eq!(last.duty(), Some([0, 0]), "the farewell is a zero duty: {last:?}");
    let settled_at = Instant::now();
    wait_for("300 ms more", || {
        (settled_at.elapsed() >= Duration::from_millis(300)).then_some(())
    });
    assert_eq!(fake.received().len(), received.len(), "nothing after the farewell");
}

/// The document's rate: a Heartbeat every 100 ms, never in bursts.
#[test]
fn heartbeats_go_out_at_the_documented_rate() {
    let fake = FakeDevice::start();
    let joystick = SerialJoystick::open(&fake.pts, &config()).unwrap();
    let beats = wait_for("eleven heartbeats", || {
        let b: Vec<Instant> = fake
            .received()
            .iter()
            .filter(|r| r.kind == HEARTBEAT)
            .map(|r| r.at)
            .collect();
        (b.len() >= 11).then_some(b)
    });
    // Arrival times, so a stalled reader can bunch two; the mean over ten
    // periods is what a rate is. (No bursts after a stall: host.rs tests.)
    let gaps: Vec<Duration> = beats.windows(2).map(|w| w[1] - w[0]).collect();
    let mean = (beats[10] - beats[0]) / 10;
    assert!(
        mean >= Duration::from_millis(80) && mean <= Duration::from_millis(250),
        "mean heartbeat period {mean:?}: {gaps:?}"
    );
    // Each is answered with a Status, which the host keeps.
    let s = wait_for("a status", || joystick.status().device_status);
    assert_eq!(s.firmware.to_string(), "0.9.0");
}

/// Unplugged while driving: deadman released at once, the port reopened
/// (here a symlink that udev would move, pointed at a new pty), and the
/// stick does not count until the deadman is released and pressed again,
/// though the device comes back with it held.
#[test]
fn a_reconnect_requires_a_fresh_deadman_press() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("haptic-joystick");
    let fake = FakeDevice::start();
    point(&link, &fake.pts);
    let (mut input, _haptics) = SerialJoystick::open(&link, &config()).unwrap().split();
    arm(&fake, &mut input);
    drop(fake);
    let s = wait_for("the disconnect", || {
        let s = input.sample(0.0, &view()).stick;
        matches!(input.status().state, LinkState::Closed { .. }).then_some(s)
    });
    assert!(s == Stick::default(), "{s:?}");
    assert!(input.describe().contains("disconnected"), "{}", input.describe());
    assert_eq!(input.status().counters.disconnects, 1);

    let fake = FakeDevice::start();
    fake.set([0, 511], true);
    point(&link, &fake.pts);
    wait_for("the reopen and the handshake", || {
        let s = input.status();
        (s.counters.opens == 2 && s.state == LinkState::WaitingForDeadman).then_some(())
    });
    let before = input.status().counters.frames_received;
    wait_for("positions with the deadman held", || {
        (input.status().counters.frames_received > before + 20).then_some(())
    });
    let s = input.sample(0.0, &view()).stick;
    assert!(s == Stick::default(), "held through the reconnect: {s:?}");
    arm(&fake, &mut input);
    assert_eq!(input.status().state, LinkState::Live);
}

/// Protects against a power-up Hello left on the line before the host
/// opened it passing for the answer to the host's own: the real answer,
/// when late, would then look like a device restart and disarm the gate the
/// operator had armed meanwhile.
#[test]
fn a_hello_from_before_the_open_is_not_taken_for_the_answer() {
    let fake = FakeDevice::start();
    let late = Duration::from_millis(300);
    fake.answer_hellos_after(late);
    let opened = Instant::now();
    let (mut input, _haptics) = SerialJoystick::open(&fake.pts, &config()).unwrap().split();
    arm(&fake, &mut input);
    assert!(opened.elapsed() >= late, "armed before the device answered");
    let answered = fake
        .received()
        .iter()
        .find(|r| r.kind == HOST_HELLO)
        .map(|r| r.at + late)
        .expect("the host said hello");
    wait_for("the device's answer to have been read", || {
        (Instant::now() > answered + Duration::from_millis(100)).then_some(())
    });
    let s = input.sample(0.0, &view()).stick;
    assert!(
        s.deadman && s.x_m.x == 1.0,
        "disarmed by the answer: {s:?}, {:?}",
        input.status()
    );
}

/// Points `link` at `target`, replacing it in one step, as udev does.
fn point(link: &Path, target: &Path) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

/// `operator-station test-force serial:PATH`, the command a user checks the
/// motors with: the fake device sees the force's duty, then zero, and the
/// command says what it sent.
#[test]
fn test_force_pushes_then_releases_through_the_cli() {
    let fake = FakeDevice::start();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_operator-station"))
        .args(["test-force", &format!("serial:{}", fake.pts.display())])
        .args(["--direction", "0", "--level", "1", "--seconds", "0.4"])
        .output()
        .expect("operator-station runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    // Full forward at the default 50 % duty limit; the forward axis counts
    // up when pulled back, so the duty is negative.
    assert!(stdout.contains("duty x -500 y 0"), "{stdout}");
    // The fake may still be reading the command's last frames.
    let duties = wait_for("a zero duty after the force", || {
        let duties: Vec<[i16; 2]> = fake.received().iter().filter_map(Received::duty).collect();
        let pushed = duties.iter().position(|d| *d == [-500, 0])?;
        duties[pushed..].contains(&[0, 0]).then_some(duties)
    });
    assert_eq!(duties.last(), Some(&[0, 0]), "the last duty is zero: {duties:?}");
}

/// A port that is not there is said so by name, and nothing panics.
#[test]
fn a_missing_port_is_a_clear_error() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_operator-station"))
        .args(["test-force", "serial:/dev/ttyNOPE9"])
        .output()
        .expect("operator-station runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("/dev/ttyNOPE9") && !stderr.contains("panicked"),
        "{stderr}"
    );
}
