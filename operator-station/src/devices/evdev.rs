//! evdev glue: any Linux joystick or gamepad (`/dev/input/event*`) as X_m,
//! with τ_b as a force-feedback effect where it has one.
//!
//! Two threads per device, each behind a small trait so that tests run them
//! on fakes ([`Backend`], [`EventSource`], [`ForceDevice`]):
//!
//! - the **reader** waits for events (poll with a 100 ms timeout, so it can
//!   be stopped) and feeds the pure [`JoystickState`] behind a mutex, which
//!   [`EvdevInput::sample`] reads. When reading fails (unplugged) it marks
//!   the joystick disconnected — deadman released, stick zero — and looks
//!   for the same path, or name, every 500 ms until it is back. That is
//!   polling, not udev monitoring, on purpose: udev events need libudev, a
//!   system library this project does not depend on, and half a second is
//!   quick enough for a person re-plugging a cable.
//! - the **force** thread ticks every 10 ms and lets the pure
//!   [`ForceUpdater`] decide whether to update, refresh or stop the one
//!   effect it owns on its own read/write handle (see [`super::force`] for
//!   the rate). [`EvdevForce::render`] and [`EvdevForce::release`] only
//!   store the newest torque, so the GPP loop never waits on a device.
//!   On unplug, stale feedback, release and exit the force stops; on unplug
//!   and exit the effect is erased (and the kernel erases whatever a closed
//!   file left behind, so even a killed process leaves no force applied).

use std::fs::{File, OpenOptions};
use std::io;
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use evdev::{
    AbsoluteAxisCode, Device, EventType, FFEffect, FFEffectCode, FFEffectData, FFEffectKind, FFEnvelope, FFReplay,
    FFTrigger, KeyCode,
};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};

use super::DeviceError;
use super::force::{
    EFFECT_LENGTH_MS, FfCommand, FfEffect, ForceKind, ForceMapping, ForceUpdater, Rendered, UpdatePolicy,
};
use super::joystick::{
    AxisMap, CalibrationRecorder, JoystickConfig, JoystickEvent, JoystickMap, JoystickState, JoystickStatus,
    ReportedRange, SnippetAxes, restatement,
};
use super::listing::{self, Access, AxisInfo, Candidate, DeviceId, DeviceInfo, Selector};
use crate::haptics::HapticSink;
use crate::input::{InputSource, Sample, View};
use crate::link::Torque;

/// Where event devices live.
pub const INPUT_DIR: &str = "/dev/input";
/// How often an unplugged device is looked for (s).
pub const RESCAN_S: f64 = 0.5;
/// The reader's longest wait for events, so that it notices being stopped.
const READ_TIMEOUT: Duration = Duration::from_millis(100);
/// The force thread's tick: the most often an effect is updated.
const FORCE_TICK: Duration = Duration::from_millis(10);

/// Finding and opening devices: evdev for real, fakes in tests.
pub trait Backend: Send + Sync {
    /// The device file a selector means now.
    fn find(&self, selector: &Selector) -> Result<PathBuf, DeviceError>;
    /// What the device at `path` is and has.
    fn describe(&self, path: &Path) -> Result<DeviceInfo, DeviceError>;
    /// Opens `path` for reading; also returns its current state as events
    /// (the mapped axes, the deadman button, a `Sync`).
    fn open_events(
        &self,
        path: &Path,
        map: &JoystickMap,
    ) -> Result<(Box<dyn EventSource>, Vec<JoystickEvent>), DeviceError>;
    /// Opens `path` for force output.
    fn open_force(&self, path: &Path) -> Result<Box<dyn ForceDevice>, DeviceError>;
}

/// One open device's input events.
pub trait EventSource: Send {
    /// Waits up to `timeout`; an empty batch when nothing came, an error
    /// when the device is gone.
    fn wait(&mut self, timeout: Duration) -> io::Result<Vec<JoystickEvent>>;
}

/// One open device's single force effect. Dropping it erases the effect.
pub trait ForceDevice: Send {
    /// Uploads (the first time) or updates the effect, then plays it.
    fn set(&mut self, effect: &FfEffect) -> io::Result<()>;
    /// Stops the effect; it stays uploaded.
    fn stop(&mut self) -> io::Result<()>;
}

/// Opens the joystick `selector` names (a path, or a name: exact, else a
/// case-insensitive part) with `config`: the input, and the force sink if
/// the device renders force (`None`, with a warning, when it has none or
/// `force = "off"`).
pub fn open(selector: &str, config: &JoystickConfig) -> Result<(EvdevInput, Option<EvdevForce>), DeviceError> {
    open_with(Arc::new(EvdevBackend), &Selector::parse(selector), config)
}

/// [`open`] on any backend.
pub fn open_with(
    backend: Arc<dyn Backend>,
    selector: &Selector,
    config: &JoystickConfig,
) -> Result<(EvdevInput, Option<EvdevForce>), DeviceError> {
    let path = backend.find(selector)?;
    let info = backend.describe(&path)?;
    let (map, kind) = resolve(config, &info)?;
    let device_name = info.name.clone().unwrap_or_else(|| path.display().to_string());
    let force_device = match kind {
        // Force output needs write access; input alone would not.
        Some(_) => Some(backend.open_force(&path).map_err(|e| match e {
            DeviceError::PermissionDenied { path } if info.access == Access::ReadOnly => {
                DeviceError::NoWriteAccess { path }
            }
            other => other,
        })?),
        None => {
            if config.force != super::force::ForceMode::Off {
                tracing::warn!(device = %device_name, "the device has no force feedback: τ_b is shown on the status line only");
            }
            None
        }
    };
    let (source, initial) = backend.open_events(&path, &map)?;
    let clock = Instant::now();
    let mut joystick = JoystickState::new(map, 0.0);
    for e in initial {
        joystick.handle(0.0, e);
    }
    let shared = Arc::new(Mutex::new(Shared {
        joystick,
        generation: 1,
        path: Some(path.clone()),
        latest: None,
        stats: ForceStats::default(),
    }));
    let description = format!(
        "evdev `{device_name}` at {} (deadman {}, force {})",
        path.display(),
        key_name(map.deadman),
        match kind {
            Some(ForceKind::Constant) => "constant",
            Some(ForceKind::Rumble) => "rumble",
            None => "none",
        }
    );
    let reader = Reader {
        backend: backend.clone(),
        selector: selector.clone(),
        map,
        source: Some(source),
        next_scan_s: 0.0,
        shared: shared.clone(),
        device_name: device_name.clone(),
        expected_name: info.name.clone(),
        last_scan_error: None,
    };
    let input = EvdevInput::start(reader, shared.clone(), clock, description)?;
    let force = match (kind, force_device) {
        (Some(kind), Some(device)) => Some(EvdevForce::start(
            ForceLoop::new(backend, kind, mapping(config), shared, Some((1, device))),
            clock,
        )?),
        _ => None,
    };
    Ok((input, force))
}

/// The force mapping a configuration asks for.
pub fn mapping(config: &JoystickConfig) -> ForceMapping {
    ForceMapping {
        gain: config.force_gain,
        invert_forward: config.invert_force_forward,
        invert_left: config.invert_force_left,
    }
}

