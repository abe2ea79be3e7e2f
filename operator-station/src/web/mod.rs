//! The operator's dashboard in a browser (`--ui web`): one page, embedded
//! in the binary, that shows the session as it happens and is an input of
//! its own.
//!
//! - [`core`] (pure) builds every message the page is sent from the
//!   session's [`Link`], the stick and the [`SharedView`], remembers the
//!   map, and checks what the page sends.
//! - [`input`] is the page as an input source, and the rule that merges it
//!   with `--input`.
//! - [`Dashboard`] is the meeting point, shared by the session (which
//!   attaches its link and reports each GPP period and the robot's
//!   answers), the input and the server; [`start`] serves it over HTTP
//!   and a WebSocket (`/ws`, JSON text messages, see [`core`]).
//!
//! Locks: the GPP thread calls [`Dashboard::on_period`] holding the link's
//! lock, so the dashboard never takes the link's lock while holding its
//! own; it takes the view's (briefly) while holding the link's, never the
//! other way round.

pub mod core;
pub mod input;
mod server;

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use teleop_protocol::robot_to_operator::Welcome;

pub use server::{WebError, WebServer, start};

use self::core::{Answer, BadMessage, BrowserMessage, MapCursor, MapMemory, Period, Phase};
use crate::input::{Action, Stick};
use crate::link::{Link, Torque};
use crate::view::SharedView;

/// Robot answers kept for pages that have not had them yet.
const ANSWERS_KEPT: usize = 16;
/// Browser actions kept until the GPP thread takes them (an e-stop is
/// always kept).
const ACTIONS_KEPT: usize = 64;

/// The dashboard's shared state; cheap to clone (one `Arc`).
#[derive(Clone)]
pub struct Dashboard(Arc<Hub>);

struct Hub {
    /// The dashboard's own clock, for the age of browser sticks.
    epoch: Instant,
    state: Mutex<HubState>,
    bad_messages: AtomicU64,
    clients: AtomicUsize,
}

#[derive(Default)]
struct HubState {
    session: Option<Attached>,
    generation: u64,
    ended: bool,
    period: Period,
    map: MapMemory,
    browser: Option<(Stick, f64)>,
    actions: Vec<Action>,
    answers: VecDeque<(u64, Answer)>,
    next_answer: u64,
    input: String,
}

/// The session the dashboard shows.
#[derive(Clone)]
struct Attached {
    link: Arc<Mutex<Link>>,
    clock: Instant,
    view: SharedView,
    welcome: Welcome,
}

impl Default for Dashboard {
    fn default() -> Self {
        Dashboard::new()
    }
}

impl Dashboard {
    /// A dashboard with no session yet.
    pub fn new() -> Dashboard {
        Dashboard(Arc::new(Hub {
            epoch: Instant::now(),
            state: Mutex::new(HubState::default()),
            bad_messages: AtomicU64::new(0),
            clients: AtomicUsize::new(0),
        }))
    }

    /// The session opened: `link` on the session clock `clock`, what it
    /// sees in `view`. Call without holding the link's lock.
    pub fn attach(&self, link: Arc<Mutex<Link>>, clock: Instant, view: SharedView) {
        let welcome = lock_link(&link).welcome().clone();
        let mut s = self.lock();
        s.session = Some(Attached {
            link,
            clock,
            view,
            welcome,
        });
        s.generation += 1;
        s.ended = false;
        s.map = MapMemory::default();
    }

    /// One GPP period at `now_s`: the torque rendered and the stick sent.
    /// Called with the link locked (`link`).
    pub fn on_period(&self, link: &Link, torque: &Torque, stick: &Stick) {
        let newest = link.last_feedback().map(|(f, _)| f);
        let sonar = link.welcome().sonar;
        let mut s = self.lock();
        if let Some(feedback) = newest {
            s.map.feed(feedback, &sonar);
        }
        s.period.torque = *torque;
        s.period.stick = *stick;
    }

    /// The robot answered a request on the control stream.
    pub fn on_answer(&self, answer: Answer) {
        let mut s = self.lock();
        let id = s.next_answer;
        s.next_answer += 1;
        s.answers.push_back((id, answer));
        while s.answers.len() > ANSWERS_KEPT {
            s.answers.pop_front();
        }
    }

    /// The session is over.
    pub fn detach(&self) {
        self.lock().ended = true;
    }

    fn lock(&self) -> MutexGuard<'_, HubState> {
        // Plain data: still safe to use after a panic elsewhere.
        self.0.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Seconds on the dashboard's own clock.
    fn now_s(&self) -> f64 {
        self.0.epoch.elapsed().as_secs_f64()
    }

    /// Names the `--input` source for the page.
    pub(crate) fn set_input(&self, describe: String) {
        self.lock().input = describe;
    }

    /// Which source drove in the newest period.
    pub(crate) fn set_source(&self, source: Option<String>) {
        self.lock().period.source = source;
    }

    /// The newest browser stick with its arrival, and the time now (both on
    /// the dashboard's clock).
    pub(crate) fn browser_stick(&self) -> (Option<(Stick, f64)>, f64) {
        let newest = self.lock().browser;
        (newest, self.now_s())
    }

