//! Messages the robot daemon sends to the operator station.

use serde::{Deserialize, Serialize};

use crate::Role;

/// The answer to an accepted [`crate::operator_to_robot::Hello`]: what the
/// operator needs to know about this robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    /// The robot's [`crate::WIRE_VERSION`].
    pub version: u16,
    /// Names this session in both sides' logs.
    pub session_id: u64,
    /// The robot's name.
    pub robot_name: String,
    /// The role granted.
    pub role: Role,
    /// What the base may do.
    pub limits: LimitsInfo,
    /// The sonar ring, to draw the ranges in feedback.
    pub sonar: SonarInfo,
    /// Loop periods and timeouts.
    pub periods: Periods,
    /// The avoidance method in use.
    pub method: String,
    /// The gains in use, by name.
    pub gains: Vec<(String, f64)>,
}

/// The base's limits, as the servo enforces them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LimitsInfo {
    /// Largest |u| (m/s).
    pub max_speed_mps: f64,
    /// Largest change of u per second (m/s²).
    pub max_accel_mps2: f64,
    /// Largest |ω| (rad/s).
    pub max_turn_rate_rps: f64,
    /// Deceleration of every safety stop: watchdog, deadman, e-stop, stale
    /// sonar, shutdown (m/s²).
    pub brake_decel_mps2: f64,
}

/// The sonar ring: `count` transducers evenly spaced, number 0 on the
/// heading, counter-clockwise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SonarInfo {
    /// Transducers.
    pub count: u16,
    /// Distance from the robot centre (m).
    pub mount_radius_m: f64,
    /// Shortest range reported (m).
    pub min_range_m: f64,
    /// Range reported when no echo is heard (m).
    pub max_range_m: f64,
}

/// The robot's loop periods and timeouts (s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Periods {
    /// T1, servo.
    pub servo_s: f64,
    /// T2, DAP and sonar.
    pub dap_s: f64,
    /// T3, the GPP period the robot expects commands at.
    pub gpp_s: f64,
    /// Feedback period.
    pub feedback_s: f64,
    /// No valid command for this long trips the watchdog.
    pub command_timeout_s: f64,
}

/// Why the robot refused a session; the connection closes after it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
pub enum Reject {
    /// The operator speaks another wire version.
    #[error("robot speaks wire version {robot}, operator {operator}: use matching releases")]
    VersionMismatch {
        /// The robot's version.
        robot: u16,
        /// The operator's.
        operator: u16,
    },
    /// Another controller holds the lease.
    #[error("`{holder}` is driving this robot; connect as an observer or wait until it disconnects")]
    LeaseHeld {
        /// The holder's client name.
        holder: String,
    },
    /// The first message was not a hello, or came too late.
    #[error("the session must open with a hello within {timeout_s} s")]
    NoHello {
        /// How long the robot waited.
        timeout_s: f64,
    },
    /// The daemon is shutting down.
    #[error("the robot daemon is shutting down")]
    ShuttingDown,
    /// The peer's certificate is the robot's own, not an operator's.
    #[error("certificate `{name}` is this robot's own; connect with an operator certificate")]
    NotAnOperator {
        /// The certificate's name.
        name: String,
    },
    /// As many sessions as the robot serves are open.
    #[error("the robot serves at most {limit} sessions at once; try again when one closes")]
    Busy {
        /// The limit.
        limit: u16,
    },
}

/// The robot's state, sent as a datagram to every session at the feedback
/// rate. Robot frame for forces, world (odometry) frame for the pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feedback {
    /// Increases by one per feedback to this session: gaps are loss.
    pub seq: u64,
    /// When it left, µs on the robot's monotonic clock.
    pub robot_time_us: u64,
    /// The newest command applied, if any.
    pub echo: Option<CommandEcho>,
    /// F_b (eq 3), robot frame (N).
    pub force: [f64; 2],
    /// Odometry pose: x, y (m), heading (rad).
    pub pose: [f64; 3],
    /// Translation speed u (m/s) and turn rate ω (rad/s) commanded to the base.
    pub twist: [f64; 2],
    /// Sonar ranges (m), one per transducer.
    pub ranges: Vec<f32>,
    /// Collision vectors, from each obstacle to the robot centre, robot frame (m).
    pub collision_vectors: Vec<[f32; 2]>,
    /// Status bits, [`Status`].
    pub status: Status,
    /// Counters since the daemon started.
    pub counters: Counters,
}

