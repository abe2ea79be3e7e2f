//! The dashboard's pure core: what the page is sent (hello, state, camera,
//! scene) built from the session's [`Link`], the stick and the
//! [`ViewState`]; the map the page draws, remembered from feedback; and
//! what the page may send, checked. No sockets and no clocks: times are
//! passed in (s, the operator's session clock unless said otherwise).

use std::collections::HashSet;

use base64::Engine as _;
use serde::{Deserialize, Serialize};
use teleop_protocol::Role;
use teleop_protocol::operator_to_robot::SetParams;
use teleop_protocol::robot_to_operator::{
    CameraFrame, Counters, Feedback, LimitsInfo, Outline, Periods, Scene, SonarInfo, Status, Welcome,
};

use super::input::Driver;
use crate::haptics::Saturation;
use crate::input::Stick;
use crate::link::{Link, LinkStatus, Torque};
use crate::view::ViewState;

/// A browser's stick counts as released this long after its newest
/// message (s): a tab that froze, lost its network or its focus stops
/// driving by itself. The page sends at 30 Hz while a stick is held.
pub const BROWSER_STALE_S: f64 = 0.3;

/// Feedback older than this shows as "no feedback" (s), as on the status line.
pub const NO_FEEDBACK_S: f64 = 0.5;

/// Gains one `params` message may carry.
pub const MAX_GAINS: usize = 16;

/// Sent once per session to every page (on connect, and when a session
/// opens): what the robot is and what can be changed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Hello {
    /// `"hello"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// The robot's name.
    pub robot: String,
    /// The session id, as in both sides' logs.
    pub session_id: String,
    /// `controller` or `observer`.
    pub role: String,
    /// The avoidance method in use.
    pub method: String,
    /// Every method the robot knows (for the form).
    pub methods: Vec<String>,
    /// The gains in use, `[name, value]`.
    pub gains: Vec<(String, f64)>,
    /// The base's limits.
    pub limits: LimitsInfo,
    /// The sonar ring, to draw the ranges.
    pub sonar: SonarInfo,
    /// The robot's loop periods.
    pub periods: Periods,
    /// K_b of eq 4.
    pub k_b: f64,
    /// x_max of eq 5: |τ_b| at saturation.
    pub x_max: f64,
    /// `per_axis` or `preserve_direction`.
    pub saturation: &'static str,
    /// The whole input: the `--input` source and the page.
    pub input: String,
    /// The `--input` device's own name (`None`: `--input web`, the page
    /// alone), for "driving from".
    pub primary: Option<String>,
    /// A page's stick is released this long after its newest message (s).
    pub browser_stale_s: f64,
}

/// The avoidance parameters in use: the welcome's, until the robot
/// applies others.
#[derive(Debug, Clone, PartialEq)]
pub struct InUse {
    /// The method.
    pub method: String,
    /// The gains, `[name, value]`.
    pub gains: Vec<(String, f64)>,
}

impl InUse {
    /// What `welcome` says is in use.
    pub fn from_welcome(welcome: &Welcome) -> InUse {
        InUse {
            method: welcome.method.clone(),
            gains: welcome.gains.clone(),
        }
    }
}

/// What the GPP thread did in its newest period: the torque it rendered
/// and the stick it sent, with the source that drove it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Period {
    /// τ_b rendered.
    pub torque: Torque,
    /// X_m and the deadman sent.
    pub stick: Stick,
    /// Which source's stick that was.
    pub source: Driver,
}

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No robot yet.
    Connecting,
    /// Driving or observing.
    Open,
    /// The session is over.
    Ended,
}

/// The one word the page shows biggest, most urgent first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Banner {
    /// No session yet.
    Connecting,
    /// The session is over.
    Ended,
    /// The e-stop is latched.
    EStop,
    /// The robot daemon is stopping.
    ShuttingDown,
    /// No feedback for [`NO_FEEDBACK_S`].
    NoFeedback,
    /// The base reports a fault.
    BaseFault,
    /// The robot's watchdog stopped it.
    Watchdog,
    /// Sonar too old to plan with: turn only.
    SonarStale,
    /// Nobody holds a deadman: the robot stands.
    DeadmanReleased,
    /// An observer: someone else drives.
    Observing,
    /// Driving.
    Driving,
}

/// Link health for the sparklines.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinkHealth {
    /// Newest round trip (ms).
    pub rtt_ms: Option<f64>,
    /// Uplink loss (fraction).
    pub loss_up: f64,
    /// Downlink loss (fraction).
    pub loss_down: f64,
    /// Age of the command the robot applied at its newest feedback (ms).
    pub command_age_ms: Option<f64>,
    /// Seconds since the newest feedback.
    pub feedback_age_s: Option<f64>,
}

/// Sent at 25 Hz to every page.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct State {
    /// `"state"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// Session clock (s).
    pub t_s: f64,
    /// Where the session is.
    pub phase: Phase,
    /// The big word.
    pub banner: Banner,
    /// The newest feedback's status bits by name.
    pub flags: Vec<&'static str>,
    /// Odometry pose x, y (m), heading (rad).
    pub pose: Option<[f64; 3]>,
    /// Commanded u (m/s) and ω (rad/s).
    pub twist: Option<[f64; 2]>,
    /// Sonar ranges (m), transducer 0 on the heading, counter-clockwise.
    pub ranges: Vec<f32>,
    /// Collision vectors, obstacle to robot centre, robot frame (m).
    pub collision_vectors: Vec<[f32; 2]>,
    /// F_b, robot frame (N).
    pub f_b: [f64; 2],
    /// τ_b rendered, robot frame.
    pub tau: [f64; 2],
    /// K_b·F_b was beyond x_max.
    pub saturated: bool,
    /// 1 with fresh feedback, to 0 as it goes stale.
    pub fade: f64,
    /// X_m sent.
    pub x_m: [f64; 2],
    /// Deadman sent.
    pub deadman: bool,
    /// Whose stick drove: `primary` (the `--input` device), `browser` or
    /// `nobody`.
    pub source: Driver,
    /// Link health.
    pub link: LinkHealth,
    /// The robot's counters.
    pub counters: Counters,
    /// Age of the newest camera picture (s).
    pub camera_age_s: Option<f64>,
    /// Camera frames received.
    pub frames: u64,
    /// View messages refused.
    pub view_refused: u64,
    /// Map points new to this page.
    pub map: MapDelta,
    /// Browser messages refused since start (all pages).
    pub bad_messages: u64,
    /// Pages connected.
    pub clients: usize,
}