/// The configuration resolved against a device: the axis map and the
/// force kind, or what the device lacks.
pub fn resolve(config: &JoystickConfig, info: &DeviceInfo) -> Result<(JoystickMap, Option<ForceKind>), DeviceError> {
    let device = || {
        format!(
            "{} ({})",
            info.name.as_deref().unwrap_or("the device"),
            info.path.display()
        )
    };
    let axis = |c: &super::joystick::AxisConfig| -> Result<AxisMap, DeviceError> {
        let code = axis_code(&c.axis)?;
        let reported = info.axes.iter().find(|a| a.code == code);
        if reported.is_none() {
            let has: Vec<&str> = info.axes.iter().map(|a| a.name.as_str()).collect();
            return Err(DeviceError::Missing {
                device: device(),
                what: format!("axis {} (it has: {})", c.axis, list_or_none(&has)),
            });
        }
        let calibration = c.calibration(reported.map(|a| ReportedRange {
            min: a.min,
            max: a.max,
            flat: a.flat,
        }))?;
        Ok(AxisMap { code, calibration })
    };
    let forward = axis(&config.forward)?;
    let left = axis(&config.left)?;
    let has_button = |code: u16| info.buttons.iter().any(|(c, _)| *c == code);
    let deadman = match &config.deadman {
        Some(name) => {
            let code = button_code(name)?;
            if !has_button(code) {
                return Err(DeviceError::Missing {
                    device: device(),
                    what: format!("deadman button {name} (set `deadman` in [joystick] to one of its buttons)"),
                });
            }
            code
        }
        None => DEADMAN_DEFAULTS
            .iter()
            .map(|k| k.code())
            .find(|&c| has_button(c))
            .ok_or_else(|| DeviceError::Missing {
                device: device(),
                what: "BTN_TRIGGER, BTN_TR or BTN_SOUTH for the deadman (set `deadman` in [joystick])".into(),
            })?,
    };
    let has_ff = |name: &str| info.ff.iter().any(|f| f == name);
    let kind = config
        .force
        .choose(has_ff("FF_CONSTANT"), has_ff("FF_RUMBLE"))
        .map_err(|what| DeviceError::Missing {
            device: device(),
            what: format!("{what} (set force = \"auto\", \"rumble\" or \"off\" in [joystick])"),
        })?;
    Ok((JoystickMap { forward, left, deadman }, kind))
}

/// Checks a `[joystick]` table without a device, when the configuration is
/// read: names resolve, the gain is 0…1, ranges given in full are valid.
pub fn check_config(config: &JoystickConfig) -> Result<(), DeviceError> {
    for axis in [&config.forward, &config.left] {
        axis_code(&axis.axis)?;
        if axis.min.is_some() && axis.max.is_some() {
            axis.calibration(None)?;
        } else {
            // The range comes from the driver; the rest can be checked now.
            axis.calibration(Some(ReportedRange {
                min: -1000,
                max: 1000,
                flat: 0,
            }))
            .map(|_| ())
            .or_else(|e| match e {
                DeviceError::Calibration {
                    source: super::calibration::CalibrationError::Range { .. },
                    ..
                } => Ok(()),
                other => Err(other),
            })?;
        }
    }
    if let Some(name) = &config.deadman {
        button_code(name)?;
    }
    if !(config.force_gain.is_finite() && (0.0..=1.0).contains(&config.force_gain)) {
        return Err(DeviceError::Config {
            field: "force_gain",
            why: format!("{} is outside 0…1 (1 is the device's full force)", config.force_gain),
        });
    }
    Ok(())
}

/// The deadman when none is configured, in order: a joystick's trigger, a
/// gamepad's right shoulder, a gamepad's south face button.
pub const DEADMAN_DEFAULTS: [KeyCode; 3] = [KeyCode::BTN_TRIGGER, KeyCode::BTN_TR, KeyCode::BTN_SOUTH];

/// An axis by evdev name (`ABS_Y`) or number.
pub fn axis_code(name: &str) -> Result<u16, DeviceError> {
    name.parse::<AbsoluteAxisCode>()
        .map(|c| c.0)
        .ok()
        .or_else(|| number(name))
        .ok_or_else(|| DeviceError::UnknownCode {
            what: "axis",
            name: name.to_owned(),
            example: "ABS_Y",
        })
}

/// A button by evdev name (`BTN_TRIGGER`) or number.
pub fn button_code(name: &str) -> Result<u16, DeviceError> {
    name.parse::<KeyCode>()
        .map(|c| c.code())
        .ok()
        .or_else(|| number(name))
        .ok_or_else(|| DeviceError::UnknownCode {
            what: "button",
            name: name.to_owned(),
            example: "BTN_TRIGGER",
        })
}

fn number(text: &str) -> Option<u16> {
    match text.strip_prefix("0x") {
        Some(hex) => u16::from_str_radix(hex, 16).ok(),
        None => text.parse().ok(),
    }
}

/// The evdev name of an axis code.
pub fn axis_name(code: u16) -> String {
    format!("{:?}", AbsoluteAxisCode(code))
}

/// The evdev name of a button code.
pub fn key_name(code: u16) -> String {
    format!("{:?}", KeyCode::new(code))
}

fn list_or_none(items: &[&str]) -> String {
    if items.is_empty() {
        "none".into()
    } else {
        items.join(", ")
    }
}

/// Everything under `/dev/input`, for `operator-station devices`.
#[derive(Debug, Clone)]
pub struct DeviceList {
    /// `/dev/input` exists.
    pub dir_exists: bool,
    /// Each `event*` file, in number order.
    pub devices: Vec<DeviceInfo>,
}

/// Lists every `/dev/input/event*` device, including those this user may
/// not open.
pub fn list_devices() -> DeviceList {
    let dir = Path::new(INPUT_DIR);
    DeviceList {
        dir_exists: dir.is_dir(),
        devices: event_paths(dir).iter().map(|p| describe(p)).collect(),
    }
}

/// What `test-force` did.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceTest {
    /// The device's name.
    pub device: String,
    /// Its file.
    pub path: PathBuf,
    /// The effect kind used.
    pub kind: ForceKind,
    /// The effect as sent.
    pub effect: FfEffect,
    /// How long it played (s).
    pub seconds: f64,
    /// What the force thread did.
    pub stats: ForceStats,
}

/// What `test-force` plays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceTestSpec {
    /// Direction on the stick (degrees): 0 forward, 90 left.
    pub direction_deg: f64,
    /// |τ_b|, 0…1.
    pub level: f64,
    /// How long (s, at most 60).
    pub seconds: f64,
}

/// Plays τ_b = `level` along `direction_deg` for `seconds` through the same
/// force path as `drive`, then stops and erases it; `announce` hears the
/// device's name just before the force starts. `force = "off"` in `config`
/// is read as `auto` here.
pub fn test_force(
    selector: &str,
    config: &JoystickConfig,
    spec: ForceTestSpec,
    announce: &mut dyn FnMut(&str),
) -> Result<ForceTest, DeviceError> {
    test_force_with(
        Arc::new(EvdevBackend),
        &Selector::parse(selector),
        config,
        spec,
        announce,
    )
}

/// [`test_force`] on any backend.
pub fn test_force_with(
    backend: Arc<dyn Backend>,
    selector: &Selector,
    config: &JoystickConfig,
    spec: ForceTestSpec,
    announce: &mut dyn FnMut(&str),
) -> Result<ForceTest, DeviceError> {
    let ForceTestSpec {
        direction_deg,
        level,
        seconds,
    } = spec;
    let path = backend.find(selector)?;
    let info = backend.describe(&path)?;
    let device = info.name.clone().unwrap_or_else(|| path.display().to_string());
    let has_ff = |name: &str| info.ff.iter().any(|f| f == name);
    let mode = match config.force {
        super::force::ForceMode::Off => super::force::ForceMode::Auto,
        m => m,
    };
    let kind = mode
        .choose(has_ff("FF_CONSTANT"), has_ff("FF_RUMBLE"))
        .map_err(|what| DeviceError::Missing {
            device: device.clone(),
            what: what.into(),
        })?
        .ok_or_else(|| DeviceError::Missing {
            device: device.clone(),
            what: "force feedback (neither FF_CONSTANT nor FF_RUMBLE)".into(),
        })?;
    let force_device = backend.open_force(&path)?;
    let level = if level.is_finite() { level.clamp(0.0, 1.0) } else { 0.0 };
    let angle = direction_deg.to_radians();
    let torque = Torque {
        tau: [level * angle.cos(), level * angle.sin()],
        saturated: level >= 1.0,
        fade: 1.0,
    };
    let mapping = mapping(config);
    let shared = Arc::new(Mutex::new(Shared {
        joystick: JoystickState::new(
            JoystickMap {
                forward: placeholder_axis(),
                left: placeholder_axis(),
                deadman: 0,
            },
            0.0,
        ),
        generation: 1,
        path: Some(path.clone()),
        latest: None,
        stats: ForceStats::default(),
    }));
    announce(&device);
    let clock = Instant::now();
    let mut sink = EvdevForce::start(
        ForceLoop::new(backend, kind, mapping, shared.clone(), Some((1, force_device))),
        clock,
    )?;
    let seconds = if seconds.is_finite() {
        seconds.clamp(0.0, 60.0)
    } else {
        0.0
    };
    let end = clock + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        sink.render(&torque);
        std::thread::sleep(Duration::from_millis(50).min(end.saturating_duration_since(Instant::now())));
    }
    sink.release();
    // Joins the force thread, which stops the effect and erases it.
    drop(sink);
    let stats = lock(&shared).map(|s| s.stats.clone()).unwrap_or_default();
    Ok(ForceTest {
        device,
        path,
        kind,
        effect: mapping.effect(kind, &torque),
        seconds,
        stats,
    })
}

