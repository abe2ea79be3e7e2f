//! `operator-station demo`: the whole system on one machine. A robot daemon
//! with the simulator runs in this process on loopback, with an ephemeral
//! CA made in memory (mutual TLS as in the field, nothing to set up), and
//! the operator drives it over QUIC like any other robot.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use nalgebra::Point2;
use robot_daemon::serve::config::{ConfigError, ServeConfig};
use robot_daemon::serve::control::LoopReport;
use robot_daemon::serve::{self, StartError};
use serde::Serialize;
use sim_robot::scenario::Scenario;
use teleop_protocol::Role;
use teleop_protocol::certs::{Authority, CertError};
use teleop_protocol::quic::Identity;
use teleop_record::{RecordError, RecordOptions, RecordStats, Recorder};

use crate::devices::DeviceConfigs;
use crate::drive::{Dial, DriveError, DriveOptions, drive};
use crate::haptics::TerminalIndicator;
use crate::input::{self, InputError};
use crate::link::{DriveReport, HapticConfig};
use crate::view::SharedView;
use crate::web::Dashboard;

/// What to run.
pub struct DemoOptions {
    /// The robot's settings; `listen` is forced to loopback.
    pub robot: ServeConfig,
    /// The `--input` value.
    pub input: String,
    /// Print the live status line.
    pub status_line: bool,
    /// End after this long (s).
    pub time_limit_s: Option<f64>,
    /// Configuration of an `evdev:` or `serial:` input.
    pub devices: DeviceConfigs,
    /// Set (by Ctrl-C) to end the session as the input's quit would.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Serve the dashboard here (`--ui web`); `None`: no dashboard.
    pub web_listen: Option<SocketAddr>,
    /// Record both sides' topics to this one MCAP file.
    pub record: Option<PathBuf>,
}

/// What a demo run leaves behind.
#[derive(Debug, Serialize)]
pub struct DemoOutcome {
    /// The scenario driven.
    pub scenario: String,
    /// The robot's true position came within the scenario's goal tolerance.
    pub reached_goal: bool,
    /// Distance from the true final position to the goal (m).
    pub distance_to_goal_m: f64,
    /// The operator's report.
    pub operator: DriveReport,
    /// The robot daemon's loop report.
    pub robot: LoopReport,
    /// The recording's final counts, with `--record`.
    pub record: Option<RecordStats>,
}

