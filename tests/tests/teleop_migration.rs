//! A robot on a mobile network: it cannot accept connections, so it dials
//! the listening operator station, and its address changes mid-drive (QUIC
//! connection migration). Protects against sessions tied to who dialled or
//! to the robot's first address.

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use nalgebra::Point2;
use operator_station::drive::{Dial, DriveOptions, drive_on};
use operator_station::haptics::TerminalIndicator;
use operator_station::input::RouteInput;
use operator_station::link::HapticConfig;
use sim_robot::scenario::Scenario;
use teleop_protocol::Role;
use teleop_tests::{Pki, scenario, settings, start_robot};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_that_dials_out_and_changes_address_mid_drive_keeps_its_session() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = scenario("fig11");
    let mut fig11 = Scenario::load(&path)?;
    fig11.operator.speed_mps = 0.6;

    let operator = pki
        .identity("operator")?
        .endpoint(SocketAddr::from(([127, 0, 0, 1], 0)))?;
    let listening = operator.local_addr()?;
    let robot = start_robot(
        &pki,
        &settings(&path, |c| {
            c.listen = None;
            c.dial = Some(listening);
            c.dial_name = Some("operator".into());
        })?,
    )?;
    assert_eq!(robot.local_addr, None, "a dialling robot does not listen");
    let first_addr = robot.endpoint().local_addr()?;

    let drive = tokio::spawn(async move {
        let report = drive_on(
            &operator,
            DriveOptions {
                dial: Dial::Listen { addr: listening },
                identity: pki.identity("operator")?,
                client_name: "operator".into(),
                role: Role::Controller,
                input: Box::new(RouteInput::new(&fig11)),
                haptic: Box::new(TerminalIndicator::default()),
                haptics: HapticConfig::default(),
                status_line: false,
                time_limit_s: Some(60.0),
                delay_shaping: None,
                view: Default::default(),
                dashboard: None,
                record: None,
            },
        )
        .await;
        operator.close(0u32.into(), b"done");
        anyhow::Ok((report?, fig11, pki))
    });

    // Mid-drive, the robot's network changes: a new socket, a new port.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let before = robot.telemetry.borrow().feedback.counters.commands_applied;
    assert!(before > 50, "not driving before the move: {before} commands");
    robot.endpoint().rebind(UdpSocket::bind("127.0.0.1:0")?)?;
    let second_addr = robot.endpoint().local_addr()?;
    assert_ne!(first_addr.port(), second_addr.port());

    let (report, fig11, _pki) = drive.await??;
    let end = robot.telemetry.borrow().clone();
    robot.shutdown().await.expect("loop ran");

    let goal = fig11.operator.waypoints[0];
    let off = (Point2::from(end.truth.expect("simulated").translation.vector) - goal).norm();
    assert!(off < 0.4, "ended {off:.2} m from the goal");
    // One session throughout: its commands kept being applied after the move.
    assert!(
        end.feedback.counters.commands_applied > before + 100,
        "{:?}",
        end.feedback.counters
    );
    assert_eq!(report.commands_applied, end.feedback.counters.commands_applied);
    assert!(
        report.watchdog_tripped_s < 0.5,
        "the move stopped the robot for {} s",
        report.watchdog_tripped_s
    );
    assert_eq!(report.contacts, 0);
    Ok(())
}
