//! The view stream: what the operator *sees*, apart from the datagrams that
//! carry what it feels.
//!
//! A thread of its own (never the control loop's) samples the true pose from
//! the loop's telemetry, renders the simulated forward camera
//! ([`sim_robot::camera`]), PNG-encodes the frame and holds it for
//! `camera_latency_s` (a [`DelayLine`]) before it is due to leave; once a
//! second it takes the scene (every obstacle's outline and the true pose).
//! Each is framed once and published in a `watch` channel per kind. Every
//! session's writer ([`serve_session`]) sends bursts, each on a
//! unidirectional stream of its own, and the operator allows one at a time:
//! a burst waits until the operator has read the last and then carries the
//! newest of each kind, so a session whose operator does not read blocks
//! only its own writer, after one burst, and skips the frames it missed
//! instead of queueing them.
//!
//! Only simulated backends have a world to render; with a real base the
//! daemon starts none of this.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use bytes::Bytes;
use nalgebra::Isometry2;
use serde::Serialize;
use sim_robot::camera::ForwardCamera;
use sim_robot::geometry::Shape;
use sim_robot::world::World;
use teleop_protocol::quic::{frame_view, write_framed};
use teleop_protocol::robot_to_operator::{CameraFrame, ImageFormat, Outline, Scene, View};
use teleop_protocol::{MAX_OUTLINE_POINTS, MAX_OUTLINES, micros};
use tokio::sync::watch;

use super::config::CameraSettings;
use super::control::{Clock, Telemetry};
use super::record::RobotRecorder;

/// Time between scenes (s).
pub const SCENE_PERIOD_S: f64 = 1.0;

/// The newest view messages and their counts: what every session's writer
/// reads, and where an in-process user (a recorder, a test) finds the
/// frames and scenes as they leave.
#[derive(Debug, Clone)]
pub struct ViewFeed {
    /// The newest camera frame due to leave (taken `camera_latency_s`
    /// ago); `None` until the first, and always with the camera off.
    pub frames: watch::Receiver<Option<Arc<Outgoing<CameraFrame>>>>,
    /// The newest scene; `None` until the first.
    pub scenes: watch::Receiver<Option<Arc<Outgoing<Scene>>>>,
    /// What was taken, sent and skipped.
    pub counters: Arc<ViewCounters>,
}

/// A view message as it leaves: decoded for in-process users, framed once
/// for every session's stream.
#[derive(Debug)]
pub struct Outgoing<T> {
    /// The message.
    pub message: T,
    /// Its bytes on the view stream (length prefix and body).
    pub framed: Bytes,
}

/// Counts since the daemon started, over all sessions.
#[derive(Debug, Default)]
pub struct ViewCounters {
    /// Frames rendered and encoded.
    pub frames_taken: AtomicU64,
    /// Frames written to a session's stream.
    pub frames_sent: AtomicU64,
    /// Frames a session never got because its stream was still busy with
    /// an older one (counted when it takes the next, or ends).
    pub frames_skipped: AtomicU64,
    /// Frames that could not be encoded or were over the view-message limit.
    pub frames_refused: AtomicU64,
    /// Scenes written to a session's stream.
    pub scenes_sent: AtomicU64,
    /// Scenes that could not be framed.
    pub scenes_refused: AtomicU64,
}

/// [`ViewCounters`] at one moment, for logs and reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ViewReport {
    /// Frames rendered and encoded.
    pub frames_taken: u64,
    /// Frames written to a session's stream.
    pub frames_sent: u64,
    /// Frames sessions skipped.
    pub frames_skipped: u64,
    /// Frames refused before sending.
    pub frames_refused: u64,
    /// Scenes written to a session's stream.
    pub scenes_sent: u64,
    /// Scenes refused before sending.
    pub scenes_refused: u64,
}

impl ViewCounters {
    /// The counts now.
    pub fn report(&self) -> ViewReport {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        ViewReport {
            frames_taken: get(&self.frames_taken),
            frames_sent: get(&self.frames_sent),
            frames_skipped: get(&self.frames_skipped),
            frames_refused: get(&self.frames_refused),
            scenes_sent: get(&self.scenes_sent),
            scenes_refused: get(&self.scenes_refused),
        }
    }
}