fn placeholder_axis() -> AxisMap {
    AxisMap {
        code: 0,
        calibration: super::calibration::AxisCalibration::from_range(-1, 1),
    }
}

/// Records axis ranges while the user moves the stick for `seconds`, then
/// returns a `[joystick]` TOML snippet for `config`'s axes. `progress` hears
/// what to do and when.
pub fn calibrate(
    selector: &str,
    config: &JoystickConfig,
    seconds: f64,
    progress: &mut dyn FnMut(&str),
) -> Result<String, DeviceError> {
    let selector = Selector::parse(selector);
    let backend = EvdevBackend;
    let path = backend.find(&selector)?;
    let info = backend.describe(&path)?;
    let device = info.name.clone().unwrap_or_else(|| path.display().to_string());
    let forward = axis_code(&config.forward.axis)?;
    let left = axis_code(&config.left.axis)?;
    for (code, name) in [(forward, &config.forward.axis), (left, &config.left.axis)] {
        if !info.axes.iter().any(|a| a.code == code) {
            return Err(DeviceError::Missing {
                device: device.clone(),
                what: format!("axis {name}"),
            });
        }
    }
    let mut recorder = CalibrationRecorder::new(info.axes.iter().map(|a| (a.code, a.value)));
    // Calibration records only what the stick does: nothing is restated.
    let mut source = EvdevEvents {
        device: open_device(&path, false)?,
        map: None,
    };
    progress(&format!(
        "Calibrating `{device}` ({}): the rest points are where the axes are now.\n\
         Move the stick to every end, slowly, for {seconds:.0} s; press the button you want as the deadman.",
        path.display()
    ));
    // NaN reads as the shortest recording rather than a panic.
    let end = Instant::now() + Duration::try_from_secs_f64(seconds.clamp(1.0, 600.0)).unwrap_or(Duration::from_secs(1));
    while Instant::now() < end {
        let events = source.wait(READ_TIMEOUT).map_err(|e| DeviceError::io(&path, e))?;
        for e in &events {
            recorder.observe(e);
        }
    }
    let deadman = config.deadman.clone().or_else(|| recorder.first_button().map(key_name));
    let axes = SnippetAxes {
        forward: (forward, &config.forward.axis, config.forward.invert),
        left: (left, &config.left.axis, config.left.invert),
        dead_zone: super::calibration::DEFAULT_DEAD_ZONE,
    };
    let mut text = recorder
        .snippet(&axes, deadman.as_deref())
        .map_err(|missing| DeviceError::Missing {
            device: device.clone(),
            what: format!(
                "movement both ways on {} during calibration (move the stick to every end)",
                missing.join(" and ")
            ),
        })?;
    let others: Vec<String> = info
        .axes
        .iter()
        .filter(|a| a.code != forward && a.code != left)
        .filter_map(|a| {
            recorder
                .calibration(a.code, 0.0)
                .map(|c| format!("# {}: min {} centre {} max {}", a.name, c.min, c.centre, c.max))
        })
        .collect();
    if !others.is_empty() {
        text.push_str("\n# Other axes that moved (use one with `axis = \"…\"` above):\n");
        text.push_str(&others.join("\n"));
        text.push('\n');
    }
    Ok(text)
}

/// The joystick as an [`InputSource`]: the newest state the reader thread
/// has seen. Dropping it stops the reader.
pub struct EvdevInput {
    shared: Arc<Mutex<Shared>>,
    clock: Instant,
    description: String,
    stop: Arc<AtomicBool>,
    reader: Option<JoinHandle<()>>,
}

impl EvdevInput {
    fn start(
        mut reader: Reader,
        shared: Arc<Mutex<Shared>>,
        clock: Instant,
        description: String,
    ) -> Result<EvdevInput, DeviceError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("evdev-reader".into())
            .spawn(move || {
                let now = || clock.elapsed().as_secs_f64();
                while !flag.load(Ordering::Relaxed) {
                    if let Some(pause) = reader.step(&now) {
                        std::thread::sleep(pause.min(READ_TIMEOUT));
                    }
                }
            })
            .map_err(|e| DeviceError::Io {
                path: "evdev reader thread".into(),
                source: e,
            })?;
        Ok(EvdevInput {
            shared,
            clock,
            description,
            stop,
            reader: Some(handle),
        })
    }

    /// Connected or unplugged, and the deadman's state.
    pub fn status(&self) -> JoystickStatus {
        let now = self.clock.elapsed().as_secs_f64();
        lock(&self.shared).map_or(JoystickStatus::Unplugged { for_s: 0.0 }, |s| s.joystick.status(now))
    }
}

impl InputSource for EvdevInput {
    fn describe(&self) -> String {
        self.description.clone()
    }

    /// The reader's clock dates the events; `now_s` is not needed.
    fn sample(&mut self, _now_s: f64, _view: &View) -> Sample {
        // A poisoned lock means a thread died mid-update: no deadman.
        let stick = lock(&self.shared).map(|s| s.joystick.stick()).unwrap_or_default();
        Sample {
            stick,
            ..Sample::default()
        }
    }
}

impl Drop for EvdevInput {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.reader.take() {
            let _ = h.join();
        }
    }
}

/// What the force thread has done, for `test-force` and tests.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ForceStats {
    /// Effects uploaded or updated and played.
    pub sets: u64,
    /// Stops.
    pub stops: u64,
    /// Effects erased (device dropped with one uploaded).
    pub closes: u64,
    /// Errors, newest last (at most 8).
    pub errors: Vec<String>,
}

impl ForceStats {
    fn error(&mut self, e: String) {
        if self.errors.len() == 8 {
            self.errors.remove(0);
        }
        self.errors.push(e);
    }
}

/// τ_b to the device's motors, as a [`HapticSink`]. Dropping it stops the
/// force thread, which stops and erases the effect.
pub struct EvdevForce {
    shared: Arc<Mutex<Shared>>,
    clock: Instant,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EvdevForce {
    fn start(mut force: ForceLoop, clock: Instant) -> Result<EvdevForce, DeviceError> {
        let shared = force.shared.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("evdev-force".into())
            .spawn(move || {
                let mut deadline = Instant::now();
                loop {
                    let stopping = flag.load(Ordering::Relaxed);
                    force.tick(clock.elapsed().as_secs_f64(), stopping);
                    if stopping {
                        break;
                    }
                    deadline += FORCE_TICK;
                    let now = Instant::now();
                    if deadline > now {
                        std::thread::sleep(deadline - now);
                    } else {
                        deadline = now;
                    }
                }
                force.finish();
            })
            .map_err(|e| DeviceError::Io {
                path: "evdev force thread".into(),
                source: e,
            })?;
        Ok(EvdevForce {
            shared,
            clock,
            stop,
            thread: Some(thread),
        })
    }

    /// What the force thread has done so far.
    pub fn stats(&self) -> ForceStats {
        lock(&self.shared).map(|s| s.stats.clone()).unwrap_or_default()
    }
}

impl HapticSink for EvdevForce {
    fn render(&mut self, torque: &Torque) {
        let at_s = self.clock.elapsed().as_secs_f64();
        if let Some(mut s) = lock(&self.shared) {
            s.latest = Some(Rendered { torque: *torque, at_s });
        }
    }