/// A camera picture, sent when a new one arrived.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraMessage {
    /// `"camera"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// The frame's seq.
    pub seq: u64,
    /// Pixels across.
    pub width: u16,
    /// Pixels down.
    pub height: u16,
    /// Horizontal field of view (degrees).
    pub fov_deg: f64,
    /// `png`.
    pub format: &'static str,
    /// The encoded picture, base64.
    pub data: String,
    /// How old the picture is (s).
    pub age_s: f64,
}

/// The simulator's world, sent on connect and when a new one arrived.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneMessage {
    /// `"scene"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// The robot's true pose, world frame.
    pub truth: [f64; 3],
    /// Obstacle outlines, world frame, as on the wire:
    /// `{"circle": {"centre", "radius"}}` or `{"polygon": {"points"}}`.
    pub obstacles: Vec<Outline>,
}

/// A robot's answer to a `SetParams`, or a refusal, for every page.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Answer {
    /// The robot applied parameters; the values now in use.
    ParamsApplied {
        /// Method in use.
        method: String,
        /// Gains in use.
        gains: Vec<(String, f64)>,
    },
    /// The robot refused a request.
    Refused {
        /// Why, in the robot's words.
        reason: String,
    },
}

/// Sent to one page whose message was refused.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorMessage {
    /// `"error"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// Which refusal, for the page to act on ([`BadMessage::code`]).
    pub code: &'static str,
    /// What was wrong and what is expected.
    pub error: String,
}

impl ErrorMessage {
    /// The message for `bad`.
    pub fn new(bad: &BadMessage) -> ErrorMessage {
        ErrorMessage {
            kind: "error",
            code: bad.code(),
            error: bad.to_string(),
        }
    }
}

/// The hello for `link`'s session with `in_use` applied; `input` names
/// the whole input, `primary` the `--input` device alone.
pub fn hello(link: &Link, in_use: &InUse, input: &str, primary: Option<&str>, methods: &[&str]) -> Hello {
    let w = link.welcome();
    let h = link.haptics();
    Hello {
        kind: "hello",
        robot: w.robot_name.clone(),
        session_id: format!("{:012x}", w.session_id),
        role: w.role.to_string(),
        method: in_use.method.clone(),
        methods: methods.iter().map(|m| m.to_string()).collect(),
        gains: in_use.gains.clone(),
        limits: w.limits,
        sonar: w.sonar,
        periods: w.periods,
        k_b: h.k_b,
        x_max: h.x_max,
        saturation: match h.saturation {
            Saturation::PerAxis => "per_axis",
            Saturation::PreserveDirection => "preserve_direction",
        },
        input: input.to_owned(),
        primary: primary.map(str::to_owned),
        browser_stale_s: BROWSER_STALE_S,
    }
}

/// The state at `now_s`: `link` is `None` before the session opens. The
/// map, the refused-message count and the page count are the caller's. A
/// pose or twist with a number that is not finite is left out (JSON has
/// no NaN: the page would get a null where it expects a number).
pub fn state(now_s: f64, link: Option<&Link>, period: &Period, view: &ViewState, phase: Phase) -> State {
    let status = link.map(|l| l.status(now_s)).unwrap_or_default();
    let feedback = link.and_then(|l| l.last_feedback()).map(|(f, _)| f);
    let role = link.map_or(Role::Controller, |l| l.welcome().role);
    let camera_age_s = view
        .frame
        .as_ref()
        .map(|(frame, arrived_s)| camera_age_s(now_s, link, frame, *arrived_s));
    State {
        kind: "state",
        t_s: now_s,
        phase,
        banner: banner(phase, role, &status),
        flags: feedback.map(|f| flag_names(f.status)).unwrap_or_default(),
        pose: feedback.map(|f| f.pose).filter(|p| p.iter().all(|v| v.is_finite())),
        twist: feedback.map(|f| f.twist).filter(|t| t.iter().all(|v| v.is_finite())),
        ranges: feedback.map(|f| f.ranges.clone()).unwrap_or_default(),
        collision_vectors: feedback.map(|f| f.collision_vectors.clone()).unwrap_or_default(),
        f_b: feedback.map_or([0.0; 2], |f| f.force),
        tau: period.torque.tau,
        saturated: period.torque.saturated,
        fade: period.torque.fade,
        x_m: [period.stick.x_m.x, period.stick.x_m.y],
        deadman: period.stick.deadman,
        source: period.source,
        link: LinkHealth {
            rtt_ms: status.rtt_ms,
            loss_up: status.loss_up,
            loss_down: status.loss_down,
            command_age_ms: status.command_age_ms,
            feedback_age_s: status.feedback_age_s,
        },
        counters: feedback.map(|f| f.counters).unwrap_or_default(),
        camera_age_s,
        frames: view.frames,
        view_refused: view.refused,
        map: MapDelta::default(),
        bad_messages: 0,
        clients: 0,
    }
}

/// The big word for a session in `phase` with `status`, in the order of
/// the status line: what stops the robot first, then why it stands.
pub fn banner(phase: Phase, role: Role, status: &LinkStatus) -> Banner {
    match phase {
        Phase::Connecting => return Banner::Connecting,
        Phase::Ended => return Banner::Ended,
        Phase::Open => {}
    }
    let flags = status.status;
    if flags.has(Status::ESTOP) {
        Banner::EStop
    } else if flags.has(Status::SHUTTING_DOWN) {
        Banner::ShuttingDown
    } else if status.feedback_age_s.is_none_or(|a| a.is_nan() || a > NO_FEEDBACK_S) {
        Banner::NoFeedback
    } else if flags.has(Status::BASE_FAULT) {
        Banner::BaseFault
    } else if flags.has(Status::WATCHDOG) {
        Banner::Watchdog
    } else if flags.has(Status::SONAR_STALE) {
        Banner::SonarStale
    } else if role == Role::Observer {
        Banner::Observing
    } else if flags.has(Status::DEADMAN_RELEASED) {
        Banner::DeadmanReleased
    } else {
        Banner::Driving
    }
}

