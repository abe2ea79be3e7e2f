//! The `teleop.*` messages both sides record (commands, feedback, the
//! simulator's scene) and the well-known ones both fill from wire messages
//! (pose, camera), built from the protocol's types. Each side's own topics
//! live with its glue (`robot_daemon::serve::record`,
//! `operator_station::record`).

use base64::Engine;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use teleop_protocol::operator_to_robot as up;
use teleop_protocol::robot_to_operator::{self as down, CameraFrame, Outline, Status};

use crate::LogTime;
use crate::foxglove::{CompressedImage, Pose, PoseInFrame, t_s};
use crate::schema::{Schema, array, boolean, count, nullable, number, numbers, object, string};

/// `teleop.Command`: a command as the operator sent it or the robot
/// received it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Session clock of the recording side (s): the send time on the
    /// operator, the arrival on the robot.
    pub t_s: f64,
    /// The session it came in, as the logs print it (empty on the operator).
    pub session: String,
    /// Sequence number.
    pub seq: u64,
    /// Send time on the operator's clock (µs).
    pub sent_at_us: u64,
    /// X_d, look-ahead displacement, robot frame (m).
    pub x_d: [f64; 2],
    /// V_d, desired velocity, robot frame (m/s).
    pub v_d: [f64; 2],
    /// The deadman was held.
    pub enable: bool,
    /// Why the robot refused it; `null` when applied (and on the operator).
    pub refused: Option<String>,
}

impl Command {
    /// The record of `command` at `t_s`.
    pub fn new(t_s: f64, session: String, command: &up::Command, refused: Option<String>) -> Command {
        Command {
            t_s,
            session,
            seq: command.seq,
            sent_at_us: command.sent_at_us,
            x_d: command.x_d,
            v_d: command.v_d,
            enable: command.enable,
            refused,
        }
    }
}

/// `teleop.Feedback`: a feedback as the robot sent it or the operator
/// received it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feedback {
    /// Session clock of the recording side (s): the send time on the
    /// robot, the arrival on the operator.
    pub t_s: f64,
    /// Departure on the robot's clock (µs).
    pub robot_time_us: u64,
    /// F_b, robot frame (N).
    pub force: [f64; 2],
    /// Odometry pose x, y (m), heading (rad).
    pub pose: [f64; 3],
    /// Commanded u (m/s) and ω (rad/s).
    pub twist: [f64; 2],
    /// Sonar ranges (m), one per transducer.
    pub ranges: Vec<f32>,
    /// Collision vectors, robot frame (m).
    pub collision_vectors: Vec<[f32; 2]>,
    /// Status bits.
    pub status: u16,
    /// The status bits set, by name ([`flags`]).
    pub flags: Vec<String>,
    /// The robot's counters.
    pub counters: down::Counters,
    /// The newest command applied, if any.
    pub echo: Option<down::CommandEcho>,
}

impl Feedback {
    /// The record of `feedback` at `t_s`.
    pub fn new(t_s: f64, feedback: &down::Feedback) -> Feedback {
        Feedback {
            t_s,
            robot_time_us: feedback.robot_time_us,
            force: feedback.force,
            pose: feedback.pose,
            twist: feedback.twist,
            ranges: feedback.ranges.clone(),
            collision_vectors: feedback.collision_vectors.clone(),
            status: feedback.status.0,
            flags: flags(feedback.status).into_iter().map(String::from).collect(),
            counters: feedback.counters,
            echo: feedback.echo,
        }
    }
}

/// `teleop.Scene`: the simulator's world at one instant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Session clock of the recording side (s).
    pub t_s: f64,
    /// The robot's true pose x, y (m), heading (rad), world frame.
    pub truth: [f64; 3],
    /// The obstacles, world frame, as on the wire:
    /// `{"circle": {"centre", "radius"}}` or `{"polygon": {"points"}}`.
    pub obstacles: Vec<Outline>,
}

impl Scene {
    /// The record of `scene` at `t_s`.
    pub fn new(t_s: f64, scene: &down::Scene) -> Scene {
        Scene {
            t_s,
            truth: scene.truth,
            obstacles: scene.obstacles.clone(),
        }
    }
}

