//! `operator-station replay`: what a recording says about a session.
//!
//! Pure core: [`Replay::read`] takes the bytes of an MCAP file written by
//! `--record` (any [`Read`], so tests pass a slice) and returns a summary
//! (channels, commands, feedback, peak F_b, distance, time with each stop
//! flag, contacts, camera frames) that prints with `Display` and serialises
//! as JSON, and keeps the series that [`Replay::fig19`] and
//! [`Replay::trajectory_svg`] plot. Glue at the edge: [`open`] and
//! [`Replay::write_plots`] touch the file system.
//!
//! The topics and JSON fields are those of the recording contract (issue 6):
//! `/operator/*` topics are preferred over `/robot/*` ones, since they are
//! what the operator lived through. Times are MCAP `log_time`s, the one
//! clock every topic in a file shares (the `t_s` fields are the two sides'
//! own clocks). A file cut short by a crash is read up to its last whole
//! chunk or record, with a warning.

use std::collections::BTreeMap;
use std::fmt;
use std::io::{self, Read};
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use nalgebra::{Point2, Rotation2, Vector2};
use robot_daemon::core::profile::Profile;
use serde::{Deserialize, Serialize};
use sim_robot::Shape;
use sim_robot::plot::{Fig19Plot, PlotError, TimedPair, TrajectoryPlot};
use teleop_protocol::robot_to_operator::{Outline, Status};

/// The Fig. 19 plot's file name in the `--plots` folder.
pub const FIG19_FILE: &str = "fig19.svg";
/// The trajectory plot's file name in the `--plots` folder.
pub const TRAJECTORY_FILE: &str = "trajectory.svg";

/// Topics, as the recorder names them.
const OPERATOR_FEEDBACK: &str = "/operator/feedback";
const ROBOT_FEEDBACK: &str = "/robot/feedback";
const OPERATOR_COMMAND: &str = "/operator/command";
const ROBOT_COMMAND: &str = "/robot/command";
const STICK: &str = "/operator/stick";
const TORQUE: &str = "/operator/torque";
const CAMERAS: [&str; 2] = ["/operator/camera", "/robot/camera"];

/// The key under which a recording may state the control offset (in an
/// MCAP metadata record or a channel's metadata).
const CONTROL_OFFSET_KEY: &str = "control_offset_m";
/// Collision vectors are drawn every this much of the path (m): denser
/// hides the path, sparser misses the obstacles the robot passed.
const VECTOR_SPACING_M: f64 = 0.5;
/// At most this many points per plotted series: an hour at 100 Hz would
/// otherwise make a 10 MB SVG. The summary's numbers use every sample.
const MAX_PLOT_POINTS: usize = 5000;
/// The largest record read (bytes). A chunk holds about a second of a
/// session, a few MB at most; the limit also turns the placeholder length
/// (u64::MAX) of a chunk the recorder never closed into an error, which
/// mcap 0.26's reader would otherwise overflow on and panic.
const MAX_RECORD_BYTES: usize = 1 << 30;
/// The length an MCAP writer gives a chunk until it closes it.
const OPEN_CHUNK_LEN: u64 = u64::MAX;
/// log_times from before 2000 are not wall-clock times (a test, a replayed
/// clock), so no date is printed for them.
const WALL_CLOCK_AFTER_NS: u64 = 946_684_800_000_000_000;

/// Reading or plotting a recording failed.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file does not start with the MCAP magic bytes.
    #[error(
        "{file} is not an MCAP file (it does not start with the MCAP magic bytes): give a recording made with \
         `--record FILE.mcap`"
    )]
    NotMcap {
        /// The file.
        file: String,
    },
    /// The file could not be opened or read.
    #[error("cannot read {file}: {source}; check the path and that it is readable")]
    Read {
        /// The file.
        file: String,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
    /// A plot could not be drawn.
    #[error("cannot draw {plot} from {file}: {source}")]
    Plot {
        /// The recording.
        file: String,
        /// Which plot.
        plot: &'static str,
        /// What went wrong.
        #[source]
        source: PlotError,
    },
    /// A plot could not be written.
    #[error("cannot write {}: {source} (check that the --plots folder can be created and written)", path.display())]
    Write {
        /// The plot file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: io::Error,
    },
}

/// What a recording says about a session.
#[derive(Debug, Clone, Serialize)]
pub struct Replay {
    /// The file, as given.
    pub file: String,
    /// Wall-clock time of the first message (s since the Unix epoch), when
    /// the log times are wall-clock times.
    pub start_unix_s: Option<f64>,
    /// From the first message to the last (s).
    pub duration_s: f64,
    /// Messages read.
    pub messages: u64,
    /// Every channel, by topic.
    pub channels: Vec<ChannelSummary>,
    /// Commands sent, applied and refused.
    pub commands: CommandCounts,
    /// Feedback sent by the robot and received by the operator station.
    pub feedback: FeedbackCounts,
    /// The topic the feedback numbers below come from.
    pub feedback_topic: Option<String>,
    /// The largest |F_b| in the feedback.
    pub peak_force: Option<Peak>,
    /// Distance travelled, from the feedback's odometry poses (m).
    pub distance_m: Option<f64>,
    /// Time with each stop flag set in the feedback.
    pub flags: Vec<FlagTime>,
    /// Contact onsets the robot counted during the recording.
    pub contacts: Option<u32>,
    /// Camera frames, and on which topic.
    pub camera: Option<TopicCount>,
    /// The offset that turns ω into the sideways speed offset · ω in Fig. 19.
    pub control_offset: ControlOffset,
    /// What the reader had to skip or guess, for the user.
    pub warnings: Vec<String>,
    /// The series the plots draw.
    #[serde(skip)]
    traces: Traces,
}

/// One channel of the recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelSummary {
    /// Topic.
    pub topic: String,
    /// Schema name (`teleop.Feedback`, `foxglove.PoseInFrame` …), if any.
    pub schema: Option<String>,
    /// Schema encoding (`jsonschema`), if a schema.
    pub schema_encoding: Option<String>,
    /// Message encoding (`json`).
    pub encoding: String,
    /// Messages on it.
    pub messages: u64,
    /// Messages per second between its first and last message.
    pub rate_hz: Option<f64>,
    /// Messages the replay needed but could not decode.
    pub undecodable: u64,
}

/// Commands in the recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CommandCounts {
    /// Sent by the operator station (`/operator/command`).
    pub sent: Option<u64>,
    /// Applied by the robot.
    pub applied: Option<u64>,
    /// Refused by the robot.
    pub refused: Option<u64>,
    /// Refusals by reason (only from `/robot/command`).
    pub refusals: BTreeMap<String, u64>,
    /// Where `applied` and `refused` come from: `/robot/command`, or the
    /// feedback's counters when the robot's side was not recorded.
    pub counted_from: Option<String>,
}

/// Feedback in the recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FeedbackCounts {
    /// Sent by the robot (`/robot/feedback`).
    pub sent: Option<u64>,
    /// Received by the operator station (`/operator/feedback`).
    pub received: Option<u64>,
}

/// A peak value and when it happened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Peak {
    /// The value.
    pub value: f64,
    /// Seconds from the start of the recording.
    pub t_s: f64,
}

