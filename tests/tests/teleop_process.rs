//! Process deaths and signals, with real processes: this test binary runs
//! itself again as the operator station or the robot daemon (the `child_*`
//! tests, ignored unless a parent starts them).
//!
//! Protects against a robot that keeps driving when its operator's process
//! is killed mid-drive, and a daemon that exits on Ctrl-C with the base
//! still moving, even while an operator keeps pushing.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use operator_station::drive::{Dial, DriveOptions, drive};
use operator_station::haptics::TerminalIndicator;
use operator_station::input::ScriptInput;
use operator_station::link::HapticConfig;
use robot_daemon::serve;
use teleop_protocol::Role;
use teleop_protocol::quic::Identity;
use teleop_protocol::robot_to_operator::Status;
use teleop_tests::{OPEN_FLOOR, Pki, RawSession, Recorder, forward, settings, speed, start_robot};

const CHILD: &str = "TELEOP_TEST_CHILD";
const ADDR: &str = "TELEOP_TEST_ADDR";
const CERTS: &str = "TELEOP_TEST_CERTS";
const SCENARIO: &str = "TELEOP_TEST_SCENARIO";

/// Kills the child if a test fails before it does.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `test` of this binary as a child process; its stderr goes to `log`.
fn spawn_child(test: &str, env: &[(&str, String)], log: &std::path::Path) -> anyhow::Result<Reaped> {
    let mut cmd = Command::new(std::env::current_exe()?);
    cmd.args(["--exact", test, "--ignored", "--nocapture", "--test-threads=1"])
        .env(CHILD, test)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log)?);
    for (k, v) in env {
        cmd.env(k, v);
    }
    Ok(Reaped(cmd.spawn()?))
}

fn env_path(name: &str) -> anyhow::Result<PathBuf> {
    Ok(std::env::var(name)?.into())
}

