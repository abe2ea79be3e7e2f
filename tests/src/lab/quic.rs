//! The quic link mode: the robot daemon in a child process (this binary's
//! hidden `robot` command, which runs `robot-daemon serve`'s code with the
//! impairment beneath its QUIC socket, both directions), the operator
//! station in this process with the same operator model as the sim mode,
//! over loopback, in real time. The child writes the true path it drove; the
//! parent scores it with the sim mode's metrics.

use std::io::{BufRead, BufReader, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Point2, Vector2};
use operator_station::delay::DelayShaping;
use operator_station::drive::{Dial, DriveOptions, drive};
use operator_station::haptics::HapticSink;
use operator_station::input::ModelInput;
use operator_station::link::{HapticConfig, Torque};
use robot_daemon::serve::config::ServeConfig;
use robot_daemon::serve::{self, RobotHandle};
use serde::{Deserialize, Serialize};
use teleop_protocol::Role;
use teleop_protocol::quic::Identity;

use super::metrics::{PathMetrics, RunMetrics, TorqueMetrics};
use super::sim::RunOutcome;
use super::{LabError, RunSpec};

/// What the child prints once it listens.
const READY: &str = "LISTENING ";
/// How long the child may take to start.
const START_TIMEOUT: Duration = Duration::from_secs(20);
/// Slack on the goal tolerance for odometry drift (m), as in the sim mode.
const GOAL_SLACK_M: f64 = 0.25;

/// One sample of the robot's true state, as the child records it.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct TruthRow {
    /// Robot clock (s).
    pub t: f64,
    /// True x (m).
    pub x: f64,
    /// True y (m).
    pub y: f64,
    /// Contact onsets so far.
    pub contacts: u32,
}

/// The child side: serve with `flags` until stdin closes, recording the
/// truth to `truth` as CSV. Prints `LISTENING addr` on stdout when ready.
pub async fn serve_child(flags: ServeConfig, truth: &Path) -> anyhow::Result<()> {
    let settings = flags.settle()?;
    let identity = Identity::load(&settings.certs, &settings.robot_name)?;
    let backend = serve::backend(&settings)?;
    let robot: RobotHandle = serve::start(&settings, &identity, backend)?;
    let addr = robot
        .local_addr
        .ok_or_else(|| anyhow::anyhow!("the robot must listen (--listen)"))?;
    println!("{READY}{addr}");
    std::io::stdout().flush()?;
    let rows = Arc::new(Mutex::new(Vec::<TruthRow>::new()));
    let mut telemetry = robot.telemetry.clone();
    let recorder = {
        let rows = rows.clone();
        tokio::spawn(async move {
            while telemetry.changed().await.is_ok() {
                let t = telemetry.borrow_and_update().clone();
                if let (Some(pose), Ok(mut rows)) = (t.truth, rows.lock()) {
                    rows.push(TruthRow {
                        t: t.t_s,
                        x: pose.translation.x,
                        y: pose.translation.y,
                        contacts: t.feedback.counters.contacts,
                    });
                }
            }
        })
    };
    // The parent closes our stdin when the operator is done (or dies).
    tokio::task::spawn_blocking(|| {
        let mut sink = String::new();
        let _ = std::io::stdin().read_line(&mut sink);
    })
    .await?;
    let _ = robot.shutdown().await;
    recorder.abort();
    let rows = rows.lock().map_err(|_| anyhow::anyhow!("recorder panicked"))?.clone();
    let mut w = csv::Writer::from_path(truth)?;
    for row in rows {
        w.serialize(row)?;
    }
    w.flush()?;
    Ok(())
}

/// τ_b as rendered, for the oscillation metric.
struct RecordingSink(Arc<Mutex<TorqueMetrics>>);

impl HapticSink for RecordingSink {
    fn render(&mut self, torque: &Torque) {
        if let Ok(mut m) = self.0.lock() {
            m.observe(Vector2::from(torque.tau));
        }
    }

    fn release(&mut self) {}
}

/// The child process; killed if still running when dropped.
struct RobotChild {
    child: Child,
}

