//! Real operator devices: evdev joysticks and gamepads (with force feedback
//! where they have it) and the seed's serial haptic joystick. Pure parts
//! (calibration, force mappings, the serial protocol) are separate from the
//! glue that opens files under `/dev`:
//!
//! - pure: [`calibration`] (counts → −1…1), [`joystick`] (events → stick,
//!   the deadman's rules, the `[joystick]` table), [`force`] (τ_b → an
//!   `FF_CONSTANT` or rumble effect, and when to send it), [`listing`]
//!   (what `operator-station devices` prints, choosing a device by name);
//! - glue: [`evdev`] (`/dev/input/event*`: reader and force threads,
//!   hot-plug, `devices`, `--calibrate` and `test-force`) and [`serial`]
//!   (the seed's joystick: its protocol and host state machine are pure,
//!   its port thread is glue).

pub mod calibration;
pub mod evdev;
pub mod force;
pub mod joystick;
pub mod listing;
pub mod serial;

use std::path::PathBuf;

/// The configuration of every kind of device an `--input` may name: the
/// `[joystick]` table (evdev) and the `[serial_joystick]` table (the seed's
/// serial haptic joystick).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeviceConfigs {
    /// Axes, deadman and force output of an `evdev:` input.
    pub joystick: joystick::JoystickConfig,
    /// Port settings, calibration and PWM limits of a `serial:` input.
    pub serial: serial::SerialJoystickConfig,
}

/// A device that cannot be used, said so that the user knows what to do.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// Nothing matches the name or path.
    #[error("no input device matches `{0}`: list them with `operator-station devices`")]
    NotFound(String),
    /// The device exists but this user may not open it.
    #[error(
        "permission denied opening {path}: install deploy/99-teleop-joystick.rules (see README \"Devices\") or add yourself to the `input` group"
    )]
    PermissionDenied {
        /// The device file.
        path: PathBuf,
    },
    /// The device can be read but not written, and force output needs writing.
    #[error(
        "{path} is read-only for this user, and force output needs write access: install \
         deploy/99-teleop-joystick.rules (see README \"Devices\"), or set force = \"off\" in [joystick] to drive without force"
    )]
    NoWriteAccess {
        /// The device file.
        path: PathBuf,
    },
    /// More than one device matches a name.
    #[error(
        "`{selector}` matches {} devices: {}; give the whole name or the path (a /dev/input/by-id/ link stays the same across replugs)",
        candidates.len(),
        candidates.join(", ")
    )]
    Ambiguous {
        /// What the user gave.
        selector: String,
        /// Each match, as `path "name"`.
        candidates: Vec<String>,
    },
    /// A serial port exists but this user may not open it.
    #[error(
        "permission denied opening serial port {path}: install deploy/99-teleop-joystick.rules (see README \"Devices\") or add yourself to the `dialout` group (`sudo usermod -aG dialout $USER`, then log in again)"
    )]
    PortPermissionDenied {
        /// The port.
        path: PathBuf,
    },
    /// The device went away while in use.
    #[error("{0} was unplugged")]
    Unplugged(String),
    /// The device lacks what was asked of it.
    #[error("{device} has no {what}")]
    Missing {
        /// The device.
        device: String,
        /// The axis, button or force effect.
        what: String,
    },
    /// An axis or button name in the configuration is not an evdev code.
    #[error(
        "`{name}` is not an evdev {what} code: use a name such as {example} (see `operator-station devices`) or a number"
    )]
    UnknownCode {
        /// `axis` or `button`.
        what: &'static str,
        /// What the configuration says.
        name: String,
        /// A valid name of that kind.
        example: &'static str,
    },
    /// A `[joystick]` value is not allowed.
    #[error("[joystick] `{field}`: {why}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is allowed.
        why: String,
    },
    /// A `[serial_joystick]` number the device cannot work with.
    #[error("[serial_joystick] {0}")]
    SerialConfig(String),
    /// The calibration in the configuration is wrong.
    #[error("calibration of {axis}: {source}")]
    Calibration {
        /// Which axis.
        axis: String,
        /// What is wrong.
        source: calibration::CalibrationError,
    },
    /// Any other I/O error, with the file it happened on.
    #[error("{path}: {source}")]
    Io {
        /// The device file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

impl DeviceError {
    /// The error for an I/O failure on `path`, naming permission problems as such.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> DeviceError {
        let path = path.into();
        match source.kind() {
            std::io::ErrorKind::PermissionDenied => DeviceError::PermissionDenied { path },
            std::io::ErrorKind::NotFound => DeviceError::NotFound(path.display().to_string()),
            _ => DeviceError::Io { path, source },
        }
    }
}
