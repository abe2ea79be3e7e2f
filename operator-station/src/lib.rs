//! The operator side of the teleoperation system.
//!
//! For now the two pieces of the seed's math that run at the operator: the
//! global path planner ([`gpp`], eq 1–2) that turns the stick into a
//! command, and the force saturation ([`haptics`], eq 4–5) that turns the
//! robot's F_b into joystick torque. Input devices, the QUIC client and the
//! user interface come with the live-teleoperation issue.

pub mod gpp;
pub mod haptics;
