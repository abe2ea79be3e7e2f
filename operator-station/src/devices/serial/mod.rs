//! The seed's own haptic joystick (two potentiometers on 10-bit ADCs, two
//! motors on L298N drivers, a current sensor, a small microcontroller) on a
//! serial port: `deploy/haptic-joystick-protocol.md` is its protocol.
//!
//! Pure: the wire ([`protocol`]) and the host's state machine ([`host`]).
//! Glue, here: opening the port, one I/O thread that owns it (reads with a
//! short timeout, feeds the state machine, writes what it says is due, and
//! reopens the port every `reopen_period_ms` after a disconnect), and two
//! facades for the GPP thread, an [`InputSource`] and a [`HapticSink`],
//! that only lock the state machine for a moment and never wait on the port.
//!
//! Entry point: [`open`].

pub mod host;
pub mod protocol;

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serialport::{SerialPort, TTYPort};

use super::DeviceError;
use super::calibration::AxisCalibration;
use crate::haptics::HapticSink;
use crate::input::{InputSource, Sample, View};
use crate::link::Torque;
use host::{Host, JoystickStatus, LinkState};
use protocol::{ADC_MAX, PwmLimits, encode};

/// How the serial joystick is read and driven. Every field has a default;
/// a configuration names only what differs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SerialJoystickConfig {
    /// UART baud rate, 8N1, no flow control; a USB-CDC device ignores it.
    pub baud: u32,
    /// Axis 0 (fore-aft potentiometer) counts → X_m.x, forward. Inverted by
    /// default: the protocol's counts rise when the stick is pulled back.
    pub x: AxisCalibration,
    /// Axis 1 (left-right potentiometer) counts → X_m.y, left. Inverted by
    /// default: the counts rise when the stick is pushed right.
    pub y: AxisCalibration,
    /// τ_b → duty.
    pub pwm: PwmLimits,
    /// PwmDuty is sent at least this often (ms), and at once on a change.
    /// 20 ms keeps a dozen frames inside the device's watchdog.
    pub pwm_period_ms: u64,
    /// A Heartbeat goes out this often (ms); the device answers each with a
    /// Status.
    pub heartbeat_period_ms: u64,
    /// The motor watchdog the device is asked for in the Hello (ms, 50…1000):
    /// no PwmDuty for this long and it switches the motors off itself.
    pub watchdog_ms: u16,
    /// No Position for this long (ms) and the device is silent: deadman
    /// released, stick zero. Ten of the device's 10 ms Positions.
    pub silent_after_ms: u64,
    /// No render for this long (ms) and the host sends zero duty: the GPP
    /// loop has stopped. Three of the seed's 250 ms GPP periods.
    pub hold_duty_ms: u64,
    /// After a disconnect, the port is reopened this often (ms).
    pub reopen_period_ms: u64,
    /// An unanswered Hello is repeated this often (ms).
    pub hello_retry_ms: u64,
}

impl Default for SerialJoystickConfig {
    fn default() -> Self {
        let ten_bit = AxisCalibration::from_range(0, i32::from(ADC_MAX)).inverted();
        SerialJoystickConfig {
            baud: 115_200,
            x: ten_bit,
            y: ten_bit,
            pwm: PwmLimits::default(),
            pwm_period_ms: 20,
            heartbeat_period_ms: 100,
            watchdog_ms: 250,
            silent_after_ms: 100,
            hold_duty_ms: 750,
            reopen_period_ms: 500,
            hello_retry_ms: 500,
        }
    }
}

