//! The wire between the operator station and the robot daemon.
//!
//! - [`can`]: the robot's internal CAN bus: frame map, codec, in-process bus.
//! - [`operator_to_robot`] and [`robot_to_operator`]: every message, one
//!   module per direction.
//! - [`codec`]: the one encode and one decode entry point (postcard), with
//!   size limits and typed errors.
//! - [`quic`]: endpoint builders (quinn + rustls, mutual TLS) and stream
//!   framing; [`certs`]: a project CA and its certificates (rcgen).
//! - [`netem`]: network impairment as a pure model, and beneath quinn;
//!   [`relay`]: the core of the `netem-relay` UDP relay.
//!
//! Commands and feedback travel as unreliable QUIC datagrams (newest wins, no
//! head-of-line blocking); everything else on one reliable bidirectional
//! stream that the operator opens, whoever dialled. What the operator sees
//! (camera frames, the simulator's scene) goes on a view stream of its own
//! that the robot opens.

pub mod can;
pub mod certs;
pub mod codec;
pub mod netem;
pub mod operator_to_robot;
pub mod quic;
pub mod relay;
pub mod robot_to_operator;

/// The version of the messages in this crate. Carried in the ALPN and in
/// [`operator_to_robot::Hello`]; a change to any message's encoding bumps it.
pub const WIRE_VERSION: u16 = 1;

/// The ALPN protocol id: a peer speaking another version fails the TLS
/// handshake instead of misreading our bytes.
pub const ALPN: &[u8] = b"teleop/1";

/// Largest datagram either side accepts (bytes). A feedback with 16 ranges
/// and 8 collision vectors is about 330 bytes; QUIC carries at least 1162.
pub const MAX_DATAGRAM_BYTES: usize = 1024;

/// Largest control-stream message either side accepts (bytes).
pub const MAX_CONTROL_BYTES: usize = 16 * 1024;

/// Largest view-stream message either side accepts (bytes): a camera
/// frame or a scene.
pub const MAX_VIEW_BYTES: usize = 48 * 1024;

/// Most obstacle outlines a [`robot_to_operator::Scene`] carries.
pub const MAX_OUTLINES: usize = 256;

/// Most vertices of one [`robot_to_operator::Outline::Polygon`].
pub const MAX_OUTLINE_POINTS: usize = 64;

/// Most sonar ranges a feedback carries.
pub const MAX_RANGES: usize = 32;

/// Most collision vectors a feedback carries; more obstacles are dropped
/// farthest first by the robot.
pub const MAX_VECTORS: usize = 8;

/// Seconds to whole microseconds, the wire's unit of time, saturating (a
/// negative or NaN time is 0).
pub fn micros(s: f64) -> u64 {
    (s * 1e6).clamp(0.0, u64::MAX as f64) as u64
}

/// Longest peer name kept (characters).
pub const MAX_NAME_CHARS: usize = 64;

/// A peer-chosen name made safe to log and to show on another operator's
/// terminal: at most [`MAX_NAME_CHARS`] characters, control characters
/// (terminal escapes) replaced by `?`.
pub fn printable_name(name: &str) -> String {
    name.chars()
        .take(MAX_NAME_CHARS)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// Whether two peers can talk: same [`WIRE_VERSION`].
pub fn compatible(version: u16) -> bool {
    version == WIRE_VERSION
}

/// Which role a session plays. Roles do not depend on who dialled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Role {
    /// Drives the robot; one at a time holds the lease.
    Controller,
    /// Receives feedback only.
    Observer,
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Role::Controller => "controller",
            Role::Observer => "observer",
        })
    }
}