    fn release(&mut self) {
        if let Some(mut s) = lock(&self.shared) {
            s.latest = None;
        }
    }
}

impl Drop for EvdevForce {
    fn drop(&mut self) {
        self.release();
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.thread.take() {
            let _ = h.join();
        }
    }
}

/// What the reader, the force thread and the two handles share.
struct Shared {
    joystick: JoystickState,
    /// Counts (re)connections: a force handle of an older one is dead.
    generation: u64,
    /// The device file, `None` while unplugged.
    path: Option<PathBuf>,
    /// The newest torque rendered; `None` when released.
    latest: Option<Rendered>,
    stats: ForceStats,
}

/// The lock, or `None` if a thread panicked holding it; callers then act
/// as if released (no deadman, no force).
fn lock(shared: &Mutex<Shared>) -> Option<MutexGuard<'_, Shared>> {
    shared.lock().ok()
}

/// The reader thread's work, one step at a time.
struct Reader {
    backend: Arc<dyn Backend>,
    selector: Selector,
    map: JoystickMap,
    source: Option<Box<dyn EventSource>>,
    next_scan_s: f64,
    shared: Arc<Mutex<Shared>>,
    /// The name, for logs.
    device_name: String,
    /// The name the device had when opened: only that device comes back.
    expected_name: Option<String>,
    last_scan_error: Option<String>,
}

impl Reader {
    /// Waits for events (or looks for the unplugged device) once; returns
    /// how long to pause when it did not wait itself.
    fn step(&mut self, now: &dyn Fn() -> f64) -> Option<Duration> {
        if let Some(source) = &mut self.source {
            let batch = source.wait(READ_TIMEOUT);
            let t = now();
            let Some(mut s) = lock(&self.shared) else {
                return Some(READ_TIMEOUT);
            };
            match batch {
                Ok(events) => {
                    for e in events {
                        s.joystick.handle(t, e);
                    }
                    None
                }
                Err(e) => {
                    s.joystick.handle(t, JoystickEvent::Disconnected);
                    s.path = None;
                    drop(s);
                    self.source = None;
                    self.next_scan_s = t + RESCAN_S;
                    tracing::warn!(
                        device = %self.device_name,
                        error = %e,
                        "joystick unplugged: deadman released, the robot stops; plug it back in, then release and press the deadman"
                    );
                    Some(Duration::from_secs_f64(RESCAN_S))
                }
            }
        } else {
            let t = now();
            if t < self.next_scan_s {
                return Some(Duration::from_secs_f64(self.next_scan_s - t));
            }
            let found = self.backend.find(&self.selector).and_then(|path| {
                // eventN numbers are reused: the file may now be another device.
                let info = self.backend.describe(&path)?;
                if info.name != self.expected_name {
                    return Err(DeviceError::Missing {
                        device: path.display().to_string(),
                        what: format!(
                            "the name `{}` (it is now `{}`): still waiting for the joystick",
                            self.device_name,
                            info.name.as_deref().unwrap_or("")
                        ),
                    });
                }
                self.backend.open_events(&path, &self.map).map(|o| (path, o))
            });
            match found {
                Ok((path, (source, initial))) => {
                    let t = now();
                    let Some(mut s) = lock(&self.shared) else {
                        return Some(READ_TIMEOUT);
                    };
                    s.joystick.handle(t, JoystickEvent::Reconnected);
                    for e in initial {
                        s.joystick.handle(t, e);
                    }
                    s.generation += 1;
                    s.path = Some(path.clone());
                    drop(s);
                    self.source = Some(source);
                    self.last_scan_error = None;
                    tracing::warn!(
                        device = %self.device_name,
                        path = %path.display(),
                        "joystick back: release and press the deadman to drive again"
                    );
                    None
                }
                Err(e) => {
                    let text = e.to_string();
                    if self.last_scan_error.as_deref() != Some(text.as_str()) {
                        // NotFound is the normal state while unplugged; say anything else.
                        if !matches!(e, DeviceError::NotFound(_)) {
                            tracing::warn!(device = %self.device_name, error = %text, "joystick not usable yet");
                        }
                        self.last_scan_error = Some(text);
                    }
                    self.next_scan_s = t + RESCAN_S;
                    Some(Duration::from_secs_f64(RESCAN_S))
                }
            }
        }
    }
}

/// The force thread's work, one tick at a time.
struct ForceLoop {
    backend: Arc<dyn Backend>,
    updater: ForceUpdater,
    device: Option<(u64, Box<dyn ForceDevice>)>,
    /// The connection whose force handle failed: not retried until the
    /// next one.
    failed: Option<u64>,
    shared: Arc<Mutex<Shared>>,
}

impl ForceLoop {
    fn new(
        backend: Arc<dyn Backend>,
        kind: ForceKind,
        mapping: ForceMapping,
        shared: Arc<Mutex<Shared>>,
        device: Option<(u64, Box<dyn ForceDevice>)>,
    ) -> ForceLoop {
        ForceLoop {
            backend,
            updater: ForceUpdater::new(kind, mapping, UpdatePolicy::default()),
            device,
            failed: None,
            shared,
        }
    }

    /// One tick at `now_s`; `stopping`: the sink is being dropped.
    fn tick(&mut self, now_s: f64, stopping: bool) {
        let (generation, path, latest) = match lock(&self.shared) {
            Some(s) => (s.generation, s.path.clone(), s.latest),
            None => (0, None, None),
        };
        let latest = if stopping { None } else { latest };
        // A handle from before an unplug is dead; so is the device.
        if self
            .device
            .as_ref()
            .is_some_and(|(g, _)| *g != generation || path.is_none())
        {
            self.close();
        }
        if self.device.is_none()
            && !stopping
            && self.failed != Some(generation)
            && let Some(path) = &path
        {
            match self.backend.open_force(path) {
                Ok(d) => self.device = Some((generation, d)),
                Err(e) => {
                    tracing::warn!(error = %e, "force output unavailable until the joystick is replugged");
                    self.record(|s| s.error(e.to_string()));
                    self.failed = Some(generation);
                }
            }
        }
        let Some((_, device)) = self.device.as_mut() else {
            self.updater.lost();
            return;
        };
        let Some(command) = self.updater.step(now_s, latest.as_ref()) else {
            return;
        };
        let result = match command {
            FfCommand::Set(effect) => device.set(&effect),
            FfCommand::Stop => device.stop(),
        };
        match result {
            Ok(()) => self.record(|s| match command {
                FfCommand::Set(_) => s.sets += 1,
                FfCommand::Stop => s.stops += 1,
            }),
            Err(e) => {
                tracing::warn!(error = %e, "force output failed: effect dropped");
                self.record(|s| s.error(e.to_string()));
                self.failed = Some(generation);
                self.close();
            }
        }
    }

    /// Stops a playing force and erases the effect.
    fn finish(&mut self) {
        if let Some((_, device)) = self.device.as_mut()
            && self.updater.playing()
        {
            match device.stop() {
                Ok(()) => self.record(|s| s.stops += 1),
                Err(e) => self.record(|s| s.error(e.to_string())),
            }
        }
        self.close();
    }

    /// Drops the handle, which erases its effect.
    fn close(&mut self) {
        if self.device.take().is_some() {
            self.record(|s| s.closes += 1);
        }
        self.updater.lost();
    }

    fn record(&self, f: impl FnOnce(&mut ForceStats)) {
        if let Some(mut s) = lock(&self.shared) {
            f(&mut s.stats);
        }
    }
}

/// The real thing.
struct EvdevBackend;