impl SerialJoystickConfig {
    /// Checks the numbers once, when the configuration is read.
    pub fn validate(&self) -> Result<(), DeviceError> {
        for (axis, c) in [("serial joystick x", &self.x), ("serial joystick y", &self.y)] {
            c.validate().map_err(|source| DeviceError::Calibration {
                axis: axis.into(),
                source,
            })?;
        }
        let bad = |why: String| Err(DeviceError::SerialConfig(why));
        if let Err(why) = self.pwm.check() {
            return bad(why);
        }
        if self.baud == 0 {
            return bad("baud = 0: use the device's rate, e.g. 115200".into());
        }
        if !(50..=1000).contains(&self.watchdog_ms) {
            return bad(format!("watchdog_ms = {} is outside 50…1000", self.watchdog_ms));
        }
        if self.pwm_period_ms == 0 || self.pwm_period_ms.saturating_mul(2) > u64::from(self.watchdog_ms) {
            return bad(format!(
                "pwm_period_ms = {} must be at least 1 and at most half of watchdog_ms ({}), \
                 or one late frame trips the device's watchdog",
                self.pwm_period_ms, self.watchdog_ms
            ));
        }
        // The upper bounds are safety limits: a silent device must release
        // the deadman soon, and no period may be so long that a deadline
        // overflows the clock and ends the I/O thread.
        for (name, v, max) in [
            ("silent_after_ms", self.silent_after_ms, 1_000),
            ("hold_duty_ms", self.hold_duty_ms, 10_000),
            ("heartbeat_period_ms", self.heartbeat_period_ms, 10_000),
            ("reopen_period_ms", self.reopen_period_ms, 10_000),
            ("hello_retry_ms", self.hello_retry_ms, 10_000),
        ] {
            if !(10..=max).contains(&v) {
                return bad(format!("{name} = {v} is outside 10…{max} ms"));
            }
        }
        Ok(())
    }
}

/// Opens the joystick on the serial port at `path` (e.g. `/dev/ttyACM0`)
/// and returns its two halves for the GPP loop. The port is opened here,
/// so a missing device or a permission problem is an error now; once open,
/// a lost port is reopened in the background and the input says so.
// The pair spelled out, not behind an alias: it is the signature the CLI's
// `--input serial:PATH` is wired to.
#[allow(clippy::type_complexity)]
pub fn open(
    path: &Path,
    config: &SerialJoystickConfig,
) -> Result<(Box<dyn InputSource>, Box<dyn HapticSink>), DeviceError> {
    let (input, haptics) = SerialJoystick::open(path, config)?.split();
    Ok((Box::new(input), Box::new(haptics)))
}

/// What [`test_force`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceTestReport {
    /// The device's firmware, from its Hello.
    pub firmware: String,
    /// The duty of the force, per mille per axis, as sent.
    pub duty: [i16; 2],
    /// The newest duty sent when the test ended: zero unless the release was lost.
    pub final_duty: [i16; 2],
    /// Frames the device sent that failed their CRC or framing.
    pub corrupt_frames: u64,
}

