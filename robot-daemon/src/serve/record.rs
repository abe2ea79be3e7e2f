//! What `serve --record FILE.mcap` records: the robot's topics, each a
//! JSON message with its schema, timed on the robot clock.
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/robot/command` | `teleop.Command` | every command handled, with the refusal if refused |
//! | `/robot/feedback` | `teleop.Feedback` | every feedback period |
//! | `/robot/pose` | `foxglove.PoseInFrame` (`odom`) | every feedback period |
//! | `/robot/tf` | `foxglove.FrameTransform` (`world` → `odom` once, `odom` → `base_link`) | every feedback period |
//! | `/robot/truth` | `foxglove.PoseInFrame` (`world`) | every feedback period, simulators only |
//! | `/robot/dap` | `teleop.DapCycle` | every DAP cycle |
//! | `/robot/sonar` | `foxglove.LaserScan` (`base_link`) | every new scan |
//! | `/robot/link` | `teleop.RobotLink` | 10 Hz |
//! | `/robot/camera` | `foxglove.CompressedImage` (`camera`) | every frame the view task sends ([`RobotRecorder::camera`]) |
//! | `/robot/scene` | `teleop.Scene` | every scene the view task sends ([`RobotRecorder::scene`]) |
//!
//! Every message carries `t_s`, when it happened on the robot clock (a
//! command's arrival, a scan's taking); its log time is when the loop
//! recorded it. All of it costs the loop one JSON serialization per
//! message and a queue push that never waits (see [`teleop_record`]).

use nalgebra::{Isometry2, Vector2};
use serde::Serialize;
use teleop_protocol::operator_to_robot::Command;
use teleop_protocol::robot_to_operator::{CameraFrame, Counters, Feedback, Scene};
use teleop_record::foxglove::{self, FrameTransform, LaserScan, Pose, Quaternion, Vector3};
use teleop_record::schema::{Schema, array, boolean, count, nullable, numbers, object, string};
use teleop_record::{Channel, Every, RecordStats, Recorder, SessionClock, teleop};

use crate::backend::BaseHealth;
use crate::can::CanCounters;
use crate::core::session::{Rejection, SessionId};
use crate::core::sonar::SonarLayout;
use crate::core::supervisor::{PlannedCycle, Scan, StopReason};
use crate::serve::control::hex;

/// Period of `/robot/link` (s).
const LINK_PERIOD_S: f64 = 0.1;

/// The robot's topics on a recording; clones share it. The loop records
/// through [`LoopRecorder`]; other tasks (the camera's) call
/// [`RobotRecorder::camera`] and [`RobotRecorder::scene`].
#[derive(Debug, Clone)]
pub struct RobotRecorder {
    clock: SessionClock,
    layout: SonarLayout,
    command: Channel,
    feedback: Channel,
    pose: Channel,
    tf: Channel,
    truth: Channel,
    dap: Channel,
    sonar: Channel,
    link: Channel,
    camera: Channel,
    scene: Channel,
}

impl RobotRecorder {
    /// Declares the robot's topics on `recorder`; the robot clock reads
    /// `now_s` now.
    pub fn new(recorder: &Recorder, now_s: f64, layout: SonarLayout) -> RobotRecorder {
        let pose = foxglove::pose_in_frame();
        let topics = RobotRecorder {
            clock: recorder.session_clock(now_s),
            layout,
            command: recorder.channel("/robot/command", &teleop::command()),
            feedback: recorder.channel("/robot/feedback", &teleop::feedback()),
            pose: recorder.channel("/robot/pose", &pose),
            tf: recorder.channel("/robot/tf", &foxglove::frame_transform()),
            truth: recorder.channel("/robot/truth", &pose),
            dap: recorder.channel("/robot/dap", &dap_cycle()),
            sonar: recorder.channel("/robot/sonar", &foxglove::laser_scan()),
            link: recorder.channel("/robot/link", &robot_link()),
            camera: recorder.channel("/robot/camera", &foxglove::compressed_image()),
            scene: recorder.channel("/robot/scene", &teleop::scene()),
        };
        // The odometry starts at the true pose, so `odom` is `world` (it
        // drifts from there): one transform lets Foxglove draw the truth,
        // the scene and the odometry in one frame.
        let at = topics.clock.at(now_s);
        topics.tf.log(
            at,
            &FrameTransform {
                t_s: now_s,
                timestamp: at.timestamp(),
                parent_frame_id: "world".into(),
                child_frame_id: "odom".into(),
                translation: Vector3 { x: 0.0, y: 0.0, z: 0.0 },
                rotation: Quaternion::yaw(0.0),
            },
        );
        topics
    }

    /// The recording.
    pub fn recorder(&self) -> &Recorder {
        self.command.recorder()
    }

    /// A camera frame as sent at `now_s` (robot clock); its timestamp is
    /// when it was taken.
    pub fn camera(&self, now_s: f64, frame: &CameraFrame) {
        let taken_s = frame.taken_us as f64 * 1e-6;
        let image = teleop::image(taken_s, self.clock.at(taken_s), frame);
        self.camera.log(self.clock.at(now_s), &image);
    }

    /// The simulator's scene as sent at `now_s` (robot clock).
    pub fn scene(&self, now_s: f64, scene: &Scene) {
        let t_s = scene.t_us as f64 * 1e-6;
        self.scene.log(self.clock.at(now_s), &teleop::Scene::new(t_s, scene));
    }
}

/// The loop's state one servo period, for [`LoopRecorder::tick`].
#[derive(Debug, Clone, Copy)]
pub struct LoopState<'a> {
    /// Robot clock (s).
    pub now_s: f64,
    /// The newest DAP cycle, when it ran this period.
    pub planned: Option<&'a PlannedCycle>,
    /// The feedback, when one was due this period.
    pub feedback: Option<&'a Feedback>,
    /// The true pose, when the backend knows it.
    pub truth: Option<Isometry2<f64>>,
    /// The counters now.
    pub counters: Counters,
    /// Whether a controller holds the lease.
    pub controller: bool,
    /// Sessions open.
    pub sessions: usize,
    /// Why the robot brakes, if it does.
    pub stop: Option<StopReason>,
    /// The base's faults and counters (CAN).
    pub base: Option<&'a BaseHealth>,
}

/// The control loop's recorder: decides which of each period's state is
/// new (a scan, a DAP cycle) or due (the link rate).
#[derive(Debug)]
pub struct LoopRecorder {
    topics: RobotRecorder,
    last_scan_s: Option<f64>,
    link_due: Every,
    refusals: RefusalBudget,
}

/// Most refused commands recorded a second: a controller that floods the
/// robot with bad commands must not flood the recording (or the loop's
/// time with their serialization); the rest are only counted, in
/// `/robot/link`'s `commands_rejected`.
const REFUSALS_PER_S: u32 = 50;

/// How many refusals the current second has left to record.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RefusalBudget {
    second_s: f64,
    left: u32,
}

impl RefusalBudget {
    /// Whether a refusal at `now_s` is recorded, spending from the budget.
    fn spend(&mut self, now_s: f64) -> bool {
        if now_s - self.second_s >= 1.0 || now_s < self.second_s {
            *self = RefusalBudget {
                second_s: now_s,
                left: REFUSALS_PER_S,
            };
        }
        let ok = self.left > 0;
        self.left = self.left.saturating_sub(1);
        ok
    }
}

impl LoopRecorder {
    /// Records the loop on `topics`.
    pub fn new(topics: RobotRecorder) -> LoopRecorder {
        LoopRecorder {
            topics,
            last_scan_s: None,
            link_due: Every::new(LINK_PERIOD_S),
            refusals: RefusalBudget {
                second_s: f64::NEG_INFINITY,
                left: 0,
            },
        }
    }

    /// A command handled at `now_s`, applied or `refused` (at most
    /// 50 refusals a second).
    pub fn command(
        &mut self,
        now_s: f64,
        session: SessionId,
        command: &Command,
        arrived_s: f64,
        refused: Option<&Rejection>,
    ) {
        if refused.is_some() && !self.refusals.spend(now_s) {
            return;
        }
        let t = &self.topics;
        let record = teleop::Command::new(arrived_s, hex(session), command, refused.map(|r| r.to_string()));
        t.command.log(t.clock.at(now_s), &record);
    }

    /// The newest scan at `now_s`, recorded when it is new.
    pub fn scan(&mut self, now_s: f64, scan: Option<&Scan>) {
        if let Some(scan) = scan
            && self.last_scan_s != Some(scan.taken_at_s)
        {
            self.last_scan_s = Some(scan.taken_at_s);
            let t = &self.topics;
            t.sonar.log(t.clock.at(now_s), &sonar_scan(&t.layout, scan, t.clock));
        }
    }

    /// Records what else is new or due this period.
    pub fn tick(&mut self, s: &LoopState<'_>) {
        let t = &self.topics;
        let at = t.clock.at(s.now_s);
        if let Some(plan) = s.planned {
            t.dap.log(at, &DapCycle::new(plan));
        }
        if let Some(feedback) = s.feedback {
            t.feedback.log(at, &teleop::Feedback::new(s.now_s, feedback));
            let [x, y, heading] = feedback.pose;
            t.pose.log(at, &teleop::pose(s.now_s, at, "odom", feedback.pose));
            t.tf.log(
                at,
                &FrameTransform {
                    t_s: s.now_s,
                    timestamp: at.timestamp(),
                    parent_frame_id: "odom".into(),
                    child_frame_id: "base_link".into(),
                    translation: Vector3 { x, y, z: 0.0 },
                    rotation: Quaternion::yaw(heading),
                },
            );
            if let Some(truth) = s.truth {
                let pose = [truth.translation.x, truth.translation.y, truth.rotation.angle()];
                t.truth.log(at, &teleop::pose(s.now_s, at, "world", pose));
            }
        }
        if self.link_due.due(s.now_s) {
            t.link.log(
                at,
                &RobotLink {
                    t_s: s.now_s,
                    counters: s.counters,
                    controller: s.controller,
                    sessions: s.sessions,
                    stop: s.stop.map(stop_name),
                    base: s.base.map(|b| BaseState {
                        faults: b.faults.iter().map(|f| f.to_string()).collect(),
                        counters: b.counters,
                    }),
                },
            );
        }
    }

    /// Ends the recording: the file's summary, and the final counts.
    pub fn finish(self) -> RecordStats {
        self.topics.recorder().finish()
    }
}

/// `teleop.DapCycle`: one DAP cycle's internals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DapCycle {
    /// When it ran (s, robot clock).
    pub t_s: f64,
    /// F_m, the operator's pull at the current velocity, world frame (N).
    pub f_m: [f64; 2],
    /// Each F_oi at the current velocity, robot frame (N).
    pub f_o: Vec<[f64; 2]>,
    /// Each repulsion's collision vector, from the obstacle to the robot
    /// centre, robot frame (m).
    pub collision_vectors: Vec<[f64; 2]>,
    /// F_b = Σ F_oi, robot frame (N): what the operator feels.
    pub f_b: [f64; 2],
    /// ẍ_s, world frame (m/s²).
    pub xdd_s: [f64; 2],
    /// X_r, world frame (m).
    pub x_r: [f64; 2],
    /// Ẋ_r, world frame (m/s).
    pub v_r: [f64; 2],
    /// Why the cycle refused its input and braked, if it did.
    pub fault: Option<String>,
}

impl DapCycle {
    /// The record of `plan`.
    pub fn new(plan: &PlannedCycle) -> DapCycle {
        let out = &plan.output;
        let v_robot = plan.pose.rotation.inverse() * plan.velocity;
        let pair = |v: Vector2<f64>| [v.x, v.y];
        DapCycle {
            t_s: plan.at_s,
            f_m: pair(out.attraction),
            f_o: out.repulsions.iter().map(|r| pair(r.force_at(v_robot))).collect(),
            collision_vectors: out.repulsions.iter().map(|r| pair(r.along)).collect(),
            f_b: pair(out.feedback_force),
            xdd_s: pair(out.acceleration),
            x_r: [out.reference.position.x, out.reference.position.y],
            v_r: pair(out.reference.velocity),
            fault: out.fault.map(|f| f.to_string()),
        }
    }
}

/// `teleop.RobotLink`: who is connected and what the robot counted.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotLink {
    /// Robot clock (s).
    pub t_s: f64,
    /// The counters.
    pub counters: Counters,
    /// Whether a controller holds the lease.
    pub controller: bool,
    /// Sessions open.
    pub sessions: usize,
    /// Why the robot brakes ([`stop_name`]), if it does.
    pub stop: Option<&'static str>,
    /// The CAN base's state; `null` for the simulator.
    pub base: Option<BaseState>,
}

/// The CAN base's faults and counters in a [`RobotLink`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaseState {
    /// Every fault active, most important first, in words.
    pub faults: Vec<String>,
    /// The backend's counts.
    pub counters: CanCounters,
}

/// A stop reason's name in recordings.
pub fn stop_name(stop: StopReason) -> &'static str {
    match stop {
        StopReason::ShuttingDown => "shutting_down",
        StopReason::EStop => "estop",
        StopReason::BaseFault => "base_fault",
        StopReason::NoController => "no_controller",
        StopReason::Watchdog => "watchdog",
        StopReason::Deadman => "deadman",
    }
}

/// A scan as a `foxglove.LaserScan` from the robot centre: each range is
/// the transducer's plus its mount radius (the echo lies on its axis), and
/// transducer 0 is on the heading, the rest counter-clockwise.
pub fn sonar_scan(layout: &SonarLayout, scan: &Scan, clock: SessionClock) -> LaserScan {
    let n = scan.ranges.len();
    LaserScan {
        t_s: scan.taken_at_s,
        timestamp: clock.at(scan.taken_at_s).timestamp(),
        frame_id: "base_link".into(),
        pose: Pose::planar(0.0, 0.0, 0.0),
        start_angle: 0.0,
        end_angle: layout.spacing() * n.saturating_sub(1) as f64,
        ranges: scan.ranges.iter().map(|r| r + layout.mount_radius_m).collect(),
        intensities: Vec::new(),
    }
}

/// The schema of [`DapCycle`].
pub fn dap_cycle() -> Schema {
    let vectors = |d| array(numbers(2, d), d);
    Schema::new(
        "teleop.DapCycle",
        &object(
            "teleop.DapCycle",
            "One cycle of the dynamic avoidance planner (T2): the forces and references of eq 3 and 10-13",
            &[
                ("t_s", foxglove::t_s()),
                (
                    "f_m",
                    numbers(2, "F_m, the operator's pull at the current velocity, world frame (N)"),
                ),
                ("f_o", vectors("Each F_oi at the current velocity, robot frame (N)")),
                (
                    "collision_vectors",
                    vectors("Each repulsion's vector from the obstacle to the robot centre, robot frame (m)"),
                ),
                ("f_b", numbers(2, "F_b = sum of F_oi, robot frame (N)")),
                (
                    "xdd_s",
                    numbers(2, "Acceleration of the control point, world frame (m/s^2)"),
                ),
                ("x_r", numbers(2, "X_r, reference position, world frame (m)")),
                ("v_r", numbers(2, "Reference velocity, world frame (m/s)")),
                ("fault", nullable(string("Why the cycle refused its input and braked"))),
            ],
        ),
    )
}

/// The schema of [`RobotLink`].
pub fn robot_link() -> Schema {
    let base = object(
        "teleop.BaseState",
        "The CAN base's faults and counters",
        &[
            ("faults", array(serde_json::json!({"type": "string"}), "Active faults")),
            (
                "counters",
                serde_json::json!({"type": "object", "description": "The CAN backend's counts"}),
            ),
        ],
    );
    Schema::new(
        "teleop.RobotLink",
        &object(
            "teleop.RobotLink",
            "Sessions, counters and stop state of the robot daemon",
            &[
                ("t_s", foxglove::t_s()),
                ("counters", teleop::counters()),
                ("controller", boolean("A controller holds the lease")),
                ("sessions", count("Sessions open")),
                (
                    "stop",
                    nullable(string(
                        "Why the robot brakes: shutting_down, estop, base_fault, no_controller, watchdog, deadman",
                    )),
                ),
                ("base", nullable(base)),
            ],
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::avoidance::Repulsion;
    use crate::core::dap::DapOutput;
    use crate::core::impedance::VirtualDynamics;
    use crate::core::reference::Reference;
    use nalgebra::Point2;

    fn check<T: Serialize>(schema: Schema, sample: &T) {
        schema.assert_conforms(sample);
    }

    fn plan(heading: f64) -> PlannedCycle {
        PlannedCycle {
            at_s: 1.0,
            pose: Isometry2::new(Vector2::new(1.0, 2.0), heading),
            velocity: Vector2::new(0.0, 0.5),
            output: DapOutput {
                reference: Reference {
                    position: Point2::new(1.5, 2.0),
                    velocity: Vector2::new(0.3, 0.0),
                },
                attraction: Vector2::new(2.0, 0.0),
                repulsions: vec![Repulsion {
                    push: Vector2::new(-1.0, 0.0),
                    damping: 2.0,
                    along: Vector2::new(-0.8, 0.1),
                    sensors: vec![0],
                }],
                feedback_force: Vector2::new(-1.0, -1.0),
                acceleration: Vector2::new(0.1, 0.2),
                dynamics: VirtualDynamics {
                    drive: Vector2::zeros(),
                    damping: 1.0,
                    mass: 1.0,
                },
                fault: None,
                ranges: vec![1.0; 16],
            },
        }
    }

    #[test]
    fn a_dap_cycle_records_each_obstacle_force_at_the_robot_frame_velocity() {
        // Facing +y, a world velocity along +y is forward in the robot frame:
        // the damper takes 2 N·s/m × 0.5 m/s off x.
        let c = DapCycle::new(&plan(std::f64::consts::FRAC_PI_2));
        assert!(
            (c.f_o[0][0] - -2.0).abs() < 1e-9 && c.f_o[0][1].abs() < 1e-9,
            "{:?}",
            c.f_o
        );
        assert_eq!(c.collision_vectors, vec![[-0.8, 0.1]]);
        assert_eq!((c.f_m, c.f_b, c.x_r), ([2.0, 0.0], [-1.0, -1.0], [1.5, 2.0]));
        check(dap_cycle(), &c);
    }

    #[test]
    fn link_and_scan_match_their_schemas() {
        let link = RobotLink {
            t_s: 1.0,
            counters: Counters::default(),
            controller: true,
            sessions: 1,
            stop: Some(stop_name(StopReason::Watchdog)),
            base: Some(BaseState {
                faults: vec!["drive module silent".into()],
                counters: CanCounters::default(),
            }),
        };
        check(robot_link(), &link);
        check(
            robot_link(),
            &RobotLink {
                base: None,
                stop: None,
                ..link
            },
        );
        let layout = SonarLayout::default();
        let scan = Scan {
            ranges: vec![1.0; 16],
            taken_at_s: 2.0,
        };
        let laser = sonar_scan(&layout, &scan, SessionClock::starting_at(teleop_record::LogTime(0)));
        assert!(
            (laser.ranges[0] - 1.2).abs() < 1e-12,
            "from the centre, not the transducer"
        );
        assert!((laser.end_angle - 15.0 * std::f64::consts::TAU / 16.0).abs() < 1e-12);
        assert_eq!((laser.timestamp.sec, laser.timestamp.nsec), (2, 0));
        check(foxglove::laser_scan(), &laser);
    }

    #[test]
    fn the_loop_records_new_scans_due_feedback_and_refusals_once_each() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("robot.mcap");
        let recorder = Recorder::create(&path, teleop_record::RecordOptions::default()).unwrap();
        let mut record = LoopRecorder::new(RobotRecorder::new(&recorder, 0.0, SonarLayout::default()));
        let scan = Scan {
            ranges: vec![2.0; 16],
            taken_at_s: 0.0,
        };
        let feedback = Feedback {
            seq: 0,
            robot_time_us: 0,
            echo: None,
            force: [0.0; 2],
            pose: [0.0, 0.0, 0.0],
            twist: [0.0; 2],
            ranges: vec![2.0; 16],
            collision_vectors: vec![],
            status: teleop_protocol::robot_to_operator::Status::default(),
            counters: Counters::default(),
        };
        let planned = plan(0.0);
        for k in 0..5 {
            let now_s = k as f64 * 0.01;
            record.scan(now_s, Some(&scan));
            record.tick(&LoopState {
                now_s,
                planned: (k == 0).then_some(&planned),
                feedback: (k % 2 == 0).then_some(&feedback),
                truth: Some(Isometry2::identity()),
                counters: Counters::default(),
                controller: false,
                sessions: 0,
                stop: Some(StopReason::NoController),
                base: None,
            });
        }
        let command = Command {
            seq: 1,
            sent_at_us: 0,
            x_d: [0.0; 2],
            v_d: [0.0; 2],
            enable: true,
        };
        record.command(0.05, 42, &command, 0.04, Some(&Rejection::NotController { seq: 1 }));
        // A flood of refusals: only the second's budget is recorded.
        for k in 0..200 {
            let refusal = Rejection::NotController { seq: 2 + k };
            record.command(0.06 + 1e-4 * k as f64, 42, &command, 0.04, Some(&refusal));
        }
        // An applied command is always recorded, budget or not.
        record.command(0.09, 7, &command, 0.085, None);
        let stats = record.finish();
        assert_eq!((stats.dropped, stats.error.as_deref()), (0, None), "{stats}");
        let bytes = std::fs::read(&path).unwrap();
        let mut counts = std::collections::BTreeMap::<String, usize>::new();
        let mut refused = Vec::new();
        for m in teleop_record::mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == "/robot/command" {
                let c: teleop::Command = serde_json::from_slice(&m.data).unwrap();
                refused.push(c.refused);
            }
            *counts.entry(m.channel.topic.clone()).or_default() += 1;
        }
        let count = |t: &str| counts.get(t).copied().unwrap_or(0);
        assert_eq!(count("/robot/sonar"), 1, "{counts:?}");
        assert_eq!(count("/robot/dap"), 1);
        assert_eq!(
            (count("/robot/feedback"), count("/robot/pose"), count("/robot/tf")),
            (3, 3, 1 + 3),
        );
        assert_eq!(count("/robot/truth"), 3);
        assert_eq!(count("/robot/link"), 1, "10 Hz: once in 40 ms");
        assert_eq!(
            refused.len(),
            REFUSALS_PER_S as usize + 1,
            "the budget, and the applied command"
        );
        assert_eq!(
            refused[0].as_deref(),
            Some("command 1 from a session that is not the controller")
        );
        assert_eq!(refused.last(), Some(&None), "the applied command");
    }
}