/// A count of messages on one topic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicCount {
    /// Topic.
    pub topic: String,
    /// Messages.
    pub count: u64,
}

/// A stop flag of the feedback's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopFlag {
    /// No valid command in time: braking or stopped.
    Watchdog,
    /// E-stop latched.
    Estop,
    /// The controller's deadman released.
    DeadmanReleased,
    /// Sonar too old to plan with.
    SonarStale,
    /// The base reported a fault.
    BaseFault,
}

impl StopFlag {
    /// Every flag, in the order the summary lists them.
    pub const ALL: [StopFlag; 5] = [
        StopFlag::Watchdog,
        StopFlag::Estop,
        StopFlag::DeadmanReleased,
        StopFlag::SonarStale,
        StopFlag::BaseFault,
    ];

    /// Its bit in [`Status`].
    pub fn bit(self) -> u16 {
        match self {
            StopFlag::Watchdog => Status::WATCHDOG,
            StopFlag::Estop => Status::ESTOP,
            StopFlag::DeadmanReleased => Status::DEADMAN_RELEASED,
            StopFlag::SonarStale => Status::SONAR_STALE,
            StopFlag::BaseFault => Status::BASE_FAULT,
        }
    }

    /// What the summary calls it.
    pub fn label(self) -> &'static str {
        match self {
            StopFlag::Watchdog => "watchdog",
            StopFlag::Estop => "e-stop",
            StopFlag::DeadmanReleased => "deadman released",
            StopFlag::SonarStale => "sonar stale",
            StopFlag::BaseFault => "base fault",
        }
    }
}

/// How long one stop flag was set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FlagTime {
    /// The flag.
    pub flag: StopFlag,
    /// Seconds with it set: each feedback's status holds until the next.
    pub seconds: f64,
    /// How many times it went on.
    pub episodes: u32,
}

/// The control offset used for offset · ω.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControlOffset {
    /// Metres ahead of the axle.
    pub m: f64,
    /// Whether the recording stated it (else the robot daemon's default
    /// profile's value).
    pub recorded: bool,
}

/// Opens and reads the recording at `path` (glue: the file system).
pub fn open(path: &Path) -> Result<Replay, ReplayError> {
    let file = path.display().to_string();
    let f = std::fs::File::open(path).map_err(|source| ReplayError::Read {
        file: file.clone(),
        source,
    })?;
    Replay::read(&file, io::BufReader::with_capacity(1 << 20, f))
}

impl Replay {
    /// Reads a recording from `source`; `file` names it in messages.
    ///
    /// Only a source that is not MCAP, or that fails to read, is an error:
    /// a file cut short or damaged is read as far as it is whole, and the
    /// rest is a warning.
    pub fn read(file: &str, mut source: impl Read) -> Result<Replay, ReplayError> {
        let read_err = |source| ReplayError::Read {
            file: file.to_string(),
            source,
        };
        let mut magic = [0u8; 8];
        let got = read_fully(&mut source, &mut magic).map_err(read_err)?;
        if magic[..got] != *mcap::MAGIC {
            return Err(ReplayError::NotMcap { file: file.to_string() });
        }
        let mut source = io::Cursor::new(magic).chain(source);
        // Chunks come whole and are opened here, so that a chunk cut off by
        // a crash contributes nothing rather than half of itself.
        let options = LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD_BYTES);
        let mut reader = LinearReader::new_with_options(options);
        let mut acc = Accumulator::default();
        let mut ending = Ending::Complete;
        while let Some(event) = reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = read_retrying(&mut source, reader.insert(need)).map_err(read_err)?;
                    reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { opcode, data }) => match mcap::parse_record(opcode, data) {
                    Ok(Record::Chunk { header, data }) => acc.chunk(header, &data),
                    Ok(record) => acc.record(record),
                    Err(e) => {
                        ending = Ending::Damaged(e.to_string());
                        break;
                    }
                },
                // The end of the file, or a chunk still open when the recorder died.
                Err(mcap::McapError::UnexpectedEof)
                | Err(mcap::McapError::RecordTooLarge {
                    opcode: mcap::records::op::CHUNK,
                    len: OPEN_CHUNK_LEN,
                }) => {
                    ending = Ending::Truncated;
                    break;
                }
                Err(e) => {
                    ending = Ending::Damaged(e.to_string());
                    break;
                }
            }
        }
        Ok(acc.finish(file, ending))
    }

    /// The seed's Fig. 19: X_m from `/operator/stick`, u and offset · ω from
    /// the feedback's twist, F_b from its force, τ_b from `/operator/torque`.
    pub fn fig19(&self) -> Fig19Plot {
        let t = &self.traces;
        let offset = self.control_offset.m;
        let velocity: Vec<_> = t
            .twist
            .iter()
            .map(|s| TimedPair::new(s.t, [s.v[0], s.v[1] * offset]))
            .collect();
        let source = self.feedback_topic.as_deref().unwrap_or("no feedback");
        Fig19Plot {
            title: format!("{}: X_m, velocities and F_b ({source})", self.short_name()),
            x_m: thin(&t.stick),
            velocity: thin(&velocity),
            force: thin(&t.force),
            torque: thin(&t.torque),
        }
    }

    /// The trajectory: the path from the feedback's poses, the obstacles of
    /// the newest scene, collision vectors every 0.5 m of
    /// the path, and where contacts began.
    pub fn trajectory_svg(&self) -> Result<String, PlotError> {
        let t = &self.traces;
        let path: Vec<Point2<f64>> = thin(&t.path);
        let obstacles = match &t.scene {
            Some(scene) => format!("obstacles from {} at {:.1} s", scene.topic, scene.t_s),
            None => "no scene recorded".to_string(),
        };
        let source = self.feedback_topic.as_deref().unwrap_or("no feedback");
        TrajectoryPlot {
            title: format!("{}: path ({source} odometry), {obstacles}", self.short_name()),
            shapes: t.scene.as_ref().map(|s| s.shapes.clone()).unwrap_or_default(),
            moving_paths: Vec::new(),
            ghosts: Vec::new(),
            route: &[],
            path: &path,
            discs: &[],
            vectors: &t.vectors,
            collisions: &t.contact_points,
        }
        .to_svg()
    }

    /// The file's name without its folders, for plot titles.
    fn short_name(&self) -> &str {
        Path::new(&self.file)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or(&self.file)
    }

    /// What the plots lack, to tell the user alongside them.
    pub fn plot_notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        let t = &self.traces;
        if t.stick.is_empty() {
            notes.push(format!("{}: no {STICK} topic, so Fig. 19 has no X_m", self.file));
        }
        if self.feedback_topic.is_none() {
            notes.push(format!(
                "{}: no {OPERATOR_FEEDBACK} or {ROBOT_FEEDBACK} topic, so there are no velocities, F_b or path",
                self.file
            ));
        }
        if t.scene.is_none() {
            notes.push(format!(
                "{}: no scene topic, so the trajectory has no obstacles",
                self.file
            ));
        }
        notes
    }

    /// Writes [`FIG19_FILE`] and [`TRAJECTORY_FILE`] into `dir` (created if
    /// missing) and returns their paths (glue: the file system).
    pub fn write_plots(&self, dir: &Path) -> Result<Vec<PathBuf>, ReplayError> {
        let plot_err = |plot| {
            let file = self.file.clone();
            move |source| ReplayError::Plot { file, plot, source }
        };
        let fig19 = self.fig19().to_svg().map_err(plot_err("Fig. 19"))?;
        let trajectory = self.trajectory_svg().map_err(plot_err("the trajectory"))?;
        std::fs::create_dir_all(dir).map_err(|source| ReplayError::Write {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut written = Vec::new();
        for (name, svg) in [(FIG19_FILE, fig19), (TRAJECTORY_FILE, trajectory)] {
            let path = dir.join(name);
            std::fs::write(&path, svg).map_err(|source| ReplayError::Write {
                path: path.clone(),
                source,
            })?;
            written.push(path);
        }
        Ok(written)
    }
}

impl fmt::Display for Replay {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let start = self
            .start_unix_s
            .map(|s| format!(" from {}", utc(s)))
            .unwrap_or_default();
        writeln!(
            f,
            "{}: {:.1} s{start}, {} messages on {} channels",
            self.file,
            self.duration_s,
            self.messages,
            self.channels.len()
        )?;
        for w in &self.warnings {
            writeln!(f, "warning: {w}")?;
        }
        if !self.channels.is_empty() {
            let topic_w = self.channels.iter().map(|c| c.topic.len()).max().unwrap_or(0).max(5);
            let schema_w = self
                .channels
                .iter()
                .map(|c| schema_label(c).len())
                .max()
                .unwrap_or(0)
                .max(6);
            writeln!(
                f,
                "\n  {:topic_w$}  {:schema_w$}  {:8}  {:>8}  {:>9}",
                "topic", "schema", "encoding", "messages", "rate"
            )?;
            for c in &self.channels {
                let rate = c.rate_hz.map_or("-".to_string(), |r| format!("{r:.1} Hz"));
                let undecodable = match c.undecodable {
                    0 => String::new(),
                    n => format!("  ({n} undecodable)"),
                };
                writeln!(
                    f,
                    "  {:topic_w$}  {:schema_w$}  {:8}  {:>8}  {rate:>9}{undecodable}",
                    c.topic,
                    schema_label(c),
                    c.encoding,
                    c.messages
                )?;
            }
            writeln!(f)?;
        }
        let line = |f: &mut fmt::Formatter<'_>, label: &str, text: &str| writeln!(f, "{label:18}{text}");
        line(f, "commands", &self.commands.to_string())?;
        line(f, "feedback", &self.feedback.to_string())?;
        if let Some(topic) = &self.feedback_topic {
            line(f, "  numbers below", &format!("from {topic}"))?;
        }
        let none = || "-".to_string();
        let peak = self
            .peak_force
            .map_or_else(none, |p| format!("{:.1} N at {:.1} s", p.value, p.t_s));
        line(f, "peak |F_b|", &peak)?;
        let distance = self.distance_m.map_or_else(none, |d| format!("{d:.2} m (odometry)"));
        line(f, "distance", &distance)?;
        for flag in &self.flags {
            let text = match flag.episodes {
                0 => "never".to_string(),
                1 => format!("{:.1} s, once", flag.seconds),
                n => format!("{:.1} s, {n} times", flag.seconds),
            };
            line(f, flag.flag.label(), &text)?;
        }
        line(f, "contacts", &self.contacts.map_or_else(none, |c| c.to_string()))?;
        let camera = self
            .camera
            .as_ref()
            .map_or_else(none, |c| format!("{} ({})", c.count, c.topic));
        line(f, "camera frames", &camera)?;
        let offset = &self.control_offset;
        let whence = if offset.recorded {
            "as recorded"
        } else {
            "not recorded: the robot daemon's default profile"
        };
        line(
            f,
            "control offset",
            &format!("{:.2} m ({whence}), for offset·ω", offset.m),
        )
    }
}