fn bump(counter: &AtomicU64, by: u64) {
    counter.fetch_add(by, Ordering::Relaxed);
}

/// Starts the view thread for `world`, with the camera if `camera` is
/// set; it reads the true pose from `telemetry` and ends when the control
/// loop does (its telemetry sender is dropped).
pub fn start(
    world: World,
    camera: Option<CameraSettings>,
    telemetry: watch::Receiver<Telemetry>,
    clock: Clock,
    record: Option<RobotRecorder>,
) -> std::io::Result<ViewFeed> {
    let (frames_tx, frames) = watch::channel(None);
    let (scenes_tx, scenes) = watch::channel(None);
    let counters = Arc::new(ViewCounters::default());
    let now_s = clock.now_s();
    let camera = camera.map(|c| Camera {
        lens: ForwardCamera::with_fov(c.fov_rad),
        fov_rad: c.fov_rad,
        ticker: Ticker::new(c.period_s, now_s),
        // Frames in flight: the latency over the period, and one to spare.
        line: DelayLine::new(c.latency_s, (c.latency_s / c.period_s).ceil() as usize + 2),
        seq: 0,
    });
    if let Some(c) = &camera {
        tracing::info!(
            hz = 1.0 / c.ticker.period_s,
            latency_s = c.line.latency_s,
            fov_deg = c.fov_rad.to_degrees(),
            "simulated camera on"
        );
    }
    let thread = ViewThread {
        world,
        camera,
        scenes: Ticker::new(SCENE_PERIOD_S, now_s),
        telemetry,
        clock,
        frames: frames_tx,
        scene_tx: scenes_tx,
        counters: counters.clone(),
        record,
    };
    std::thread::Builder::new()
        .name("view".into())
        .spawn(move || thread.run())?;
    Ok(ViewFeed {
        frames,
        scenes,
        counters,
    })
}

/// Sends `feed` to one session in bursts, each on a unidirectional stream
/// of its own: the scene if it changed, then the newest frame, then finish.
/// The operator allows one such stream at a time, so the next burst waits
/// (in `open_uni`) until the operator has read the last: at most one burst
/// is in flight, and whatever changed meanwhile goes in the next one. A
/// session that reads nothing costs one burst, never a queue. Ends with the
/// connection or the feed.
pub async fn serve_session(connection: quinn::Connection, mut feed: ViewFeed) {
    let counters = feed.counters.clone();
    let mut frames = FrameGaps::default();
    // The first burst carries what there is now.
    let (mut scene_new, mut frame_new) = (true, true);
    loop {
        if !scene_new && !frame_new {
            tokio::select! {
                changed = feed.scenes.changed() => match changed {
                    Ok(()) => scene_new = true,
                    Err(_) => break,
                },
                changed = feed.frames.changed() => match changed {
                    Ok(()) => frame_new = true,
                    Err(_) => break,
                },
            }
        }
        let mut send = match connection.open_uni().await {
            Ok(s) => s,
            Err(e) => {
                tracing::debug!(error = %e, "view stream closed");
                break;
            }
        };
        // Below the control stream: a pong or a refusal never waits behind a
        // picture.
        let _ = send.set_priority(-1);
        // What changed while the operator read the last burst goes too.
        scene_new |= feed.scenes.has_changed().unwrap_or(false);
        frame_new |= feed.frames.has_changed().unwrap_or(false);
        let scene = if scene_new {
            feed.scenes.borrow_and_update().clone()
        } else {
            None
        };
        let frame = if frame_new {
            feed.frames.borrow_and_update().clone()
        } else {
            None
        };
        (scene_new, frame_new) = (false, false);
        if let Some(scene) = scene {
            if write_framed(&mut send, &scene.framed).await.is_err() {
                break;
            }
            bump(&counters.scenes_sent, 1);
        }
        if let Some(frame) = frame {
            if write_framed(&mut send, &frame.framed).await.is_err() {
                break;
            }
            frames.sent(frame.message.seq, &counters);
        }
        if send.finish().is_err() {
            break;
        }
    }
    // What left after the last frame this session got, it never will.
    if let Some(newest) = feed.frames.borrow().as_ref() {
        frames.skipped_to(newest.message.seq, &counters);
    }
}