impl Backend for EvdevBackend {
    fn find(&self, selector: &Selector) -> Result<PathBuf, DeviceError> {
        match selector {
            Selector::Path(path) => {
                // `exists` follows links: a by-id link to an unplugged device is dangling.
                if path.exists() {
                    Ok(path.clone())
                } else {
                    Err(DeviceError::NotFound(path.display().to_string()))
                }
            }
            Selector::Name(name) => listing::select(&candidates(Path::new(INPUT_DIR)), name),
        }
    }

    fn describe(&self, path: &Path) -> Result<DeviceInfo, DeviceError> {
        let info = describe(path);
        match &info.access {
            Access::Denied => Err(DeviceError::PermissionDenied { path: path.into() }),
            Access::Failed(why) => Err(DeviceError::Io {
                path: path.into(),
                source: io::Error::other(why.clone()),
            }),
            Access::ReadWrite | Access::ReadOnly => Ok(info),
        }
    }

    fn open_events(
        &self,
        path: &Path,
        map: &JoystickMap,
    ) -> Result<(Box<dyn EventSource>, Vec<JoystickEvent>), DeviceError> {
        let device = open_device(path, false)?;
        let initial = kernel_state(&device, map, true).map_err(|e| DeviceError::io(path, e))?;
        Ok((
            Box::new(EvdevEvents {
                device,
                map: Some(*map),
            }),
            initial,
        ))
    }

    fn open_force(&self, path: &Path) -> Result<Box<dyn ForceDevice>, DeviceError> {
        let mut device = open_device(path, true)?;
        // FF_GAIN is device-wide and outlives us; full gain makes
        // `force_gain` the only scaling, whatever another program left.
        if device
            .supported_ff()
            .is_some_and(|ff| ff.contains(FFEffectCode::FF_GAIN))
            && let Err(e) = device.set_ff_gain(u16::MAX)
        {
            tracing::warn!(path = %path.display(), error = %e, "cannot set the force-feedback gain");
        }
        Ok(Box::new(EvdevEffect { effect: None, device }))
    }
}

/// Opens a device file read-only or read/write, errors said plainly.
fn open_device(path: &Path, write: bool) -> Result<Device, DeviceError> {
    let file: File = OpenOptions::new()
        .read(true)
        .write(write)
        .open(path)
        .map_err(|e| DeviceError::io(path, e))?;
    Device::from_fd(file.into()).map_err(|e| DeviceError::io(path, e))
}

