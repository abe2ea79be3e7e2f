//! The operator side of the teleoperation system.
//!
//! Pure: the global path planner ([`gpp`], eq 1–2), force saturation
//! ([`haptics`], eq 4–5) and the session's link state ([`link`]: commands,
//! RTT, loss, the faded torque, the report). Glue: input sources
//! ([`input`], [`keyboard`]), real devices with their motors ([`devices`]:
//! evdev joysticks and gamepads, the seed's serial haptic joystick), the
//! QUIC session ([`drive`]), the in-process demo ([`demo`]) and the
//! operator's dashboard in a browser ([`web`]).

pub mod config;
pub mod delay;
pub mod demo;
pub mod devices;
pub mod drive;
pub mod gpp;
pub mod haptics;
pub mod input;
pub mod keyboard;
pub mod link;
pub mod record;
pub mod replay;
pub mod view;
pub mod web;
