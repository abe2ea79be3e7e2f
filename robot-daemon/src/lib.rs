//! The robot side of the teleoperation system.
//!
//! [`core`] is the control math of the seed paper (reference generation,
//! virtual impedance, obstacle avoidance, servo) and the supervisor's
//! decisions (lease, command gate, watchdog, stops) as pure functions and
//! small state machines stepped with explicit time. [`simulate`] runs that
//! core in a closed loop against `sim-robot` on a virtual clock. [`serve`]
//! runs it live: a real-time loop over a [`backend::Backend`] (the
//! simulator, or the CAN base of [`can`]), with operators over QUIC.

pub mod backend;
pub mod can;
pub mod core;
pub mod serve;
pub mod simulate;
