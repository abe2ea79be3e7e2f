//! The evdev glue against a real kernel device: a uinput virtual joystick
//! with `FF_CONSTANT`, opened by name through `devices::evdev::open`.
//! Protects against the glue and the kernel disagreeing on what the pure
//! modules assume: axis and button events reaching the stick, τ_b forward
//! arriving as an `FF_CONSTANT` upload with direction 0x8000, release
//! stopping it, dropping the sink erasing it, and unplug → deadman released,
//! replug → deadman only after a release and a press.
//!
//! It needs `/dev/uinput` (and, usually, root). Where that is missing — as
//! on the project's CI machine, which has no `/dev/input` at all — it prints
//! why and passes without checking anything; run it on a developer machine:
//! `sudo -E cargo test -p operator-station --test evdev_uinput -- --nocapture`.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use evdev::uinput::VirtualDevice;
use evdev::{
    AbsInfo, AbsoluteAxisCode, AttributeSet, EventSummary, EventType, FFEffectCode, FFEffectData, FFEffectKind,
    InputEvent, KeyCode, UInputCode, UinputAbsSetup,
};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use operator_station::devices::evdev as glue;
use operator_station::devices::joystick::{DeadmanState, JoystickConfig, JoystickStatus};
use operator_station::haptics::HapticSink;
use operator_station::input::{InputSource, View};
use operator_station::link::Torque;

/// What the virtual device's owner saw.
#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Upload { id: i16, data: FFEffectData },
    Erase(u32),
    Play { id: u16, count: i32 },
    Gain(i32),
}

enum Command {
    Emit(Vec<InputEvent>),
    Quit,
}

/// A virtual FF joystick, serviced by a thread that answers the kernel's
/// upload and erase requests and records what it is asked.
struct FakeStick {
    commands: Sender<Command>,
    seen: Arc<Mutex<Vec<Seen>>>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
}

impl FakeStick {
    fn create(name: &str) -> std::io::Result<FakeStick> {
        let axis = |code| UinputAbsSetup::new(code, AbsInfo::new(512, 0, 1023, 0, 0, 0));
        let mut device = VirtualDevice::builder()?
            .name(name)
            .with_absolute_axis(&axis(AbsoluteAxisCode::ABS_X))?
            .with_absolute_axis(&axis(AbsoluteAxisCode::ABS_Y))?
            .with_keys(&AttributeSet::from_iter([KeyCode::BTN_TRIGGER, KeyCode::BTN_THUMB]))?
            .with_ff(&AttributeSet::from_iter([
                FFEffectCode::FF_CONSTANT,
                FFEffectCode::FF_GAIN,
            ]))?
            .with_ff_effects_max(4)
            .build()?;
        let path = device
            .enumerate_dev_nodes_blocking()?
            .filter_map(Result::ok)
            .find(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("event")))
            .ok_or_else(|| std::io::Error::other("the virtual device has no event node"))?;
        let (commands, rx) = mpsc::channel();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let log = seen.clone();
        let thread = std::thread::spawn(move || serve(device, rx, log));
        Ok(FakeStick {
            commands,
            seen,
            thread: Some(thread),
            path,
        })
    }

    fn emit(&self, events: &[(EventType, u16, i32)]) {
        let events = events.iter().map(|&(t, c, v)| InputEvent::new(t.0, c, v)).collect();
        self.commands
            .send(Command::Emit(events))
            .expect("the service thread runs");
    }

    fn seen(&self) -> Vec<Seen> {
        self.seen.lock().expect("log lock").clone()
    }

    /// Unplugs it: the virtual device is destroyed.
    fn unplug(mut self) {
        let _ = self.commands.send(Command::Quit);
        if let Some(t) = self.thread.take() {
            t.join().expect("the service thread ends");
        }
    }
}

fn serve(mut device: VirtualDevice, commands: Receiver<Command>, seen: Arc<Mutex<Vec<Seen>>>) {
    let record = |s| seen.lock().expect("log lock").push(s);
    loop {
        match commands.try_recv() {
            Ok(Command::Emit(events)) => device.emit(&events).expect("emit"),
            Ok(Command::Quit) | Err(TryRecvError::Disconnected) => return,
            Err(TryRecvError::Empty) => {}
        }
        let ready = {
            let mut fds = [PollFd::new(std::os::fd::AsFd::as_fd(&device), PollFlags::POLLIN)];
            poll(&mut fds, PollTimeout::from(5u16)).unwrap_or(0) > 0
        };
        if !ready {
            continue;
        }
        let events: Vec<InputEvent> = device.fetch_events().expect("read uinput").collect();
        for event in events {
            match event.destructure() {
                EventSummary::UInput(e, UInputCode::UI_FF_UPLOAD, ..) => {
                    // ff-core has already given the effect its id.
                    let mut upload = device.process_ff_upload(e).expect("upload request");
                    upload.set_retval(0);
                    record(Seen::Upload {
                        id: upload.effect_id(),
                        data: upload.effect(),
                    });
                }
                EventSummary::UInput(e, UInputCode::UI_FF_ERASE, ..) => {
                    let erase = device.process_ff_erase(e).expect("erase request");
                    record(Seen::Erase(erase.effect_id()));
                }
                EventSummary::ForceFeedback(_, FFEffectCode::FF_GAIN, value) => record(Seen::Gain(value)),
                EventSummary::ForceFeedback(_, code, count) => record(Seen::Play { id: code.0, count }),
                _ => {}
            }
        }
    }
}