/// The status bits that are set, by name.
pub fn flag_names(status: Status) -> Vec<&'static str> {
    [
        (Status::WATCHDOG, "watchdog"),
        (Status::ESTOP, "estop"),
        (Status::SONAR_STALE, "sonar_stale"),
        (Status::DEADMAN_RELEASED, "deadman_released"),
        (Status::CONTROLLED, "controlled"),
        (Status::DAP_FAULT, "dap_fault"),
        (Status::SHUTTING_DOWN, "shutting_down"),
        (Status::STOPPED, "stopped"),
        (Status::BASE_FAULT, "base_fault"),
    ]
    .into_iter()
    .filter(|(bit, _)| status.has(*bit))
    .map(|(_, name)| name)
    .collect()
}

/// How old `frame` (arrived at `arrived_s`) is at `now_s`: from when it
/// was taken, on the robot's clock, once pings give the clock offset;
/// before that, from its arrival (which leaves out the camera's latency).
pub fn camera_age_s(now_s: f64, link: Option<&Link>, frame: &CameraFrame, arrived_s: f64) -> f64 {
    let since_taken = link
        .and_then(|l| l.robot_time_s(now_s))
        .map(|robot_now| robot_now - frame.taken_us as f64 * 1e-6)
        .filter(|age| age.is_finite() && *age >= 0.0);
    since_taken.unwrap_or((now_s - arrived_s).max(0.0))
}

/// The camera message for `frame`, `age_s` old.
pub fn camera(frame: &CameraFrame, age_s: f64) -> CameraMessage {
    CameraMessage {
        kind: "camera",
        seq: frame.seq,
        width: frame.width,
        height: frame.height,
        fov_deg: (frame.fov_rad as f64).to_degrees(),
        format: frame.format.name(),
        data: base64::engine::general_purpose::STANDARD.encode(&frame.data),
        age_s,
    }
}

/// The scene message for `scene`.
pub fn scene(scene: &Scene) -> SceneMessage {
    SceneMessage {
        kind: "scene",
        truth: scene.truth,
        obstacles: scene.obstacles.clone(),
    }
}

/// The robot's path and the sonar's echo points, world (odometry) frame,
/// remembered from feedback so a page that connects late sees them too.
/// Both are thinned (a path point per [`PATH_STEP_M`], an echo per
/// [`ECHO_CELL_M`] cell) and bounded; when a bound is hit the oldest half
/// goes and every page starts over ([`MapDelta::reset`]).
#[derive(Debug, Clone, Default)]
pub struct MapMemory {
    epoch: u64,
    path: Vec<[f32; 2]>,
    echoes: Vec<[f32; 2]>,
    cells: HashSet<(i32, i32)>,
    newest_seq: u64,
}

/// Path points closer than this to the previous one are skipped (m).
pub const PATH_STEP_M: f64 = 0.02;
/// One echo point per square cell this wide (m).
pub const ECHO_CELL_M: f64 = 0.05;
/// Path points kept.
pub const MAX_PATH_POINTS: usize = 5_000;
/// Echo points kept.
pub const MAX_ECHO_POINTS: usize = 20_000;
/// Points of each kind one message carries at most; the rest follow.
pub const MAX_DELTA_POINTS: usize = 4_000;

/// How far a page has been sent the map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MapCursor {
    epoch: Option<u64>,
    path: usize,
    echoes: usize,
}

/// Map points new to one page.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MapDelta {
    /// Forget the points sent before.
    pub reset: bool,
    /// New path points.
    pub path: Vec<[f32; 2]>,
    /// New echo points.
    pub echoes: Vec<[f32; 2]>,
}

impl MapMemory {
    /// Forgets everything for a new session; every page starts over (the
    /// epoch moves on, so no page's cursor from before still fits).
    pub fn restart(&mut self) {
        *self = MapMemory {
            epoch: self.epoch + 1,
            ..MapMemory::default()
        };
    }

    /// Takes in `feedback` from a ring laid out as `sonar`; an older or
    /// repeated one (by seq) adds nothing, nor do numbers that are not.
    pub fn feed(&mut self, feedback: &Feedback, sonar: &SonarInfo) {
        if feedback.seq <= self.newest_seq {
            return;
        }
        self.newest_seq = feedback.seq;
        let [x, y, heading] = feedback.pose;
        if !(x.is_finite() && y.is_finite() && heading.is_finite()) {
            return;
        }
        let far = self
            .path
            .last()
            .is_none_or(|p| (p[0] as f64 - x).hypot(p[1] as f64 - y) >= PATH_STEP_M);
        if far {
            self.path.push([x as f32, y as f32]);
        }
        let count = usize::from(sonar.count);
        for (k, &range) in feedback.ranges.iter().enumerate().take(count) {
            let r = range as f64;
            // As the robot's own layout: a reading near max range is "nothing heard".
            if !(r.is_finite() && r >= sonar.min_range_m && r < sonar.max_range_m - 0.01) {
                continue;
            }
            let bearing = heading + std::f64::consts::TAU * k as f64 / count as f64;
            let d = sonar.mount_radius_m + r;
            let (px, py) = (x + d * bearing.cos(), y + d * bearing.sin());
            let cell = ((px / ECHO_CELL_M).floor() as i32, (py / ECHO_CELL_M).floor() as i32);
            if self.cells.insert(cell) {
                self.echoes.push([px as f32, py as f32]);
            }
        }
        if self.path.len() > MAX_PATH_POINTS {
            // Every other point: the whole path, coarser.
            let mut i = 0;
            self.path.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.epoch += 1;
        }
        if self.echoes.len() > MAX_ECHO_POINTS {
            self.echoes.drain(..self.echoes.len() / 2);
            self.cells = self
                .echoes
                .iter()
                .map(|p| {
                    (
                        (p[0] as f64 / ECHO_CELL_M).floor() as i32,
                        (p[1] as f64 / ECHO_CELL_M).floor() as i32,
                    )
                })
                .collect();
            self.epoch += 1;
        }
    }

