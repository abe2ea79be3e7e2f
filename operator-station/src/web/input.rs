//! The dashboard as an input, merged with the `--input` source.
//!
//! The rule: a source whose deadman is held drives; if both hold it, the
//! `--input` source wins (a physical device outranks a browser tab that
//! can lose focus). Each page has its own stick; the newest held one of
//! them is the dashboard's. A page's stick counts as held only while the
//! page repeats it (each held message within [`BROWSER_REPEAT_S`] of the
//! one before) and until it is [`BROWSER_STALE_S`] old. An e-stop from
//! either source always goes through, and in a period with an e-stop
//! every reset is dropped. `--input web` is the dashboard alone.

use serde::Serialize;

use crate::input::{Action, InputError, InputSource, Opened, Sample, Stick, View};
use crate::web::Dashboard;
use crate::web::core::BROWSER_STALE_S;

/// A page's held stick counts only if it came this soon after the page's
/// previous held one (s). The page repeats a held stick at 30 Hz; a
/// background tab, which browsers tick about once a second, or anything
/// else that sends held sticks in pulses never drives. Not tighter: a
/// busy machine delays a page's timers or the server's reading by more
/// than 100 ms now and then (140 ms seen with headless Chromium and the
/// demo on two cores, and a screenshot stalls the page as long), and each
/// such gap would brake the robot in the middle of a drive.
pub const BROWSER_REPEAT_S: f64 = 0.25;

/// Who drove in one period.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Driver {
    /// The `--input` source.
    Primary,
    /// A page.
    Browser,
    /// Nobody holds a deadman.
    #[default]
    Nobody,
}

/// One page's stick: its newest message, and when the held one before it
/// arrived (dashboard clock, s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PageStick {
    newest: Option<(Stick, f64)>,
    previous_held_s: Option<f64>,
}

impl PageStick {
    /// The page sent `stick`, arriving at `at_s`.
    pub fn on_message(&mut self, stick: Stick, at_s: f64) {
        self.previous_held_s = self.newest.filter(|(s, _)| s.deadman).map(|(_, t)| t);
        self.newest = Some((stick, at_s));
    }

    /// The page's stick with its arrival, if it counts as held at `now_s`:
    /// its deadman is down, it is at most [`BROWSER_STALE_S`] old (and not
    /// from the future: a clock that cannot be trusted holds nothing), and
    /// it came within [`BROWSER_REPEAT_S`] of the page's previous held one.
    pub fn held(&self, now_s: f64) -> Option<(Stick, f64)> {
        let (stick, at_s) = self.newest?;
        let fresh = (0.0..=BROWSER_STALE_S).contains(&(now_s - at_s));
        let repeated = self
            .previous_held_s
            .is_some_and(|before| (0.0..BROWSER_REPEAT_S).contains(&(at_s - before)));
        (stick.deadman && fresh && repeated).then_some((stick, at_s))
    }
}

/// The dashboard's stick at `now_s` from every page's: the newest of those
/// that count as held, else released.
pub fn pages_stick<'a>(pages: impl IntoIterator<Item = &'a PageStick>, now_s: f64) -> Stick {
    pages
        .into_iter()
        .filter_map(|p| p.held(now_s))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or_else(Stick::default, |(stick, _)| stick)
}

/// One period's sample from `primary` (the `--input` source) and `browser`
/// (the pages), merged: the deadman holder drives, the primary first;
/// every action of both goes through, except that an e-stop from either
/// drops the period's resets (a reset must never cancel an e-stop asked
/// for at the same time); done when the primary is.
pub fn merge(primary: Sample, browser: Sample) -> (Sample, Driver) {
    let (stick, driver) = if primary.stick.deadman {
        (primary.stick, Driver::Primary)
    } else if browser.stick.deadman {
        (browser.stick, Driver::Browser)
    } else {
        (
            Stick {
                deadman: false,
                ..primary.stick
            },
            Driver::Nobody,
        )
    };
    let mut actions = primary.actions;
    actions.extend(browser.actions);
    if actions.contains(&Action::EStop) {
        actions.retain(|a| *a != Action::ResetEStop);
    }
    (
        Sample {
            stick,
            actions,
            finished: primary.finished,
        },
        driver,
    )
}

/// The page's stick and actions, as an input source.
pub struct WebInput {
    dashboard: Dashboard,
}

impl WebInput {
    /// Reads `dashboard`'s pages.
    pub fn new(dashboard: Dashboard) -> WebInput {
        WebInput { dashboard }
    }
}

impl InputSource for WebInput {
    fn describe(&self) -> String {
        "the dashboard (arrows/WASD or a gamepad, Space = e-stop)".into()
    }

    fn sample(&mut self, _now_s: f64, _view: &View) -> Sample {
        Sample {
            stick: self.dashboard.browser_stick(),
            actions: self.dashboard.take_actions(),
            finished: false,
        }
    }
}