/// A command's sequence number and send time returned to its sender, with
/// how long it waited at the robot, so the operator can tell the network
/// round trip (RTT − hold) apart from the feedback period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandEcho {
    /// The command's seq.
    pub seq: u64,
    /// The command's send time (operator clock, µs).
    pub sent_at_us: u64,
    /// From the command's arrival to this feedback's departure (µs).
    pub hold_us: u64,
}

/// Status bits of a feedback.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Status(pub u16);

impl Status {
    /// No valid command within `command_timeout`: braking or stopped.
    pub const WATCHDOG: u16 = 1 << 0;
    /// E-stop latched.
    pub const ESTOP: u16 = 1 << 1;
    /// Sonar data is too old to plan with: stopped, may turn in place.
    pub const SONAR_STALE: u16 = 1 << 2;
    /// The controller's deadman is released.
    pub const DEADMAN_RELEASED: u16 = 1 << 3;
    /// A controller holds the lease.
    pub const CONTROLLED: u16 = 1 << 4;
    /// The DAP refused its input this cycle.
    pub const DAP_FAULT: u16 = 1 << 5;
    /// The daemon is stopping the robot to exit.
    pub const SHUTTING_DOWN: u16 = 1 << 6;
    /// The wheel command is still: translation and turn rate both under
    /// 1 mm/s and 1 mrad/s (what the base reports may lag by its own response).
    pub const STOPPED: u16 = 1 << 7;
    /// The base reports a fault (a silent module, a CAN bus error, a module
    /// in fault): braking or stopped whatever the operator asks; once it
    /// clears, release the deadman once to drive again.
    pub const BASE_FAULT: u16 = 1 << 8;

    /// Whether `bit` is set.
    pub fn has(self, bit: u16) -> bool {
        self.0 & bit != 0
    }

    /// This status with `bit` set to `on`.
    pub fn with(self, bit: u16, on: bool) -> Status {
        if on {
            Status(self.0 | bit)
        } else {
            Status(self.0 & !bit)
        }
    }
}

/// Counters since the daemon started (`commands_applied`: since the current
/// controller joined), so the operator can compute the uplink loss and see
/// what the robot refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Commands applied from the current controller.
    pub commands_applied: u64,
    /// Commands refused: non-finite, out of range, stale, out of order or
    /// from an observer.
    pub commands_rejected: u64,
    /// Datagrams or control messages that did not decode.
    pub undecodable: u64,
    /// Servo periods that started late by more than a period.
    pub overruns: u64,
    /// Contact onsets the backend detected (the simulator's ground truth).
    pub contacts: u32,
    /// Datagrams dropped before the control loop: observers' commands, and
    /// any arriving while the loop's inbox was full.
    pub dropped: u64,
    /// Connections refused in the TLS handshake (no or foreign certificate).
    pub refused_handshakes: u64,
}

/// Every datagram the robot sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Datagram {
    /// The robot's state.
    Feedback(Feedback),
}

/// Every control-stream message the robot sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// The session is open.
    Welcome(Welcome),
    /// The session is refused.
    Reject(Reject),
    /// The answer to a ping.
    Pong(Pong),
    /// Parameters were applied; the values now in use.
    ParamsApplied {
        /// Method in use.
        method: String,
        /// Gains in use.
        gains: Vec<(String, f64)>,
    },
    /// A control request was refused, with why.
    Refused {
        /// What to tell the operator.
        reason: String,
    },
}

/// The answer to a [`crate::operator_to_robot::Ping`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pong {
    /// The ping's id.
    pub id: u32,
    /// The ping's send time (operator clock, µs).
    pub ping_sent_at_us: u64,
    /// When the robot answered (robot clock, µs).
    pub robot_time_us: u64,
}

/// Every message on the view stream: what the operator *sees*, at a low
/// rate (a few per second), apart from the datagrams that carry what it
/// *feels*, so a picture never delays a feedback. The robot sends bursts,
/// each a unidirectional stream of its own (the scene if it changed, then
/// the newest frame, then finish); the operator allows one at a time, so
/// the next burst waits until the last was read and carries the newest of
/// each kind: frames the operator could not take are skipped, not queued.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum View {
    /// A picture from the forward camera.
    Frame(CameraFrame),
    /// The simulator's world (only when the backend is simulated).
    Scene(Scene),
}

