//! End to end on loopback QUIC with mutual TLS from `certs init` files: an
//! operator drives the simulated robot to its goal and feels its
//! obstacles; a timed stick script moves it as scripted. Protects against a
//! session that connects but does not drive, or drives into things.

use std::time::Duration;

use nalgebra::Point2;
use operator_station::drive::{DriveOptions, drive};
use operator_station::haptics::TerminalIndicator;
use operator_station::input::{RouteInput, ScriptInput};
use operator_station::link::HapticConfig;
use sim_robot::scenario::Scenario;
use teleop_protocol::Role;
use teleop_tests::{Pki, dial, scenario, settings, start_robot};

fn options(pki: &Pki, robot: &robot_daemon::serve::RobotHandle) -> anyhow::Result<DriveOptions> {
    Ok(DriveOptions {
        dial: dial(robot),
        identity: pki.identity("operator")?,
        client_name: "operator".into(),
        role: Role::Controller,
        input: Box::new(ScriptInput::parse("t_s,x,y,deadman\n0,0,0,0\n", "-".as_ref())?),
        haptic: Box::new(TerminalIndicator::default()),
        haptics: HapticConfig::default(),
        status_line: false,
        time_limit_s: Some(60.0),
        delay_shaping: None,
        view: Default::default(),
        dashboard: None,
        record: None,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn route_drives_fig11_to_its_goal_over_quic_without_contact() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = scenario("fig11");
    let mut fig11 = Scenario::load(&path)?;
    // 0.6 m/s so the run takes 15 s, not the seed's 50.
    fig11.operator.speed_mps = 0.6;
    let robot = start_robot(&pki, &settings(&path, |_| {})?)?;
    let report = drive(DriveOptions {
        input: Box::new(RouteInput::new(&fig11)),
        ..options(&pki, &robot)?
    })
    .await?;
    let truth = robot.telemetry.borrow().truth.expect("the simulator knows the truth");
    let robot_report = robot.shutdown().await.expect("loop ran");

    let goal = fig11.operator.waypoints[0];
    let off = (Point2::from(truth.translation.vector) - goal).norm();
    assert!(off < 0.4, "robot ended {off:.2} m from the goal");
    assert_eq!(report.contacts, 0, "contact in fig11: {report:?}");
    assert!(report.feedback_received > 100, "{report:?}");
    // On a loaded machine a command can arrive later than command_timeout
    // and be refused as late; nearly all must apply.
    assert!(
        report.commands_applied > 100 && report.commands_applied * 20 >= report.commands_sent * 19,
        "{report:?}"
    );
    assert!(report.rtt_ms.count > 50 && report.rtt_ms.p50 > 0.0, "{report:?}");
    // The two cylinders were felt.
    assert!(report.peak_force_n > 1.0, "no force fed back: {report:?}");
    assert!(report.loss_down < 0.05 && report.loss_up < 0.05, "{report:?}");
    assert_eq!(robot_report.counters.undecodable, 0);
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_stick_script_moves_the_robot_forward_then_stops_it() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, teleop_tests::OPEN_FLOOR)?;
    let robot = start_robot(&pki, &settings(&path, |_| {})?)?;
    // Half stick forward for 2 s (0.6 m/s at full scale 1.2), deadman
    // released for the last second.
    let script = ScriptInput::parse(
        "t_s,x,y,deadman\n0,0.5,0,1\n2,0.5,0,0\n3,0,0,0\n",
        "script.csv".as_ref(),
    )?;
    let report = drive(DriveOptions {
        input: Box::new(script),
        ..options(&pki, &robot)?
    })
    .await?;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let end = robot.telemetry.borrow().clone();
    robot.shutdown().await.expect("loop ran");

    let x = end.truth.expect("simulated").translation.x;
    // 2 s at up to 0.6 m/s after accelerating at 1.5 m/s², then braking.
    assert!(x > 0.6 && x < 1.6, "travelled {x:.2} m");
    assert!(
        end.feedback.twist[0].abs() < 1e-3,
        "still moving: {:?}",
        end.feedback.twist
    );
    assert!(report.commands_sent >= 50, "{report:?}");
    Ok(())
}