    /// The actions pages asked for since the last call.
    pub(crate) fn take_actions(&self) -> Vec<Action> {
        std::mem::take(&mut self.lock().actions)
    }

    /// One text message from a page: applied, or refused (and counted).
    pub(crate) fn handle_text(&self, text: &str) -> Result<(), BadMessage> {
        let welcome = self.lock().session.as_ref().map(|a| a.welcome.clone());
        let parsed = self::core::parse_browser(text, welcome.as_ref(), &robot_daemon::core::avoidance::METHODS);
        let message = match parsed {
            Ok(m) => m,
            Err(bad) => {
                self.count_bad();
                return Err(bad);
            }
        };
        let now_s = self.now_s();
        let mut s = self.lock();
        let action = match message {
            BrowserMessage::Stick(stick) => {
                s.browser = Some((stick, now_s));
                return Ok(());
            }
            BrowserMessage::EStop => Action::EStop,
            BrowserMessage::ResetEStop => Action::ResetEStop,
            BrowserMessage::Params(p) => Action::SetParams(p),
        };
        if s.actions.len() < ACTIONS_KEPT || action == Action::EStop {
            s.actions.push(action);
        }
        Ok(())
    }

    /// Counts a refused page message.
    pub(crate) fn count_bad(&self) {
        self.0.bad_messages.fetch_add(1, Ordering::Relaxed);
    }

    /// What `client` has not been sent yet, as JSON texts: a hello when a
    /// session opened, the robot's answers, a scene and a camera picture
    /// when new ones arrived, and the state.
    pub(crate) fn outgoing(&self, client: &mut Client) -> Vec<String> {
        let (session, generation, phase, period, map, answers, input) = {
            let s = self.lock();
            let phase = match (&s.session, s.ended) {
                (_, true) => Phase::Ended,
                (Some(_), false) => Phase::Open,
                (None, false) => Phase::Connecting,
            };
            let answers: Vec<Answer> = s
                .answers
                .iter()
                .filter(|(id, _)| *id >= client.next_answer)
                .map(|(_, a)| a.clone())
                .collect();
            client.next_answer = s.next_answer;
            (
                s.session.clone(),
                s.generation,
                phase,
                s.period.clone(),
                s.map.since(&mut client.map),
                answers,
                s.input.clone(),
            )
        };
        let mut out = Vec::new();
        let Some(session) = session else {
            let mut state = self::core::state(self.now_s(), None, &period, &Default::default(), phase);
            self.fill(&mut state, map);
            push(&mut out, &state);
            return out;
        };
        let now_s = session.clock.elapsed().as_secs_f64();
        let link = lock_link(&session.link);
        if client.generation != generation {
            client.generation = generation;
            client.frame = None;
            client.scene = None;
            let hello = self::core::hello(&link, &input, &robot_daemon::core::avoidance::METHODS);
            push(&mut out, &hello);
        }
        for answer in &answers {
            push(&mut out, answer);
        }
        let view = session.view.lock();
        if let Some((scene, arrived_s)) = &view.scene
            && client.scene != Some(*arrived_s)
        {
            client.scene = Some(*arrived_s);
            push(&mut out, &self::core::scene(scene));
        }
        if let Some((frame, arrived_s)) = &view.frame
            && client.frame != Some((frame.seq, *arrived_s))
        {
            client.frame = Some((frame.seq, *arrived_s));
            let age = self::core::camera_age_s(now_s, Some(&link), frame, *arrived_s);
            push(&mut out, &self::core::camera(frame, age));
        }
        let mut state = self::core::state(now_s, Some(&link), &period, &view, phase);
        drop(view);
        drop(link);
        self.fill(&mut state, map);
        push(&mut out, &state);
        out
    }

    /// The parts of a state that are the dashboard's own.
    fn fill(&self, state: &mut self::core::State, map: self::core::MapDelta) {
        state.map = map;
        state.bad_messages = self.0.bad_messages.load(Ordering::Relaxed);
        state.clients = self.0.clients.load(Ordering::Relaxed);
    }

    /// A page connected; it counts until the guard is dropped.
    pub(crate) fn connect(&self) -> (Client, ClientGuard) {
        self.0.clients.fetch_add(1, Ordering::Relaxed);
        let client = Client {
            next_answer: self.lock().next_answer,
            ..Client::default()
        };
        (client, ClientGuard(self.clone()))
    }
}

/// What one page has been sent.
#[derive(Debug, Default)]
pub(crate) struct Client {
    generation: u64,
    map: MapCursor,
    frame: Option<(u64, f64)>,
    scene: Option<f64>,
    next_answer: u64,
}

/// Counts a page as connected while it lives.
pub(crate) struct ClientGuard(Dashboard);

impl Drop for ClientGuard {
    fn drop(&mut self) {
        self.0.0.clients.fetch_sub(1, Ordering::Relaxed);
    }
}

