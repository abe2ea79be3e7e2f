//! Where the stick position X_m comes from, behind one trait: a timed
//! script, a route follower, the keyboard, an evdev joystick or gamepad
//! (which may also take τ_b, see [`open_with_haptics`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{Isometry2, Vector2};
use sim_robot::human::{Camera, HumanOperator, HumanProfile};
use sim_robot::operator::ScriptedOperator;
use sim_robot::scenario::Scenario;
use sim_robot::world::World;

/// The stick and its buttons at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stick {
    /// X_m, each axis −1…1: x forward, y left.
    pub x_m: Vector2<f64>,
    /// The deadman is held: without it the robot brakes.
    pub deadman: bool,
}

/// Something the operator asked for besides moving the stick.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Latch the robot's e-stop.
    EStop,
    /// Release it.
    ResetEStop,
    /// Change the avoidance method or gains (the dashboard's form).
    SetParams(teleop_protocol::operator_to_robot::SetParams),
    /// End the session.
    Quit,
}

/// One reading of an input source.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sample {
    /// The stick.
    pub stick: Stick,
    /// Actions since the last reading.
    pub actions: Vec<Action>,
    /// The source has nothing more to give (end of script, goal reached).
    pub finished: bool,
}

/// What the operator side knows when the stick is read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// The robot's newest odometry pose, from its feedback.
    pub pose: Option<Isometry2<f64>>,
    /// When the robot sent that feedback, on the robot's clock (s): the
    /// moment the pose (and a camera picture with it) is of.
    pub pose_time_s: Option<f64>,
    /// The newest F_b the robot sent (N, robot frame).
    pub force: Vector2<f64>,
    /// τ_b the motors push the stick with now (robot frame, stick units).
    pub torque: Vector2<f64>,
    /// The GPP's K_m (m/s per unit stick).
    pub k_m: f64,
}

/// An input source, read every GPP period from the GPP thread. Must not block.
pub trait InputSource: Send {
    /// What it is, for logs.
    fn describe(&self) -> String;
    /// The reading at `now_s` (s since the session opened).
    fn sample(&mut self, now_s: f64, view: &View) -> Sample;
}

/// An `--input` value that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// Not one of the known forms.
    #[error(
        "unknown input `{0}`: use `keyboard`, `web`, `evdev:NAME_OR_PATH`, `serial:PORT`, `script:FILE.csv`, \
         `route:SCENARIO.toml` or `model:careful|steady|hasty:SCENARIO.toml`"
    )]
    Unknown(String),
    /// `--input web` is the dashboard's stick, and there is no dashboard.
    #[error("`--input web` drives from the dashboard in the browser: add `--ui web` (it is off)")]
    WebWithoutUi,
    /// A joystick or gamepad cannot be used.
    #[error(transparent)]
    Device(#[from] crate::devices::DeviceError),
    /// The script cannot be read.
    #[error("cannot read script {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A script row is wrong.
    #[error("{path}:{line}: {why}")]
    Script {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong and what is expected.
        why: String,
    },
    /// The route's scenario does not load.
    #[error(transparent)]
    Scenario(#[from] sim_robot::scenario::ScenarioError),
    /// The operator model needs a world to look at.
    #[error("`{0}` needs a scenario to see and a route to follow: use `{0}:SCENARIO.toml`")]
    ModelWithoutScenario(String),
    /// The operator model's profile is not known.
    #[error(transparent)]
    Human(#[from] sim_robot::human::UnknownHuman),
    /// The keyboard needs a terminal.
    #[error(
        "keyboard input needs a terminal: {0} (without one, use --input route in the demo, script:FILE.csv or route:SCENARIO.toml)"
    )]
    NoTerminal(String),
}

/// One row of a script: from `t_s` on, the stick moves linearly to the next
/// row's position; the deadman is as the row says until the next row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptRow {
    /// Time since the session opened (s).
    pub t_s: f64,
    /// X_m.
    pub x_m: Vector2<f64>,
    /// Deadman held.
    pub deadman: bool,
}

/// Timed joystick positions from a CSV file with the header
/// `t_s,x,y,deadman`: `t_s` seconds since the session opened (increasing),
/// `x` forward and `y` left in −1…1, `deadman` 0 or 1. Between rows the
/// stick moves linearly; after the last row the script is finished.
#[derive(Debug, Clone)]
pub struct ScriptInput {
    name: String,
    rows: Vec<ScriptRow>,
}

impl ScriptInput {
    /// Reads and checks a script file.
    pub fn load(path: &Path) -> Result<ScriptInput, InputError> {
        let text = std::fs::read_to_string(path).map_err(|source| InputError::Read {
            path: path.into(),
            source,
        })?;
        ScriptInput::parse(&text, path)
    }