#[test]
#[ignore = "the operator process of operator_killed_mid_drive"]
fn child_operator() -> anyhow::Result<()> {
    anyhow::ensure!(
        std::env::var(CHILD).as_deref() == Ok("child_operator"),
        "run by its parent test only"
    );
    let addr: SocketAddr = std::env::var(ADDR)?.parse()?;
    let identity = Identity::load(&env_path(CERTS)?, "operator")?;
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async {
        let script = ScriptInput::parse("t_s,x,y,deadman\n0,0.8,0,1\n120,0.8,0,1\n", "forward.csv".as_ref())?;
        drive(DriveOptions {
            dial: Dial::Connect {
                addr,
                server_name: "robot".into(),
            },
            identity,
            client_name: "doomed".into(),
            role: Role::Controller,
            input: Box::new(script),
            haptic: Box::new(TerminalIndicator::default()),
            haptics: HapticConfig::default(),
            status_line: false,
            time_limit_s: Some(120.0),
            delay_shaping: None,
            view: Default::default(),
            dashboard: None,
            record: None,
        })
        .await?;
        Ok(())
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_killed_mid_drive_the_robot_stops_within_timeout_plus_braking() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let settings = settings(&path, |_| {})?;
    let robot = start_robot(&pki, &settings)?;
    let addr = robot.local_addr.expect("listens");
    let recorder = Recorder::start(&robot);
    let mut child = spawn_child(
        "child_operator",
        &[(ADDR, addr.to_string()), (CERTS, pki.dir().display().to_string())],
        &pki.scratch("operator.log"),
    )?;

    // Wait until the robot cruises under the child's commands.
    let deadline = Instant::now() + Duration::from_secs(20);
    while speed(&robot.telemetry.borrow()) < 0.5 {
        anyhow::ensure!(Instant::now() < deadline, "the child never got the robot moving");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    child.0.kill()?;
    let _ = child.0.wait();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let log = recorder.finish().await;
    let report = robot.shutdown().await.expect("loop ran");

    // The newest command the robot applied, and when it arrived (robot clock).
    let last = log
        .iter()
        .rev()
        .find_map(|t| t.feedback.echo.map(|e| (t, e)))
        .expect("commands arrived");
    let arrived_s = last.0.t_s - last.1.hold_us as f64 * 1e-6;
    // The robot keeps accelerating until the watchdog trips: brake from
    // the fastest it went after the last command.
    let cruising = log.iter().filter(|t| t.t_s >= arrived_s).map(speed).fold(0.0, f64::max);
    let stopped = log
        .iter()
        .find(|t| t.t_s > arrived_s && speed(t) < 1e-3 && t.feedback.twist[1].abs() < 1e-3)
        .expect("the robot never stopped");
    let brake = settings.brake_decel_mps2.min(settings.profile.limits.max_accel_mps2);
    // The watchdog trips on the first servo period past the timeout and the
    // stop shows one period after the last decrement; each of those two
    // periods may start late, by at most the worst lateness of this run
    // (a loaded 2-core machine: tens of ms).
    let period_s = settings.profile.servo_period_s;
    let late_s = report.start_lateness_us.max as f64 * 1e-6;
    // The test's recorder may miss samples when its task runs late: the
    // stop may have shown up to the longest such gap earlier than seen,
    // and the peak speed (still accelerating) been that gap's worth higher.
    let missed_s = log
        .windows(2)
        .filter(|w| w[1].t_s > arrived_s && w[0].t_s <= stopped.t_s)
        .map(|w| w[1].t_s - w[0].t_s - period_s)
        .fold(0.0, f64::max);
    let accel = settings.profile.limits.max_accel_mps2;
    let slack_s = 2.0 * (period_s + late_s) + missed_s * (1.0 + accel / brake);
    let allowed = settings.command_timeout_s + cruising / brake + slack_s;
    let took = stopped.t_s - arrived_s;
    assert!(cruising > 0.5, "was not cruising: {cruising:.2} m/s");
    assert!(
        took <= allowed,
        "stopped {took:.3} s after the last command; allowed {allowed:.3} s (timeout {} s + {cruising:.2} m/s at {brake} m/s² + 2 × ({period_s} s period + {late_s:.3} s worst lateness) + {missed_s:.3} s unrecorded)",
        settings.command_timeout_s
    );
    assert!(
        stopped.feedback.status.has(Status::WATCHDOG),
        "{:?}",
        stopped.feedback.status
    );
    // And it stays stopped.
    assert!(log.iter().filter(|t| t.t_s > stopped.t_s).all(|t| speed(t) < 1e-3));
    Ok(())
}

#[test]
#[ignore = "the robot daemon process of ctrl_c_stops_the_robot_before_the_daemon_exits"]
fn child_robot() -> anyhow::Result<()> {
    anyhow::ensure!(
        std::env::var(CHILD).as_deref() == Ok("child_robot"),
        "run by its parent test only"
    );
    let settings = settings(&env_path(SCENARIO)?, |_| {})?;
    let identity = Identity::load(&env_path(CERTS)?, "robot")?;
    let runtime = tokio::runtime::Runtime::new()?;
    runtime.block_on(async {
        let robot = serve::start(&settings, &identity, serve::backend(&settings)?)?;
        println!("{}", robot.local_addr.expect("listens"));
        // What `robot-daemon serve` runs after starting.
        serve::until_signal(robot).await?;
        Ok(())
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ctrl_c_stops_the_robot_before_the_daemon_exits() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let mut child = spawn_child(
        "child_robot",
        &[
            (SCENARIO, path.display().to_string()),
            (CERTS, pki.dir().display().to_string()),
        ],
        &pki.scratch("robot.log"),
    )?;
    let stdout = child.0.stdout.take().expect("piped");
    // libtest may print `test child_robot ... ` on the same line first. The
    // reader drains the rest, or libtest's later writes break the pipe.
    let (found, address) = tokio::sync::oneshot::channel();
    std::thread::spawn(move || {
        let mut found = Some(found);
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(addr) = line
                .split_whitespace()
                .last()
                .and_then(|w| w.parse::<SocketAddr>().ok())
                && let Some(tx) = found.take()
            {
                let _ = tx.send(addr);
            }
        }
    });
    let addr = tokio::time::timeout(Duration::from_secs(20), address)
        .await
        .map_err(|_| anyhow::anyhow!("the robot child printed no address within 20 s"))?
        .map_err(|_| anyhow::anyhow!("the robot child exited without printing its address"))?;

    let endpoint = pki.identity("operator")?.endpoint("127.0.0.1:0".parse()?)?;
    let dial = Dial::Connect {
        addr,
        server_name: "robot".into(),
    };
    let session = operator_station::drive::open(&endpoint, &dial, Role::Controller, "operator").await?;
    let raw = RawSession::from_session(session, endpoint);
    let t0 = Instant::now();
    let mut seq = 0;
    let mut send = |raw: &RawSession| -> anyhow::Result<()> {
        seq += 1;
        raw.command(forward(seq, t0.elapsed().as_micros() as u64, 0.8))
    };
    let mut cruising = 0.0;
    while t0.elapsed() < Duration::from_secs(3) {
        send(&raw)?;
        tokio::time::sleep(Duration::from_millis(20)).await;
        while let Ok(f) = raw.feedback(Duration::from_millis(1)).await {
            cruising = f.twist[0];
        }
    }
    assert!(cruising > 0.5, "not cruising before Ctrl-C: {cruising:.2} m/s");

    let pid = child.0.id();
    let status = Command::new("sh").args(["-c", &format!("kill -INT {pid}")]).status()?;
    anyhow::ensure!(status.success(), "cannot signal the child");
    // Keep pushing: the daemon must stop anyway.
    let feedback = raw
        .feedback_until_closed(Duration::from_secs(10), |raw| {
            if let Err(e) = send(raw) {
                anyhow::ensure!(!raw.is_open(), "a command failed on an open session: {e}");
            }
            Ok(())
        })
        .await?;
    let saw_shutdown = feedback.iter().any(|f| f.status.has(Status::SHUTTING_DOWN));
    let exit = child.0.wait()?;
    let last = feedback.last().expect("feedback after Ctrl-C");
    assert!(saw_shutdown, "no feedback said the daemon was shutting down");
    assert!(
        last.twist[0].abs() < 1e-3 && last.twist[1].abs() < 1e-3,
        "exited moving: {:?}",
        last.twist
    );
    assert!(last.status.has(Status::STOPPED), "{:?}", last.status);
    let log = std::fs::read_to_string(pki.scratch("robot.log")).unwrap_or_default();
    assert!(exit.success(), "daemon exit status {exit}; its stderr:\n{log}");
    Ok(())
}
