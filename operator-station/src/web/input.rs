//! The dashboard as an input, merged with the `--input` source.
//!
//! The rule: a source whose deadman is held drives; if both hold it, the
//! `--input` source wins (a physical device outranks a browser tab that
//! can lose focus). A page's stick older than [`BROWSER_STALE_S`] counts as
//! released. Actions (e-stop, reset, parameters) from either source all go
//! through. `--input web` is the dashboard alone.

use crate::input::{InputError, InputSource, Opened, Sample, Stick, View};
use crate::web::Dashboard;
use crate::web::core::BROWSER_STALE_S;

/// Who drove in one period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Driver {
    /// The `--input` source.
    Primary,
    /// A page.
    Browser,
    /// Nobody holds a deadman.
    Nobody,
}

/// The page's stick as it counts at `now_s`: `newest` (the stick and when
/// it arrived), released once older than [`BROWSER_STALE_S`] (or from the
/// future: a clock that cannot be trusted holds nothing).
pub fn fresh_stick(newest: Option<(Stick, f64)>, now_s: f64) -> Stick {
    match newest {
        Some((stick, at_s)) if (0.0..=BROWSER_STALE_S).contains(&(now_s - at_s)) => stick,
        _ => Stick::default(),
    }
}

/// One period's sample from `primary` (the `--input` source) and `browser`
/// (the page), merged: the deadman holder drives, the primary first;
/// every action of both goes through; done when the primary is.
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
        // Ages are on the dashboard's clock, where the sticks were stamped.
        let (newest, now_s) = self.dashboard.browser_stick();
        Sample {
            stick: fresh_stick(newest, now_s),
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
        self.dashboard.set_source(match driver {
            Driver::Primary => Some("input".into()),
            Driver::Browser => Some("browser".into()),
            Driver::Nobody => None,
        });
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
    let merged = Merged::new(primary, dashboard.clone());
    dashboard.set_input(merged.describe());
    Ok(Opened {
        input: Box::new(merged),
        haptic,
    })
}

/// The merge rule and the page's staleness, by hand. Protects against a
/// browser tab that lost focus and keeps driving, a tab that overrides the
/// operator's own joystick, and an e-stop that one source's stick hides.
#[cfg(test)]
mod tests {
    use nalgebra::Vector2;

    use super::*;
    use crate::input::{Action, ScriptInput};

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
    fn an_estop_from_either_source_goes_through_whoever_drives() {
        let (s, _) = merge(sample(held(0.3), vec![]), sample(held(0.9), vec![Action::EStop]));
        assert_eq!(s.actions, vec![Action::EStop]);
        let (s, d) = merge(
            sample(Stick::default(), vec![Action::EStop]),
            sample(held(0.9), vec![Action::ResetEStop]),
        );
        assert_eq!(
            (s.actions, d),
            (vec![Action::EStop, Action::ResetEStop], Driver::Browser)
        );
        let done = Sample {
            finished: true,
            ..Sample::default()
        };
        assert!(merge(done, sample(held(1.0), vec![])).0.finished);
        assert!(!merge(Sample::default(), sample(held(1.0), vec![])).0.finished);
    }

    #[test]
    fn a_browser_stick_older_than_300_ms_is_released() {
        assert_eq!(fresh_stick(Some((held(0.5), 10.0)), 10.0), held(0.5));
        assert_eq!(fresh_stick(Some((held(0.5), 10.0)), 10.25), held(0.5));
        assert_eq!(fresh_stick(Some((held(0.5), 10.0)), 10.31), Stick::default());
        assert_eq!(fresh_stick(Some((held(0.5), 10.0)), 9.0), Stick::default());
        assert_eq!(fresh_stick(None, 10.0), Stick::default());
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
        d.handle_text(r#"{"type":"stick","x":0.7,"y":0.1,"deadman":true}"#)
            .unwrap();
        d.handle_text(r#"{"type":"estop"}"#).unwrap();
        // The script's deadman is up until 5 s: the page drives.
        let s = input.sample(1.0, &view());
        assert_eq!(s.stick.x_m, Vector2::new(0.7, 0.1));
        assert_eq!(s.actions, vec![Action::EStop]);
        assert_eq!(d.lock().period.source.as_deref(), Some("browser"));
        // From 5 s the script holds it and wins.
        let s = input.sample(6.0, &view());
        assert_eq!(s.stick.x_m, Vector2::new(0.2, 0.0));
        assert_eq!(d.lock().period.source.as_deref(), Some("input"));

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
