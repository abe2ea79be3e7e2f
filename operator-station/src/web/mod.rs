//! The operator's dashboard in a browser (`--ui web`): one page, embedded
//! in the binary, that shows the session as it happens and is an input of
//! its own.
//!
//! - [`core`] (pure) builds every message the page is sent from the
//!   session's [`Link`], the stick and the [`SharedView`], remembers the
//!   map, and checks what the page sends.
//! - [`input`] is the pages as an input source (one stick per page), and
//!   the rule that merges it with `--input`.
//! - [`Dashboard`] is the meeting point, shared by the session (which
//!   attaches its link and reports each GPP period and the robot's
//!   answers), the input and the server; [`start`] serves it over HTTP
//!   and a WebSocket (`/ws`, JSON text messages, see [`core`]).
//!
//! Locks: the GPP thread calls [`Dashboard::on_period`] holding the link's
//! lock, so the dashboard never takes the link's lock while holding its
//! own; it takes the view's (briefly) while holding the link's, never the
//! other way round. Nothing is encoded or serialized under the link's or
//! the view's lock.

pub mod core;
pub mod input;
mod server;

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use teleop_protocol::robot_to_operator::CameraFrame;

pub use server::{WebError, WebServer, start};

use self::core::{Answer, BadMessage, BrowserMessage, InUse, MapCursor, MapMemory, Period, Phase};
use self::input::{Driver, PageStick};
use crate::input::{Action, Stick};
use crate::link::{Link, Torque};
use crate::view::SharedView;

/// Robot answers kept for pages that have not had them yet.
const ANSWERS_KEPT: usize = 16;
/// Resets and parameter changes kept until the GPP thread takes them (it
/// does every period); more are dropped. An e-stop is a flag of its own
/// and never dropped.
const ACTIONS_KEPT: usize = 64;

/// The avoidance methods a page may ask for: the robot daemon's own list
/// (the robot refuses any other anyway; this says so before sending).
const METHODS: &[&str] = &robot_daemon::core::avoidance::METHODS;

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
    /// Each connected page's stick, by page id.
    sticks: HashMap<u64, PageStick>,
    next_page: u64,
    /// A page asked for an e-stop the GPP thread has not taken yet: kept
    /// across no session or an ended one, and sent when the next opens.
    estop_pending: bool,
    /// Resets and parameter changes, in order, at most [`ACTIONS_KEPT`];
    /// only while a session is open.
    actions: Vec<Action>,
    answers: VecDeque<(u64, Answer)>,
    next_answer: u64,
    /// The whole input, described.
    input: String,
    /// The `--input` device alone, described (`None`: `--input web`).
    primary: Option<String>,
    /// The avoidance parameters in use in the session.
    in_use: Option<InUse>,
}

impl HubState {
    fn phase(&self) -> Phase {
        match (&self.session, self.ended) {
            (_, true) => Phase::Ended,
            (Some(_), false) => Phase::Open,
            (None, false) => Phase::Connecting,
        }
    }

    /// Nobody drives: what the GPP thread did and what pages held belongs
    /// to a session that is over (or to none).
    fn release_inputs(&mut self) {
        self.period = Period::default();
        for stick in self.sticks.values_mut() {
            *stick = PageStick::default();
        }
    }
}

/// The session the dashboard shows.
#[derive(Clone)]
struct Attached {
    link: Arc<Mutex<Link>>,
    clock: Instant,
    view: SharedView,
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
    /// sees in `view`. Call without holding the link's lock. Resets and
    /// parameters asked for before it are dropped (they were refused, or
    /// meant for another session); a pending e-stop is kept and goes out.
    pub fn attach(&self, link: Arc<Mutex<Link>>, clock: Instant, view: SharedView) {
        let in_use = InUse::from_welcome(lock_link(&link).welcome());
        let mut s = self.lock();
        s.session = Some(Attached { link, clock, view });
        s.generation += 1;
        s.ended = false;
        s.map.restart();
        s.in_use = Some(in_use);
        s.actions.clear();
        s.release_inputs();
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
        if let Answer::ParamsApplied { method, gains } = &answer {
            s.in_use = Some(InUse {
                method: method.clone(),
                gains: gains.clone(),
            });
        }
        let id = s.next_answer;
        s.next_answer += 1;
        s.answers.push_back((id, answer));
        while s.answers.len() > ANSWERS_KEPT {
            s.answers.pop_front();
        }
    }