/// The pose x, y, heading as a `foxglove.PoseInFrame` in `frame`.
pub fn pose(t_s: f64, time: LogTime, frame: &str, pose: [f64; 3]) -> PoseInFrame {
    PoseInFrame {
        t_s,
        timestamp: time.timestamp(),
        frame_id: frame.into(),
        pose: Pose::planar(pose[0], pose[1], pose[2]),
    }
}

/// A camera frame as a `foxglove.CompressedImage` in the `camera` frame,
/// taken at `taken`.
pub fn image(t_s: f64, taken: LogTime, frame: &CameraFrame) -> CompressedImage {
    CompressedImage {
        t_s,
        timestamp: taken.timestamp(),
        frame_id: "camera".into(),
        data: base64::engine::general_purpose::STANDARD.encode(&frame.data),
        format: frame.format.name().into(),
    }
}

/// The names of the status bits set, in bit order.
pub fn flags(status: Status) -> Vec<&'static str> {
    FLAG_NAMES
        .iter()
        .filter(|(bit, _)| status.has(*bit))
        .map(|&(_, name)| name)
        .collect()
}

const FLAG_NAMES: [(u16, &str); 9] = [
    (Status::WATCHDOG, "watchdog"),
    (Status::ESTOP, "estop"),
    (Status::SONAR_STALE, "sonar_stale"),
    (Status::DEADMAN_RELEASED, "deadman_released"),
    (Status::CONTROLLED, "controlled"),
    (Status::DAP_FAULT, "dap_fault"),
    (Status::SHUTTING_DOWN, "shutting_down"),
    (Status::STOPPED, "stopped"),
    (Status::BASE_FAULT, "base_fault"),
];

/// The schema of [`Command`].
pub fn command() -> Schema {
    Schema::new(
        "teleop.Command",
        &object(
            "teleop.Command",
            "A command datagram: X_d and V_d in the robot frame, and the deadman",
            &[
                ("t_s", t_s()),
                (
                    "session",
                    string("Session id (hex) it arrived in; empty on the operator"),
                ),
                ("seq", count("Sequence number")),
                ("sent_at_us", count("Send time, operator clock (µs)")),
                ("x_d", numbers(2, "X_d, look-ahead displacement, robot frame (m)")),
                ("v_d", numbers(2, "V_d, desired velocity, robot frame (m/s)")),
                ("enable", boolean("Deadman held")),
                (
                    "refused",
                    nullable(string("Why the robot refused it; null when applied")),
                ),
            ],
        ),
    )
}

/// The schema of [`Feedback`].
pub fn feedback() -> Schema {
    Schema::new(
        "teleop.Feedback",
        &object(
            "teleop.Feedback",
            "A feedback datagram: F_b, pose, twist, sonar, collision vectors, status",
            &[
                ("t_s", t_s()),
                ("robot_time_us", count("Departure, robot clock (µs)")),
                ("force", numbers(2, "F_b, robot frame (N)")),
                ("pose", numbers(3, "Odometry pose x, y (m), heading (rad)")),
                ("twist", numbers(2, "Commanded u (m/s), omega (rad/s)")),
                ("ranges", array(json!({"type": "number"}), "Sonar ranges (m)")),
                (
                    "collision_vectors",
                    array(numbers(2, "From an obstacle to the robot centre"), "Robot frame (m)"),
                ),
                ("status", count("Status bits")),
                ("flags", array(json!({"type": "string"}), "Status bits set, by name")),
                ("counters", counters()),
                ("echo", nullable(echo())),
            ],
        ),
    )
}

/// The schema of [`Scene`].
pub fn scene() -> Schema {
    let point = numbers(2, "x, y (m)");
    let circle = object(
        "circle",
        "A disc",
        &[(
            "circle",
            object(
                "circle",
                "A disc",
                &[("centre", point.clone()), ("radius", number("Radius (m)"))],
            ),
        )],
    );
    let polygon = object(
        "polygon",
        "A closed polygon",
        &[(
            "polygon",
            object(
                "polygon",
                "A closed polygon",
                &[("points", array(point, "Vertices in order"))],
            ),
        )],
    );
    Schema::new(
        "teleop.Scene",
        &object(
            "teleop.Scene",
            "The simulator's world: the robot's true pose and the obstacles, world frame",
            &[
                ("t_s", t_s()),
                ("truth", numbers(3, "True pose x, y (m), heading (rad)")),
                (
                    "obstacles",
                    array(json!({"anyOf": [circle, polygon]}), "Obstacle outlines"),
                ),
            ],
        ),
    )
}