/// One picture from the robot's forward camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraFrame {
    /// Increases by one per frame taken: gaps are frames skipped or lost.
    pub seq: u64,
    /// When the picture was taken, µs on the robot's clock: earlier than its
    /// departure by the camera's own latency.
    pub taken_us: u64,
    /// Pixels across.
    pub width: u16,
    /// Pixels down.
    pub height: u16,
    /// Full horizontal field of view (rad).
    pub fov_rad: f32,
    /// How `data` is encoded.
    pub format: ImageFormat,
    /// The encoded picture, at most [`crate::MAX_VIEW_BYTES`] in all.
    pub data: Vec<u8>,
}

/// Encodings of a [`CameraFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ImageFormat {
    /// PNG, 8-bit RGB.
    Png,
}

impl ImageFormat {
    /// The name Foxglove's `CompressedImage` and browsers know it by.
    pub fn name(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
        }
    }
}

/// The simulator's world at one instant: the obstacles to draw on the
/// operator's map, and the robot's true pose to draw next to its odometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The instant, µs on the robot's clock.
    pub t_us: u64,
    /// The robot's true pose: x, y (m), heading (rad), world frame (the
    /// odometry starts there too, and drifts).
    pub truth: [f64; 3],
    /// Every obstacle's outline, world frame; at most [`crate::MAX_OUTLINES`].
    pub obstacles: Vec<Outline>,
}

/// An obstacle's outline, world frame (m). Snake-case names, for the
/// JSON of recordings and the dashboard (postcard encodes the variant's
/// index, not its name).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outline {
    /// A disc.
    Circle {
        /// Centre.
        centre: [f32; 2],
        /// Radius.
        radius: f32,
    },
    /// A closed polygon, at most [`crate::MAX_OUTLINE_POINTS`] vertices.
    Polygon {
        /// Vertices in order.
        points: Vec<[f32; 2]>,
    },
}