    /// Parses script text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<ScriptInput, InputError> {
        let err = |line: usize, why: String| InputError::Script {
            path: path.into(),
            line,
            why,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        match lines.next() {
            Some((_, header)) if header.replace(' ', "") == "t_s,x,y,deadman" => {}
            Some((n, other)) => return Err(err(n, format!("header is `{other}`, expected `t_s,x,y,deadman`"))),
            None => {
                return Err(err(
                    1,
                    "empty script: expected the header `t_s,x,y,deadman` and rows".into(),
                ));
            }
        }
        let mut rows: Vec<ScriptRow> = Vec::new();
        for (n, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let [t, x, y, d] = fields[..] else {
                return Err(err(n, format!("{} fields, expected 4: t_s,x,y,deadman", fields.len())));
            };
            let num = |name: &str, s: &str| {
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| err(n, format!("{name} = `{s}` is not a finite number")))
            };
            let (t_s, x, y) = (num("t_s", t)?, num("x", x)?, num("y", y)?);
            if x.abs() > 1.0 || y.abs() > 1.0 {
                return Err(err(n, format!("stick ({x}, {y}) is outside −1…1")));
            }
            let deadman = match d {
                "1" | "true" => true,
                "0" | "false" => false,
                other => return Err(err(n, format!("deadman = `{other}`, expected 0 or 1"))),
            };
            if let Some(prev) = rows.last()
                && t_s <= prev.t_s
            {
                return Err(err(
                    n,
                    format!("t_s = {t_s} is not after the previous row's {}", prev.t_s),
                ));
            }
            rows.push(ScriptRow {
                t_s,
                x_m: Vector2::new(x, y),
                deadman,
            });
        }
        if rows.is_empty() {
            return Err(err(1, "the script has a header but no rows".into()));
        }
        Ok(ScriptInput {
            name: path.display().to_string(),
            rows,
        })
    }

    /// The stick at `t_s`, and whether the script is over.
    pub fn at(&self, t_s: f64) -> (Stick, bool) {
        // `parse` refuses a script without rows.
        let last = self.rows[self.rows.len() - 1];
        if t_s >= last.t_s {
            return (Stick::default(), true);
        }
        let i = self.rows.iter().rposition(|r| r.t_s <= t_s);
        let Some(i) = i else {
            return (Stick::default(), false);
        };
        // Row i starts at or before t_s < the last row's time: i + 1 exists.
        let (a, b) = (self.rows[i], self.rows[i + 1]);
        let k = (t_s - a.t_s) / (b.t_s - a.t_s);
        (
            Stick {
                x_m: a.x_m + (b.x_m - a.x_m) * k,
                deadman: a.deadman,
            },
            false,
        )
    }
}

impl InputSource for ScriptInput {
    fn describe(&self) -> String {
        format!("script {}", self.name)
    }

    fn sample(&mut self, now_s: f64, _view: &View) -> Sample {
        let (stick, finished) = self.at(now_s);
        Sample {
            stick,
            actions: Vec::new(),
            finished,
        }
    }
}

/// A scenario's scripted operator driving from the robot's reported
/// odometry: it steers towards each waypoint in turn, as a person watching
/// the robot would, holds the deadman, and finishes at the goal.
pub struct RouteInput {
    name: String,
    operator: ScriptedOperator,
}

impl RouteInput {
    /// Follows `scenario`'s route from its start pose.
    pub fn new(scenario: &Scenario) -> RouteInput {
        RouteInput {
            name: scenario.name.clone(),
            operator: ScriptedOperator::new(&scenario.operator, scenario.start_pose().translation.vector.into()),
        }
    }
}

impl InputSource for RouteInput {
    fn describe(&self) -> String {
        format!("route of scenario `{}`", self.name)
    }

    fn sample(&mut self, _now_s: f64, view: &View) -> Sample {
        let k_m = view.k_m;
        let Some(pose) = &view.pose else {
            // No feedback yet: hold still with the deadman held.
            return Sample {
                stick: Stick {
                    x_m: Vector2::zeros(),
                    deadman: true,
                },
                ..Sample::default()
            };
        };
        let v_d = self.operator.step(pose);
        let x_m = if k_m > 0.0 { v_d / k_m } else { Vector2::zeros() };
        Sample {
            stick: Stick {
                x_m: x_m.map(|c| c.clamp(-1.0, 1.0)),
                deadman: !self.operator.reached_goal(),
            },
            actions: Vec::new(),
            finished: self.operator.reached_goal(),
        }
    }
}