/// The link's mutex; a panic elsewhere while holding it leaves plain data
/// that is still safe to read.
fn lock_link(link: &Mutex<Link>) -> MutexGuard<'_, Link> {
    link.lock().unwrap_or_else(|p| p.into_inner())
}

/// Adds `message` as JSON text to `out`. The dashboard's messages have no
/// maps with non-string keys, so serializing them cannot fail.
fn push(out: &mut Vec<String>, message: &impl serde::Serialize) {
    if let Ok(text) = serde_json::to_string(message) {
        out.push(text);
    }
}

/// The dashboard as the session and the page use it, without sockets:
/// protects against a page that misses the hello or the robot's answers,
/// a refused message that is not counted, and a browser e-stop that is
/// dropped when the action queue is full.
#[cfg(test)]
mod tests {
    use teleop_protocol::Role;
    use teleop_protocol::robot_to_operator::{LimitsInfo, Periods, SonarInfo};

    use super::*;
    use crate::link::HapticConfig;

    fn welcome() -> Welcome {
        Welcome {
            version: teleop_protocol::WIRE_VERSION,
            session_id: 1,
            robot_name: "robot".into(),
            role: Role::Controller,
            limits: LimitsInfo {
                max_speed_mps: 1.2,
                max_accel_mps2: 1.5,
                max_turn_rate_rps: 2.0,
                brake_decel_mps2: 1.5,
            },
            sonar: SonarInfo {
                count: 16,
                mount_radius_m: 0.2,
                min_range_m: 0.05,
                max_range_m: 5.0,
            },
            periods: Periods {
                servo_s: 0.01,
                dap_s: 0.05,
                gpp_s: 0.05,
                feedback_s: 0.02,
                command_timeout_s: 0.15,
            },
            method: "collision-vector".into(),
            gains: vec![("k_o".into(), 15.0)],
        }
    }

    fn types(out: &[String]) -> Vec<String> {
        out.iter()
            .map(|t| {
                serde_json::from_str::<serde_json::Value>(t).unwrap()["type"]
                    .as_str()
                    .unwrap()
                    .to_owned()
            })
            .collect()
    }

    #[test]
    fn a_page_gets_state_then_a_hello_once_the_session_opens_and_every_answer_once() {
        let d = Dashboard::new();
        let (mut client, _guard) = d.connect();
        let out = d.outgoing(&mut client);
        assert_eq!(types(&out), ["state"]);
        assert!(out[0].contains(r#""banner":"connecting""#), "{}", out[0]);
        assert!(out[0].contains(r#""clients":1"#), "{}", out[0]);

        let link = Arc::new(Mutex::new(Link::new(welcome(), HapticConfig::default(), 0.0)));
        d.attach(link.clone(), Instant::now(), SharedView::default());
        assert_eq!(types(&d.outgoing(&mut client)), ["hello", "state"]);
        assert_eq!(types(&d.outgoing(&mut client)), ["state"]);
        d.on_answer(Answer::Refused {
            reason: "observer".into(),
        });
        assert_eq!(types(&d.outgoing(&mut client)), ["refused", "state"]);
        assert_eq!(types(&d.outgoing(&mut client)), ["state"]);
        // A page that connects later gets the hello, not old answers.
        let (mut late, _g) = d.connect();
        assert_eq!(types(&d.outgoing(&mut late)), ["hello", "state"]);
        d.detach();
        assert!(d.outgoing(&mut client)[0].contains(r#""banner":"ended""#));
    }

    #[test]
    fn page_messages_become_actions_or_errors_and_an_estop_is_never_dropped() {
        let d = Dashboard::new();
        assert!(
            d.handle_text(r#"{"type":"stick","x":0.5,"y":0,"deadman":true}"#)
                .is_ok()
        );
        let (stick, _now) = d.browser_stick();
        assert_eq!(stick.map(|(s, _)| s.deadman), Some(true));
        assert_eq!(
            d.handle_text(r#"{"type":"params","method":"potential-field"}"#),
            Err(BadMessage::NoSession)
        );
        assert!(d.handle_text("{").is_err());
        assert_eq!(d.0.bad_messages.load(Ordering::Relaxed), 2);
        for _ in 0..ACTIONS_KEPT + 10 {
            d.handle_text(r#"{"type":"reset_estop"}"#).unwrap();
        }
        d.handle_text(r#"{"type":"estop"}"#).unwrap();
        let actions = d.take_actions();
        assert_eq!(actions.len(), ACTIONS_KEPT + 1);
        assert_eq!(actions.last(), Some(&Action::EStop));
        assert!(d.take_actions().is_empty());

        let link = Arc::new(Mutex::new(Link::new(welcome(), HapticConfig::default(), 0.0)));
        d.attach(link, Instant::now(), SharedView::default());
        d.handle_text(r#"{"type":"params","gains":[["k_o",12]]}"#).unwrap();
        assert_eq!(
            d.take_actions(),
            vec![Action::SetParams(teleop_protocol::operator_to_robot::SetParams {
                method: None,
                gains: vec![("k_o".into(), 12.0)],
            })]
        );
    }
}