/// The frames one session got, to count the ones it skipped.
#[derive(Debug, Default)]
struct FrameGaps {
    last: Option<u64>,
}

impl FrameGaps {
    fn sent(&mut self, seq: u64, counters: &ViewCounters) {
        self.skipped_to(seq.saturating_sub(1), counters);
        self.last = Some(seq);
        bump(&counters.frames_sent, 1);
    }

    /// Counts as skipped every frame after the last sent up to `seq`.
    fn skipped_to(&mut self, seq: u64, counters: &ViewCounters) {
        if let Some(last) = self.last {
            bump(&counters.frames_skipped, seq.saturating_sub(last));
            self.last = Some(last.max(seq));
        }
    }
}

/// Something due every `period_s`, on absolute deadlines; a late call
/// skips the deadlines it missed instead of catching up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ticker {
    /// Time between deadlines (s).
    pub period_s: f64,
    next_s: f64,
}

impl Ticker {
    /// A ticker first due at `start_s`.
    pub fn new(period_s: f64, start_s: f64) -> Ticker {
        Ticker {
            period_s,
            next_s: start_s,
        }
    }

    /// Whether a deadline has come by `now_s`; if so, the next is set.
    pub fn due(&mut self, now_s: f64) -> bool {
        if now_s < self.next_s {
            return false;
        }
        self.next_s += self.period_s;
        if self.next_s <= now_s {
            self.next_s = now_s + self.period_s;
        }
        true
    }

    /// The next deadline (s).
    pub fn next_s(&self) -> f64 {
        self.next_s
    }
}

/// Items held until `latency_s` after they were taken, then released
/// newest first: what a camera pipeline with that latency shows. At most
/// `capacity` are held (the oldest go first).
#[derive(Debug, Clone)]
pub struct DelayLine<T> {
    latency_s: f64,
    capacity: usize,
    pending: VecDeque<(f64, T)>,
}

impl<T> DelayLine<T> {
    /// An empty line.
    pub fn new(latency_s: f64, capacity: usize) -> DelayLine<T> {
        DelayLine {
            latency_s,
            capacity: capacity.max(1),
            pending: VecDeque::new(),
        }
    }

    /// Holds `item`, taken at `taken_s`; returns how many old ones were
    /// dropped to make room.
    pub fn push(&mut self, taken_s: f64, item: T) -> usize {
        let mut dropped = 0;
        while self.pending.len() >= self.capacity {
            self.pending.pop_front();
            dropped += 1;
        }
        self.pending.push_back((taken_s, item));
        dropped
    }

    /// The newest item due by `now_s` (taken at least `latency_s` ago),
    /// with the older due ones dropped: only the newest is worth sending.
    pub fn release(&mut self, now_s: f64) -> Option<T> {
        let mut newest = None;
        while let Some(&(taken_s, _)) = self.pending.front() {
            if taken_s + self.latency_s > now_s {
                break;
            }
            newest = self.pending.pop_front().map(|(_, item)| item);
        }
        newest
    }

    /// When the oldest held item falls due (s), if any is held.
    pub fn next_release_s(&self) -> Option<f64> {
        self.pending.front().map(|&(taken_s, _)| taken_s + self.latency_s)
    }

