//! Messages the operator station sends to the robot daemon.

use serde::{Deserialize, Serialize};

use crate::Role;

/// First message on the control stream, sent by the operator as soon as the
/// connection is up, whoever dialled. The robot answers with a
/// [`crate::robot_to_operator::Welcome`] or a [`crate::robot_to_operator::Reject`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// The operator's [`crate::WIRE_VERSION`].
    pub version: u16,
    /// The role the operator asks for.
    pub role: Role,
    /// A name for logs and for the reason a second controller is refused.
    pub client_name: String,
}

/// The GPP's output (eq 1–2), sent as a datagram every T3 by the
/// controller. Robot frame: x forward, y left.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Increases by one per command; the robot applies only newer ones.
    pub seq: u64,
    /// When it was sent, µs on the operator's monotonic clock.
    pub sent_at_us: u64,
    /// X_d, the look-ahead displacement (m).
    pub x_d: [f64; 2],
    /// V_d, the desired velocity (m/s).
    pub v_d: [f64; 2],
    /// The deadman is held: released, the robot brakes to a stop.
    pub enable: bool,
}

/// Every datagram the operator sends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Datagram {
    /// A command.
    Command(Command),
}

/// Every control-stream message the operator sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Opens the session.
    Hello(Hello),
    /// Changes the avoidance method or gains (controller only).
    SetParams(SetParams),
    /// Stops the robot and latches until [`Control::ResetEStop`].
    EStop,
    /// Releases a latched e-stop (controller only); the robot stays still
    /// until the next command with the deadman held.
    ResetEStop,
    /// Time sync: the robot answers with a pong carrying its clock.
    Ping(Ping),
}

/// Avoidance method and gain changes; fields left out stay as they are.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SetParams {
    /// New avoidance method name.
    pub method: Option<String>,
    /// Gains to change, by name (`k_o`, `rho_o`, ...), as the daemon's
    /// configuration names them.
    pub gains: Vec<(String, f64)>,
}

/// A time-sync probe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ping {
    /// Matches the pong to its ping.
    pub id: u32,
    /// When it was sent, µs on the operator's clock.
    pub sent_at_us: u64,
}