/// The operator model of `sim-robot` ([`HumanOperator`]) at the stick:
/// it sees through a camera rendered from the scenario's world at the pose
/// and robot time of the newest feedback (so the picture is as late as the
/// feedback, plus the profile's video latency, and moving obstacles are
/// where they were then), feels τ_b, and follows the scenario's route. The
/// world is the simulator's ground truth and the pose the robot's odometry,
/// so the picture drifts with the odometry, as a camera would not.
pub struct ModelInput {
    name: String,
    human: HumanOperator,
    camera: Camera,
    world: World,
    next_frame_s: f64,
}

impl ModelInput {
    /// `profile` driving `scenario`'s route, its variation drawn from `seed`.
    pub fn new(scenario: &Scenario, profile: HumanProfile, seed: u64) -> ModelInput {
        let start = scenario.start_pose().translation.vector.into();
        ModelInput {
            name: format!("operator model `{}` on scenario `{}`", profile.name, scenario.name),
            human: HumanOperator::new(profile, &scenario.operator, start, scenario.robot.radius_m, seed),
            camera: profile.camera(),
            world: scenario.world(),
            next_frame_s: 0.0,
        }
    }

    /// The model.
    pub fn human(&self) -> &HumanOperator {
        &self.human
    }
}

impl InputSource for ModelInput {
    fn describe(&self) -> String {
        self.name.clone()
    }

    fn sample(&mut self, now_s: f64, view: &View) -> Sample {
        let profile = *self.human.profile();
        if let (Some(pose), Some(taken_s)) = (&view.pose, view.pose_time_s)
            && now_s >= self.next_frame_s
        {
            let frame = self.camera.capture(&self.world, pose, taken_s);
            self.human.show(frame, now_s + profile.video_latency_s);
            self.next_frame_s = now_s + 1.0 / profile.frame_rate_hz.max(1e-3);
        }
        let stick = self.human.step(now_s, view.torque, view.k_m);
        Sample {
            stick: Stick {
                x_m: stick.x_m,
                deadman: stick.deadman,
            },
            actions: Vec::new(),
            finished: stick.finished,
        }
    }
}

/// Opens the source an `--input` value names: `keyboard`,
/// `script:FILE.csv`, `route:SCENARIO.toml`, `model:PROFILE:SCENARIO.toml`,
/// or `route` / `model:PROFILE` for `scenario`'s.
pub fn open(spec: &str, scenario: Option<&Scenario>) -> Result<Box<dyn InputSource>, InputError> {
    if let Some(rest) = spec.strip_prefix("model:") {
        let (profile, path) = rest.split_once(':').map_or((rest, None), |(p, f)| (p, Some(f)));
        let profile = HumanProfile::by_name(profile)?;
        return match (path, scenario) {
            (Some(path), _) => {
                let scenario = Scenario::load(Path::new(path))?;
                Ok(Box::new(ModelInput::new(&scenario, profile, scenario.seed)))
            }
            (None, Some(s)) => Ok(Box::new(ModelInput::new(s, profile, s.seed))),
            (None, None) => Err(InputError::ModelWithoutScenario(spec.to_owned())),
        };
    }
    if spec == "keyboard" {
        return Ok(Box::new(crate::keyboard::KeyboardInput::new()?));
    }
    if spec == "web" {
        // With a dashboard, `crate::web::input::open` takes `web` first.
        return Err(InputError::WebWithoutUi);
    }
    if let Some(path) = spec.strip_prefix("script:") {
        return Ok(Box::new(ScriptInput::load(Path::new(path))?));
    }
    if let Some(path) = spec.strip_prefix("route:") {
        return Ok(Box::new(RouteInput::new(&Scenario::load(Path::new(path))?)));
    }
    match (spec, scenario) {
        ("route", Some(s)) => Ok(Box::new(RouteInput::new(s))),
        _ => Err(InputError::Unknown(spec.to_owned())),
    }
}

/// An opened input: where X_m comes from and, for a device with motors,
/// where τ_b goes (`None`: show it on the status line).
pub struct Opened {
    /// The stick.
    pub input: Box<dyn InputSource>,
    /// The device's own haptic output, if it has one.
    pub haptic: Option<Box<dyn crate::haptics::HapticSink>>,
}

/// [`open`], and also devices: `evdev:NAME_OR_PATH` opens a joystick or
/// gamepad with the `[joystick]` axes, deadman and force output, and
/// `serial:PATH` the seed's serial haptic joystick with `[serial_joystick]`.
pub fn open_with_haptics(
    spec: &str,
    scenario: Option<&Scenario>,
    devices: &crate::devices::DeviceConfigs,
) -> Result<Opened, InputError> {
    if let Some(selector) = spec.strip_prefix("evdev:") {
        let (input, force) = crate::devices::evdev::open(selector, &devices.joystick)?;
        return Ok(Opened {
            input: Box::new(input),
            haptic: force.map(|f| Box::new(f) as Box<dyn crate::haptics::HapticSink>),
        });
    }
    if let Some(path) = spec.strip_prefix("serial:") {
        let (input, haptic) = crate::devices::serial::open(Path::new(path), &devices.serial)?;
        return Ok(Opened {
            input,
            haptic: Some(haptic),
        });
    }
    Ok(Opened {
        input: open(spec, scenario)?,
        haptic: None,
    })
}