    /// The points `cursor` has not had yet (at most [`MAX_DELTA_POINTS`]
    /// of each), moving it on.
    pub fn since(&self, cursor: &mut MapCursor) -> MapDelta {
        let reset = cursor.epoch != Some(self.epoch);
        if reset {
            *cursor = MapCursor {
                epoch: Some(self.epoch),
                path: 0,
                echoes: 0,
            };
        }
        let take = |all: &[[f32; 2]], from: &mut usize| {
            let start = (*from).min(all.len());
            let end = (start + MAX_DELTA_POINTS).min(all.len());
            *from = end;
            all[start..end].to_vec()
        };
        MapDelta {
            reset,
            path: take(&self.path, &mut cursor.path),
            echoes: take(&self.echoes, &mut cursor.echoes),
        }
    }
}

/// What a page may send.
#[derive(Debug, Clone, PartialEq)]
pub enum BrowserMessage {
    /// The page's stick (keyboard or gamepad).
    Stick(Stick),
    /// Latch the e-stop.
    EStop,
    /// Release it.
    ResetEStop,
    /// Change the method or gains.
    Params(SetParams),
}

/// A page's message that was refused; the page is told why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BadMessage {
    /// Not JSON, or not one of the messages.
    #[error(
        "not a dashboard message ({0}): send JSON text with \"type\" stick {{x, y, deadman}}, estop, reset_estop or \
         params {{method, gains}}"
    )]
    Malformed(String),
    /// A binary WebSocket message.
    #[error("binary messages are not understood: send JSON text")]
    Binary,
    /// A stick outside −1…1.
    #[error("stick ({x}, {y}) is outside −1…1")]
    StickOutOfRange {
        /// Forward.
        x: f64,
        /// Left.
        y: f64,
    },
    /// No open session to send a reset or parameters to (none yet, or it
    /// ended): they are not kept for a later one.
    #[error("no open session with a robot: a reset or parameters cannot be sent (nor are they kept)")]
    NoSession,
    /// An e-stop with no open session: it is kept and goes out as soon as
    /// one opens, but nothing has stopped yet.
    #[error("E-STOP NOT SENT: no open session with a robot; it goes out as soon as one opens")]
    EStopNotSent,
    /// A method the robot does not know.
    #[error("unknown avoidance method `{name}`: choose one of {known}")]
    UnknownMethod {
        /// What was asked for.
        name: String,
        /// The methods there are.
        known: String,
    },
    /// A gain the robot does not have.
    #[error("unknown gain `{name}`: the robot's gains are {known}")]
    UnknownGain {
        /// What was asked for.
        name: String,
        /// The gains there are.
        known: String,
    },
    /// A gain value that is not a finite number.
    #[error("gain `{name}` = {value} is not a finite number")]
    GainNotFinite {
        /// The gain.
        name: String,
        /// Its value.
        value: f64,
    },
    /// More gains than [`MAX_GAINS`].
    #[error("{0} gains in one message; at most {MAX_GAINS}")]
    TooManyGains(usize),
    /// A `params` message that changes nothing.
    #[error("params without a method or gains change nothing")]
    EmptyParams,
}

impl BadMessage {
    /// A short name for the page: `malformed`, `binary`,
    /// `stick_out_of_range`, `no_session`, `estop_not_sent`,
    /// `unknown_method`, `unknown_gain`, `gain_not_finite`,
    /// `too_many_gains` or `empty_params`.
    pub fn code(&self) -> &'static str {
        match self {
            BadMessage::Malformed(_) => "malformed",
            BadMessage::Binary => "binary",
            BadMessage::StickOutOfRange { .. } => "stick_out_of_range",
            BadMessage::NoSession => "no_session",
            BadMessage::EStopNotSent => "estop_not_sent",
            BadMessage::UnknownMethod { .. } => "unknown_method",
            BadMessage::UnknownGain { .. } => "unknown_gain",
            BadMessage::GainNotFinite { .. } => "gain_not_finite",
            BadMessage::TooManyGains(_) => "too_many_gains",
            BadMessage::EmptyParams => "empty_params",
        }
    }

    /// The page sent something wrong (counted), rather than something
    /// right at the wrong time.
    pub fn is_page_fault(&self) -> bool {
        !matches!(self, BadMessage::NoSession | BadMessage::EStopNotSent)
    }
}

/// The JSON forms, before their numbers are checked.
#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum Wire {
    Stick {
        x: f64,
        y: f64,
        deadman: bool,
    },
    Estop,
    ResetEstop,
    Params {
        #[serde(default)]
        method: Option<String>,
        #[serde(default)]
        gains: Vec<(String, f64)>,
    },
}

/// Reads one text message from a page. `gains` are the gains in use
/// (`None`: no open session, when a reset or parameters are refused),
/// `methods` the methods a `params` may ask for. An e-stop is always read.
pub fn parse_browser(
    text: &str,
    gains: Option<&[(String, f64)]>,
    methods: &[&str],
) -> Result<BrowserMessage, BadMessage> {
    let wire: Wire = serde_json::from_str(text).map_err(|e| {
        let mut why = e.to_string();
        // The page's own text comes back in serde's message: keep it short.
        if why.len() > 160 {
            let cut = (0..=160).rev().find(|&i| why.is_char_boundary(i)).unwrap_or(0);
            why.truncate(cut);
            why.push('…');
        }
        BadMessage::Malformed(why)
    })?;
    match wire {
        Wire::Stick { x, y, deadman } => {
            if !(x.abs() <= 1.0 && y.abs() <= 1.0) {
                return Err(BadMessage::StickOutOfRange { x, y });
            }
            Ok(BrowserMessage::Stick(Stick {
                x_m: nalgebra::Vector2::new(x, y),
                deadman,
            }))
        }
        Wire::Estop => Ok(BrowserMessage::EStop),
        Wire::ResetEstop => gains.map(|_| BrowserMessage::ResetEStop).ok_or(BadMessage::NoSession),
        Wire::Params { method, gains: asked } => {
            let known = gains.ok_or(BadMessage::NoSession)?;
            let gains = asked;
            if method.is_none() && gains.is_empty() {
                return Err(BadMessage::EmptyParams);
            }
            if gains.len() > MAX_GAINS {
                return Err(BadMessage::TooManyGains(gains.len()));
            }
            if let Some(name) = &method
                && !methods.contains(&name.as_str())
            {
                return Err(BadMessage::UnknownMethod {
                    name: teleop_protocol::printable_name(name),
                    known: methods.join(", "),
                });
            }
            for (name, value) in &gains {
                if !known.iter().any(|(k, _)| k == name) {
                    return Err(BadMessage::UnknownGain {
                        name: teleop_protocol::printable_name(name),
                        known: known.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", "),
                    });
                }
                if !value.is_finite() {
                    return Err(BadMessage::GainNotFinite {
                        name: name.clone(),
                        value: *value,
                    });
                }
            }
            Ok(BrowserMessage::Params(SetParams { method, gains }))
        }
    }
}

