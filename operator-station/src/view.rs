//! What the operator sees, apart from what it feels: the newest camera frame
//! and the simulator's scene from the robot's view stream, shared between
//! the stream's reader, the dashboard and the recorder.

use std::sync::{Arc, Mutex, MutexGuard};

use teleop_protocol::robot_to_operator::{CameraFrame, Scene};

/// The newest of each kind of view message, with when it arrived.
#[derive(Debug, Clone, Default)]
pub struct ViewState {
    /// The newest camera frame and its arrival (s, operator session clock).
    pub frame: Option<(CameraFrame, f64)>,
    /// The newest scene and its arrival (s, operator session clock).
    pub scene: Option<(Scene, f64)>,
    /// Camera frames received.
    pub frames: u64,
    /// View messages that did not decode, or were out of bounds.
    pub refused: u64,
}

/// A [`ViewState`] shared between threads; a panic elsewhere while holding
/// it leaves plain data that is still safe to read.
#[derive(Debug, Clone, Default)]
pub struct SharedView(Arc<Mutex<ViewState>>);

impl SharedView {
    /// The state, locked.
    pub fn lock(&self) -> MutexGuard<'_, ViewState> {
        self.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}