impl fmt::Display for CommandCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if let Some(n) = self.sent {
            parts.push(format!("{n} sent"));
        }
        if let Some(n) = self.applied {
            parts.push(format!("{n} applied"));
        }
        if let Some(n) = self.refused {
            let reasons: Vec<_> = self.refusals.iter().map(|(why, n)| format!("{n} {why}")).collect();
            if reasons.is_empty() {
                parts.push(format!("{n} refused"));
            } else {
                parts.push(format!("{n} refused ({})", reasons.join(", ")));
            }
        }
        if parts.is_empty() {
            return write!(f, "-");
        }
        write!(f, "{}", parts.join(", "))?;
        match &self.counted_from {
            Some(from) if from != ROBOT_COMMAND => write!(f, " (applied/refused from {from})"),
            _ => Ok(()),
        }
    }
}

impl fmt::Display for FeedbackCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.sent, self.received) {
            (Some(sent), Some(received)) => {
                let lost = if sent > 0 {
                    100.0 * sent.saturating_sub(received) as f64 / sent as f64
                } else {
                    0.0
                };
                write!(f, "{sent} sent, {received} received ({lost:.1} % lost)")
            }
            (Some(sent), None) => write!(f, "{sent} sent"),
            (None, Some(received)) => write!(f, "{received} received"),
            (None, None) => write!(f, "-"),
        }
    }
}

fn schema_label(c: &ChannelSummary) -> String {
    c.schema.clone().unwrap_or_else(|| "(none)".to_string())
}

/// How reading ended.
enum Ending {
    /// At the end magic.
    Complete,
    /// The file stops inside a record (a crash, or still being written).
    Truncated,
    /// A record did not parse.
    Damaged(String),
}

/// The newest scene's obstacles.
#[derive(Debug, Clone)]
struct SceneSnapshot {
    topic: String,
    t_s: f64,
    shapes: Vec<Shape>,
}

/// The series the plots draw, times in seconds from the start.
#[derive(Debug, Clone, Default)]
struct Traces {
    stick: Vec<TimedPair>,
    /// u (m/s) and ω (rad/s).
    twist: Vec<TimedPair>,
    force: Vec<TimedPair>,
    torque: Vec<TimedPair>,
    path: Vec<Point2<f64>>,
    /// Base point (the obstacle) and the vector to the robot centre, world.
    vectors: Vec<(Point2<f64>, Vector2<f64>)>,
    contact_points: Vec<Point2<f64>>,
    scene: Option<SceneSnapshot>,
}

/// A channel as read, with its counts.
#[derive(Debug, Clone, Default)]
struct ChannelState {
    topic: String,
    schema_id: u16,
    encoding: String,
    metadata_offset: Option<f64>,
    messages: u64,
    first_ns: u64,
    last_ns: u64,
    undecodable: u64,
    first_error: Option<String>,
}

/// One feedback topic's samples (raw log times, ns).
#[derive(Debug, Clone, Default)]
struct FeedbackTrace {
    log_ns: Vec<u64>,
    force: Vec<[f64; 2]>,
    twist: Vec<[f64; 2]>,
    pose: Vec<[f64; 3]>,
    status: Vec<u16>,
    distance_m: f64,
    /// Path since the last collision-vector sample (m); `None` before the first.
    since_vectors_m: Option<f64>,
    vectors: Vec<(Point2<f64>, Vector2<f64>)>,
    contacts: Option<(u32, u32)>,
    contact_points: Vec<Point2<f64>>,
    applied_last: Option<u64>,
    rejected: Option<(u64, u64)>,
}

