//! What `drive --record FILE.mcap` and `demo --record FILE.mcap` record:
//! the operator's topics, each a JSON message with its schema, timed on
//! the session clock (seconds since the welcome).
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/operator/command` | `teleop.Command` | every command sent (`session` empty) |
//! | `/operator/feedback` | `teleop.Feedback` | every feedback received, `t_s` its arrival |
//! | `/operator/pose` | `foxglove.PoseInFrame` (`odom`) | with every feedback |
//! | `/operator/stick` | `teleop.Stick` | every GPP period |
//! | `/operator/torque` | `teleop.Torque` | every GPP period |
//! | `/operator/link` | `teleop.OperatorLink` | 10 Hz |
//! | `/operator/camera` | `foxglove.CompressedImage` (`camera`) | every frame that arrives ([`OperatorRecorder::camera`]) |
//! | `/operator/scene` | `teleop.Scene` | every scene that arrives ([`OperatorRecorder::scene`]) |
//!
//! Recording costs the GPP thread and the feedback reader one JSON
//! serialization per message and a queue push that never waits (see
//! [`teleop_record`]).

use serde::{Deserialize, Serialize};
use teleop_protocol::operator_to_robot::Command;
use teleop_protocol::robot_to_operator::{CameraFrame, Feedback, Scene};
use teleop_record::foxglove;
use teleop_record::schema::{Schema, array, boolean, count, nullable, number, numbers, object};
use teleop_record::{Channel, Every, Recorder, SessionClock, teleop};

use crate::input::Stick;
use crate::link::{LinkStatus, Torque};

/// Period of `/operator/link` (s).
const LINK_PERIOD_S: f64 = 0.1;

/// The operator's topics on a recording; clones share it.
#[derive(Debug, Clone)]
pub struct OperatorRecorder {
    clock: SessionClock,
    command: Channel,
    feedback: Channel,
    pose: Channel,
    stick: Channel,
    torque: Channel,
    link: Channel,
    camera: Channel,
    scene: Channel,
}

impl OperatorRecorder {
    /// Declares the operator's topics on `recorder`; the session clock
    /// reads `now_s` now.
    pub fn new(recorder: &Recorder, now_s: f64) -> OperatorRecorder {
        OperatorRecorder {
            clock: recorder.session_clock(now_s),
            command: recorder.channel("/operator/command", &teleop::command()),
            feedback: recorder.channel("/operator/feedback", &teleop::feedback()),
            pose: recorder.channel("/operator/pose", &foxglove::pose_in_frame()),
            stick: recorder.channel("/operator/stick", &stick()),
            torque: recorder.channel("/operator/torque", &torque()),
            link: recorder.channel("/operator/link", &operator_link()),
            camera: recorder.channel("/operator/camera", &foxglove::compressed_image()),
            scene: recorder.channel("/operator/scene", &teleop::scene()),
        }
    }

    /// The recording.
    pub fn recorder(&self) -> &Recorder {
        self.command.recorder()
    }

    /// A command sent at `t_s`.
    pub fn command(&self, t_s: f64, command: &Command) {
        let record = teleop::Command::new(t_s, String::new(), command, None);
        self.command.log(self.clock.at(t_s), &record);
    }

    /// A feedback arrived at `t_s`, and the pose it carries.
    pub fn feedback(&self, t_s: f64, feedback: &Feedback) {
        let at = self.clock.at(t_s);
        self.feedback.log(at, &teleop::Feedback::new(t_s, feedback));
        self.pose.log(at, &teleop::pose(t_s, at, "odom", feedback.pose));
    }

    /// A camera frame arrived at `t_s`; its timestamp is its arrival too
    /// (the robot's clock is not this one).
    pub fn camera(&self, t_s: f64, frame: &CameraFrame) {
        let at = self.clock.at(t_s);
        self.camera.log(at, &teleop::image(t_s, at, frame));
    }

    /// A scene arrived at `t_s`.
    pub fn scene(&self, t_s: f64, scene: &Scene) {
        self.scene.log(self.clock.at(t_s), &teleop::Scene::new(t_s, scene));
    }
}

/// The GPP thread's recorder: the stick and torque every period, the link
/// at 10 Hz.
#[derive(Debug)]
pub struct GppRecorder {
    topics: OperatorRecorder,
    link_due: Every,
}

impl GppRecorder {
    /// Records the GPP's topics on `topics`.
    pub fn new(topics: OperatorRecorder) -> GppRecorder {
        GppRecorder {
            topics,
            link_due: Every::new(LINK_PERIOD_S),
        }
    }

    /// A command sent at `t_s`.
    pub fn command(&self, t_s: f64, command: &Command) {
        self.topics.command(t_s, command);
    }

    /// One GPP period at `t_s`: the stick read, the torque rendered from
    /// the newest F_b, and the link's state.
    pub fn period(&mut self, t_s: f64, stick: &Stick, torque: &Torque, f_b: [f64; 2], link: &LinkStatus) {
        let t = &self.topics;
        let at = t.clock.at(t_s);
        t.stick.log(
            at,
            &StickRecord {
                t_s,
                x_m: [stick.x_m.x, stick.x_m.y],
                deadman: stick.deadman,
            },
        );
        t.torque.log(
            at,
            &TorqueRecord {
                t_s,
                f_b,
                tau: torque.tau,
                saturated: torque.saturated,
                fade: torque.fade,
            },
        );
        if self.link_due.due(t_s) {
            t.link.log(at, &OperatorLink::new(t_s, link));
        }
    }
}

/// `teleop.Stick`: what the operator's hand asked for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StickRecord {
    /// Session clock (s).
    pub t_s: f64,
    /// X_m, each axis −1…1: x forward, y left.
    pub x_m: [f64; 2],
    /// The deadman is held.
    pub deadman: bool,
}

/// `teleop.Torque`: the force the operator felt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TorqueRecord {
    /// Session clock (s).
    pub t_s: f64,
    /// F_b of the newest feedback, robot frame (N).
    pub f_b: [f64; 2],
    /// τ_b rendered, full scale 1.
    pub tau: [f64; 2],
    /// K_b·F_b was beyond x_max and was saturated.
    pub saturated: bool,
    /// 1 with fresh feedback, falling to 0 as it goes stale.
    pub fade: f64,
}

/// `teleop.OperatorLink`: the link as the operator sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorLink {
    /// Session clock (s).
    pub t_s: f64,
    /// Newest network round trip (ms).
    pub rtt_ms: Option<f64>,
    /// Commands that never took effect (fraction).
    pub loss_up: f64,
    /// Feedback that never arrived (fraction).
    pub loss_down: f64,
    /// Age of the command the robot applied at its newest feedback (ms).
    pub command_age_ms: Option<f64>,
    /// Seconds since the newest feedback.
    pub feedback_age_s: Option<f64>,
    /// The newest status bits.
    pub status: u16,
    /// Those bits by name.
    pub flags: Vec<String>,
}

impl OperatorLink {
    /// The record of `link` at `t_s`.
    pub fn new(t_s: f64, link: &LinkStatus) -> OperatorLink {
        OperatorLink {
            t_s,
            rtt_ms: link.rtt_ms,
            loss_up: link.loss_up,
            loss_down: link.loss_down,
            command_age_ms: link.command_age_ms,
            feedback_age_s: link.feedback_age_s,
            status: link.status.0,
            flags: teleop::flags(link.status).into_iter().map(String::from).collect(),
        }
    }
}

/// The schema of [`StickRecord`].
pub fn stick() -> Schema {
    Schema::new(
        "teleop.Stick",
        &object(
            "teleop.Stick",
            "The operator's stick each GPP period",
            &[
                ("t_s", foxglove::t_s()),
                ("x_m", numbers(2, "X_m, each axis -1..1: x forward, y left")),
                ("deadman", boolean("Deadman held")),
            ],
        ),
    )
}

/// The schema of [`TorqueRecord`].
pub fn torque() -> Schema {
    Schema::new(
        "teleop.Torque",
        &object(
            "teleop.Torque",
            "The force reflected to the operator each GPP period (eq 4-5)",
            &[
                ("t_s", foxglove::t_s()),
                ("f_b", numbers(2, "F_b of the newest feedback, robot frame (N)")),
                ("tau", numbers(2, "tau_b rendered, full scale 1")),
                ("saturated", boolean("K_b F_b was beyond x_max")),
                ("fade", number("1 with fresh feedback, falling to 0 as it goes stale")),
            ],
        ),
    )
}

/// The schema of [`OperatorLink`].
pub fn operator_link() -> Schema {
    Schema::new(
        "teleop.OperatorLink",
        &object(
            "teleop.OperatorLink",
            "Link health as the operator station measures it",
            &[
                ("t_s", foxglove::t_s()),
                ("rtt_ms", nullable(number("Newest network round trip (ms)"))),
                ("loss_up", number("Commands that never took effect (fraction)")),
                ("loss_down", number("Feedback that never arrived (fraction)")),
                (
                    "command_age_ms",
                    nullable(number("Age of the command the robot applied (ms)")),
                ),
                ("feedback_age_s", nullable(number("Seconds since the newest feedback"))),
                ("status", count("Status bits of the newest feedback")),
                (
                    "flags",
                    array(serde_json::json!({"type": "string"}), "Status bits set, by name"),
                ),
            ],
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Serialize>(schema: Schema, sample: &T) {
        schema.assert_conforms(sample);
    }

    #[test]
    fn every_record_matches_its_schema() {
        check(
            stick(),
            &StickRecord {
                t_s: 1.0,
                x_m: [0.5, -0.5],
                deadman: true,
            },
        );
        check(
            torque(),
            &TorqueRecord {
                t_s: 1.0,
                f_b: [1.0, 2.0],
                tau: [0.05, 0.1],
                saturated: false,
                fade: 1.0,
            },
        );
        let mut status = LinkStatus::default();
        check(operator_link(), &OperatorLink::new(1.0, &status));
        status.rtt_ms = Some(1.5);
        status.command_age_ms = Some(20.0);
        status.feedback_age_s = Some(0.01);
        check(operator_link(), &OperatorLink::new(1.0, &status));
    }

    #[test]
    fn the_link_is_recorded_at_10_hz_and_the_stick_every_period() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("operator.mcap");
        let recorder = Recorder::create(&path, teleop_record::RecordOptions::default()).unwrap();
        let mut gpp = GppRecorder::new(OperatorRecorder::new(&recorder, 0.0));
        for k in 0..10 {
            let t_s = k as f64 * 0.05;
            gpp.period(
                t_s,
                &Stick::default(),
                &Torque::default(),
                [0.0; 2],
                &LinkStatus::default(),
            );
        }
        let stats = recorder.finish();
        let bytes = std::fs::read(&path).unwrap();
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        for m in teleop_record::mcap::MessageStream::new(&bytes).unwrap() {
            *counts.entry(m.unwrap().channel.topic.clone()).or_default() += 1;
        }
        assert_eq!(stats.written, 25, "{stats}");
        assert_eq!(counts["/operator/stick"], 10);
        assert_eq!(counts["/operator/torque"], 10);
        assert_eq!(counts["/operator/link"], 5, "{counts:?}");
    }
}