impl Drop for RobotChild {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Runs `spec` in real time with the robot in a child process started from
/// `exe` (this binary). Call inside tokio.
pub async fn run(spec: &RunSpec, exe: &Path, scenario_file: Option<&Path>) -> Result<RunOutcome, LabError> {
    let wall = Instant::now();
    let err = |what: &str, e: &dyn std::fmt::Display| LabError::Quic(format!("{what}: {e}"));
    let dir = tempfile::tempdir().map_err(|e| err("temporary directory", &e))?;
    let certs = dir.path().join("certs");
    teleop_protocol::certs::init_dir(&certs, "robot", &["operator".into()]).map_err(|e| err("certificates", &e))?;
    let truth_path = dir.path().join("truth.csv");
    let mut args: Vec<String> = vec![
        "robot".into(),
        "--truth".into(),
        truth_path.display().to_string(),
        "--certs".into(),
        certs.display().to_string(),
        "--listen".into(),
        "127.0.0.1:0".into(),
        "--seed".into(),
        spec.seed.to_string(),
        "--autonomous-avoidance".into(),
        spec.condition.autonomy().to_string(),
        "--netem-seed".into(),
        spec.seed.to_string(),
    ];
    if let Some(path) = scenario_file {
        args.extend(["--scenario".into(), path.display().to_string()]);
    }
    if !spec.impairment.up.is_none() {
        args.extend(["--netem-up".into(), spec.impairment.up.to_string()]);
    }
    if !spec.impairment.down.is_none() {
        args.extend(["--netem-down".into(), spec.impairment.down.to_string()]);
    }
    let child = Command::new(exe)
        .args(&args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .env("RUST_LOG", "warn")
        .spawn()
        .map_err(|e| err(&format!("cannot start {}", exe.display()), &e))?;
    let mut robot = RobotChild { child };
    let addr = wait_ready(&mut robot.child)?;

    let identity = Identity::load(&certs, "operator").map_err(|e| err("operator identity", &e))?;
    let torque = Arc::new(Mutex::new(TorqueMetrics::default()));
    let haptics = HapticConfig {
        k_b: if spec.condition.force() {
            HapticConfig::default().k_b
        } else {
            0.0
        },
        ..HapticConfig::default()
    };
    let report = drive(DriveOptions {
        dial: Dial::Connect {
            addr,
            server_name: "robot".into(),
        },
        identity,
        client_name: "lab".into(),
        role: Role::Controller,
        input: Box::new(ModelInput::new(&spec.scenario, spec.operator, spec.seed)),
        haptic: Box::new(RecordingSink(torque.clone())),
        haptics,
        status_line: false,
        time_limit_s: Some(spec.time_limit_s),
        delay_shaping: spec.remedy.then(DelayShaping::default),
    })
    .await
    .map_err(|e| err("drive", &e))?;

    // Closing stdin tells the child to stop and write its truth.
    drop(robot.child.stdin.take());
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        match robot.child.try_wait() {
            Ok(Some(status)) if status.success() => break,
            Ok(Some(status)) => return Err(err("robot child", &status)),
            Ok(None) if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(50)).await,
            Ok(None) => return Err(err("robot child", &"did not exit 15 s after the operator finished")),
            Err(e) => return Err(err("robot child", &e)),
        }
    }
    let truth = read_truth(&truth_path)?;

    let scenario = &*spec.scenario;
    let world = scenario.world();
    let radius = scenario.robot.radius_m;
    let mut route = vec![scenario.start_pose().translation.vector.into()];
    route.extend(scenario.operator.waypoints.iter().copied());
    let mut path_metrics = PathMetrics::new(&route);
    let mut path = Vec::new();
    let mut contacts = Vec::new();
    let mut last_contacts = 0;
    for (i, row) in truth.iter().enumerate() {
        let p = Point2::new(row.x, row.y);
        path_metrics.observe(p, world.clearance(p, radius, row.t));
        if i % 10 == 0 {
            path.push(p);
        }
        if row.contacts > last_contacts {
            contacts.push(p);
            last_contacts = row.contacts;
        }
    }
    let goal = *scenario.operator.waypoints.last().unwrap_or(&Point2::origin());
    let end = truth.last().map_or(Point2::origin(), |r| Point2::new(r.x, r.y));
    let distance_to_goal_m = (end - goal).norm();
    // The operator model let go before the time limit: it believed it had arrived.
    let finished = report.duration_s < spec.time_limit_s - 0.5;
    let reached_goal = finished && distance_to_goal_m <= scenario.operator.goal_tolerance_m + GOAL_SLACK_M;
    let (torque_variation_per_s, torque_reversals_per_min, peak_torque) =
        torque.lock().map(|m| m.summary(report.duration_s)).unwrap_or_default();
    let metrics = RunMetrics {
        mode: "quic",
        scenario: scenario.name.clone(),
        condition: spec.condition.name().into(),
        operator: spec.operator.name.into(),
        impairment: spec.impairment.label.clone(),
        nominal_rtt_ms: spec.impairment.rtt_ms,
        up: spec.impairment.up.to_string(),
        down: spec.impairment.down.to_string(),
        seed: spec.seed,
        remedy: spec.remedy,
        reached_goal,
        time_to_goal_s: reached_goal.then_some(report.duration_s),
        distance_to_goal_m,
        collisions: last_contacts,
        min_clearance_m: path_metrics.min_clearance_m,
        path_length_m: path_metrics.length_m,
        tracking_rmse_m: path_metrics.tracking_rmse_m(),
        rtt_p50_ms: report.rtt_ms.p50,
        rtt_p99_ms: report.rtt_ms.p99,
        command_age_p50_ms: None,
        command_age_p99_ms: None,
        loss_up: report.loss_up,
        loss_down: report.loss_down,
        watchdog_s: report.watchdog_tripped_s,
        commands_rejected: report.commands_rejected,
        torque_variation_per_s,
        torque_reversals_per_min,
        peak_torque,
        peak_force_n: report.peak_force_n,
        duration_s: report.duration_s,
        wall_ms: wall.elapsed().as_secs_f64() * 1e3,
    };
    Ok(RunOutcome {
        metrics,
        trace: Vec::new(),
        path,
        contacts,
    })
}

fn wait_ready(child: &mut Child) -> Result<SocketAddr, LabError> {
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| LabError::Quic("robot child has no stdout".into()))?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx
        .recv_timeout(START_TIMEOUT)
        .map_err(|_| LabError::Quic(format!("robot child not listening after {} s", START_TIMEOUT.as_secs())))?;
    line.trim()
        .strip_prefix(READY)
        .and_then(|a| a.parse().ok())
        .ok_or_else(|| LabError::Quic(format!("robot child said `{}` instead of its address", line.trim())))
}

fn read_truth(path: &PathBuf) -> Result<Vec<TruthRow>, LabError> {
    let mut r = csv::Reader::from_path(path).map_err(|e| LabError::Quic(format!("{}: {e}", path.display())))?;
    r.deserialize()
        .collect::<Result<Vec<TruthRow>, _>>()
        .map_err(|e| LabError::Quic(format!("{}: {e}", path.display())))
}