/// The robot's counters, as feedback and the robot's link topic carry them.
pub fn counters() -> Value {
    object(
        "teleop.Counters",
        "Counters since the daemon started",
        &[
            (
                "commands_applied",
                count("Commands applied from the current controller"),
            ),
            ("commands_rejected", count("Commands refused")),
            ("undecodable", count("Messages that did not decode")),
            ("overruns", count("Servo periods started late")),
            ("contacts", count("Contact onsets")),
            ("dropped", count("Datagrams dropped before the control loop")),
            ("refused_handshakes", count("Connections refused in the TLS handshake")),
        ],
    )
}

fn echo() -> Value {
    object(
        "teleop.CommandEcho",
        "The newest command applied",
        &[
            ("seq", count("Its sequence number")),
            ("sent_at_us", count("Its send time, operator clock (µs)")),
            ("hold_us", count("From its arrival to this feedback's departure (µs)")),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::foxglove;
    use teleop_protocol::robot_to_operator::{CommandEcho, Counters, ImageFormat};

    fn check<T: Serialize>(schema: Schema, sample: &T) {
        schema.assert_conforms(sample);
    }

    #[test]
    fn every_struct_matches_its_schema() {
        let wire = up::Command {
            seq: 7,
            sent_at_us: 1_000,
            x_d: [0.1, 0.0],
            v_d: [0.2, 0.0],
            enable: true,
        };
        check(command(), &Command::new(1.0, "00000000002a".into(), &wire, None));
        check(
            command(),
            &Command::new(1.0, String::new(), &wire, Some("stale".into())),
        );
        let mut fb = down::Feedback {
            seq: 3,
            robot_time_us: 5,
            echo: None,
            force: [1.0, -2.0],
            pose: [0.0, 1.0, 0.5],
            twist: [0.3, 0.1],
            ranges: vec![1.0; 16],
            collision_vectors: vec![[0.5, -0.5]],
            status: Status(Status::CONTROLLED | Status::STOPPED),
            counters: Counters::default(),
        };
        check(feedback(), &Feedback::new(2.0, &fb));
        fb.echo = Some(CommandEcho {
            seq: 1,
            sent_at_us: 2,
            hold_us: 3,
        });
        check(feedback(), &Feedback::new(2.0, &fb));
        let scene_wire = down::Scene {
            t_us: 1,
            truth: [1.0, 2.0, 0.0],
            obstacles: vec![
                Outline::Circle {
                    centre: [1.0, 1.0],
                    radius: 0.3,
                },
                Outline::Polygon {
                    points: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
                },
            ],
        };
        let s = Scene::new(3.0, &scene_wire);
        check(scene(), &s);
        let text = serde_json::to_string(&s).unwrap();
        assert!(
            text.contains("\"circle\":{") && text.contains("\"polygon\":{"),
            "{text}"
        );
        let frame = CameraFrame {
            seq: 1,
            taken_us: 2,
            width: 2,
            height: 2,
            fov_rad: 1.0,
            format: ImageFormat::Png,
            data: vec![0x89, b'P', b'N', b'G'],
        };
        let img = image(1.0, LogTime(5), &frame);
        assert_eq!((img.data.as_str(), img.format.as_str()), ("iVBORw==", "png"));
        check(foxglove::compressed_image(), &img);
        check(
            foxglove::pose_in_frame(),
            &pose(1.0, LogTime(5), "odom", [1.0, 2.0, 3.0]),
        );
    }

    #[test]
    fn flags_name_the_bits_set() {
        assert_eq!(
            flags(Status(Status::ESTOP | Status::BASE_FAULT)),
            vec!["estop", "base_fault"]
        );
        assert!(flags(Status::default()).is_empty());
    }
}