/// Whether a WebSocket upgrade with these `Host` and `Origin` headers may
/// connect. A page on another site must not drive the robot through the
/// operator's browser: a browser always sends `Origin`, and it must be
/// this server. Bound to loopback, `Host` must also be `localhost` or an
/// address, or a site could rename itself to 127.0.0.1 (DNS rebinding)
/// and be "this server". No `Origin` is not a browser: allowed.
pub fn origin_allowed(host: Option<&str>, origin: Option<&str>, loopback: bool) -> bool {
    if loopback && !host.is_some_and(host_is_local) {
        return false;
    }
    match (origin, host) {
        (None, _) => true,
        (Some(origin), Some(host)) => origin.eq_ignore_ascii_case(&format!("http://{host}")),
        (Some(_), None) => false,
    }
}

/// `localhost` or an IP address, with or without a port.
fn host_is_local(host: &str) -> bool {
    let name = if let Some(rest) = host.strip_prefix('[') {
        // [v6]:port
        return rest
            .split_once(']')
            .is_some_and(|(addr, _)| addr.parse::<std::net::Ipv6Addr>().is_ok());
    } else {
        host.rsplit_once(':').map_or(host, |(name, _)| name)
    };
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::Ipv4Addr>().is_ok()
}

/// The dashboard's messages, by hand numbers. Protects against a page that
/// shows a robot driving while it is e-stopped or silent, echo points in
/// the wrong place, a map that grows without bound or resends everything,
/// a page (or another site) that drives with numbers out of range, and
/// parameters the robot does not have.
#[cfg(test)]
mod tests {
    use nalgebra::Vector2;
    use teleop_protocol::robot_to_operator::{CommandEcho, ImageFormat, Pong};

    use super::*;
    use crate::link::HapticConfig;

    /// The link's, with 4 sonars and a ρ_o among the gains.
    fn welcome() -> Welcome {
        let w = crate::link::tests::welcome();
        Welcome {
            sonar: SonarInfo { count: 4, ..w.sonar },
            gains: vec![("k_o".into(), 15.0), ("rho_o".into(), 1.0)],
            ..w
        }
    }

    fn feedback(seq: u64, pose: [f64; 3], ranges: Vec<f32>) -> Feedback {
        Feedback {
            seq,
            robot_time_us: 0,
            echo: None,
            force: [0.0; 2],
            pose,
            twist: [0.0; 2],
            ranges,
            collision_vectors: Vec::new(),
            status: Status(Status::CONTROLLED),
            counters: Counters::default(),
        }
    }

    const METHODS: [&str; 2] = ["collision-vector", "potential-field"];

