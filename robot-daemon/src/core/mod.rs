//! The control core: every function here takes its inputs and the elapsed time
//! as arguments and returns data. Nothing reads a clock, a socket or a device,
//! so the same code runs on the real clock in the daemon and on a virtual clock
//! in `simulate` and in tests.
//!
//! Frames: the *world* frame is fixed; the *robot* frame has x along the
//! heading and y to the left, as the joystick. Poses are `Isometry2<f64>`.

pub mod avoidance;
pub mod dap;
pub mod detect;
pub mod fault;
pub mod gains;
pub mod guard;
pub mod impedance;
pub mod profile;
pub mod reference;
pub mod servo;
pub mod session;
pub mod sonar;
pub mod supervisor;