    /// Items held.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

/// The scene at `t_s`: the shapes as outlines (a wall as a polygon of two
/// vertices), the true pose, within the view message's bounds: the
/// [`MAX_OUTLINES`] nearest to the robot, polygons thinned to
/// [`MAX_OUTLINE_POINTS`] vertices.
pub fn scene(shapes: &[Shape], truth: &Isometry2<f64>, t_s: f64) -> Scene {
    let robot = nalgebra::Point2::from(truth.translation.vector);
    let outlines: Vec<Outline> = shapes.iter().map(outline).collect();
    let mut keep: Vec<usize> = (0..shapes.len()).collect();
    let total: usize = outlines.iter().map(encoded_bytes).sum();
    if keep.len() > MAX_OUTLINES || total > SCENE_OUTLINE_BYTES {
        let distance = |i: usize| {
            let (c, r) = shapes[i].bounding_circle();
            (c - robot).norm() - r
        };
        keep.sort_by(|&a, &b| distance(a).total_cmp(&distance(b)));
        keep.truncate(MAX_OUTLINES);
        // The nearest that fit one view message.
        let mut bytes = 0;
        keep.retain(|&i| {
            bytes += encoded_bytes(&outlines[i]);
            bytes <= SCENE_OUTLINE_BYTES
        });
        // Back in the world's order, so an obstacle keeps its place.
        keep.sort_unstable();
    }
    Scene {
        t_us: micros(t_s),
        truth: [truth.translation.x, truth.translation.y, truth.rotation.angle()],
        obstacles: keep.into_iter().map(|i| outlines[i].clone()).collect(),
    }
}

/// What a scene's outlines may take of one view message (bytes): the rest
/// is room for the frame prefix, the tags, the time and the pose.
const SCENE_OUTLINE_BYTES: usize = teleop_protocol::MAX_VIEW_BYTES - 128;

/// An upper bound of `outline`'s postcard encoding (bytes): a one-byte tag,
/// four bytes an `f32`, at most five a length.
fn encoded_bytes(outline: &Outline) -> usize {
    match outline {
        Outline::Circle { .. } => 1 + 3 * 4,
        Outline::Polygon { points } => 1 + 5 + points.len() * 2 * 4,
    }
}

/// One shape as the operator's map draws it.
pub fn outline(shape: &Shape) -> Outline {
    let p = |q: &nalgebra::Point2<f64>| [q.x as f32, q.y as f32];
    match shape {
        Shape::Circle { center, radius } => Outline::Circle {
            centre: p(center),
            radius: *radius as f32,
        },
        Shape::Segment { a, b } => Outline::Polygon {
            points: vec![p(a), p(b)],
        },
        Shape::Polygon { points } => {
            let step = points.len().div_ceil(MAX_OUTLINE_POINTS).max(1);
            Outline::Polygon {
                points: points.iter().step_by(step).map(p).collect(),
            }
        }
    }
}

/// Longest the view thread sleeps (s): it notices the loop's end this soon.
const POLL_S: f64 = 0.1;

struct Camera {
    lens: ForwardCamera,
    fov_rad: f64,
    ticker: Ticker,
    line: DelayLine<CameraFrame>,
    seq: u64,
}

struct ViewThread {
    world: World,
    camera: Option<Camera>,
    scenes: Ticker,
    telemetry: watch::Receiver<Telemetry>,
    clock: Clock,
    frames: watch::Sender<Option<Arc<Outgoing<CameraFrame>>>>,
    scene_tx: watch::Sender<Option<Arc<Outgoing<Scene>>>>,
    counters: Arc<ViewCounters>,
    /// Frames and scenes are recorded as they leave.
    record: Option<RobotRecorder>,
}

impl ViewThread {
    fn run(self) {
        let ViewThread {
            world,
            mut camera,
            mut scenes,
            telemetry,
            clock,
            frames,
            scene_tx,
            counters,
            record,
        } = self;
        // The loop's newest instant and true pose; the lock is held only to copy.
        let pose = || {
            let t = telemetry.borrow();
            (t.t_s, t.truth)
        };
        // An error means the loop has ended and dropped its sender.
        while telemetry.has_changed().is_ok() {
            let now_s = clock.now_s();
            let mut wake_s = now_s + POLL_S;
            if let Some(camera) = &mut camera {
                if camera.ticker.due(now_s)
                    && let (t_s, Some(truth)) = pose()
                {
                    take(camera, &world, &truth, t_s, &counters);
                }
                if let Some(frame) = camera.line.release(now_s) {
                    if let Some(r) = &record {
                        r.camera(now_s, &frame);
                    }
                    publish(&frames, View::Frame(frame.clone()), frame, &counters.frames_refused);
                }
                wake_s = wake_s.min(camera.ticker.next_s());
                if let Some(due_s) = camera.line.next_release_s() {
                    wake_s = wake_s.min(due_s);
                }
            }
            if scenes.due(now_s)
                && let (t_s, Some(truth)) = pose()
            {
                let scene = scene(&world.shapes_at(t_s), &truth, t_s);
                if let Some(r) = &record {
                    r.scene(now_s, &scene);
                }
                publish(&scene_tx, View::Scene(scene.clone()), scene, &counters.scenes_refused);
            }
            wake_s = wake_s.min(scenes.next_s());
            let sleep_s = wake_s - clock.now_s();
            if sleep_s > 0.0 {
                std::thread::sleep(Duration::from_secs_f64(sleep_s));
            }
        }
        tracing::debug!(report = ?counters.report(), "view thread done");
    }
}

/// Frames `view` once and publishes it with `message`, its decoded form;
/// counts a refusal in `refused`.
fn publish<T>(to: &watch::Sender<Option<Arc<Outgoing<T>>>>, view: View, message: T, refused: &AtomicU64) {
    match frame_view(&view) {
        Ok(framed) => {
            to.send_replace(Some(Arc::new(Outgoing {
                message,
                framed: framed.into(),
            })));
        }
        Err(e) => {
            tracing::warn!(error = %e, "view message not sent");
            bump(refused, 1);
        }
    }
}

/// Renders and encodes one frame taken at `t_s` from `truth`, and holds it
/// in the camera's delay line.
fn take(camera: &mut Camera, world: &World, truth: &Isometry2<f64>, t_s: f64, counters: &ViewCounters) {
    let picture = camera.lens.render(world, truth, t_s);
    match picture.to_png() {
        Ok(data) => {
            camera.seq += 1;
            bump(&counters.frames_taken, 1);
            let frame = CameraFrame {
                seq: camera.seq,
                taken_us: micros(t_s),
                width: picture.width(),
                height: picture.height(),
                fov_rad: camera.fov_rad as f32,
                format: ImageFormat::Png,
                data,
            };
            // A drop here means the thread fell far behind; the seq gap shows it.
            camera.line.push(t_s, frame);
        }
        Err(e) => {
            tracing::warn!(error = %e, "camera frame not encoded");
            bump(&counters.frames_refused, 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point2, Vector2};

    #[test]
    fn the_delay_line_releases_the_newest_frame_taken_latency_ago() {
        let mut line = DelayLine::new(0.2, 8);
        assert_eq!(line.release(10.0), None);
        line.push(0.0, 'a');
        line.push(0.1, 'b');
        line.push(0.2, 'c');
        assert_eq!(line.next_release_s(), Some(0.2));
        assert_eq!(line.release(0.19), None);
        assert_eq!(line.release(0.2), Some('a'));
        // Both b and c are due by 0.45: only the newest leaves.
        assert_eq!(line.release(0.45), Some('c'));
        assert!(line.is_empty() && line.next_release_s().is_none());
        // With no latency, what is pushed is due at once.
        let mut now = DelayLine::new(0.0, 1);
        now.push(3.0, 1);
        assert_eq!(now.release(3.0), Some(1));
    }

    #[test]
    fn the_delay_line_holds_at_most_its_capacity() {
        let mut line = DelayLine::new(1.0, 3);
        let dropped: usize = (0..10).map(|i| line.push(f64::from(i) * 0.01, i)).sum();
        assert_eq!((line.len(), dropped), (3, 7));
        assert_eq!(line.release(5.0), Some(9));
    }

    #[test]
    fn the_ticker_keeps_absolute_deadlines_and_skips_missed_ones() {
        let mut t = Ticker::new(0.2, 1.0);
        assert!(!t.due(0.99));
        assert!(t.due(1.0));
        assert!(!t.due(1.1));
        // A little late: the next deadline does not drift.
        assert!(t.due(1.23));
        assert!((t.next_s() - 1.4).abs() < 1e-12);
        // Very late: one tick, not a burst.
        assert!(t.due(3.05));
        assert!(!t.due(3.06));
        assert!((t.next_s() - 3.25).abs() < 1e-12);
    }

    #[test]
    fn a_scene_carries_every_shape_within_the_bounds_and_validates() {
        let room = sim_robot::Scenario::parse(crate::serve::config::BUILTIN_SCENARIO, "built-in").unwrap();
        let world = room.world();
        let truth = room.start_pose();
        let s = scene(&world.shapes_at(2.0), &truth, 2.0);
        assert_eq!(s.obstacles.len(), world.obstacles().len());
        assert_eq!(s.t_us, 2_000_000);
        assert!((s.truth[2] - truth.rotation.angle()).abs() < 1e-12);
        assert_eq!(View::Scene(s.clone()).validate(), Ok(()));
        // Walls go as two-vertex polygons, circles as circles.
        assert!(matches!(&s.obstacles[0], Outline::Polygon { points } if points.len() == 2));
        assert!(s.obstacles.iter().any(|o| matches!(o, Outline::Circle { .. })));
    }

    #[test]
    fn a_crowded_world_keeps_the_nearest_outlines_and_thins_big_polygons() {
        let truth = Isometry2::new(Vector2::zeros(), 0.0);
        let mut shapes: Vec<Shape> = (0..MAX_OUTLINES + 50)
            .map(|i| Shape::Circle {
                center: Point2::new(1.0 + i as f64, 0.0),
                radius: 0.1,
            })
            .collect();
        let ring: Vec<Point2<f64>> = (0..500)
            .map(|k| {
                let a = f64::from(k) * std::f64::consts::TAU / 500.0;
                Point2::new(a.cos(), a.sin() - 5.0)
            })
            .collect();
        shapes.push(Shape::Polygon { points: ring });
        let s = scene(&shapes, &truth, 0.0);
        assert_eq!(s.obstacles.len(), MAX_OUTLINES);
        assert_eq!(View::Scene(s.clone()).validate(), Ok(()));
        assert!(frame_view(&View::Scene(s.clone())).is_ok());
        // The far circles went; the near polygon stayed, thinned.
        let Some(Outline::Polygon { points }) = s.obstacles.last() else {
            panic!("the polygon is gone: {:?}", s.obstacles.last());
        };
        assert!(points.len() <= MAX_OUTLINE_POINTS && points.len() > MAX_OUTLINE_POINTS / 2);
        let farthest = s
            .obstacles
            .iter()
            .filter_map(|o| match o {
                Outline::Circle { centre, .. } => Some(centre[0]),
                Outline::Polygon { .. } => None,
            })
            .fold(0.0f32, f32::max);
        assert!(farthest < MAX_OUTLINES as f32 + 1.0, "kept a circle at {farthest} m");
    }

    #[test]
    fn a_world_of_big_polygons_is_cut_to_the_nearest_that_fit_one_message() {
        let truth = Isometry2::new(Vector2::zeros(), 0.0);
        // 200 polygons of 64 vertices: about 100 kB, twice what one view
        // message holds.
        let shapes: Vec<Shape> = (0..200)
            .map(|i| Shape::Polygon {
                points: (0..MAX_OUTLINE_POINTS)
                    .map(|k| {
                        let a = k as f64 * std::f64::consts::TAU / MAX_OUTLINE_POINTS as f64;
                        Point2::new(2.0 + i as f64 + 0.3 * a.cos(), 0.3 * a.sin())
                    })
                    .collect(),
            })
            .collect();
        let s = scene(&shapes, &truth, 0.0);
        let framed = frame_view(&View::Scene(s.clone())).expect("the scene fits one view message");
        assert!(framed.len() <= teleop_protocol::MAX_VIEW_BYTES + 4);
        assert!(
            s.obstacles.len() > 50 && s.obstacles.len() < 200,
            "{}",
            s.obstacles.len()
        );
        // The nearest were kept: the first polygon, not the last.
        let first_x = |o: &Outline| match o {
            Outline::Polygon { points } => points[0][0],
            Outline::Circle { centre, .. } => centre[0],
        };
        assert!(first_x(&s.obstacles[0]) < 3.0);
        assert!(s.obstacles.iter().map(first_x).fold(0.0f32, f32::max) < 150.0);
    }

    #[test]
    fn a_session_counts_the_frames_it_skipped() {
        let counters = ViewCounters::default();
        let mut gaps = FrameGaps::default();
        gaps.sent(3, &counters);
        gaps.sent(4, &counters);
        gaps.sent(7, &counters);
        gaps.skipped_to(9, &counters);
        let r = counters.report();
        assert_eq!((r.frames_sent, r.frames_skipped), (3, 4));
    }
}