/// Everything gathered while reading.
#[derive(Debug, Default)]
struct Accumulator {
    schemas: BTreeMap<u16, (String, String)>,
    channels: BTreeMap<u16, ChannelState>,
    metadata_offset: Option<f64>,
    messages: u64,
    unknown_channel: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    data_end: bool,
    damaged_chunks: Vec<String>,
    operator_feedback: FeedbackTrace,
    robot_feedback: FeedbackTrace,
    robot_refusals: BTreeMap<String, u64>,
    robot_commands: u64,
    stick: Vec<(u64, [f64; 2])>,
    torque: Vec<(u64, [f64; 2])>,
    scene: Option<(u64, String, Vec<Shape>)>,
}

/// `teleop.Feedback`, the fields the replay uses.
#[derive(Deserialize)]
struct FeedbackJson {
    force: [f64; 2],
    pose: [f64; 3],
    twist: [f64; 2],
    #[serde(default)]
    collision_vectors: Vec<[f64; 2]>,
    status: u16,
    #[serde(default)]
    counters: Option<CountersJson>,
}

/// `teleop.Feedback.counters`, the fields the replay uses.
#[derive(Deserialize)]
struct CountersJson {
    commands_applied: Option<u64>,
    commands_rejected: Option<u64>,
    contacts: Option<u32>,
}

/// `teleop.Command` on `/robot/command`: why it was refused, if it was.
#[derive(Deserialize)]
struct RobotCommandJson {
    refused: Option<String>,
}

/// `teleop.Stick`.
#[derive(Deserialize)]
struct StickJson {
    x_m: [f64; 2],
}

/// `teleop.Torque`.
#[derive(Deserialize)]
struct TorqueJson {
    tau: [f64; 2],
}

/// `teleop.Scene`: its outlines as on the wire.
#[derive(Deserialize)]
struct SceneJson {
    obstacles: Vec<Outline>,
}

/// A scene's outline as a plot shape, if it is a well-formed one.
fn shape(outline: &Outline) -> Option<Shape> {
    let point = |p: &[f32; 2]| Point2::new(f64::from(p[0]), f64::from(p[1]));
    let finite = |p: &[f32; 2]| p.iter().all(|v| v.is_finite());
    match outline {
        Outline::Circle { centre, radius } => {
            (finite(centre) && radius.is_finite() && *radius > 0.0).then(|| Shape::Circle {
                center: point(centre),
                radius: f64::from(*radius),
            })
        }
        Outline::Polygon { points } if !points.iter().all(finite) => None,
        // The robot sends a thin wall as a polygon of its two ends.
        Outline::Polygon { points } if points.len() == 2 => Some(Shape::Segment {
            a: point(&points[0]),
            b: point(&points[1]),
        }),
        Outline::Polygon { points } => (points.len() >= 3).then(|| Shape::Polygon {
            points: points.iter().map(point).collect(),
        }),
    }
}

impl Accumulator {
    /// A whole chunk: its records count only if all of it decodes.
    fn chunk(&mut self, header: mcap::records::ChunkHeader, data: &[u8]) {
        let records: Result<Vec<_>, _> = match mcap::read::ChunkReader::new(header, data) {
            Ok(reader) => reader.collect(),
            Err(e) => Err(e),
        };
        match records {
            Ok(records) => records.into_iter().for_each(|r| self.record(r)),
            Err(e) => self.damaged_chunks.push(e.to_string()),
        }
    }

    fn record(&mut self, record: Record<'_>) {
        match record {
            Record::Schema { header, .. } => {
                self.schemas.entry(header.id).or_insert((header.name, header.encoding));
            }
            Record::Channel(c) => {
                let metadata_offset = c.metadata.get(CONTROL_OFFSET_KEY).and_then(|v| offset_value(v));
                self.channels.entry(c.id).or_insert(ChannelState {
                    topic: c.topic,
                    schema_id: c.schema_id,
                    encoding: c.message_encoding,
                    metadata_offset,
                    ..ChannelState::default()
                });
            }
            Record::Message { header, data } => self.message(header.channel_id, header.log_time, &data),
            Record::Metadata(m) => {
                if let Some(v) = m.metadata.get(CONTROL_OFFSET_KEY).and_then(|v| offset_value(v)) {
                    self.metadata_offset = Some(v);
                }
            }
            Record::DataEnd(_) => self.data_end = true,
            _ => {}
        }
    }

    fn message(&mut self, channel_id: u16, log_ns: u64, data: &[u8]) {
        let Some(channel) = self.channels.get_mut(&channel_id) else {
            self.unknown_channel += 1;
            return;
        };
        self.messages += 1;
        self.first_ns = Some(self.first_ns.map_or(log_ns, |t| t.min(log_ns)));
        self.last_ns = self.last_ns.max(log_ns);
        if channel.messages == 0 {
            channel.first_ns = log_ns;
        }
        channel.messages += 1;
        channel.last_ns = channel.last_ns.max(log_ns);
        let topic = channel.topic.as_str();
        let decoded = match topic {
            OPERATOR_FEEDBACK => decode(data).map(|m| self.operator_feedback.push(log_ns, &m)),
            ROBOT_FEEDBACK => decode(data).map(|m| self.robot_feedback.push(log_ns, &m)),
            ROBOT_COMMAND => decode(data).map(|m: RobotCommandJson| {
                self.robot_commands += 1;
                if let Some(why) = m.refused {
                    *self.robot_refusals.entry(why).or_default() += 1;
                }
            }),
            STICK => decode(data).map(|m: StickJson| {
                if finite2(&m.x_m) {
                    self.stick.push((log_ns, m.x_m));
                }
            }),
            TORQUE => decode(data).map(|m: TorqueJson| {
                if finite2(&m.tau) {
                    self.torque.push((log_ns, m.tau));
                }
            }),
            t if t.ends_with("/scene") => decode(data).map(|m: SceneJson| {
                if self.scene.as_ref().is_none_or(|(newest, ..)| log_ns >= *newest) {
                    let shapes = m.obstacles.iter().filter_map(shape).collect();
                    self.scene = Some((log_ns, t.to_string(), shapes));
                }
            }),
            _ => Ok(()),
        };
        if let Err(e) = decoded {
            channel.undecodable += 1;
            channel.first_error.get_or_insert(e.to_string());
        }
    }