/// The `--input` source (or none, for `--input web`) and the page, merged
/// by [`merge`]; tells the dashboard who drove.
pub struct Merged {
    primary: Option<Box<dyn InputSource>>,
    web: WebInput,
    dashboard: Dashboard,
}

impl Merged {
    /// `primary` and `dashboard`'s pages.
    pub fn new(primary: Option<Box<dyn InputSource>>, dashboard: Dashboard) -> Merged {
        Merged {
            primary,
            web: WebInput::new(dashboard.clone()),
            dashboard,
        }
    }
}

impl InputSource for Merged {
    fn describe(&self) -> String {
        match &self.primary {
            Some(p) => format!("{} and the dashboard", p.describe()),
            None => self.web.describe(),
        }
    }

    fn sample(&mut self, now_s: f64, view: &View) -> Sample {
        let primary = self
            .primary
            .as_mut()
            .map_or_else(Sample::default, |p| p.sample(now_s, view));
        let browser = self.web.sample(now_s, view);
        let (sample, driver) = merge(primary, browser);
        self.dashboard.set_source(driver);
        sample
    }
}

/// Opens `--input spec` for a session with `dashboard` (`None`: `--ui
/// none`): `web` is the page alone, anything else is opened by `open`
/// (e.g. [`crate::input::open_with_haptics`]) and merged with the page.
pub fn open(
    spec: &str,
    dashboard: Option<&Dashboard>,
    open: impl FnOnce(&str) -> Result<Opened, InputError>,
) -> Result<Opened, InputError> {
    let Some(dashboard) = dashboard else {
        return open(spec);
    };
    let (primary, haptic) = if spec == "web" {
        (None, None)
    } else {
        let opened = open(spec)?;
        (Some(opened.input), opened.haptic)
    };
    let primary_name = primary.as_ref().map(|p| p.describe());
    let merged = Merged::new(primary, dashboard.clone());
    dashboard.set_input(merged.describe(), primary_name);
    Ok(Opened {
        input: Box::new(merged),
        haptic,
    })
}

/// The merge rule and the pages' sticks, by hand. Protects against a
/// browser tab that lost focus and keeps driving (stale, or ticking in the
/// background), a tab that overrides the operator's own joystick or
/// another tab's held stick, an e-stop that one source's stick hides, and
/// a reset that cancels an e-stop asked for at the same time.
#[cfg(test)]
mod tests {
    use std::time::Instant;

    use nalgebra::Vector2;

    use super::*;
    use crate::input::ScriptInput;
    use crate::view::SharedView;
    use crate::web::testing::link;

    fn held(x: f64) -> Stick {
        Stick {
            x_m: Vector2::new(x, 0.0),
            deadman: true,
        }
    }

    fn sample(stick: Stick, actions: Vec<Action>) -> Sample {
        Sample {
            stick,
            actions,
            finished: false,
        }
    }

    #[test]
    fn both_held_the_input_device_wins_and_either_alone_drives() {
        let (s, d) = merge(sample(held(0.3), vec![]), sample(held(0.9), vec![]));
        assert_eq!((s.stick, d), (held(0.3), Driver::Primary));
        let (s, d) = merge(sample(Stick::default(), vec![]), sample(held(0.9), vec![]));
        assert_eq!((s.stick, d), (held(0.9), Driver::Browser));
        let (s, d) = merge(sample(held(-0.5), vec![]), sample(Stick::default(), vec![]));
        assert_eq!((s.stick, d), (held(-0.5), Driver::Primary));
        // Nobody holds: released, whatever the sticks say.
        let off = Stick {
            x_m: Vector2::new(1.0, 0.0),
            deadman: false,
        };
        let (s, d) = merge(sample(off, vec![]), sample(off, vec![]));
        assert_eq!(d, Driver::Nobody);
        assert!(!s.stick.deadman);
    }

    #[test]
    fn an_estop_from_either_source_goes_through_and_drops_the_periods_resets() {
        let (s, _) = merge(sample(held(0.3), vec![]), sample(held(0.9), vec![Action::EStop]));
        assert_eq!(s.actions, vec![Action::EStop]);
        // A reset asked for in the same period never cancels the e-stop,
        // whichever source asks for which.
        let (s, d) = merge(
            sample(Stick::default(), vec![Action::EStop]),
            sample(held(0.9), vec![Action::ResetEStop]),
        );
        assert_eq!((s.actions, d), (vec![Action::EStop], Driver::Browser));
        let (s, _) = merge(
            sample(Stick::default(), vec![Action::ResetEStop, Action::Quit]),
            sample(Stick::default(), vec![Action::ResetEStop, Action::EStop]),
        );
        assert_eq!(s.actions, vec![Action::Quit, Action::EStop]);
        // Without an e-stop, a reset goes through.
        let (s, _) = merge(
            sample(Stick::default(), vec![]),
            sample(held(0.9), vec![Action::ResetEStop]),
        );
        assert_eq!(s.actions, vec![Action::ResetEStop]);
        let done = Sample {
            finished: true,
            ..Sample::default()
        };
        assert!(merge(done, sample(held(1.0), vec![])).0.finished);
        assert!(!merge(Sample::default(), sample(held(1.0), vec![])).0.finished);
    }