    /// The session is over: nobody drives, and what was asked for it is
    /// dropped (but a pending e-stop).
    pub fn detach(&self) {
        let mut s = self.lock();
        s.ended = true;
        s.actions.clear();
        s.release_inputs();
    }

    fn lock(&self) -> MutexGuard<'_, HubState> {
        // Plain data: still safe to use after a panic elsewhere.
        self.0.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Seconds on the dashboard's own clock.
    fn now_s(&self) -> f64 {
        self.0.epoch.elapsed().as_secs_f64()
    }

    /// Names the input for the page: `input` the whole of it, `primary`
    /// the `--input` device alone (`None`: `--input web`).
    pub(crate) fn set_input(&self, input: String, primary: Option<String>) {
        let mut s = self.lock();
        s.input = input;
        s.primary = primary;
    }

    /// Which source drove in the newest period.
    pub(crate) fn set_source(&self, source: Driver) {
        self.lock().period.source = source;
    }

    /// The pages' stick now: the newest that counts as held
    /// ([`input::pages_stick`]), else released.
    pub(crate) fn browser_stick(&self) -> Stick {
        let now_s = self.now_s();
        input::pages_stick(self.lock().sticks.values(), now_s)
    }

    /// The actions pages asked for since the last call: a pending e-stop
    /// first, then resets and parameters in order.
    pub(crate) fn take_actions(&self) -> Vec<Action> {
        let mut s = self.lock();
        let mut actions = Vec::with_capacity(s.actions.len() + 1);
        if std::mem::take(&mut s.estop_pending) {
            actions.push(Action::EStop);
        }
        actions.append(&mut s.actions);
        actions
    }