/// A view message that decoded but is out of bounds: input from the
/// network, refused before anyone draws it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvalidView {
    /// A scene with more outlines than [`crate::MAX_OUTLINES`].
    #[error("scene with {count} outlines, over the {max} limit")]
    TooManyOutlines {
        /// Outlines in the scene.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// A polygon with more vertices than [`crate::MAX_OUTLINE_POINTS`], or
    /// fewer than two.
    #[error("polygon with {count} vertices: between 2 and {max} are allowed")]
    PolygonPoints {
        /// Its vertices.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// A coordinate, radius, pose or field of view that is NaN, infinite,
    /// or negative where a size is meant.
    #[error("{what} is {value}, not a finite number in range")]
    OutOfRange {
        /// Which number.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A frame with no pixels, or no data.
    #[error("camera frame of {width}×{height} px with {len} bytes of data")]
    EmptyFrame {
        /// Pixels across.
        width: u16,
        /// Pixels down.
        height: u16,
        /// Bytes of data.
        len: usize,
    },
}

impl View {
    /// Whether the message is within bounds (see [`InvalidView`]); the size
    /// limit is the framing's, [`crate::MAX_VIEW_BYTES`].
    pub fn validate(&self) -> Result<(), InvalidView> {
        match self {
            View::Frame(frame) => frame.validate(),
            View::Scene(scene) => scene.validate(),
        }
    }
}

impl CameraFrame {
    /// Whether the frame has pixels, data and a field of view in (0, 2π].
    pub fn validate(&self) -> Result<(), InvalidView> {
        if self.width == 0 || self.height == 0 || self.data.is_empty() {
            return Err(InvalidView::EmptyFrame {
                width: self.width,
                height: self.height,
                len: self.data.len(),
            });
        }
        let fov = f64::from(self.fov_rad);
        if !(fov > 0.0 && fov <= std::f64::consts::TAU) {
            return Err(InvalidView::OutOfRange {
                what: "field of view",
                value: fov,
            });
        }
        Ok(())
    }
}

impl Scene {
    /// Whether the scene has at most [`crate::MAX_OUTLINES`] outlines, each
    /// polygon 2 to [`crate::MAX_OUTLINE_POINTS`] vertices (a wall is a
    /// polygon of two), and only finite numbers.
    pub fn validate(&self) -> Result<(), InvalidView> {
        if self.obstacles.len() > crate::MAX_OUTLINES {
            return Err(InvalidView::TooManyOutlines {
                count: self.obstacles.len(),
                max: crate::MAX_OUTLINES,
            });
        }
        for value in self.truth {
            finite("true pose", value)?;
        }
        self.obstacles.iter().try_for_each(Outline::validate)
    }
}

impl Outline {
    /// Whether the outline is within bounds (see [`Scene::validate`]).
    pub fn validate(&self) -> Result<(), InvalidView> {
        match self {
            Outline::Circle { centre, radius } => {
                centre.iter().try_for_each(|&v| finite("circle centre", f64::from(v)))?;
                let r = f64::from(*radius);
                if !(r.is_finite() && r >= 0.0) {
                    return Err(InvalidView::OutOfRange {
                        what: "circle radius",
                        value: r,
                    });
                }
                Ok(())
            }
            Outline::Polygon { points } => {
                if !(2..=crate::MAX_OUTLINE_POINTS).contains(&points.len()) {
                    return Err(InvalidView::PolygonPoints {
                        count: points.len(),
                        max: crate::MAX_OUTLINE_POINTS,
                    });
                }
                points
                    .iter()
                    .flatten()
                    .try_for_each(|&v| finite("polygon vertex", f64::from(v)))
            }
        }
    }
}

fn finite(what: &'static str, value: f64) -> Result<(), InvalidView> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(InvalidView::OutOfRange { what, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{MAX_OUTLINE_POINTS, MAX_OUTLINES};

    fn scene(obstacles: Vec<Outline>) -> Scene {
        Scene {
            t_us: 1,
            truth: [0.0, 0.0, 0.0],
            obstacles,
        }
    }

    fn circle(radius: f32) -> Outline {
        Outline::Circle {
            centre: [1.0, 2.0],
            radius,
        }
    }

    fn polygon(n: usize) -> Outline {
        Outline::Polygon {
            points: (0..n).map(|i| [i as f32, 0.0]).collect(),
        }
    }

    #[test]
    fn scenes_within_bounds_pass_and_every_bound_is_checked() {
        let full = scene(vec![polygon(MAX_OUTLINE_POINTS); MAX_OUTLINES]);
        assert_eq!(full.validate(), Ok(()));
        assert_eq!(scene(vec![polygon(2), circle(0.0)]).validate(), Ok(()));
        let refused = [
            scene(vec![circle(0.3); MAX_OUTLINES + 1]),
            scene(vec![polygon(MAX_OUTLINE_POINTS + 1)]),
            scene(vec![polygon(1)]),
            scene(vec![circle(-0.1)]),
            scene(vec![circle(f32::INFINITY)]),
            scene(vec![Outline::Polygon {
                points: vec![[0.0, 0.0], [f32::NAN, 1.0]],
            }]),
            Scene {
                truth: [0.0, f64::NAN, 0.0],
                ..scene(vec![])
            },
        ];
        for s in refused {
            assert!(View::Scene(s.clone()).validate().is_err(), "{s:?}");
        }
    }

    #[test]
    fn frames_need_pixels_data_and_a_field_of_view() {
        let good = CameraFrame {
            seq: 1,
            taken_us: 2,
            width: 160,
            height: 96,
            fov_rad: 1.05,
            format: ImageFormat::Png,
            data: vec![1],
        };
        assert_eq!(good.validate(), Ok(()));
        for bad in [
            CameraFrame {
                width: 0,
                ..good.clone()
            },
            CameraFrame {
                data: vec![],
                ..good.clone()
            },
            CameraFrame {
                fov_rad: 0.0,
                ..good.clone()
            },
            CameraFrame {
                fov_rad: f32::NAN,
                ..good.clone()
            },
            CameraFrame {
                fov_rad: 7.0,
                ..good.clone()
            },
        ] {
            assert!(View::Frame(bad.clone()).validate().is_err(), "{bad:?}");
        }
    }
}