    /// A page that sent `stick` at each of `times`.
    fn page(stick: Stick, times: &[f64]) -> PageStick {
        let mut p = PageStick::default();
        for &t in times {
            p.on_message(stick, t);
        }
        p
    }

    #[test]
    fn a_page_stick_is_held_while_repeated_and_released_300_ms_after_its_newest() {
        let p = page(held(0.5), &[9.97, 10.0]);
        assert_eq!(p.held(10.0), Some((held(0.5), 10.0)));
        assert_eq!(p.held(10.25), Some((held(0.5), 10.0)));
        assert_eq!(p.held(10.31), None);
        assert_eq!(p.held(9.0), None, "from the future");
        assert_eq!(PageStick::default().held(10.0), None);
        // A release ends it at once, and the first held message after a
        // release does not count until it is repeated.
        let mut p = page(held(0.5), &[9.97, 10.0]);
        p.on_message(Stick::default(), 10.03);
        assert_eq!(p.held(10.04), None);
        p.on_message(held(0.5), 10.06);
        assert_eq!(p.held(10.07), None);
        p.on_message(held(0.5), 10.09);
        assert_eq!(p.held(10.1), Some((held(0.5), 10.09)));
    }

    #[test]
    fn held_sticks_in_pulses_never_drive() {
        // A background tab ticks about once a second: each message alone
        // would count for 300 ms.
        let p = page(held(0.5), &[1.0, 2.0, 3.0, 4.0]);
        for now in [4.0, 4.05, 4.2] {
            assert_eq!(p.held(now), None, "at {now}");
        }
        assert_eq!(page(held(0.5), &[1.0]).held(1.01), None);
        assert_eq!(page(held(0.5), &[1.0, 1.25]).held(1.26), None, "250 ms apart");
        // A page that stalls for a moment keeps driving.
        assert!(page(held(0.5), &[1.0, 1.2]).held(1.21).is_some());
    }

    #[test]
    fn the_newest_held_page_drives_and_a_release_moves_only_its_own_stick() {
        let a = page(held(0.3), &[0.97, 1.0]);
        let mut b = page(held(-0.6), &[0.98, 1.02]);
        assert_eq!(pages_stick([&a, &b], 1.05), held(-0.6));
        // B lets go: A, still held, drives again.
        b.on_message(Stick::default(), 1.04);
        assert_eq!(pages_stick([&a, &b], 1.05), held(0.3));
        assert_eq!(pages_stick([&b], 1.05), Stick::default());
        assert_eq!(pages_stick([], 1.05), Stick::default());
    }

    fn view() -> View {
        View {
            pose: None,
            pose_time_s: None,
            force: Vector2::zeros(),
            torque: Vector2::zeros(),
            k_m: 1.0,
        }
    }

    #[test]
    fn the_merged_source_reads_the_page_and_says_who_drove() {
        let d = Dashboard::new();
        let script =
            ScriptInput::parse("t_s,x,y,deadman\n0,0.2,0,0\n5,0.2,0,1\n10,0.2,0,1\n", "s.csv".as_ref()).unwrap();
        let opened = open("script", Some(&d), |_| {
            Ok(Opened {
                input: Box::new(script),
                haptic: None,
            })
        })
        .unwrap();
        let mut input = opened.input;
        assert!(input.describe().contains("s.csv") && input.describe().contains("dashboard"));
        let (page, _guard) = d.connect();
        d.attach(link(), Instant::now(), SharedView::default());
        for _ in 0..2 {
            d.handle_text(page.id(), r#"{"type":"stick","x":0.7,"y":0.1,"deadman":true}"#)
                .unwrap();
        }
        d.handle_text(page.id(), r#"{"type":"estop"}"#).unwrap();
        // The script's deadman is up until 5 s: the page drives.
        let s = input.sample(1.0, &view());
        assert_eq!(s.stick.x_m, Vector2::new(0.7, 0.1));
        assert_eq!(s.actions, vec![Action::EStop]);
        assert_eq!(d.lock().period.source, Driver::Browser);
        // From 5 s the script holds it and wins.
        let s = input.sample(6.0, &view());
        assert_eq!(s.stick.x_m, Vector2::new(0.2, 0.0));
        assert_eq!(d.lock().period.source, Driver::Primary);

        // `web` alone needs no opener, and without a dashboard is refused.
        let web = open("web", Some(&d), |_| unreachable!("web is the dashboard's")).unwrap();
        assert!(web.input.describe().starts_with("the dashboard"));
        let e = open("web", None, |spec| {
            crate::input::open_with_haptics(spec, None, &Default::default())
        })
        .err()
        .expect("no dashboard");
        assert!(e.to_string().contains("--ui web"), "{e}");
    }
}
