//! Real operator devices: evdev joysticks and gamepads (with force feedback
//! where they have it) and the seed's serial haptic joystick. Pure parts
//! (calibration, force mappings, the serial protocol) are separate from the
//! glue that opens files under `/dev`.

pub mod calibration;
pub mod serial;

use std::path::PathBuf;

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
    /// A serial port exists but this user may not open it.
    #[error(
        "permission denied opening serial port {path}: add yourself to the `dialout` group (`sudo usermod -aG dialout $USER`, then log in again)"
    )]
    PortPermissionDenied {
        /// The port.
        path: PathBuf,
    },
    /// A device's configuration has a number it cannot work with.
    #[error("device configuration: {0}")]
    Config(String),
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
