//! The robot side of the teleoperation system.
//!
//! [`core`] is the control math of the seed paper (reference generation,
//! virtual impedance, obstacle avoidance, servo) as pure functions and small
//! state machines stepped with explicit time. [`simulate`] runs that core in a
//! closed loop against `sim-robot` on a virtual clock.

pub mod core;
pub mod simulate;