    #[test]
    fn the_state_carries_the_newest_feedback_the_torque_and_the_stick() {
        let mut link = Link::new(welcome(), HapticConfig::default(), 0.0);
        let sent = link.command(1.0, &Stick::default());
        link.on_feedback(
            1.02,
            Feedback {
                force: [-30.0, 0.0],
                twist: [0.4, 0.1],
                collision_vectors: vec![[0.5, 0.0]],
                echo: Some(CommandEcho {
                    seq: sent.seq,
                    sent_at_us: sent.sent_at_us,
                    hold_us: 0,
                }),
                ..feedback(1, [1.0, 2.0, 0.5], vec![1.0, 5.0, 2.0, 5.0])
            },
        );
        let torque = link.torque(1.04);
        let period = Period {
            torque,
            stick: Stick {
                x_m: Vector2::new(0.5, -0.25),
                deadman: true,
            },
            source: Driver::Browser,
        };
        let s = state(1.04, Some(&link), &period, &ViewState::default(), Phase::Open);
        assert_eq!(s.banner, Banner::Driving);
        assert_eq!(s.pose, Some([1.0, 2.0, 0.5]));
        assert_eq!(s.twist, Some([0.4, 0.1]));
        assert_eq!(s.f_b, [-30.0, 0.0]);
        // K_b = 0.05: 1.5 > x_max = 1, cut to length 1.
        assert_eq!((s.tau, s.saturated, s.fade), ([-1.0, 0.0], true, 1.0));
        assert_eq!((s.x_m, s.deadman, s.source), ([0.5, -0.25], true, Driver::Browser));
        assert_eq!(s.collision_vectors, vec![[0.5, 0.0]]);
        assert_eq!(s.flags, vec!["controlled"]);
        assert!((s.link.rtt_ms.unwrap() - 20.0).abs() < 1e-9);
        assert!((s.link.feedback_age_s.unwrap() - 0.02).abs() < 1e-9);
        assert_eq!(s.camera_age_s, None);
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["type"], "state");
        assert_eq!(json["banner"], "driving");
        assert_eq!(json["phase"], "open");
        assert_eq!(json["source"], "browser");
        assert_eq!(serde_json::to_value(Driver::Primary).unwrap(), "primary");
        assert_eq!(serde_json::to_value(Driver::Nobody).unwrap(), "nobody");
    }

    #[test]
    fn a_pose_or_twist_that_is_not_finite_is_left_out() {
        let mut link = Link::new(welcome(), HapticConfig::default(), 0.0);
        link.on_feedback(
            1.0,
            Feedback {
                twist: [f64::INFINITY, 0.0],
                ..feedback(1, [f64::NAN, 2.0, 0.5], vec![1.0; 4])
            },
        );
        let s = state(
            1.01,
            Some(&link),
            &Period::default(),
            &ViewState::default(),
            Phase::Open,
        );
        assert_eq!((s.pose, s.twist), (None, None));
        let json = serde_json::to_value(&s).unwrap();
        assert!(json["pose"].is_null() && json["twist"].is_null(), "{json}");
    }

    #[test]
    fn the_banner_says_what_stops_the_robot_first() {
        let open = |bits: u16, age: Option<f64>| {
            banner(
                Phase::Open,
                Role::Controller,
                &LinkStatus {
                    status: Status(bits),
                    feedback_age_s: age,
                    ..LinkStatus::default()
                },
            )
        };
        let fresh = Some(0.02);
        assert_eq!(open(0, fresh), Banner::Driving);
        assert_eq!(open(Status::ESTOP | Status::WATCHDOG, None), Banner::EStop);
        assert_eq!(open(0, None), Banner::NoFeedback);
        assert_eq!(open(0, Some(0.6)), Banner::NoFeedback);
        assert_eq!(open(0, Some(f64::NAN)), Banner::NoFeedback);
        assert_eq!(
            open(Status::WATCHDOG | Status::DEADMAN_RELEASED, fresh),
            Banner::Watchdog
        );
        assert_eq!(open(Status::BASE_FAULT | Status::WATCHDOG, fresh), Banner::BaseFault);
        assert_eq!(open(Status::SONAR_STALE, fresh), Banner::SonarStale);
        assert_eq!(
            open(Status::DEADMAN_RELEASED | Status::STOPPED, fresh),
            Banner::DeadmanReleased
        );
        assert_eq!(open(Status::SHUTTING_DOWN, fresh), Banner::ShuttingDown);
        let observer = |bits| {
            banner(
                Phase::Open,
                Role::Observer,
                &LinkStatus {
                    status: Status(bits),
                    feedback_age_s: fresh,
                    ..LinkStatus::default()
                },
            )
        };
        assert_eq!(observer(Status::DEADMAN_RELEASED), Banner::Observing);
        assert_eq!(observer(Status::ESTOP), Banner::EStop);
        let s = LinkStatus::default();
        assert_eq!(banner(Phase::Connecting, Role::Controller, &s), Banner::Connecting);
        assert_eq!(banner(Phase::Ended, Role::Controller, &s), Banner::Ended);
        assert_eq!(serde_json::to_value(Banner::EStop).unwrap(), "e_stop");
    }

    #[test]
    fn before_a_session_the_state_is_empty_and_says_connecting() {
        let s = state(0.5, None, &Period::default(), &ViewState::default(), Phase::Connecting);
        assert_eq!((s.banner, s.pose, s.flags.len()), (Banner::Connecting, None, 0));
        assert_eq!(s.link.rtt_ms, None);
    }

    #[test]
    fn the_hello_names_the_robot_its_methods_and_gains() {
        let link = Link::new(welcome(), HapticConfig::default(), 0.0);
        let h = hello(
            &link,
            &InUse::from_welcome(link.welcome()),
            "keyboard and the dashboard",
            Some("keyboard"),
            &METHODS,
        );
        let json = serde_json::to_value(&h).unwrap();
        assert_eq!(json["type"], "hello");
        assert_eq!(json["robot"], "robot");
        assert_eq!(json["session_id"], "000000000abc");
        assert_eq!(json["role"], "controller");
        assert_eq!(json["methods"][1], "potential-field");
        assert_eq!(json["gains"][0][0], "k_o");
        assert_eq!(json["gains"][0][1], 15.0);
        assert_eq!(json["sonar"]["count"], 4);
        assert_eq!(json["x_max"], 1.0);
        assert_eq!(json["saturation"], "preserve_direction");
        assert_eq!(json["browser_stale_s"], 0.3);
        assert_eq!(json["primary"], "keyboard");
        // Parameters the robot applied since its welcome are what is in use.
        let applied = InUse {
            method: "potential-field".into(),
            gains: vec![("k_o".into(), 3.0)],
        };
        let h = hello(&link, &applied, "the dashboard", None, &METHODS);
        assert_eq!(
            (h.method.as_str(), h.gains.as_slice()),
            ("potential-field", &applied.gains[..])
        );
        assert_eq!(serde_json::to_value(&h).unwrap()["primary"], serde_json::Value::Null);
    }

    fn frame(taken_us: u64) -> CameraFrame {
        CameraFrame {
            seq: 7,
            taken_us,
            width: 2,
            height: 1,
            fov_rad: std::f32::consts::FRAC_PI_3,
            format: ImageFormat::Png,
            data: b"foo".to_vec(),
        }
    }

    #[test]
    fn a_camera_picture_is_aged_from_when_it_was_taken_once_the_clocks_are_known() {
        let mut link = Link::new(welcome(), HapticConfig::default(), 0.0);
        let f = frame(99_800_000);
        // No clock offset yet: from its arrival.
        assert!((camera_age_s(10.5, Some(&link), &f, 10.2) - 0.3).abs() < 1e-9);
        assert!((camera_age_s(10.5, None, &f, 10.2) - 0.3).abs() < 1e-9);
        // The robot's clock reads 90 s more than ours: taken at our 9.8 s.
        link.on_pong(
            10.02,
            &Pong {
                id: 1,
                ping_sent_at_us: 10_000_000,
                robot_time_us: 100_010_000,
            },
        );
        assert!((camera_age_s(10.5, Some(&link), &f, 10.2) - 0.7).abs() < 1e-6);
        // A picture from the robot's future (a clock step) falls back.
        let future = frame(200_000_000);
        assert!((camera_age_s(10.5, Some(&link), &future, 10.2) - 0.3).abs() < 1e-9);
        let view = ViewState {
            frame: Some((f.clone(), 10.2)),
            frames: 3,
            ..ViewState::default()
        };
        let s = state(10.5, Some(&link), &Period::default(), &view, Phase::Open);
        assert!((s.camera_age_s.unwrap() - 0.7).abs() < 1e-6);
        assert_eq!(s.frames, 3);
        let m = camera(&f, 0.7);
        assert_eq!((m.data.as_str(), m.format, m.width), ("Zm9v", "png", 2));
        assert!((m.fov_deg - 60.0).abs() < 1e-4);
    }

    #[test]
    fn a_scene_becomes_outlines_by_kind() {
        let s = Scene {
            t_us: 1,
            truth: [1.0, 2.0, 0.0],
            obstacles: vec![
                Outline::Circle {
                    centre: [1.0, 1.0],
                    radius: 0.5,
                },
                Outline::Polygon {
                    points: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
                },
            ],
        };
        let json = serde_json::to_value(scene(&s)).unwrap();
        assert_eq!(json["type"], "scene");
        assert_eq!(json["obstacles"][0]["circle"]["radius"], 0.5);
        assert_eq!(json["obstacles"][1]["polygon"]["points"][2][1], 1.0);
    }

    #[test]
    fn echo_points_sit_on_each_transducers_axis_in_the_world() {
        let sonar = welcome().sonar;
        let mut map = MapMemory::default();
        // At (1, 0) facing +y: transducer 0 looks along +y, 1 along −x,
        // 2 along −y (nothing heard), 3 along +x (too near to count).
        map.feed(
            &feedback(1, [1.0, 0.0, std::f64::consts::FRAC_PI_2], vec![1.0, 0.8, 5.0, 0.01]),
            &sonar,
        );
        let mut cursor = MapCursor::default();
        let d = map.since(&mut cursor);
        assert!(d.reset);
        assert_eq!(d.path, vec![[1.0, 0.0]]);
        assert_eq!(d.echoes.len(), 2, "{:?}", d.echoes);
        let near = |p: [f32; 2], x: f32, y: f32| (p[0] - x).abs() < 1e-5 && (p[1] - y).abs() < 1e-5;
        assert!(near(d.echoes[0], 1.0, 1.2), "{:?}", d.echoes[0]);
        assert!(near(d.echoes[1], 0.0, 0.0), "{:?}", d.echoes[1]);
        // Nothing new: an empty delta, no reset.
        assert_eq!(map.since(&mut cursor), MapDelta::default());
        // The same seq again, an older one, and a NaN pose add nothing.
        map.feed(&feedback(1, [3.0, 0.0, 0.0], vec![1.0; 4]), &sonar);
        map.feed(&feedback(2, [f64::NAN, 0.0, 0.0], vec![1.0; 4]), &sonar);
        assert_eq!(map.since(&mut cursor), MapDelta::default());
        // A centimetre on: no path point; the same echo cell: no echo point.
        map.feed(
            &feedback(3, [1.01, 0.0, std::f64::consts::FRAC_PI_2], vec![1.0, 5.0, 5.0, 5.0]),
            &sonar,
        );
        assert_eq!(map.since(&mut cursor), MapDelta::default());
        // Ten centimetres on: a path point, and the echo in a new cell.
        map.feed(
            &feedback(
                4,
                [1.1, 0.0, std::f64::consts::FRAC_PI_2],
                vec![1.0, 5.0, 5.0, f32::NAN],
            ),
            &sonar,
        );
        let d = map.since(&mut cursor);
        assert!(!d.reset);
        assert_eq!(d.path.len(), 1);
        assert_eq!(d.echoes.len(), 1);
        assert!(near(d.echoes[0], 1.1, 1.2), "{:?}", d.echoes[0]);
        // A page that connects now gets everything.
        let d = map.since(&mut MapCursor::default());
        assert!(d.reset && d.path.len() == 2 && d.echoes.len() == 3);
    }

    #[test]
    fn the_map_stays_bounded_and_pages_start_over_when_it_is_thinned() {
        let sonar = welcome().sonar;
        let mut map = MapMemory::default();
        let mut cursor = MapCursor::default();
        let mut seq = 0;
        let mut sent_path = 0;
        // A straight drive 5 cm a step: a path point each, no echoes.
        for i in 0..MAX_PATH_POINTS {
            seq += 1;
            map.feed(&feedback(seq, [i as f64 * 0.05, 0.0, 0.0], vec![5.0; 4]), &sonar);
        }
        // At most MAX_DELTA_POINTS a message.
        loop {
            let d = map.since(&mut cursor);
            if d.path.is_empty() {
                break;
            }
            assert!(d.path.len() <= MAX_DELTA_POINTS);
            sent_path += d.path.len();
        }
        assert_eq!(sent_path, MAX_PATH_POINTS);
        seq += 1;
        map.feed(&feedback(seq, [1000.0, 0.0, 0.0], vec![5.0; 4]), &sonar);
        let d = map.since(&mut cursor);
        assert!(d.reset, "the path was thinned: the page must start over");
        assert_eq!(d.path.len(), MAX_PATH_POINTS / 2 + 1);
        assert_eq!(d.path[0], [0.0, 0.0]);
        assert_eq!(*d.path.last().unwrap(), [1000.0, 0.0]);
        // Echoes: spread over many cells, then halved.
        for i in 0..MAX_ECHO_POINTS / 2 + 100 {
            seq += 1;
            map.feed(
                &feedback(seq, [0.0, i as f64 * 0.1, 0.0], vec![1.0, 1.5, 2.0, 2.5]),
                &sonar,
            );
        }
        let d = map.since(&mut cursor);
        assert!(d.reset, "the echoes were thinned: the page must start over");
        let mut cursor = MapCursor::default();
        let mut echoes = 0;
        loop {
            let d = map.since(&mut cursor);
            if d.echoes.is_empty() && d.path.is_empty() {
                break;
            }
            echoes += d.echoes.len();
        }
        assert!(echoes <= MAX_ECHO_POINTS, "{echoes}");
        assert!(echoes >= MAX_ECHO_POINTS / 2, "{echoes}");
    }

    #[test]
    fn a_stick_must_be_in_range_and_finite() {
        let parse = |t: &str| parse_browser(t, None, &METHODS);
        assert_eq!(
            parse(r#"{"type":"stick","x":0.5,"y":-1,"deadman":true}"#),
            Ok(BrowserMessage::Stick(Stick {
                x_m: Vector2::new(0.5, -1.0),
                deadman: true
            }))
        );
        assert!(matches!(
            parse(r#"{"type":"stick","x":1.01,"y":0,"deadman":true}"#),
            Err(BadMessage::StickOutOfRange { .. })
        ));
        // JSON has no NaN; a huge number is refused by the parser or the range.
        assert!(parse(r#"{"type":"stick","x":NaN,"y":0,"deadman":true}"#).is_err());
        assert!(parse(r#"{"type":"stick","x":1e999,"y":0,"deadman":true}"#).is_err());
        assert!(matches!(
            parse(r#"{"type":"stick","x":0,"deadman":true}"#),
            Err(BadMessage::Malformed(_))
        ));
        assert!(matches!(
            parse(r#"{"type":"stick","x":0,"y":0,"deadman":1}"#),
            Err(BadMessage::Malformed(_))
        ));
        assert!(matches!(
            parse(r#"{"type":"stick","x":0,"y":0,"deadman":true,"speed":9}"#),
            Err(BadMessage::Malformed(_))
        ));
        assert_eq!(parse(r#"{"type":"estop"}"#), Ok(BrowserMessage::EStop));
        // A reset needs an open session; an e-stop does not.
        assert_eq!(parse(r#"{"type":"reset_estop"}"#), Err(BadMessage::NoSession));
        assert_eq!(
            parse_browser(r#"{"type":"reset_estop"}"#, Some(&[]), &METHODS),
            Ok(BrowserMessage::ResetEStop)
        );
        let e = parse(r#"{"type":"drive_faster"}"#).unwrap_err().to_string();
        assert!(e.contains("drive_faster") && e.contains("estop"), "{e}");
        for junk in ["", "null", "[]", "{}", "\"estop\"", "{\"type\":1}", &"x".repeat(10_000)] {
            let e = parse(junk).unwrap_err();
            assert!(e.to_string().len() < 400, "{e}");
        }
    }

    #[test]
    fn params_name_a_known_method_and_the_robots_own_gains() {
        let w = welcome();
        let parse = |t: &str| parse_browser(t, Some(&w.gains), &METHODS);
        assert_eq!(
            parse(r#"{"type":"params","method":"potential-field","gains":[["k_o",20.5]]}"#),
            Ok(BrowserMessage::Params(SetParams {
                method: Some("potential-field".into()),
                gains: vec![("k_o".into(), 20.5)],
            }))
        );
        assert_eq!(
            parse(r#"{"type":"params","gains":[["rho_o",0.8]]}"#),
            Ok(BrowserMessage::Params(SetParams {
                method: None,
                gains: vec![("rho_o".into(), 0.8)],
            }))
        );
        assert!(matches!(
            parse(r#"{"type":"params","method":"teleport"}"#),
            Err(BadMessage::UnknownMethod { .. })
        ));
        let e = parse(r#"{"type":"params","gains":[["k_z",1]]}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("k_z") && e.contains("k_o, rho_o"), "{e}");
        assert_eq!(parse(r#"{"type":"params"}"#), Err(BadMessage::EmptyParams));
        let many = format!(
            r#"{{"type":"params","gains":[{}]}}"#,
            vec![r#"["k_o",1]"#; 17].join(",")
        );
        assert_eq!(parse(&many), Err(BadMessage::TooManyGains(17)));
        assert_eq!(
            parse_browser(r#"{"type":"params","method":"potential-field"}"#, None, &METHODS),
            Err(BadMessage::NoSession)
        );
        let json = serde_json::to_string(&ErrorMessage::new(&BadMessage::EmptyParams)).unwrap();
        assert!(
            json.starts_with(r#"{"type":"error","code":"empty_params","error":"#),
            "{json}"
        );
        let not_sent = ErrorMessage::new(&BadMessage::EStopNotSent);
        assert_eq!(not_sent.code, "estop_not_sent");
        assert!(not_sent.error.starts_with("E-STOP NOT SENT"), "{}", not_sent.error);
        assert!(!BadMessage::EStopNotSent.is_page_fault() && BadMessage::EmptyParams.is_page_fault());
    }

    #[test]
    fn answers_are_tagged_for_the_page() {
        let a = Answer::ParamsApplied {
            method: "potential-field".into(),
            gains: vec![("k_o".into(), 2.0)],
        };
        let json = serde_json::to_value(&a).unwrap();
        assert_eq!(json["type"], "params_applied");
        assert_eq!(json["gains"][0][1], 2.0);
        let r = serde_json::to_value(Answer::Refused { reason: "no".into() }).unwrap();
        assert_eq!(
            (r["type"].as_str(), r["reason"].as_str()),
            (Some("refused"), Some("no"))
        );
    }

    #[test]
    fn only_this_server_may_open_the_websocket() {
        let ok = |host, origin, loopback| origin_allowed(host, origin, loopback);
        assert!(ok(Some("127.0.0.1:8080"), Some("http://127.0.0.1:8080"), true));
        assert!(ok(Some("localhost:8080"), Some("http://localhost:8080"), true));
        assert!(ok(Some("[::1]:8080"), Some("http://[::1]:8080"), true));
        assert!(ok(Some("127.0.0.1:8080"), None, true), "not a browser");
        // Another site's page in the operator's browser.
        assert!(!ok(Some("127.0.0.1:8080"), Some("http://evil.example"), true));
        assert!(!ok(Some("127.0.0.1:8080"), Some("null"), true));
        // DNS rebinding: the site's name now points at loopback.
        assert!(!ok(Some("evil.example:8080"), Some("http://evil.example:8080"), true));
        assert!(!ok(None, None, true));
        // Served on the network, a name is fine, the origin still must match.
        assert!(ok(Some("station.lab:8080"), Some("http://station.lab:8080"), false));
        assert!(!ok(Some("station.lab:8080"), Some("http://evil.example"), false));
        assert!(!ok(None, Some("http://station.lab:8080"), false));
    }
}