/// A source that ends the session (as `q` would) once `quit` is set, e.g.
/// by Ctrl-C: the session then releases the force and brakes the robot
/// instead of dying mid-command. The keyboard in raw mode sees Ctrl-C as a
/// key and needs no such help.
pub struct Interruptible {
    inner: Box<dyn InputSource>,
    quit: Arc<AtomicBool>,
}

impl Interruptible {
    /// `inner`, ended by `quit`.
    pub fn new(inner: Box<dyn InputSource>, quit: Arc<AtomicBool>) -> Interruptible {
        Interruptible { inner, quit }
    }
}

impl InputSource for Interruptible {
    fn describe(&self) -> String {
        self.inner.describe()
    }

    fn sample(&mut self, now_s: f64, view: &View) -> Sample {
        let mut sample = self.inner.sample(now_s, view);
        if self.quit.load(Ordering::Relaxed) {
            sample.actions.push(Action::Quit);
            sample.stick.deadman = false;
        }
        sample
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn script(text: &str) -> Result<ScriptInput, InputError> {
        ScriptInput::parse(text, Path::new("s.csv"))
    }

    #[test]
    fn script_interpolates_and_finishes() {
        let s = script("# a comment\nt_s,x,y,deadman\n0,0,0,1\n2,1,0,1\n3,1,-0.5,0\n").unwrap();
        let (stick, done) = s.at(1.0);
        assert_eq!((stick.x_m, stick.deadman, done), (Vector2::new(0.5, 0.0), true, false));
        let (stick, _) = s.at(2.5);
        assert!((stick.x_m - Vector2::new(1.0, -0.25)).norm() < 1e-12);
        let (stick, done) = s.at(3.0);
        assert_eq!((stick, done), (Stick::default(), true));
    }

    #[test]
    fn an_interrupted_source_quits_and_drops_the_deadman() {
        let s = script("t_s,x,y,deadman\n0,0.5,0,1\n10,0.5,0,1\n").unwrap();
        let quit = Arc::new(AtomicBool::new(false));
        let mut i = Interruptible::new(Box::new(s), quit.clone());
        let view = View {
            pose: None,
            pose_time_s: None,
            force: Vector2::zeros(),
            torque: Vector2::zeros(),
            k_m: 1.0,
        };
        let a = i.sample(1.0, &view);
        assert!(a.stick.deadman && a.actions.is_empty());
        quit.store(true, Ordering::Relaxed);
        let b = i.sample(1.1, &view);
        assert_eq!(b.actions, vec![Action::Quit]);
        assert!(!b.stick.deadman);
        assert!(i.describe().contains("s.csv"));
    }

    #[test]
    fn an_evdev_input_that_is_not_there_is_a_device_error() {
        let e = open_with_haptics(
            "evdev:/nonexistent/event42",
            None,
            &crate::devices::DeviceConfigs::default(),
        )
        .err()
        .expect("no such device")
        .to_string();
        assert!(
            e.contains("/nonexistent/event42") && e.contains("operator-station devices"),
            "{e}"
        );
        assert!(
            open("evdev-ish", None)
                .err()
                .expect("unknown")
                .to_string()
                .contains("evdev:NAME_OR_PATH")
        );
    }

    #[test]
    fn script_errors_name_the_line_and_the_problem() {
        let e = script("t_s,x,y,deadman\n0,0,0,1\n1,2,0,1\n").unwrap_err().to_string();
        assert!(e.starts_with("s.csv:3:") && e.contains("outside"), "{e}");
        let e = script("t_s,x,y,deadman\n1,0,0,1\n1,0,0,1\n").unwrap_err().to_string();
        assert!(e.contains(":3:") && e.contains("not after"), "{e}");
        let e = script("time,x,y\n").unwrap_err().to_string();
        assert!(e.contains("expected `t_s,x,y,deadman`"), "{e}");
        let e = script("t_s,x,y,deadman\n0,NaN,0,1\n").unwrap_err().to_string();
        assert!(e.contains("not a finite number"), "{e}");
        let e = script("t_s,x,y,deadman\n0,0,0,yes\n").unwrap_err().to_string();
        assert!(e.contains("expected 0 or 1"), "{e}");
        assert!(script("t_s,x,y,deadman\n").is_err());
    }
}