/// The demo could not run.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Robot settings.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Input source.
    #[error(transparent)]
    Input(#[from] InputError),
    /// Certificates.
    #[error(transparent)]
    Cert(#[from] CertError),
    /// An in-memory identity.
    #[error("demo certificates: {0}")]
    Identity(String),
    /// The robot daemon.
    #[error(transparent)]
    Start(#[from] StartError),
    /// The recording cannot start.
    #[error(transparent)]
    Record(#[from] RecordError),
    /// The session.
    #[error(transparent)]
    Drive(#[from] DriveError),
    /// The dashboard.
    #[error(transparent)]
    Web(#[from] crate::web::WebError),
    /// The robot's loop thread died.
    #[error("the robot's control loop panicked")]
    LoopPanicked,
    /// The simulated base still reports faults after its boot.
    #[error(
        "the simulated base is not well {BASE_READY_TIMEOUT:?} after start (faults: {0}); run with RUST_LOG=info to see why"
    )]
    BaseNotReady(String),
}

/// The route follower steers by odometry, which drifts from the truth
/// by a few centimetres over a room; a true position this much beyond the
/// goal tolerance still counts as arrived (m).
const ODOMETRY_SLACK_M: f64 = 0.15;

/// How long the demo waits for the simulated base to come up (its modules
/// boot in 0.1 s).
const BASE_READY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

/// Runs the demo to the end of the input; call inside tokio.
pub async fn run(options: DemoOptions) -> Result<DemoOutcome, DemoError> {
    let robot_config = ServeConfig {
        listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        dial: None,
        ..options.robot
    };
    let settings = robot_config.settle()?;
    let scenario: Scenario = settings
        .backend
        .scenario()
        .ok_or_else(|| ConfigError::Invalid {
            field: "backend",
            why: "the demo drives a simulated robot: `sim` or `sim-can`".into(),
        })?
        .clone();
    // A device is opened before anything else starts, so that its errors come first.
    let dashboard = options.web_listen.map(|_| Dashboard::new());
    let opened = crate::web::input::open(&options.input, dashboard.as_ref(), |spec| {
        input::open_with_haptics(spec, Some(&scenario), &options.devices)
    })?;
    let source: Box<dyn input::InputSource> = match options.interrupt {
        Some(flag) => Box::new(input::Interruptible::new(opened.input, flag)),
        None => opened.input,
    };
    let haptic = opened.haptic.unwrap_or_else(|| Box::new(TerminalIndicator::default()));

    let _server = match (options.web_listen, &dashboard) {
        (Some(addr), Some(d)) => Some(crate::web::start(addr, d.clone()).await?),
        _ => None,
    };

    let ca = Authority::new("teleop demo CA")?;
    let identity = |name: &str| Identity::issued(&ca, name).map_err(|e| DemoError::Identity(e.to_string()));
    // One file for both sides: the robot's loop and the operator's
    // session share the recorder.
    let recorder = match &options.record {
        Some(path) => Some(Recorder::create(path, RecordOptions::default())?),
        None => None,
    };
    let robot = serve::start_recording(
        &settings,
        &identity(&settings.robot_name)?,
        serve::backend(&settings)?,
        recorder.clone(),
    )?;
    let addr = robot
        .local_addr
        .ok_or_else(|| DemoError::Identity("robot has no address".into()))?;
    // A CAN base's modules boot for a moment, a base fault after which the
    // deadman must be released once; an input that holds it from the start
    // (a route, a model, a script) would then never move the robot. The
    // operator connects once the base is well, as it would to a robot that
    // has been running for a while.
    let mut telemetry = robot.telemetry.clone();
    let ready = telemetry.wait_for(|t| t.t_s > 0.0 && t.base.as_ref().is_none_or(|b| b.faults.is_empty()));
    if tokio::time::timeout(BASE_READY_TIMEOUT, ready).await.is_err() {
        let faults = robot.telemetry.borrow().base.as_ref().map(|b| b.faults.clone());
        let _ = robot.shutdown().await;
        return Err(DemoError::BaseNotReady(format!("{faults:?}")));
    }

    let drove = drive(DriveOptions {
        dial: Dial::Connect {
            addr,
            server_name: settings.robot_name.clone(),
        },
        identity: identity("operator")?,
        client_name: "demo operator".into(),
        role: Role::Controller,
        input: source,
        haptic,
        haptics: HapticConfig::default(),
        status_line: options.status_line,
        time_limit_s: options.time_limit_s,
        delay_shaping: None,
        view: SharedView::default(),
        dashboard,
        record: recorder.clone(),
    })
    .await;
    let truth = robot.telemetry.borrow().truth;
    let loop_report = robot.shutdown().await.ok_or(DemoError::LoopPanicked)?;
    // The robot's loop has finished it; this gives its counts.
    let record = recorder.map(|r| r.finish());
    let report = drove?;

    let goal = scenario
        .operator
        .waypoints
        .last()
        .copied()
        .unwrap_or(scenario.robot.start);
    let position = truth.map_or(scenario.robot.start, |t| Point2::from(t.translation.vector));
    let distance = (position - goal).norm();
    Ok(DemoOutcome {
        scenario: scenario.name.clone(),
        reached_goal: distance <= scenario.operator.goal_tolerance_m + ODOMETRY_SLACK_M,
        distance_to_goal_m: distance,
        operator: report,
        robot: loop_report,
        record,
    })
}
