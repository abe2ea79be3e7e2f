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

use nalgebra::Point2;
use operator_station::drive::{Dial, DriveOptions, drive};
use operator_station::haptics::TerminalIndicator;
use operator_station::input::ModelInput;
use robot_daemon::core::supervisor::StopReason;
use robot_daemon::serve::config::ServeConfig;
use robot_daemon::serve::{self, RobotHandle};
use serde::{Deserialize, Serialize};
use teleop_protocol::Role;
use teleop_protocol::quic::Identity;

use super::metrics::{Observed, PathMetrics, RunMetrics};
use super::sim::RunOutcome;
use super::{LabError, RunSpec};

/// What the child prints once it listens.
const READY: &str = "LISTENING ";
/// How long the child may take to start.
const START_TIMEOUT: Duration = Duration::from_secs(20);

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
    /// The watchdog holds the robot stopped.
    pub watchdog: bool,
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
                        watchdog: t.stop == Some(StopReason::Watchdog),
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
        // The same models as the sim mode's for this seed.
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
    let (input, seen) = Observed::new(ModelInput::new(&spec.scenario, spec.operator, spec.seed));
    let report = drive(DriveOptions {
        dial: Dial::Connect {
            addr,
            server_name: "robot".into(),
        },
        identity,
        client_name: "lab".into(),
        role: Role::Controller,
        input: Box::new(input),
        haptic: Box::new(TerminalIndicator::default()),
        haptics: spec.haptics(),
        status_line: false,
        time_limit_s: Some(spec.time_limit_s),
        delay_shaping: spec.delay_shaping(),
        view: Default::default(),
        dashboard: None,
        record: None,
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
    let seen = seen.lock().map_err(|_| err("input recorder", &"poisoned"))?.clone();

    // Score the run up to the moment the operator let go (robot clock), as
    // the sim mode does; the stop and shutdown after it are not the run's.
    let scenario = &*spec.scenario;
    let end_robot_s = seen.finished_robot_s.unwrap_or(f64::INFINITY);
    let world = scenario.world();
    let radius = scenario.robot.radius_m;
    let mut path_metrics = PathMetrics::new(&super::route(scenario));
    let mut path = Vec::new();
    let mut contacts = Vec::new();
    let mut last_contacts = 0;
    let mut watchdog_s = 0.0;
    let mut end = None;
    for (i, pair) in truth.windows(2).enumerate() {
        let (row, next) = (pair[0], pair[1]);
        if row.t > end_robot_s {
            break;
        }
        let p = Point2::new(row.x, row.y);
        path_metrics.observe(p, world.clearance(p, radius, row.t));
        end = Some(p);
        if i % 10 == 0 {
            path.push(p);
        }
        if row.contacts > last_contacts {
            contacts.push(p);
            last_contacts = row.contacts;
        }
        if row.watchdog {
            watchdog_s += next.t - row.t;
        }
    }
    let goal = *scenario.operator.waypoints.last().unwrap_or(&Point2::origin());
    let distance_to_goal_m = end.map_or(f64::INFINITY, |p| (p - goal).norm());
    let finished = seen.finished_at_s.is_some();
    let reached_goal = super::reached(scenario, finished, distance_to_goal_m);
    let duration_s = seen.finished_at_s.unwrap_or(report.duration_s);
    let (torque_variation_per_s, torque_reversals_per_min, peak_torque) = seen.torque.summary(duration_s);
    let (_, force_reversals_per_min, _) = seen.force.summary(duration_s);
    let metrics = RunMetrics {
        reached_goal,
        time_to_goal_s: reached_goal.then_some(duration_s),
        distance_to_goal_m,
        collisions: last_contacts,
        min_clearance_m: path_metrics.min_clearance_m,
        path_length_m: path_metrics.length_m,
        tracking_rmse_m: path_metrics.tracking_rmse_m(),
        rtt_p50_ms: report.rtt_ms.p50,
        rtt_p99_ms: report.rtt_ms.p99,
        loss_up: report.loss_up,
        loss_down: report.loss_down,
        watchdog_s,
        commands_rejected: report.commands_rejected,
        torque_variation_per_s,
        torque_reversals_per_min,
        force_reversals_per_min,
        peak_torque,
        peak_force_n: report.peak_force_n,
        duration_s,
        wall_ms: wall.elapsed().as_secs_f64() * 1e3,
        ..RunMetrics::of("quic", spec)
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