    /// One text message from `page`: applied, or refused (and counted if
    /// the page is at fault). An e-stop with no open session is kept for
    /// the next one, and the page is told it is not sent.
    pub(crate) fn handle_text(&self, page: PageId, text: &str) -> Result<(), BadMessage> {
        let gains = {
            let s = self.lock();
            match s.phase() {
                Phase::Open => s.in_use.as_ref().map(|u| u.gains.clone()),
                Phase::Connecting | Phase::Ended => None,
            }
        };
        let message = self::core::parse_browser(text, gains.as_deref(), METHODS).inspect_err(|bad| {
            if bad.is_page_fault() {
                self.count_bad();
            }
        })?;
        let now_s = self.now_s();
        let mut s = self.lock();
        let action = match message {
            BrowserMessage::Stick(stick) => {
                // A page that is gone (its guard dropped) holds nothing.
                if let Some(mine) = s.sticks.get_mut(&page.0) {
                    mine.on_message(stick, now_s);
                }
                return Ok(());
            }
            BrowserMessage::EStop => {
                s.estop_pending = true;
                return match s.phase() {
                    Phase::Open => Ok(()),
                    Phase::Connecting | Phase::Ended => Err(BadMessage::EStopNotSent),
                };
            }
            BrowserMessage::ResetEStop => Action::ResetEStop,
            BrowserMessage::Params(p) => Action::SetParams(p),
        };
        if s.phase() != Phase::Open {
            // The session ended since the message was read.
            return Err(BadMessage::NoSession);
        }
        if s.actions.len() < ACTIONS_KEPT {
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
        let (session, generation, phase, period, map, answers, input, primary, in_use) = {
            let s = self.lock();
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
                s.phase(),
                s.period.clone(),
                s.map.since(&mut client.map),
                answers,
                s.input.clone(),
                s.primary.clone(),
                s.in_use.clone(),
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
        let mut hello = None;
        let mut scene = None;
        let mut frame: Option<(CameraFrame, f64)> = None;
        let mut state = {
            let link = lock_link(&session.link);
            if client.generation != generation {
                client.generation = generation;
                client.frame = None;
                client.scene = None;
                let in_use = in_use.unwrap_or_else(|| InUse::from_welcome(link.welcome()));
                hello = Some(self::core::hello(&link, &in_use, &input, primary.as_deref(), METHODS));
            }
            let view = session.view.lock();
            if let Some((s, arrived_s)) = &view.scene
                && client.scene != Some(*arrived_s)
            {
                client.scene = Some(*arrived_s);
                scene = Some(self::core::scene(s));
            }
            if let Some((f, arrived_s)) = &view.frame
                && client.frame != Some((f.seq, *arrived_s))
            {
                client.frame = Some((f.seq, *arrived_s));
                // Cloned here, encoded (base64) once both locks are free.
                frame = Some((f.clone(), self::core::camera_age_s(now_s, Some(&link), f, *arrived_s)));
            }
            self::core::state(now_s, Some(&link), &period, &view, phase)
        };
        if let Some(hello) = &hello {
            push(&mut out, hello);
        }
        for answer in &answers {
            push(&mut out, answer);
        }
        if let Some(scene) = &scene {
            push(&mut out, scene);
        }
        if let Some((frame, age_s)) = &frame {
            push(&mut out, &self::core::camera(frame, *age_s));
        }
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

    /// A page connected; it counts, and has a stick, until the guard is
    /// dropped.
    pub(crate) fn connect(&self) -> (Client, ClientGuard) {
        self.0.clients.fetch_add(1, Ordering::Relaxed);
        let mut s = self.lock();
        let id = s.next_page;
        s.next_page += 1;
        s.sticks.insert(id, PageStick::default());
        let client = Client {
            id,
            next_answer: s.next_answer,
            ..Client::default()
        };
        (client, ClientGuard(self.clone(), id))
    }
}

/// Which page a message came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PageId(u64);

/// One page, and what it has been sent.
#[derive(Debug, Default)]
pub(crate) struct Client {
    id: u64,
    generation: u64,
    map: MapCursor,
    frame: Option<(u64, f64)>,
    scene: Option<f64>,
    next_answer: u64,
}

impl Client {
    /// The page's id, for [`Dashboard::handle_text`].
    pub(crate) fn id(&self) -> PageId {
        PageId(self.id)
    }
}

/// Counts a page as connected, and keeps its stick, while it lives.
pub(crate) struct ClientGuard(Dashboard, u64);

impl Drop for ClientGuard {
    fn drop(&mut self) {
        // A page that goes lets go of its stick at once.
        self.0.lock().sticks.remove(&self.1);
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

/// A robot's welcome and a link for the dashboard's tests.
#[cfg(test)]
pub(crate) mod testing {
    use std::sync::{Arc, Mutex};

    use crate::link::{HapticConfig, Link};

    pub(crate) use crate::link::tests::welcome;

    pub(crate) fn link() -> Arc<Mutex<Link>> {
        Arc::new(Mutex::new(Link::new(welcome(), HapticConfig::default(), 0.0)))
    }
}

/// The dashboard as the session and the pages use it, without sockets:
/// protects against a page that misses the hello, the parameters in use
/// or the robot's answers; a refused message that is not counted; an
/// e-stop that is dropped, goes nowhere without a word, or is cancelled by
/// a stale reset; a spamming page that grows memory; a page whose release
/// overrides another's held stick, or that holds its stick after it went;
/// and a page that shows a session after it ended, or misses path points
/// of the next one.
#[cfg(test)]
mod tests {
    use teleop_protocol::robot_to_operator::{Counters, Feedback, Scene, Status};

    use super::testing::{link, welcome};
    use super::*;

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

    /// The message of `kind` in `out`, as JSON.
    fn find(out: &[String], kind: &str) -> serde_json::Value {
        out.iter()
            .map(|t| serde_json::from_str::<serde_json::Value>(t).unwrap())
            .find(|v| v["type"] == kind)
            .unwrap_or_else(|| panic!("no {kind} in {out:?}"))
    }

    fn held(x: f64) -> String {
        format!(r#"{{"type":"stick","x":{x},"y":0,"deadman":true}}"#)
    }

    /// `page` holds a stick at `x` (twice: a held stick counts once repeated).
    fn hold(d: &Dashboard, page: &Client, x: f64) {
        for _ in 0..2 {
            d.handle_text(page.id(), &held(x)).unwrap();
        }
    }

    #[test]
    fn a_page_gets_state_then_a_hello_once_the_session_opens_and_every_answer_once() {
        let d = Dashboard::new();
        let (mut client, _guard) = d.connect();
        let out = d.outgoing(&mut client);
        assert_eq!(types(&out), ["state"]);
        assert!(out[0].contains(r#""banner":"connecting""#), "{}", out[0]);
        assert!(out[0].contains(r#""clients":1"#), "{}", out[0]);

        d.attach(link(), Instant::now(), SharedView::default());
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
    fn a_late_page_gets_the_parameters_the_robot_applied_not_the_welcomes() {
        let d = Dashboard::new();
        d.set_input("keyboard and the dashboard".into(), Some("keyboard".into()));
        d.attach(link(), Instant::now(), SharedView::default());
        d.on_answer(Answer::ParamsApplied {
            method: "potential-field".into(),
            gains: vec![("k_o".into(), 4.0)],
        });
        let (mut late, _g) = d.connect();
        let hello = find(&d.outgoing(&mut late), "hello");
        assert_eq!(hello["method"], "potential-field");
        assert_eq!(hello["gains"][0][1], 4.0);
        assert_eq!(hello["primary"], "keyboard");
        // Gains are checked against those in use.
        d.handle_text(late.id(), r#"{"type":"params","gains":[["k_o",5]]}"#)
            .unwrap();
        // A new session starts from its own welcome.
        d.attach(link(), Instant::now(), SharedView::default());
        let hello = find(&d.outgoing(&mut late), "hello");
        assert_eq!(hello["method"], welcome().method);
    }

    #[test]
    fn an_estop_without_a_session_is_kept_and_said_not_sent_and_resets_are_refused() {
        let d = Dashboard::new();
        let (page, _guard) = d.connect();
        assert_eq!(
            d.handle_text(page.id(), r#"{"type":"estop"}"#),
            Err(BadMessage::EStopNotSent)
        );
        assert_eq!(
            d.handle_text(page.id(), r#"{"type":"reset_estop"}"#),
            Err(BadMessage::NoSession)
        );
        assert_eq!(
            d.handle_text(page.id(), r#"{"type":"params","method":"potential-field"}"#),
            Err(BadMessage::NoSession)
        );
        assert!(d.handle_text(page.id(), "{").is_err());
        // Only the page's own mistakes count as refused.
        assert_eq!(d.0.bad_messages.load(Ordering::Relaxed), 1);
        // The session opens: the e-stop goes out first, nothing else with it.
        d.attach(link(), Instant::now(), SharedView::default());
        assert_eq!(d.take_actions(), vec![Action::EStop]);
        assert!(d.take_actions().is_empty());
        d.handle_text(page.id(), r#"{"type":"estop"}"#).unwrap();
        d.handle_text(page.id(), r#"{"type":"params","gains":[["k_o",12]]}"#)
            .unwrap();
        assert_eq!(
            d.take_actions(),
            vec![
                Action::EStop,
                Action::SetParams(teleop_protocol::operator_to_robot::SetParams {
                    method: None,
                    gains: vec![("k_o".into(), 12.0)],
                })
            ]
        );
        // A reset queued in one session is not sent in the next.
        d.handle_text(page.id(), r#"{"type":"reset_estop"}"#).unwrap();
        d.detach();
        d.attach(link(), Instant::now(), SharedView::default());
        assert!(d.take_actions().is_empty());
        // After the session: refused again, the e-stop kept.
        d.detach();
        assert_eq!(
            d.handle_text(page.id(), r#"{"type":"reset_estop"}"#),
            Err(BadMessage::NoSession)
        );
        assert_eq!(
            d.handle_text(page.id(), r#"{"type":"estop"}"#),
            Err(BadMessage::EStopNotSent)
        );
        assert!(d.lock().estop_pending);
    }

    #[test]
    fn a_page_that_spams_estops_and_resets_grows_nothing() {
        let d = Dashboard::new();
        let (page, _guard) = d.connect();
        d.attach(link(), Instant::now(), SharedView::default());
        for _ in 0..10 * ACTIONS_KEPT {
            d.handle_text(page.id(), r#"{"type":"estop"}"#).unwrap();
            d.handle_text(page.id(), r#"{"type":"reset_estop"}"#).unwrap();
        }
        assert!(d.lock().actions.len() <= ACTIONS_KEPT);
        let actions = d.take_actions();
        assert_eq!(actions.len(), ACTIONS_KEPT + 1);
        assert_eq!(actions[0], Action::EStop, "the e-stop is never dropped");
        assert_eq!(actions.iter().filter(|a| **a == Action::EStop).count(), 1);
        assert!(d.take_actions().is_empty());
    }

    #[test]
    fn each_page_has_its_own_stick_which_goes_with_the_page() {
        let d = Dashboard::new();
        d.attach(link(), Instant::now(), SharedView::default());
        let (a, guard_a) = d.connect();
        let (b, guard_b) = d.connect();
        hold(&d, &a, 0.3);
        hold(&d, &b, -0.6);
        assert_eq!(d.browser_stick().x_m.x, -0.6, "the newest held stick drives");
        // B lets go: A still holds, and drives.
        d.handle_text(b.id(), r#"{"type":"stick","x":0,"y":0,"deadman":false}"#)
            .unwrap();
        assert_eq!(d.browser_stick().x_m.x, 0.3);
        // A's page closes while held: released at once, not 300 ms later.
        drop(guard_a);
        assert!(!d.browser_stick().deadman);
        // A message read after its page went holds nothing.
        hold(&d, &a, 0.3);
        assert!(!d.browser_stick().deadman);
        drop(guard_b);
        assert!(d.lock().sticks.is_empty());
    }

    fn feedback(seq: u64, x: f64) -> Feedback {
        Feedback {
            seq,
            robot_time_us: 0,
            echo: None,
            force: [0.0; 2],
            pose: [x, 0.0, 0.0],
            twist: [0.5, 0.0],
            ranges: Vec::new(),
            collision_vectors: Vec::new(),
            status: Status(Status::CONTROLLED),
            counters: Counters::default(),
        }
    }

    /// The GPP thread's period with feedback `seq` at `x` and `stick`.
    fn period(d: &Dashboard, link: &Mutex<Link>, seq: u64, x: f64, stick: Stick) {
        let mut link = lock_link(link);
        link.on_feedback(seq as f64 * 0.05, feedback(seq, x));
        d.on_period(&link, &Torque::default(), &stick);
    }

    #[test]
    fn the_end_of_a_session_releases_every_stick_and_the_next_one_starts_the_map_over() {
        let d = Dashboard::new();
        let (mut page, _guard) = d.connect();
        let first = link();
        d.attach(first.clone(), Instant::now(), SharedView::default());
        hold(&d, &page, 0.5);
        d.set_source(Driver::Browser);
        let stick = d.browser_stick();
        assert!(stick.deadman);
        for seq in 1..=5 {
            period(&d, &first, seq, seq as f64, stick);
        }
        let state = find(&d.outgoing(&mut page), "state");
        assert_eq!(state["map"]["path"].as_array().unwrap().len(), 5);
        assert_eq!(
            (state["source"].as_str(), state["deadman"].as_bool()),
            (Some("browser"), Some(true))
        );

        d.detach();
        let state = find(&d.outgoing(&mut page), "state");
        assert_eq!(state["banner"], "ended");
        assert_eq!(
            (state["source"].as_str(), state["deadman"].as_bool()),
            (Some("nobody"), Some(false))
        );
        assert!(!d.browser_stick().deadman);

        // The next session's first points reach the page, from the start.
        let second = link();
        d.attach(second.clone(), Instant::now(), SharedView::default());
        period(&d, &second, 1, 10.0, Stick::default());
        let out = d.outgoing(&mut page);
        let state = find(&out, "state");
        assert_eq!(state["map"]["reset"], true);
        assert_eq!(state["map"]["path"][0][0], 10.0);
        assert_eq!(state["source"], "nobody");
    }

    #[test]
    fn a_new_session_sends_its_scene_again_after_its_hello() {
        let d = Dashboard::new();
        let (mut page, _guard) = d.connect();
        let view = SharedView::default();
        view.lock().scene = Some((
            Scene {
                t_us: 1,
                truth: [0.0; 3],
                obstacles: Vec::new(),
            },
            0.5,
        ));
        d.attach(link(), Instant::now(), view.clone());
        assert_eq!(types(&d.outgoing(&mut page)), ["hello", "scene", "state"]);
        assert_eq!(types(&d.outgoing(&mut page)), ["state"]);
        d.attach(link(), Instant::now(), view);
        assert_eq!(types(&d.outgoing(&mut page)), ["hello", "scene", "state"]);
        // A session without a scene sends none (the page clears its own).
        d.attach(link(), Instant::now(), SharedView::default());
        assert_eq!(types(&d.outgoing(&mut page)), ["hello", "state"]);
    }
}