    /// The summary, once everything readable was read.
    fn finish(self, file: &str, ending: Ending) -> Replay {
        let start_ns = self.first_ns.unwrap_or(0);
        let secs = |ns: u64| ns.saturating_sub(start_ns) as f64 * 1e-9;
        let mut warnings = Vec::new();
        match ending {
            Ending::Complete => {}
            Ending::Truncated if self.data_end => warnings.push(format!(
                "{file} ends inside its summary section (the recorder did not finish it); every message was read"
            )),
            Ending::Truncated => warnings.push(format!(
                "{file} is truncated (the recording did not finish: a crash, or it is still being written); read {} \
                 messages up to its last whole chunk or record, anything after that is lost",
                self.messages
            )),
            Ending::Damaged(e) => warnings.push(format!(
                "{file} is damaged ({e}); read {} messages up to the damage, anything after it is lost",
                self.messages
            )),
        }
        for e in &self.damaged_chunks {
            warnings.push(format!("{file}: a damaged chunk was skipped ({e})"));
        }
        if self.unknown_channel > 0 {
            warnings.push(format!(
                "{file}: {} messages on channels that were never declared were skipped",
                self.unknown_channel
            ));
        }
        let mut channels: Vec<ChannelSummary> = self
            .channels
            .values()
            .map(|c| {
                let schema = self.schemas.get(&c.schema_id);
                let span_s = (c.last_ns.saturating_sub(c.first_ns)) as f64 * 1e-9;
                ChannelSummary {
                    topic: c.topic.clone(),
                    schema: schema.map(|s| s.0.clone()),
                    schema_encoding: schema.map(|s| s.1.clone()),
                    encoding: c.encoding.clone(),
                    messages: c.messages,
                    rate_hz: (c.messages >= 2 && span_s > 0.0).then(|| (c.messages - 1) as f64 / span_s),
                    undecodable: c.undecodable,
                }
            })
            .collect();
        channels.sort_by(|a, b| a.topic.cmp(&b.topic));
        for c in self.channels.values().filter(|c| c.undecodable > 0) {
            warnings.push(format!(
                "{file}: {} of {} messages on {} did not decode and were left out ({})",
                c.undecodable,
                c.messages,
                c.topic,
                c.first_error.as_deref().unwrap_or("")
            ));
        }
        let count = |topic: &str| {
            self.channels
                .values()
                .filter(|c| c.topic == topic)
                .map(|c| c.messages)
                .reduce(|a, b| a + b)
        };
        let has_topic = |topic: &str| self.channels.values().any(|c| c.topic == topic);
        let (feedback_topic, fb) = if has_topic(OPERATOR_FEEDBACK) {
            (Some(OPERATOR_FEEDBACK), &self.operator_feedback)
        } else if has_topic(ROBOT_FEEDBACK) {
            (Some(ROBOT_FEEDBACK), &self.robot_feedback)
        } else {
            (None, &self.operator_feedback)
        };
        let commands = if has_topic(ROBOT_COMMAND) {
            let refused: u64 = self.robot_refusals.values().sum();
            CommandCounts {
                sent: count(OPERATOR_COMMAND),
                applied: Some(self.robot_commands - refused),
                refused: Some(refused),
                refusals: self.robot_refusals.clone(),
                counted_from: Some(ROBOT_COMMAND.to_string()),
            }
        } else {
            // The robot's counters: applied since this controller joined,
            // refused since the daemon started (so the difference over the
            // recording).
            let from = feedback_topic.map(|t| format!("{t} counters"));
            CommandCounts {
                sent: count(OPERATOR_COMMAND),
                applied: fb.applied_last,
                refused: fb.rejected.map(|(first, last)| last.saturating_sub(first)),
                refusals: BTreeMap::new(),
                counted_from: from.filter(|_| fb.applied_last.is_some() || fb.rejected.is_some()),
            }
        };
        let peak_force = fb
            .force
            .iter()
            .zip(&fb.log_ns)
            .map(|(f, ns)| Peak {
                value: f[0].hypot(f[1]),
                t_s: secs(*ns),
            })
            .reduce(|a, b| if b.value > a.value { b } else { a });
        let flags = StopFlag::ALL.iter().map(|&flag| flag_time(flag, fb, secs)).collect();
        let recorded_offset = self
            .metadata_offset
            .or(self.channels.values().find_map(|c| c.metadata_offset));
        let control_offset = match recorded_offset {
            Some(m) => ControlOffset { m, recorded: true },
            // `robot-daemon serve` uses the default profile unless told otherwise.
            None => ControlOffset {
                m: Profile::fast().control_offset_m,
                recorded: false,
            },
        };
        let camera = CAMERAS.iter().find_map(|topic| {
            count(topic).map(|count| TopicCount {
                topic: topic.to_string(),
                count,
            })
        });
        let pairs = |samples: &[[f64; 2]]| -> Vec<TimedPair> {
            fb.log_ns
                .iter()
                .zip(samples)
                .map(|(ns, v)| TimedPair::new(secs(*ns), *v))
                .collect()
        };
        let timed = |samples: &[(u64, [f64; 2])]| -> Vec<TimedPair> {
            samples.iter().map(|(ns, v)| TimedPair::new(secs(*ns), *v)).collect()
        };
        let traces = Traces {
            stick: timed(&self.stick),
            twist: pairs(&fb.twist),
            force: pairs(&fb.force),
            torque: timed(&self.torque),
            path: fb.pose.iter().map(|p| Point2::new(p[0], p[1])).collect(),
            vectors: fb.vectors.clone(),
            contact_points: fb.contact_points.clone(),
            scene: self.scene.map(|(ns, topic, shapes)| SceneSnapshot {
                topic,
                t_s: secs(ns),
                shapes,
            }),
        };
        Replay {
            file: file.to_string(),
            start_unix_s: self
                .first_ns
                .filter(|ns| *ns >= WALL_CLOCK_AFTER_NS)
                .map(|ns| ns as f64 * 1e-9),
            duration_s: secs(self.last_ns),
            messages: self.messages,
            channels,
            commands,
            feedback: FeedbackCounts {
                sent: count(ROBOT_FEEDBACK),
                received: count(OPERATOR_FEEDBACK),
            },
            feedback_topic: feedback_topic.map(str::to_string),
            peak_force,
            distance_m: feedback_topic.map(|_| fb.distance_m),
            flags,
            contacts: fb.contacts.map(|(first, last)| last.saturating_sub(first)),
            camera,
            control_offset,
            warnings,
            traces,
        }
    }
}

impl FeedbackTrace {
    fn push(&mut self, log_ns: u64, m: &FeedbackJson) {
        if !(finite2(&m.force) && finite2(&m.twist) && m.pose.iter().all(|v| v.is_finite())) {
            return;
        }
        let here = Point2::new(m.pose[0], m.pose[1]);
        let step = self
            .pose
            .last()
            .map_or(0.0, |p| (here - Point2::new(p[0], p[1])).norm());
        self.distance_m += step;
        let since = self.since_vectors_m.map_or(f64::INFINITY, |d| d + step);
        self.since_vectors_m = Some(since);
        if since >= VECTOR_SPACING_M && !m.collision_vectors.is_empty() {
            // Robot frame to world: rotate by the heading.
            let turn = Rotation2::new(m.pose[2]);
            for v in m.collision_vectors.iter().filter(|v| finite2(v)) {
                let world = turn * Vector2::new(v[0], v[1]);
                self.vectors.push((here - world, world));
            }
            self.since_vectors_m = Some(0.0);
        }
        if let Some(c) = &m.counters {
            if let Some(now) = c.contacts {
                let (first, last) = self.contacts.get_or_insert((now, now));
                if now > *last {
                    self.contact_points.push(here);
                }
                *last = now;
                *first = (*first).min(now);
            }
            if let Some(applied) = c.commands_applied {
                self.applied_last = Some(applied);
            }
            if let Some(now) = c.commands_rejected {
                let (first, last) = self.rejected.get_or_insert((now, now));
                *first = (*first).min(now);
                *last = now;
            }
        }
        self.log_ns.push(log_ns);
        self.force.push(m.force);
        self.twist.push(m.twist);
        self.pose.push(m.pose);
        self.status.push(m.status);
    }
}