/// `operator-station test-force serial:PATH`: waits for the device's Hello,
/// pushes the stick with `level` (0…1 of full scale) towards `direction_deg`
/// (0 forward, 90 left) for `seconds` through the same path as `drive`, then
/// releases it and waits for the zero duty to go out.
pub fn test_force(
    path: &Path,
    config: &SerialJoystickConfig,
    direction_deg: f64,
    level: f64,
    seconds: f64,
) -> Result<ForceTestReport, DeviceError> {
    let joystick = SerialJoystick::open(path, config)?;
    let answered = |s: &JoystickStatus| !matches!(s.state, LinkState::Closed { .. } | LinkState::AwaitingHello);
    let deadline = Instant::now() + Duration::from_secs(2);
    while !answered(&joystick.status()) {
        if Instant::now() > deadline {
            return Err(DeviceError::Missing {
                device: path.display().to_string(),
                what: format!(
                    "answer to the host's Hello within 2 s at {} baud: is it the haptic joystick firmware \
                     (deploy/haptic-joystick-protocol.md), at that speed?",
                    config.baud
                ),
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if let LinkState::VersionMismatch { device } = joystick.status().state {
        return Err(DeviceError::Missing {
            device: path.display().to_string(),
            what: format!(
                "protocol version {} (it speaks {device}): update its firmware",
                protocol::PROTOCOL_VERSION
            ),
        });
    }
    let (_input, mut haptics) = joystick.split();
    let a = if direction_deg.is_finite() {
        direction_deg.to_radians()
    } else {
        0.0
    };
    // A NaN level is no force (`pwm_duty` gives zero for a non-finite torque too).
    let level = if level.is_finite() { level.clamp(0.0, 1.0) } else { 0.0 };
    let torque = Torque {
        tau: [level * a.cos(), level * a.sin()],
        saturated: false,
        fade: 1.0,
    };
    let period = Duration::from_millis(config.pwm_period_ms);
    // NaN plays nothing rather than panicking.
    let end = Instant::now() + Duration::try_from_secs_f64(seconds.clamp(0.0, 60.0)).unwrap_or(Duration::ZERO);
    let mut duty = [0, 0];
    while Instant::now() < end {
        haptics.render(&torque);
        if let Some(d) = haptics.status().duty {
            duty = d.duty;
        }
        std::thread::sleep(period);
    }
    haptics.release();
    // The I/O thread sends the zero on its next pass.
    std::thread::sleep(period * 3);
    let status = haptics.status();
    Ok(ForceTestReport {
        firmware: status
            .device
            .map_or_else(|| "unknown".into(), |d| d.firmware.to_string()),
        duty,
        final_duty: status.duty.map_or([0, 0], |d| d.duty),
        corrupt_frames: status.counters.corrupt_frames,
    })
}

/// The USB serial ports this machine has, for `operator-station devices`:
/// `(path, what it is)`, found without libudev by scanning sysfs. Only USB
/// ports are listed: the haptic joystick is a USB-CDC or USB-serial device,
/// and nearly every PC has legacy `ttyS*` ports with nothing behind them
/// (a joystick on a UART is still opened by its path).
pub fn list_ports() -> Vec<(String, String)> {
    let Ok(ports) = serialport::available_ports() else {
        return Vec::new();
    };
    ports
        .into_iter()
        .filter_map(|p| match p.port_type {
            serialport::SerialPortType::UsbPort(usb) => Some((
                p.port_name,
                format!(
                    "USB {:04x}:{:04x}{}",
                    usb.vid,
                    usb.pid,
                    usb.product.map_or_else(String::new, |name| format!(" {name}"))
                ),
            )),
            _ => None,
        })
        .collect()
}

/// One open serial joystick: its I/O thread runs until every half is dropped.
pub struct SerialJoystick {
    inner: Arc<Inner>,
}

impl SerialJoystick {
    /// Opens the port and starts the I/O thread.
    pub fn open(path: &Path, config: &SerialJoystickConfig) -> Result<SerialJoystick, DeviceError> {
        config.validate()?;
        let port = open_port(path, config)?;
        let now = Instant::now();
        let mut host = Host::new(config, now);
        host.connected(now);
        let host = Arc::new(Mutex::new(host));
        let stop = Arc::new(AtomicBool::new(false));
        let io = Io {
            path: path.to_owned(),
            config: config.clone(),
            host: Arc::clone(&host),
            stop: Arc::clone(&stop),
        };
        let thread = std::thread::Builder::new()
            .name("serial-joystick".into())
            .spawn(move || io.run(port))
            .map_err(|source| DeviceError::Io {
                path: path.to_owned(),
                source,
            })?;
        Ok(SerialJoystick {
            inner: Arc::new(Inner {
                path: path.to_owned(),
                host,
                stop,
                thread: Some(thread),
            }),
        })
    }

    /// Where the link is, and what the device last said.
    pub fn status(&self) -> JoystickStatus {
        self.inner.status()
    }

    /// The input and the force halves.
    pub fn split(self) -> (SerialInput, SerialHaptics) {
        (
            SerialInput {
                inner: Arc::clone(&self.inner),
                last_state: None,
            },
            SerialHaptics { inner: self.inner },
        )
    }
}

/// The joystick as an [`InputSource`]: X_m from the calibrated ADC counts,
/// the deadman from button bit 0. Silent, disconnected or not yet re-armed
/// (after any interruption the deadman must be released and pressed again)
/// reads as the stick at rest with the deadman released.
pub struct SerialInput {
    inner: Arc<Inner>,
    last_state: Option<std::mem::Discriminant<LinkState>>,
}

impl SerialInput {
    /// Where the link is, and what the device last said.
    pub fn status(&self) -> JoystickStatus {
        self.inner.status()
    }
}

impl InputSource for SerialInput {
    fn describe(&self) -> String {
        let s = self.inner.status();
        let firmware = s
            .device
            .map_or_else(|| "firmware unknown".to_owned(), |d| format!("firmware {}", d.firmware));
        let faults = s
            .device_status
            .map(|d| d.faults.names())
            .filter(|n| !n.is_empty())
            .map_or_else(String::new, |n| format!(", faults: {}", n.join(" ")));
        format!(
            "serial haptic joystick {}: {}, {firmware}, {} corrupt frames{faults}",
            self.inner.path.display(),
            s.state,
            s.counters.corrupt_frames
        )
    }

    fn sample(&mut self, _now_s: f64, _view: &View) -> Sample {
        let now = Instant::now();
        let (stick, state) = {
            let mut host = lock(&self.inner.host);
            (host.stick(now), host.status(now).state)
        };
        let kind = std::mem::discriminant(&state);
        if self.last_state != Some(kind) {
            self.last_state = Some(kind);
            tracing::info!(joystick = %self.inner.path.display(), "serial joystick: {state}");
        }
        Sample {
            stick,
            actions: Vec::new(),
            finished: false,
        }
    }
}

/// The joystick's motors as a [`HapticSink`]: each render sets the duty the
/// I/O thread sends; release, stale feedback and dropping this send zero.
pub struct SerialHaptics {
    inner: Arc<Inner>,
}

impl SerialHaptics {
    /// Where the link is, and what the device last said.
    pub fn status(&self) -> JoystickStatus {
        self.inner.status()
    }
}

impl HapticSink for SerialHaptics {
    fn render(&mut self, torque: &Torque) {
        lock(&self.inner.host).set_torque(Instant::now(), torque);
    }

    fn release(&mut self) {
        lock(&self.inner.host).release();
    }
}

impl Drop for SerialHaptics {
    fn drop(&mut self) {
        self.release();
    }
}

/// Longest a read waits, so a release or a stop goes out within this.
const IO_TICK: Duration = Duration::from_millis(5);
/// Longest a write may wait for the port to take a frame.
const WRITE_TIMEOUT: Duration = Duration::from_millis(50);
/// Longest the thread sleeps between reopen attempts' checks of `stop`.
const IDLE_TICK: Duration = Duration::from_millis(20);

struct Inner {
    path: PathBuf,
    host: Arc<Mutex<Host>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Inner {
    fn status(&self) -> JoystickStatus {
        lock(&self.host).status(Instant::now())
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            // The thread writes the farewell zero duty before it ends.
            let _ = thread.join();
        }
    }
}

/// The state machine is never left half-updated by a panic (its methods
/// do not panic on device input), so a poisoned lock is still usable.
fn lock(host: &Mutex<Host>) -> MutexGuard<'_, Host> {
    host.lock().unwrap_or_else(PoisonError::into_inner)
}

struct Io {
    path: PathBuf,
    config: SerialJoystickConfig,
    host: Arc<Mutex<Host>>,
    stop: Arc<AtomicBool>,
}

impl Io {
    fn run(self, port: TTYPort) {
        let reopen = Duration::from_millis(self.config.reopen_period_ms);
        let mut port = Some(port);
        // A 0x00 first ends whatever partial frame the device holds.
        let mut resync = true;
        let mut next_open = Instant::now();
        let mut buf = [0u8; 512];
        while !self.stop.load(Ordering::Acquire) {
            let Some(p) = port.as_mut() else {
                let now = Instant::now();
                if now < next_open {
                    std::thread::sleep((next_open - now).min(IDLE_TICK));
                    continue;
                }
                match open_port(&self.path, &self.config) {
                    Ok(p) => {
                        tracing::info!(joystick = %self.path.display(), "serial joystick reopened");
                        port = Some(p);
                        resync = true;
                        lock(&self.host).connected(Instant::now());
                    }
                    Err(e) => {
                        lock(&self.host).open_failed(e.to_string());
                        next_open = now + reopen;
                    }
                }
                continue;
            };
            let lost = match self.exchange(p, &mut resync, &mut buf) {
                Ok(()) => continue,
                Err(e) => e,
            };
            tracing::warn!(joystick = %self.path.display(), "serial joystick lost: {lost}");
            lock(&self.host).disconnected(lost);
            port = None;
            next_open = Instant::now() + reopen;
        }
        if let Some(p) = port.as_mut() {
            let frame = lock(&self.host).farewell();
            let _ = p.set_timeout(WRITE_TIMEOUT);
            let _ = p.write_all(&encode(&frame));
            let _ = p.flush();
        }
    }

    /// Writes what is due, then reads until the next deadline (at most
    /// [`IO_TICK`]). An error is the port lost, said for the status line.
    fn exchange(&self, p: &mut TTYPort, resync: &mut bool, buf: &mut [u8]) -> Result<(), String> {
        let _ = p.set_timeout(WRITE_TIMEOUT);
        loop {
            let Some(frame) = lock(&self.host).poll_transmit(Instant::now()) else {
                break;
            };
            let mut bytes = encode(&frame);
            if *resync {
                bytes.insert(0, 0x00);
            }
            match p.write_all(&bytes) {
                Ok(()) => *resync = false,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    // Part of it may be out: start the next with a delimiter.
                    lock(&self.host).write_failed();
                    *resync = true;
                }
                Err(e) => return Err(format!("write: {e}")),
            }
        }
        let now = Instant::now();
        let wait = lock(&self.host)
            .poll_timeout()
            .map_or(IO_TICK, |t| t.saturating_duration_since(now))
            .clamp(Duration::from_millis(1), IO_TICK);
        let _ = p.set_timeout(wait);
        match p.read(buf) {
            Ok(0) => Err("end of file".into()),
            Ok(n) => {
                // `read` returns at most `buf.len()`.
                lock(&self.host).receive(Instant::now(), &buf[..n]);
                Ok(())
            }
            Err(e) => match e.kind() {
                std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => {
                    Ok(())
                }
                _ => Err(format!("read: {e}")),
            },
        }
    }
}

fn open_port(path: &Path, config: &SerialJoystickConfig) -> Result<TTYPort, DeviceError> {
    let Some(name) = path.to_str() else {
        return Err(DeviceError::Io {
            path: path.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path is not UTF-8"),
        });
    };
    let port = serialport::new(name, config.baud)
        .timeout(IO_TICK)
        .open_native()
        .map_err(|e| port_error(path, e))?;
    // What the device sent before we opened is stale: its power-up
    // DeviceHello, read after our HostHello, would pass for the answer to
    // it, and the real answer would then look like a restart (and disarm
    // the deadman gate the operator may have armed meanwhile).
    if let Err(e) = port.clear(serialport::ClearBuffer::Input) {
        tracing::debug!(joystick = %path.display(), error = %e, "cannot discard the port's stale input");
    }
    Ok(port)
}

/// A serial port error said so that the user knows what to do.
fn port_error(path: &Path, e: serialport::Error) -> DeviceError {
    use serialport::ErrorKind as K;
    let path = path.to_owned();
    match e.kind {
        K::Io(std::io::ErrorKind::NotFound) => DeviceError::NotFound(path.display().to_string()),
        K::Io(std::io::ErrorKind::PermissionDenied) => DeviceError::PortPermissionDenied { path },
        K::NoDevice => DeviceError::Io {
            path,
            source: std::io::Error::other(
                "in use by another program (a serial terminal, or ModemManager probing ttyACM devices): close it",
            ),
        },
        _ => DeviceError::Io {
            path,
            source: std::io::Error::from(e),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_a_partial_config_parses() {
        SerialJoystickConfig::default().validate().unwrap();
        let c: SerialJoystickConfig = toml::from_str(
            "baud = 57600\npwm_period_ms = 10\n[pwm]\nmax_duty = 0.7\n[x]\nmin = 20\ncentre = 500\nmax = 1000\n",
        )
        .unwrap();
        assert_eq!(
            (c.baud, c.pwm_period_ms, c.pwm.max_duty, c.x.centre),
            (57600, 10, 0.7, 500)
        );
        assert_eq!(c.y, SerialJoystickConfig::default().y);
        assert!(c.y.invert, "the default axes are inverted");
        c.validate().unwrap();
        assert!(
            toml::from_str::<SerialJoystickConfig>("bauds = 1").is_err(),
            "unknown fields are refused"
        );
    }

    /// The settings shown in the protocol document are the real defaults.
    #[test]
    fn the_documented_settings_are_the_defaults() {
        let doc = include_str!("../../../../deploy/haptic-joystick-protocol.md");
        let block = doc
            .split("```toml\n")
            .nth(1)
            .and_then(|rest| rest.split("```").next())
            .expect("a toml block in the document");
        let c: SerialJoystickConfig = toml::from_str(block).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c, SerialJoystickConfig::default());
    }

    #[test]
    fn bad_numbers_are_refused_naming_the_field() {
        let e = |c: SerialJoystickConfig| c.validate().unwrap_err().to_string();
        let d = SerialJoystickConfig::default;
        assert!(
            e(SerialJoystickConfig {
                pwm_period_ms: 200,
                ..d()
            })
            .contains("pwm_period_ms")
        );
        assert!(e(SerialJoystickConfig { watchdog_ms: 20, ..d() }).contains("watchdog_ms"));
        assert!(
            e(SerialJoystickConfig {
                silent_after_ms: 0,
                ..d()
            })
            .contains("silent_after_ms")
        );
        // Too long is refused too: a silent device must release the
        // deadman soon, and a huge period must not overflow a deadline.
        assert!(
            e(SerialJoystickConfig {
                silent_after_ms: 5_000,
                ..d()
            })
            .contains("silent_after_ms = 5000 is outside 10…1000 ms")
        );
        assert!(
            e(SerialJoystickConfig {
                hold_duty_ms: u64::MAX,
                ..d()
            })
            .contains("hold_duty_ms")
        );
        assert!(
            e(SerialJoystickConfig {
                pwm_period_ms: u64::MAX,
                ..d()
            })
            .contains("pwm_period_ms")
        );
        let mut bad_axis = d();
        bad_axis.y.centre = 5000;
        assert!(e(bad_axis).contains("serial joystick y"));
        let mut bad_pwm = d();
        bad_pwm.pwm.max_duty = 2.0;
        assert!(e(bad_pwm).contains("pwm.max_duty"));
    }

    #[test]
    fn port_errors_tell_the_user_what_to_do() {
        let p = Path::new("/dev/ttyACM7");
        let err = |kind| port_error(p, serialport::Error::new(kind, "x")).to_string();
        let denied = err(serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied));
        assert!(
            denied.contains("/dev/ttyACM7") && denied.contains("dialout"),
            "{denied}"
        );
        let missing = err(serialport::ErrorKind::Io(std::io::ErrorKind::NotFound));
        assert!(missing.contains("/dev/ttyACM7"), "{missing}");
        let busy = err(serialport::ErrorKind::NoDevice);
        assert!(busy.contains("in use"), "{busy}");
    }

    #[test]
    fn a_missing_port_is_not_found() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ttyACM-none");
        let e = open(&path, &SerialJoystickConfig::default()).err().unwrap();
        assert!(matches!(e, DeviceError::NotFound(_)), "{e}");
    }
}