/// Every `event*` file in `dir`, in number order.
fn event_paths(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut paths: Vec<(u32, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter_map(|e| {
            let name = e.file_name();
            let n = name.to_str()?.strip_prefix("event")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    paths.sort();
    paths.into_iter().map(|(_, p)| p).collect()
}

/// The device's name from sysfs, readable without opening the device.
fn sysfs_name(path: &Path) -> Option<String> {
    let node = path.file_name()?.to_str()?;
    let name = std::fs::read_to_string(Path::new("/sys/class/input").join(node).join("device/name")).ok()?;
    Some(name.trim().to_owned())
}

fn candidates(dir: &Path) -> Vec<Candidate> {
    event_paths(dir)
        .into_iter()
        .filter_map(|path| match open_device(&path, false) {
            Ok(d) => Some(Candidate {
                name: d.name().map(str::to_owned),
                path,
                denied: false,
            }),
            Err(DeviceError::PermissionDenied { .. }) => Some(Candidate {
                name: sysfs_name(&path),
                path,
                denied: true,
            }),
            Err(_) => None,
        })
        .collect()
}

/// Everything about one device file this user can find out.
fn describe(path: &Path) -> DeviceInfo {
    let empty = |access| DeviceInfo {
        path: path.into(),
        name: sysfs_name(path),
        access,
        id: None,
        axes: Vec::new(),
        buttons: Vec::new(),
        ff: Vec::new(),
        max_effects: 0,
    };
    let (device, access) = match open_device(path, true) {
        Ok(d) => (d, Access::ReadWrite),
        Err(DeviceError::PermissionDenied { .. }) => match open_device(path, false) {
            Ok(d) => (d, Access::ReadOnly),
            Err(DeviceError::PermissionDenied { .. }) => return empty(Access::Denied),
            Err(e) => return empty(Access::Failed(e.to_string())),
        },
        Err(e) => return empty(Access::Failed(e.to_string())),
    };
    let id = device.input_id();
    let axes = device
        .get_absinfo()
        .map(|axes| {
            axes.map(|(code, a)| AxisInfo {
                code: code.0,
                name: format!("{code:?}"),
                min: a.minimum(),
                max: a.maximum(),
                flat: a.flat(),
                value: a.value(),
            })
            .collect()
        })
        .unwrap_or_default();
    let buttons = device
        .supported_keys()
        .map(|keys| keys.iter().map(|k| (k.code(), format!("{k:?}"))).collect())
        .unwrap_or_default();
    let ff = device
        .supported_ff()
        .map(|ff| ff.iter().map(|c| format!("{c:?}")).collect())
        .unwrap_or_default();
    DeviceInfo {
        path: path.into(),
        name: device.name().map(str::to_owned).or_else(|| sysfs_name(path)),
        access,
        id: Some(DeviceId {
            bus: id.bus_type().0,
            vendor: id.vendor(),
            product: id.product(),
        }),
        axes,
        buttons,
        ff,
        max_effects: device.max_ff_effects(),
    }
}

/// The mapped axes and the deadman as the kernel holds them now, as events
/// (see [`restatement`]).
fn kernel_state(device: &Device, map: &JoystickMap, presses: bool) -> io::Result<Vec<JoystickEvent>> {
    let abs = device.get_abs_state()?;
    let keys = device.get_key_state()?;
    let supported = device.supported_absolute_axes();
    let value = |code: u16| {
        supported
            .is_some_and(|s| s.contains(AbsoluteAxisCode(code)))
            .then(|| abs.get(usize::from(code)).map(|info| info.value))
            .flatten()
    };
    Ok(restatement(
        [
            (map.forward.code, value(map.forward.code)),
            (map.left.code, value(map.left.code)),
        ],
        (map.deadman, keys.contains(KeyCode::new(map.deadman))),
        presses,
    ))
}

/// A device's events through `poll` and evdev's `fetch_events` (which
/// resynchronises after the kernel drops events, `SYN_DROPPED`, but only on
/// the next read: a still stick sends none, so a quiet poll period restates
/// the kernel's state instead, and a release or a return to centre lost in
/// the overflow does not hold until the stick moves again).
struct EvdevEvents {
    device: Device,
    /// What to restate after a quiet poll period, if anything.
    map: Option<JoystickMap>,
}

impl EventSource for EvdevEvents {
    fn wait(&mut self, timeout: Duration) -> io::Result<Vec<JoystickEvent>> {
        {
            let ms = u16::try_from(timeout.as_millis()).unwrap_or(u16::MAX);
            let mut fds = [PollFd::new(self.device.as_fd(), PollFlags::POLLIN)];
            match poll(&mut fds, PollTimeout::from(ms)) {
                Ok(0) => {
                    return match &self.map {
                        Some(map) => kernel_state(&self.device, map, false),
                        None => Ok(Vec::new()),
                    };
                }
                Err(nix::errno::Errno::EINTR) => return Ok(Vec::new()),
                Ok(_) => {}
                Err(e) => return Err(e.into()),
            }
        }
        // Ready, or hung up: an unplugged device fails here with ENODEV.
        let events = self.device.fetch_events()?;
        Ok(events
            .filter_map(|e| match e.event_type() {
                EventType::ABSOLUTE => Some(JoystickEvent::Axis {
                    code: e.code(),
                    value: e.value(),
                }),
                EventType::KEY => Some(JoystickEvent::Button {
                    code: e.code(),
                    pressed: e.value() != 0,
                }),
                EventType::SYNCHRONIZATION if e.code() == evdev::SynchronizationCode::SYN_REPORT.0 => {
                    Some(JoystickEvent::Sync)
                }
                _ => None,
            })
            .collect())
    }
}

/// One effect on a read/write handle. Fields drop in order: the effect is
/// erased (`EVIOCRMFF`) before the handle closes.
struct EvdevEffect {
    effect: Option<FFEffect>,
    device: Device,
}

impl ForceDevice for EvdevEffect {
    fn set(&mut self, effect: &FfEffect) -> io::Result<()> {
        let (direction, kind) = match *effect {
            FfEffect::Constant { direction, level } => (
                direction,
                FFEffectKind::Constant {
                    level,
                    envelope: FFEnvelope {
                        attack_length: 0,
                        attack_level: 0,
                        fade_length: 0,
                        fade_level: 0,
                    },
                },
            ),
            FfEffect::Rumble { strong, weak } => (
                0,
                FFEffectKind::Rumble {
                    strong_magnitude: strong,
                    weak_magnitude: weak,
                },
            ),
        };
        let data = FFEffectData {
            direction,
            trigger: FFTrigger::default(),
            replay: FFReplay {
                length: EFFECT_LENGTH_MS,
                delay: 0,
            },
            kind,
        };
        let effect = match &mut self.effect {
            Some(e) => {
                e.update(data)?;
                e
            }
            None => self.effect.insert(self.device.upload_ff_effect(data)?),
        };
        // Playing again restarts the replay timer on every kind of driver,
        // not only on the memoryless ones an update already restarts.
        effect.play(1)
    }

    fn stop(&mut self) -> io::Result<()> {
        match &mut self.effect {
            Some(e) => e.stop(),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use super::*;
    use crate::devices::force::ForceMode;
    use crate::devices::joystick::DeadmanState;

    const ABS_X: u16 = 0x00;
    const ABS_Y: u16 = 0x01;
    const BTN_TRIGGER: u16 = 0x120;
    const BTN_TR: u16 = 0x137;

    /// A world of one fake device that tests plug, unplug and script.
    #[derive(Default)]
    struct World {
        present: bool,
        /// What each `wait` returns, in turn; empty batches after that.
        batches: VecDeque<io::Result<Vec<JoystickEvent>>>,
        /// The state a fresh open reports.
        initial: Vec<JoystickEvent>,
        /// Every call to a force handle, and drops as "erase".
        calls: Vec<String>,
        /// Make force writes fail.
        force_fails: bool,
        opens: u32,
        info: Option<DeviceInfo>,
    }

    #[derive(Clone, Default)]
    struct Fake(Arc<Mutex<World>>);

    impl Fake {
        fn world(&self) -> MutexGuard<'_, World> {
            self.0.lock().expect("test world lock")
        }
    }

    struct FakeEvents(Fake);

    impl EventSource for FakeEvents {
        fn wait(&mut self, _timeout: Duration) -> io::Result<Vec<JoystickEvent>> {
            let mut w = self.0.world();
            if !w.present {
                return Err(io::Error::from_raw_os_error(19)); // ENODEV
            }
            w.batches.pop_front().unwrap_or(Ok(Vec::new()))
        }
    }

    struct FakeForce(Fake);

    impl ForceDevice for FakeForce {
        fn set(&mut self, effect: &FfEffect) -> io::Result<()> {
            let mut w = self.0.world();
            if w.force_fails || !w.present {
                return Err(io::Error::from_raw_os_error(19));
            }
            w.calls.push(format!("set {effect:?}"));
            Ok(())
        }

        fn stop(&mut self) -> io::Result<()> {
            self.0.world().calls.push("stop".into());
            Ok(())
        }
    }

    impl Drop for FakeForce {
        fn drop(&mut self) {
            self.0.world().calls.push("erase".into());
        }
    }

    impl Backend for Fake {
        fn find(&self, selector: &Selector) -> Result<PathBuf, DeviceError> {
            if self.world().present {
                Ok("/dev/input/event7".into())
            } else {
                Err(DeviceError::NotFound(selector.to_string()))
            }
        }

        fn describe(&self, _path: &Path) -> Result<DeviceInfo, DeviceError> {
            Ok(self.world().info.clone().unwrap_or_else(stick_info))
        }

        fn open_events(
            &self,
            _path: &Path,
            _map: &JoystickMap,
        ) -> Result<(Box<dyn EventSource>, Vec<JoystickEvent>), DeviceError> {
            let mut w = self.world();
            w.opens += 1;
            Ok((Box::new(FakeEvents(self.clone())), w.initial.clone()))
        }

        fn open_force(&self, path: &Path) -> Result<Box<dyn ForceDevice>, DeviceError> {
            if self.world().info.as_ref().is_some_and(|i| i.access == Access::ReadOnly) {
                return Err(DeviceError::PermissionDenied { path: path.into() });
            }
            self.world().calls.push("open".into());
            Ok(Box::new(FakeForce(self.clone())))
        }
    }

    fn stick_info() -> DeviceInfo {
        let axis = |code, name: &str| AxisInfo {
            code,
            name: name.into(),
            min: 0,
            max: 1000,
            flat: 0,
            value: 500,
        };
        DeviceInfo {
            path: "/dev/input/event7".into(),
            name: Some("Fake FF Stick".into()),
            access: Access::ReadWrite,
            id: None,
            axes: vec![axis(ABS_X, "ABS_X"), axis(ABS_Y, "ABS_Y")],
            buttons: vec![(BTN_TRIGGER, "BTN_TRIGGER".into()), (0x121, "BTN_THUMB".into())],
            ff: vec!["FF_CONSTANT".into(), "FF_RUMBLE".into(), "FF_GAIN".into()],
            max_effects: 16,
        }
    }

    fn map() -> JoystickMap {
        resolve(&JoystickConfig::default(), &stick_info()).unwrap().0
    }

    fn shared(map: JoystickMap) -> Arc<Mutex<Shared>> {
        Arc::new(Mutex::new(Shared {
            joystick: JoystickState::new(map, 0.0),
            generation: 1,
            path: Some("/dev/input/event7".into()),
            latest: None,
            stats: ForceStats::default(),
        }))
    }

    fn reader(fake: &Fake, shared: &Arc<Mutex<Shared>>) -> Reader {
        Reader {
            backend: Arc::new(fake.clone()),
            selector: Selector::Name("fake".into()),
            map: map(),
            source: Some(Box::new(FakeEvents(fake.clone()))),
            next_scan_s: 0.0,
            shared: shared.clone(),
            device_name: "Fake FF Stick".into(),
            expected_name: Some("Fake FF Stick".into()),
            last_scan_error: None,
        }
    }

    fn stick(shared: &Arc<Mutex<Shared>>) -> crate::input::Stick {
        lock(shared).expect("not poisoned").joystick.stick()
    }

    fn press(pressed: bool) -> JoystickEvent {
        JoystickEvent::Button {
            code: BTN_TRIGGER,
            pressed,
        }
    }

    #[test]
    fn names_and_numbers_resolve_and_typos_are_named() {
        assert_eq!(axis_code("ABS_RZ").unwrap(), 0x05);
        assert_eq!(axis_code("0x10").unwrap(), 0x10);
        assert_eq!(button_code("BTN_TRIGGER").unwrap(), 0x120);
        assert_eq!(button_code("304").unwrap(), 0x130);
        let e = button_code("BTN_TRIGER").unwrap_err().to_string();
        assert!(e.contains("BTN_TRIGER") && e.contains("button"), "{e}");
        assert!(axis_code("ABS_WHY").is_err());
        assert_eq!(key_name(0x120), "BTN_TRIGGER");
        assert_eq!(axis_name(0x01), "ABS_Y");
    }

    #[test]
    fn the_default_map_is_inverted_y_forward_and_x_left_with_the_trigger() {
        let (m, kind) = resolve(&JoystickConfig::default(), &stick_info()).unwrap();
        assert_eq!((m.forward.code, m.left.code, m.deadman), (ABS_Y, ABS_X, BTN_TRIGGER));
        assert!(m.forward.calibration.invert && m.left.calibration.invert);
        assert_eq!(kind, Some(ForceKind::Constant));
        // A gamepad: no trigger, so the right shoulder; rumble only.
        let pad = DeviceInfo {
            buttons: vec![(0x130, "BTN_SOUTH".into()), (BTN_TR, "BTN_TR".into())],
            ff: vec!["FF_RUMBLE".into()],
            ..stick_info()
        };
        let (m, kind) = resolve(&JoystickConfig::default(), &pad).unwrap();
        assert_eq!(m.deadman, BTN_TR);
        assert_eq!(kind, Some(ForceKind::Rumble));
    }

    #[test]
    fn what_a_device_lacks_is_named_with_what_it_has() {
        let config = JoystickConfig {
            forward: crate::devices::joystick::AxisConfig::reported("ABS_RY", true),
            ..JoystickConfig::default()
        };
        let e = resolve(&config, &stick_info()).unwrap_err().to_string();
        assert!(
            e.contains("Fake FF Stick") && e.contains("ABS_RY") && e.contains("ABS_X, ABS_Y"),
            "{e}"
        );
        let config = JoystickConfig {
            deadman: Some("BTN_TL".into()),
            ..JoystickConfig::default()
        };
        let e = resolve(&config, &stick_info()).unwrap_err().to_string();
        assert!(e.contains("deadman button BTN_TL"), "{e}");
        let rumble_only = DeviceInfo {
            ff: vec!["FF_RUMBLE".into()],
            ..stick_info()
        };
        let config = JoystickConfig {
            force: ForceMode::Constant,
            ..JoystickConfig::default()
        };
        let e = resolve(&config, &rumble_only).unwrap_err().to_string();
        assert!(e.contains("FF_CONSTANT") && e.contains("rumble"), "{e}");
        let none = DeviceInfo {
            ff: vec![],
            ..stick_info()
        };
        assert_eq!(resolve(&JoystickConfig::default(), &none).unwrap().1, None);
        let no_buttons = DeviceInfo {
            buttons: vec![],
            ..stick_info()
        };
        let e = resolve(&JoystickConfig::default(), &no_buttons)
            .unwrap_err()
            .to_string();
        assert!(e.contains("deadman"), "{e}");
    }

    #[test]
    fn unplugging_stops_the_robot_and_replugging_waits_for_a_fresh_press() {
        let fake = Fake::default();
        fake.world().present = true;
        let shared = shared(map());
        let mut r = reader(&fake, &shared);
        let t = std::cell::Cell::new(0.0);
        let now = || t.get();
        fake.world().batches.extend([
            Ok(vec![press(false), JoystickEvent::Sync]),
            Ok(vec![
                JoystickEvent::Axis { code: ABS_Y, value: 0 },
                press(true),
                JoystickEvent::Sync,
            ]),
        ]);
        assert_eq!(r.step(&now), None);
        assert_eq!(r.step(&now), None);
        let s = stick(&shared);
        assert!(s.deadman && s.x_m.x == 1.0, "driving: {s:?}");

        // Unplugged: the next read fails.
        fake.world().present = false;
        t.set(1.0);
        assert_eq!(r.step(&now), Some(Duration::from_secs_f64(RESCAN_S)));
        assert_eq!(
            stick(&shared),
            crate::input::Stick::default(),
            "deadman released, stick zero"
        );
        assert_eq!(lock(&shared).unwrap().path, None);
        // Looked for every 500 ms, not before.
        t.set(1.2);
        assert!(r.step(&now).is_some_and(|d| (d.as_secs_f64() - 0.3).abs() < 1e-9));
        t.set(1.5);
        assert!(r.step(&now).is_some(), "still gone");
        assert_eq!(fake.world().opens, 0);

        // Another device gets the number first: not taken for the joystick.
        {
            let mut w = fake.world();
            w.present = true;
            w.info = Some(DeviceInfo {
                name: Some("USB Keyboard".into()),
                ..stick_info()
            });
        }
        t.set(2.0);
        assert!(r.step(&now).is_some());
        assert_eq!(fake.world().opens, 0, "a different device is not opened");
        assert!(r.last_scan_error.as_deref().is_some_and(|e| e.contains("USB Keyboard")));
        assert!(!stick(&shared).deadman);
        fake.world().info = None;

        // Back, with the trigger still held.
        {
            let mut w = fake.world();
            w.present = true;
            w.initial = vec![
                JoystickEvent::Axis { code: ABS_Y, value: 0 },
                press(true),
                JoystickEvent::Sync,
            ];
        }
        t.set(2.5);
        assert_eq!(r.step(&now), None);
        assert_eq!(fake.world().opens, 1);
        let s = lock(&shared).unwrap();
        assert_eq!((s.generation, s.path.is_some()), (2, true));
        assert_eq!(
            s.joystick.status(2.5),
            JoystickStatus::Connected(DeadmanState::MustRepress)
        );
        assert!(!s.joystick.stick().deadman && s.joystick.stick().x_m.x == 1.0);
        drop(s);
        fake.world().batches.extend([
            Ok(vec![press(false), JoystickEvent::Sync]),
            Ok(vec![press(true), JoystickEvent::Sync]),
        ]);
        r.step(&now);
        assert!(!stick(&shared).deadman);
        r.step(&now);
        assert!(stick(&shared).deadman, "released and pressed again");
    }

    fn force_loop(fake: &Fake, shared: &Arc<Mutex<Shared>>) -> ForceLoop {
        let device: Box<dyn ForceDevice> = Box::new(FakeForce(fake.clone()));
        ForceLoop::new(
            Arc::new(fake.clone()),
            ForceKind::Constant,
            ForceMapping::default(),
            shared.clone(),
            Some((1, device)),
        )
    }

    fn render(shared: &Arc<Mutex<Shared>>, tau: [f64; 2], fade: f64, at_s: f64) {
        lock(shared).unwrap().latest = Some(Rendered {
            torque: Torque {
                tau,
                saturated: false,
                fade,
            },
            at_s,
        });
    }

    #[test]
    fn stale_feedback_stops_the_force_and_exit_stops_and_erases_it() {
        let fake = Fake::default();
        fake.world().present = true;
        let shared = shared(map());
        let mut f = force_loop(&fake, &shared);
        f.tick(0.0, false);
        assert!(fake.world().calls.is_empty(), "nothing rendered, nothing sent");
        render(&shared, [0.5, 0.0], 1.0, 0.0);
        f.tick(0.01, false);
        assert_eq!(
            fake.world().calls,
            vec!["set Constant { direction: 32768, level: 16384 }"]
        );
        // Feedback goes stale: the link's fade reaches 0.
        render(&shared, [0.0, 0.0], 0.0, 0.3);
        f.tick(0.3, false);
        assert_eq!(fake.world().calls.last().map(String::as_str), Some("stop"));
        f.tick(0.31, false);
        assert_eq!(fake.world().calls.len(), 2, "stopped once");
        render(&shared, [0.0, 0.4], 1.0, 0.4);
        f.tick(0.4, false);
        // Exit: stop and erase, whatever was rendered last.
        f.tick(0.41, true);
        f.finish();
        let calls = fake.world().calls.clone();
        assert_eq!(
            calls[2..],
            ["set Constant { direction: 16384, level: 13107 }", "stop", "erase"]
        );
        assert_eq!(lock(&shared).unwrap().stats.closes, 1);
    }

    #[test]
    fn unplugging_drops_the_effect_and_replugging_uploads_it_afresh() {
        let fake = Fake::default();
        fake.world().present = true;
        let shared = shared(map());
        let mut f = force_loop(&fake, &shared);
        render(&shared, [0.5, 0.0], 1.0, 0.0);
        f.tick(0.0, false);
        // The reader saw the unplug.
        fake.world().present = false;
        lock(&shared).unwrap().path = None;
        f.tick(0.01, false);
        f.tick(0.02, false);
        assert_eq!(
            fake.world().calls[1..],
            ["erase"],
            "dropped, and nothing sent to a missing device"
        );
        // Plugged back: a new connection, a new handle, the force again.
        fake.world().present = true;
        {
            let mut s = lock(&shared).unwrap();
            s.generation = 2;
            s.path = Some("/dev/input/event8".into());
        }
        render(&shared, [0.5, 0.0], 1.0, 0.03);
        f.tick(0.03, false);
        assert_eq!(
            fake.world().calls[2..],
            ["open", "set Constant { direction: 32768, level: 16384 }"]
        );
    }

    #[test]
    fn a_failed_write_drops_the_effect_until_the_next_connection() {
        let fake = Fake::default();
        fake.world().present = true;
        let shared = shared(map());
        let mut f = force_loop(&fake, &shared);
        fake.world().force_fails = true;
        render(&shared, [0.5, 0.0], 1.0, 0.0);
        f.tick(0.0, false);
        f.tick(0.01, false);
        f.tick(0.2, false);
        assert_eq!(fake.world().calls, ["erase"], "no reopen on the same connection");
        let stats = lock(&shared).unwrap().stats.clone();
        assert_eq!((stats.sets, stats.errors.len()), (0, 1));
        assert!(stats.errors[0].contains("os error 19"), "{stats:?}");
    }

    #[test]
    fn a_poisoned_lock_reads_as_no_deadman() {
        let fake = Fake::default();
        let shared = shared(map());
        {
            let mut s = lock(&shared).unwrap();
            s.joystick.handle(0.0, press(false));
            s.joystick.handle(0.0, press(true));
            s.joystick.handle(0.0, JoystickEvent::Sync);
        }
        assert!(stick(&shared).deadman);
        let poison = shared.clone();
        let _ = std::thread::spawn(move || {
            let _guard = poison.lock();
            panic!("a thread dies holding the lock");
        })
        .join();
        let mut input = EvdevInput {
            shared: shared.clone(),
            clock: Instant::now(),
            description: "fake".into(),
            stop: Arc::new(AtomicBool::new(false)),
            reader: None,
        };
        let view = View {
            pose: None,
            pose_time_s: None,
            force: nalgebra::Vector2::zeros(),
            torque: nalgebra::Vector2::zeros(),
            k_m: 1.0,
        };
        assert!(!input.sample(0.0, &view).stick.deadman);
        drop(fake);
    }

    #[test]
    fn open_with_a_fake_runs_both_threads_and_dropping_the_sink_erases() {
        let fake = Fake::default();
        {
            let mut w = fake.world();
            w.present = true;
            w.initial = vec![press(false), JoystickEvent::Sync];
            w.batches.push_back(Ok(vec![press(true), JoystickEvent::Sync]));
        }
        let (mut input, force) = open_with(
            Arc::new(fake.clone()),
            &Selector::Name("fake".into()),
            &JoystickConfig::default(),
        )
        .unwrap();
        assert!(input.describe().contains("Fake FF Stick") && input.describe().contains("BTN_TRIGGER"));
        let mut force = force.expect("the fake has FF_CONSTANT");
        force.render(&Torque {
            tau: [0.0, -0.5],
            saturated: false,
            fade: 1.0,
        });
        // Wait (bounded) until the reader has applied the press.
        let view = View {
            pose: None,
            pose_time_s: None,
            force: nalgebra::Vector2::zeros(),
            torque: nalgebra::Vector2::zeros(),
            k_m: 1.0,
        };
        let deadline = Instant::now() + Duration::from_secs(10);
        while !input.sample(0.0, &view).stick.deadman && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(input.sample(0.0, &view).stick.deadman);
        drop(force);
        drop(input);
        let calls = fake.world().calls.clone();
        assert_eq!(calls.first().map(String::as_str), Some("open"));
        assert_eq!(calls.last().map(String::as_str), Some("erase"), "{calls:?}");
        // Whatever was set before the drop was stopped before it was erased.
        if calls.iter().any(|c| c.starts_with("set")) {
            assert_eq!(calls[calls.len() - 2], "stop", "{calls:?}");
        }
    }

    #[test]
    fn test_force_plays_stops_and_erases() {
        let fake = Fake::default();
        fake.world().present = true;
        let report = test_force_with(
            Arc::new(fake.clone()),
            &Selector::Name("fake".into()),
            &JoystickConfig::default(),
            ForceTestSpec {
                direction_deg: 90.0,
                level: 0.5,
                seconds: 0.15,
            },
            &mut |name| assert_eq!(name, "Fake FF Stick"),
        )
        .unwrap();
        assert_eq!(report.kind, ForceKind::Constant);
        assert_eq!(
            report.effect,
            FfEffect::Constant {
                direction: 0x4000,
                level: 16384
            }
        );
        assert!(report.stats.sets >= 1 && report.stats.stops == 1, "{:?}", report.stats);
        let calls = fake.world().calls.clone();
        assert_eq!(calls[calls.len() - 2..], ["stop", "erase"], "{calls:?}");
        // A device without force says so.
        fake.world().info = Some(DeviceInfo {
            ff: vec![],
            ..stick_info()
        });
        let e = test_force_with(
            Arc::new(fake.clone()),
            &Selector::Name("fake".into()),
            &JoystickConfig::default(),
            ForceTestSpec {
                direction_deg: 0.0,
                level: 0.5,
                seconds: 0.1,
            },
            &mut |_| panic!("nothing to announce without force feedback"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("Fake FF Stick") && e.contains("force feedback"), "{e}");
    }

    #[test]
    fn a_read_only_device_says_force_needs_write_access_unless_force_is_off() {
        let fake = Fake::default();
        {
            let mut w = fake.world();
            w.present = true;
            w.info = Some(DeviceInfo {
                access: Access::ReadOnly,
                ..stick_info()
            });
        }
        let e = open_with(
            Arc::new(fake.clone()),
            &Selector::Name("fake".into()),
            &JoystickConfig::default(),
        )
        .err()
        .expect("no force output without write access");
        assert!(matches!(e, DeviceError::NoWriteAccess { .. }), "{e}");
        let text = e.to_string();
        assert!(
            text.contains("/dev/input/event7") && text.contains("force = \"off\""),
            "{text}"
        );
        let off = JoystickConfig {
            force: ForceMode::Off,
            ..JoystickConfig::default()
        };
        let (_input, force) =
            open_with(Arc::new(fake.clone()), &Selector::Name("fake".into()), &off).unwrap_or_else(|e| panic!("{e}"));
        assert!(force.is_none());
        assert_eq!(fake.world().opens, 1, "input alone works read-only");
    }

    #[test]
    fn a_missing_device_is_not_found_by_name() {
        let fake = Fake::default();
        let e = open_with(
            Arc::new(fake),
            &Selector::Name("nonexistent".into()),
            &JoystickConfig::default(),
        )
        .err()
        .expect("nothing is plugged in")
        .to_string();
        assert!(
            e.contains("`nonexistent`") && e.contains("operator-station devices"),
            "{e}"
        );
    }

    #[test]
    fn the_real_backend_reports_a_missing_path_and_an_empty_directory() {
        let e = EvdevBackend
            .find(&Selector::Path("/nonexistent/event99".into()))
            .unwrap_err();
        assert!(matches!(e, DeviceError::NotFound(ref p) if p == "/nonexistent/event99"));
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("event3"), b"").unwrap();
        std::fs::write(dir.path().join("event10"), b"").unwrap();
        std::fs::write(dir.path().join("mouse0"), b"").unwrap();
        let paths = event_paths(dir.path());
        assert_eq!(paths, vec![dir.path().join("event3"), dir.path().join("event10")]);
        assert!(event_paths(Path::new("/nonexistent")).is_empty());
        // A plain file is no input device: a clear failure, not a panic.
        let info = describe(&dir.path().join("event3"));
        assert!(matches!(info.access, Access::Failed(_)), "{info:?}");
    }
}