/// How long `flag` was set: each feedback's status holds until the next.
fn flag_time(flag: StopFlag, fb: &FeedbackTrace, secs: impl Fn(u64) -> f64) -> FlagTime {
    let mut seconds = 0.0;
    let mut episodes = 0;
    let mut was_set = false;
    for (i, status) in fb.status.iter().enumerate() {
        let set = Status(*status).has(flag.bit());
        if set && !was_set {
            episodes += 1;
        }
        was_set = set;
        if let (true, Some(next)) = (set, fb.log_ns.get(i + 1)) {
            seconds += (secs(*next) - secs(fb.log_ns[i])).max(0.0);
        }
    }
    FlagTime {
        flag,
        seconds,
        episodes,
    }
}

fn decode<'a, T: Deserialize<'a>>(data: &'a [u8]) -> Result<T, serde_json::Error> {
    serde_json::from_slice(data)
}

fn finite2(v: &[f64; 2]) -> bool {
    v[0].is_finite() && v[1].is_finite()
}

/// A control offset as recorded: a positive number of metres.
fn offset_value(text: &str) -> Option<f64> {
    text.trim().parse::<f64>().ok().filter(|v| v.is_finite() && *v > 0.0)
}

/// At most [`MAX_PLOT_POINTS`] of `samples`, evenly spaced, the last kept.
fn thin<T: Copy>(samples: &[T]) -> Vec<T> {
    let stride = samples.len().div_ceil(MAX_PLOT_POINTS).max(1);
    let mut out: Vec<T> = samples.iter().step_by(stride).copied().collect();
    if stride > 1
        && let Some(last) = samples.last()
        && !(samples.len() - 1).is_multiple_of(stride)
    {
        out.push(*last);
    }
    out
}