/// Waits (bounded) for `cond`, which a device thread makes true.
fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn view() -> View {
    View {
        pose: None,
        pose_time_s: None,
        force: nalgebra::Vector2::zeros(),
        torque: nalgebra::Vector2::zeros(),
        k_m: 1.0,
    }
}

const ABS: EventType = EventType::ABSOLUTE;
const KEY: EventType = EventType::KEY;

#[test]
fn a_virtual_ff_joystick_drives_feels_and_survives_a_replug() {
    if !Path::new("/dev/uinput").exists() {
        println!("skipped: /dev/uinput is missing on this machine, so no virtual joystick can be made");
        return;
    }
    let name = format!("teleop uinput stick {}", std::process::id());
    let stick = match FakeStick::create(&name) {
        Ok(s) => s,
        Err(e) => {
            println!("skipped: cannot create a uinput device ({e}); run as root or with access to /dev/uinput");
            return;
        }
    };
    wait_for("the event node", || stick.path.exists());
    let (mut input, force) = glue::open(&name, &JoystickConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let mut force = force.expect("the virtual stick has FF_CONSTANT");
    assert!(input.describe().contains(&name), "{}", input.describe());

    // Forward (ABS_Y to its low end) with the trigger held.
    stick.emit(&[
        (ABS, AbsoluteAxisCode::ABS_Y.0, 0),
        (KEY, KeyCode::BTN_TRIGGER.code(), 1),
    ]);
    wait_for("the stick and the deadman", || {
        let s = input.sample(0.0, &view()).stick;
        s.deadman && s.x_m.x == 1.0
    });

    // τ_b forward at half strength: an FF_CONSTANT towards the kernel's "up".
    force.render(&Torque {
        tau: [0.5, 0.0],
        saturated: false,
        fade: 1.0,
    });
    wait_for("an upload and a play", || {
        stick.seen().iter().any(|s| matches!(s, Seen::Play { count: 1, .. }))
    });
    let seen = stick.seen();
    assert!(seen.contains(&Seen::Gain(0xFFFF)), "full device gain: {seen:?}");
    let Some(Seen::Upload { id, data }) = seen.iter().find(|s| matches!(s, Seen::Upload { .. })).cloned() else {
        panic!("no upload in {seen:?}");
    };
    assert_eq!(data.direction, 0x8000, "forward is up");
    assert!(
        matches!(data.kind, FFEffectKind::Constant { level: 16384, .. }),
        "{:?}",
        data.kind
    );
    assert_eq!(data.replay.length, operator_station::devices::force::EFFECT_LENGTH_MS);

    // Released: stopped. Dropped: erased.
    force.release();
    let stopped = Seen::Play {
        id: id as u16,
        count: 0,
    };
    wait_for("a stop", || stick.seen().contains(&stopped));
    drop(force);
    wait_for("an erase", || stick.seen().contains(&Seen::Erase(id as u32)));

    // Unplugged: deadman released, stick zero.
    stick.unplug();
    wait_for("the unplug", || {
        matches!(input.status(), JoystickStatus::Unplugged { .. })
    });
    let s = input.sample(0.0, &view()).stick;
    assert!(!s.deadman && s.x_m == nalgebra::Vector2::zeros(), "{s:?}");

    // Plugged back with the trigger "still held": no deadman until released and pressed.
    let stick = FakeStick::create(&name).expect("the same device again");
    wait_for("the replug", || {
        input.status() == JoystickStatus::Connected(DeadmanState::MustRepress)
    });
    // The press comes with a pull back in one frame; once the pull shows, the press was seen.
    stick.emit(&[
        (ABS, AbsoluteAxisCode::ABS_Y.0, 1023),
        (KEY, KeyCode::BTN_TRIGGER.code(), 1),
    ]);
    wait_for("the frame after the replug", || {
        input.sample(0.0, &view()).stick.x_m.x == -1.0
    });
    assert!(
        !input.sample(0.0, &view()).stick.deadman,
        "the first press after a replug does not count"
    );
    stick.emit(&[(KEY, KeyCode::BTN_TRIGGER.code(), 0)]);
    stick.emit(&[(KEY, KeyCode::BTN_TRIGGER.code(), 1)]);
    wait_for("the fresh press", || input.sample(0.0, &view()).stick.deadman);
    drop(input);
    stick.unplug();
}
