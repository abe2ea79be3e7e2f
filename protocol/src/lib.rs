//! Wire messages, QUIC endpoints, clock estimation and network impairment for
//! the teleoperation system.
//!
//! Empty until the live-teleoperation issue: the control core and simulator
//! come first, and nothing here may know any robotics math.