/// Reads until `buf` is full or the source ends; returns the bytes read.
fn read_fully(source: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match read_retrying(source, &mut buf[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got)
}

/// One read, retried when interrupted (as `Read` asks).
fn read_retrying(source: &mut impl Read, buf: &mut [u8]) -> io::Result<usize> {
    loop {
        match source.read(buf) {
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            other => return other,
        }
    }
}

/// A Unix time as `YYYY-MM-DD hh:mm:ss UTC` (the civil-from-days algorithm).
fn utc(unix_s: f64) -> String {
    let secs = unix_s.floor() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::io::Cursor;

    use mcap::records::MessageHeader;
    use serde_json::{Value, json};

    use super::*;

    #[test]
    fn scene_outlines_become_walls_polygons_and_circles() {
        let shape = |v: Value| shape(&serde_json::from_value::<Outline>(v).expect("an outline"));
        let wall = shape(json!({"polygon": {"points": [[0.0, 0.0], [4.0, 0.0]]}}));
        assert!(matches!(wall, Some(Shape::Segment { .. })), "{wall:?}");
        let block = shape(json!({"polygon": {"points": [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]}}));
        assert!(matches!(block, Some(Shape::Polygon { .. })), "{block:?}");
        assert!(shape(json!({"polygon": {"points": [[0.0, 0.0]]}})).is_none());
        assert!(shape(json!({"circle": {"centre": [1.0, 1.0], "radius": 0.0}})).is_none());
    }

    /// 2025-01-01 00:00:00 UTC, in ns: the fixtures' wall clock at start.
    const START_NS: u64 = 1_735_689_600_000_000_000;

    /// The schema the recorder gives each contract topic.
    fn schema_of(topic: &str) -> &'static str {
        match topic {
            "/operator/command" | "/robot/command" => "teleop.Command",
            "/operator/feedback" | "/robot/feedback" => "teleop.Feedback",
            "/operator/stick" => "teleop.Stick",
            "/operator/torque" => "teleop.Torque",
            "/operator/scene" | "/robot/scene" => "teleop.Scene",
            "/operator/camera" | "/robot/camera" => "foxglove.CompressedImage",
            "/operator/link" => "teleop.OperatorLink",
            _ => "teleop.Unknown",
        }
    }

    /// Writes a recording as the contract describes it: json messages,
    /// jsonschema schemas, zstd chunks, `t_s` in every message.
    struct Fixture {
        writer: mcap::Writer<Cursor<Vec<u8>>>,
        channels: BTreeMap<String, u16>,
        sequence: u32,
    }

    impl Fixture {
        fn new(chunk_size: u64) -> Self {
            let writer = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .chunk_size(Some(chunk_size))
                .create(Cursor::new(Vec::new()))
                .expect("writer");
            Fixture {
                writer,
                channels: BTreeMap::new(),
                sequence: 0,
            }
        }

        fn channel(&mut self, topic: &str, metadata: BTreeMap<String, String>) -> u16 {
            if let Some(id) = self.channels.get(topic) {
                return *id;
            }
            let schema = self
                .writer
                .add_schema(schema_of(topic), "jsonschema", br#"{"type":"object"}"#)
                .expect("schema");
            let id = self
                .writer
                .add_channel(schema, topic, "json", &metadata)
                .expect("channel");
            self.channels.insert(topic.to_string(), id);
            id
        }

        fn log(&mut self, topic: &str, t_s: f64, mut message: Value) {
            let channel_id = self.channel(topic, BTreeMap::new());
            message["t_s"] = json!(t_s);
            self.sequence += 1;
            let log_time = START_NS + (t_s * 1e9).round() as u64;
            let header = MessageHeader {
                channel_id,
                sequence: self.sequence,
                log_time,
                publish_time: log_time,
            };
            let bytes = serde_json::to_vec(&message).expect("json");
            self.writer.write_to_known_channel(&header, &bytes).expect("message");
        }

        fn finish(mut self) -> Vec<u8> {
            self.writer.finish().expect("finish");
            self.writer.into_inner().into_inner()
        }
    }

    fn feedback(i: u32) -> Value {
        let t = f64::from(i) * 0.1;
        // Deadman released for the first second, watchdog 2–3 s, e-stop
        // 5–6.5 s; one contact at 4 s; F_b peaks at 7 N at 4 s.
        let mut status = 0;
        if i < 10 {
            status |= Status::DEADMAN_RELEASED;
        }
        if (20..30).contains(&i) {
            status |= Status::WATCHDOG;
        }
        if (50..65).contains(&i) {
            status |= Status::ESTOP;
        }
        let force = if i == 40 { [0.0, 7.0] } else { [1.0, 0.0] };
        json!({
            "robot_time_us": i * 100_000,
            "force": force,
            "pose": [0.5 * t, 0.0, 0.0],
            "twist": [0.5, 0.1],
            "ranges": [1.0, 2.0],
            "collision_vectors": [[0.0, -0.4]],
            "status": status,
            "flags": [],
            "counters": {
                "commands_applied": 2 * i, "commands_rejected": 3, "undecodable": 0, "overruns": 0,
                "contacts": u32::from(i >= 40) + 2, "dropped": 0, "refused_handshakes": 0
            },
            "echo": null
        })
    }

    fn scene(obstacles: Value) -> Value {
        json!({ "truth": [0.0, 0.0, 0.0], "obstacles": obstacles })
    }

    /// A 9.9 s demo session: both sides' topics, feedback at 10 Hz,
    /// commands and the stick at 20 Hz, two scenes, five camera frames.
    fn session(chunk_size: u64) -> Vec<u8> {
        let mut f = Fixture::new(chunk_size);
        for i in 0..100u32 {
            let t = f64::from(i) * 0.1;
            f.log("/robot/feedback", t, feedback(i));
            f.log("/operator/feedback", t, feedback(i));
            for half in [0.0, 0.05] {
                let seq = 2 * i + u32::from(half > 0.0);
                let command = json!({"session": "", "seq": seq, "sent_at_us": 0, "x_d": [0.1, 0.0],
                    "v_d": [0.5, 0.0], "enable": true, "refused": null});
                f.log("/operator/command", t + half, command.clone());
                let refused = match seq {
                    7 | 9 => json!("stale"),
                    11 => json!("out of order"),
                    _ => Value::Null,
                };
                let mut applied = command.clone();
                applied["session"] = json!("1");
                applied["refused"] = refused;
                f.log("/robot/command", t + half, applied);
                f.log(
                    "/operator/stick",
                    t + half,
                    json!({"x_m": [0.5, -0.25], "deadman": true}),
                );
            }
            f.log(
                "/operator/torque",
                t,
                json!({"f_b": [1.0, 0.0], "tau": [0.1, 0.0], "saturated": false, "fade": 1.0}),
            );
            if i % 20 == 0 {
                f.log(
                    "/operator/camera",
                    t,
                    json!({"frame_id": "camera", "format": "png", "data": "iVBORw0K"}),
                );
            }
        }
        f.log(
            "/robot/scene",
            1.0,
            scene(json!([{"circle": {"centre": [1.0, 1.0], "radius": 0.3}}])),
        );
        f.log(
            "/robot/scene",
            8.0,
            scene(json!([
                {"circle": {"centre": [2.0, 0.6], "radius": 0.25}},
                {"polygon": {"points": [[3.0, -1.0], [3.5, -1.0], [3.5, -0.5]]}}
            ])),
        );
        f.finish()
    }

    fn read(bytes: &[u8]) -> Replay {
        Replay::read("session.mcap", bytes).expect("an MCAP file")
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    #[test]
    fn a_session_is_counted_per_channel_with_its_duration() {
        let r = read(&session(64 * 1024));
        assert!(r.warnings.is_empty(), "{:?}", r.warnings);
        assert!(close(r.duration_s, 9.95), "{}", r.duration_s);
        assert_eq!(r.start_unix_s, Some(START_NS as f64 * 1e-9));
        let channel = |topic: &str| r.channels.iter().find(|c| c.topic == topic).expect(topic).clone();
        let feedback = channel("/operator/feedback");
        assert_eq!(feedback.schema.as_deref(), Some("teleop.Feedback"));
        assert_eq!(feedback.schema_encoding.as_deref(), Some("jsonschema"));
        assert_eq!(feedback.encoding, "json");
        assert_eq!(feedback.messages, 100);
        assert!(close(feedback.rate_hz.unwrap(), 10.0));
        assert!(close(channel("/operator/stick").rate_hz.unwrap(), 20.0));
        assert_eq!(channel("/robot/scene").messages, 2);
        assert_eq!(r.messages, 100 * 2 + 200 * 3 + 100 + 5 + 2);
        let topics: Vec<_> = r.channels.iter().map(|c| c.topic.as_str()).collect();
        assert!(topics.is_sorted(), "{topics:?}");
    }

    #[test]
    fn commands_feedback_force_distance_contacts_and_frames() {
        let r = read(&session(64 * 1024));
        assert_eq!(r.commands.sent, Some(200));
        assert_eq!(r.commands.applied, Some(197));
        assert_eq!(r.commands.refused, Some(3));
        assert_eq!(r.commands.refusals.get("stale"), Some(&2));
        assert_eq!(r.commands.refusals.get("out of order"), Some(&1));
        assert_eq!(
            r.feedback,
            FeedbackCounts {
                sent: Some(100),
                received: Some(100)
            }
        );
        assert_eq!(r.feedback_topic.as_deref(), Some("/operator/feedback"));
        let peak = r.peak_force.unwrap();
        assert!(close(peak.value, 7.0) && close(peak.t_s, 4.0), "{peak:?}");
        assert!(close(r.distance_m.unwrap(), 0.5 * 9.9));
        assert_eq!(r.contacts, Some(1));
        assert_eq!(r.traces.contact_points, vec![Point2::new(2.0, 0.0)]);
        assert_eq!(
            r.camera,
            Some(TopicCount {
                topic: "/operator/camera".into(),
                count: 5
            })
        );
        assert_eq!(
            r.control_offset,
            ControlOffset {
                m: Profile::fast().control_offset_m,
                recorded: false
            }
        );
    }

    #[test]
    fn time_with_each_stop_flag() {
        let r = read(&session(64 * 1024));
        let flag = |f: StopFlag| *r.flags.iter().find(|t| t.flag == f).expect("every flag listed");
        let watchdog = flag(StopFlag::Watchdog);
        assert!(close(watchdog.seconds, 1.0) && watchdog.episodes == 1, "{watchdog:?}");
        assert!(close(flag(StopFlag::Estop).seconds, 1.5));
        assert!(close(flag(StopFlag::DeadmanReleased).seconds, 1.0));
        assert_eq!(flag(StopFlag::SonarStale).episodes, 0);
        assert_eq!(flag(StopFlag::BaseFault).seconds, 0.0);
        assert_eq!(r.flags.len(), StopFlag::ALL.len());
    }

    #[test]
    fn a_file_that_is_not_mcap_is_refused_by_name() {
        for bytes in [&b"t_s,x,y\n0,1,2\n"[..], b"", b"\x89MCA"] {
            let err = Replay::read("notes.csv", bytes).unwrap_err();
            assert!(matches!(err, ReplayError::NotMcap { .. }), "{err:?}");
            assert!(err.to_string().starts_with("notes.csv is not an MCAP file"), "{err}");
        }
    }

    #[test]
    fn a_truncated_file_is_read_to_its_last_whole_chunk_with_a_warning() {
        // Small chunks, as the recorder's once-a-second flushes make them.
        let whole = session(2048);
        let all = read(&whole).messages;
        let cut = read(&whole[..whole.len() * 6 / 10]);
        assert!(cut.messages > 0 && cut.messages < all, "{} of {all}", cut.messages);
        assert_eq!(cut.warnings.len(), 1, "{:?}", cut.warnings);
        assert!(
            cut.warnings[0].contains("session.mcap is truncated"),
            "{}",
            cut.warnings[0]
        );
        assert!(cut.warnings[0].contains("last whole chunk"), "{}", cut.warnings[0]);
        assert!(cut.to_string().contains("warning: session.mcap is truncated"));
        // Every message counted is a whole one: the channels add up.
        assert_eq!(cut.channels.iter().map(|c| c.messages).sum::<u64>(), cut.messages);
        assert!(cut.channels.iter().all(|c| c.undecodable == 0));
        // Cut in the summary: every message is there.
        let summary_cut = read(&whole[..whole.len() - 20]);
        assert_eq!(summary_cut.messages, all);
        assert!(
            summary_cut.warnings[0].contains("summary"),
            "{:?}",
            summary_cut.warnings
        );
    }

    #[test]
    fn a_recording_whose_writer_died_keeps_its_closed_chunks() {
        let mut f = Fixture::new(1 << 20);
        for i in 0..30 {
            f.log("/operator/feedback", f64::from(i) * 0.1, feedback(i));
        }
        // The recorder closes a chunk every second; then the process dies.
        f.writer.flush().expect("flush");
        for i in 30..40 {
            f.log("/operator/feedback", f64::from(i) * 0.1, feedback(i));
        }
        let bytes = f.writer.into_inner().into_inner();
        // The open chunk has the writer's placeholder length (u64::MAX).
        let r = read(&bytes);
        assert_eq!(r.messages, 30, "the flushed chunk, not the open one");
        assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
        assert!(r.warnings[0].contains("session.mcap is truncated"), "{:?}", r.warnings);
    }

    #[test]
    fn robot_topics_stand_in_when_the_operator_side_is_missing() {
        let mut f = Fixture::new(64 * 1024);
        for i in 0..20 {
            f.log("/robot/feedback", f64::from(i) * 0.1, feedback(i));
        }
        let r = read(&f.finish());
        assert_eq!(r.feedback_topic.as_deref(), Some("/robot/feedback"));
        assert_eq!(r.feedback.received, None);
        // No /robot/command: the counters say what was applied and refused.
        assert_eq!(r.commands.sent, None);
        assert_eq!(r.commands.applied, Some(38));
        assert_eq!(r.commands.refused, Some(0));
        assert_eq!(r.commands.counted_from.as_deref(), Some("/robot/feedback counters"));
        assert!(r.plot_notes().iter().any(|n| n.contains("no /operator/stick")));
        let svg = r.fig19().to_svg().unwrap();
        assert!(svg.contains("joystick X_m: not recorded"));
    }

    #[test]
    fn undecodable_messages_are_counted_and_named() {
        let mut f = Fixture::new(64 * 1024);
        f.log("/operator/feedback", 0.0, feedback(0));
        f.log("/operator/feedback", 0.1, json!({"force": "strong"}));
        let r = read(&f.finish());
        assert_eq!(r.channels[0].undecodable, 1);
        assert!(
            r.warnings[0].contains("1 of 2 messages on /operator/feedback"),
            "{:?}",
            r.warnings
        );
    }

    #[test]
    fn a_recorded_control_offset_is_used() {
        let mut f = Fixture::new(64 * 1024);
        let metadata = BTreeMap::from([(CONTROL_OFFSET_KEY.to_string(), "0.35".to_string())]);
        f.channel("/robot/feedback", metadata);
        f.log("/robot/feedback", 0.0, feedback(0));
        let r = read(&f.finish());
        assert_eq!(
            r.control_offset,
            ControlOffset {
                m: 0.35,
                recorded: true
            }
        );
        let v = r.fig19().velocity;
        assert!(close(v[0].v[1], 0.1 * 0.35), "{v:?}");
    }

    #[test]
    fn fig19_plots_stick_velocities_force_and_torque() {
        let r = read(&session(64 * 1024));
        let plot = r.fig19();
        assert_eq!((plot.x_m.len(), plot.velocity.len(), plot.force.len()), (200, 100, 100));
        assert!(close(plot.velocity[0].v[1], 0.1 * r.control_offset.m));
        let svg = plot.to_svg().unwrap();
        for text in [
            "joystick X_m",
            "robot velocity",
            "force feedback F_b",
            "rendered torque τ_b",
            "session.mcap",
        ] {
            assert!(svg.contains(text), "{text}");
        }
        assert!(!svg.contains("not recorded"));
        assert!(
            svg.matches("<polyline").count() >= 8,
            "two lines in each of four panels"
        );
    }

    #[test]
    fn the_trajectory_has_the_path_the_newest_scene_and_the_vectors() {
        let r = read(&session(64 * 1024));
        let scene = r.traces.scene.as_ref().expect("a scene");
        assert_eq!(scene.shapes.len(), 2, "the newest scene, not the first");
        assert!(close(scene.t_s, 8.0));
        // Every 0.5 m of a 4.95 m path: at 0, 0.5, … 4.5 m.
        assert_eq!(r.traces.vectors.len(), 10);
        let (base, v) = r.traces.vectors[1];
        assert!(
            close(base.x, 0.5) && close(base.y, 0.4) && close(v.y, -0.4),
            "{base:?} {v:?}"
        );
        let svg = r.trajectory_svg().unwrap();
        for text in [
            "robot path",
            "repulsion vector",
            "contact",
            "obstacle",
            "/robot/scene at 8.0 s",
        ] {
            assert!(svg.contains(text), "{text}");
        }
        assert!(svg.matches("<polygon").count() >= 2, "both obstacles filled");
    }

    #[test]
    fn the_summary_reads_as_text_and_as_json() {
        let r = read(&session(64 * 1024));
        let text = r.to_string();
        for line in [
            "session.mcap: 10.0 s from 2025-01-01 00:00:00 UTC, 907 messages on 8 channels",
            "/operator/feedback",
            "200 sent, 197 applied, 3 refused (1 out of order, 2 stale)",
            "100 sent, 100 received (0.0 % lost)",
            "7.0 N at 4.0 s",
            "4.95 m",
            "watchdog          1.0 s, once",
            "base fault        never",
            "camera frames     5 (/operator/camera)",
        ] {
            assert!(text.contains(line), "{line:?} in\n{text}");
        }
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["commands"]["refused"], 3);
        assert_eq!(json["flags"][0]["flag"], "watchdog");
        assert!(json.get("traces").is_none());
    }

    #[test]
    fn plots_are_written_into_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        let r = read(&session(64 * 1024));
        let written = r.write_plots(&dir.path().join("plots")).unwrap();
        assert_eq!(written.len(), 2);
        assert!(written[0].ends_with(FIG19_FILE) && written[1].ends_with(TRAJECTORY_FILE));
        assert!(std::fs::read_to_string(&written[1]).unwrap().starts_with("<svg"));
    }

    #[test]
    fn thinning_keeps_both_ends() {
        let many: Vec<u32> = (0..12_345).collect();
        let thin = thin(&many);
        assert!(thin.len() <= MAX_PLOT_POINTS + 1);
        assert_eq!((thin[0], *thin.last().unwrap()), (0, 12_344));
        assert_eq!(super::thin(&[1, 2, 3]), vec![1, 2, 3]);
    }

    #[test]
    fn utc_dates() {
        assert_eq!(utc(0.0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(1_700_000_000.5), "2023-11-14 22:13:20 UTC");
        assert_eq!(utc(951_782_400.0), "2000-02-29 00:00:00 UTC");
    }
}
