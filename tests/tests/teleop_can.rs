//! `robot-daemon serve` with `backend = "sim-can"`, end to end over loopback
//! QUIC: the operator's commands go through the supervisor, the CAN backend,
//! the in-process bus and the simulated drive module, and the robot moves.
//! Protects against a CAN path that works in its own tests but not in the
//! daemon (thread, clock, telemetry), and a base health report that never
//! reaches telemetry or the loop's final report.

use std::time::{Duration, Instant};

use robot_daemon::serve::config::BackendChoice;
use teleop_protocol::Role;
use teleop_protocol::robot_to_operator::Status;
use teleop_tests::{OPEN_FLOOR, Pki, RawSession, forward, settings, start_robot, until};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_drives_the_simulated_can_base_through_the_daemon() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    let mut settings = settings(&path, |c| c.backend = Some("sim-can".into()))?;
    assert!(settings.backend.is_simulated());
    // A stall of the loop on a loaded machine must not stop the drive by its
    // own command watchdog (which holds until the deadman is let go): that
    // is `robot-daemon`'s CAN tests' to check.
    match &mut settings.backend {
        BackendChoice::SimCan { base, .. } => base.drive_watchdog_s = 1.0,
        other => anyhow::bail!("sim-can settled as {other:?}"),
    }
    let robot = start_robot(&pki, &settings)?;
    let start = robot
        .telemetry
        .borrow()
        .truth
        .expect("the simulated base knows the truth");
    // The modules boot, then report operational: no fault after that.
    until(&robot, "free of base faults", Duration::from_secs(3), |t| {
        t.base.as_ref().is_some_and(|b| b.faults.is_empty())
    })
    .await?;

    let raw = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let clock = Instant::now();
    let micros = || clock.elapsed().as_micros() as u64;
    // Deadman released once (a base fault at boot asks for it), then held.
    let mut seq = 0;
    for _ in 0..5 {
        seq += 1;
        raw.command(teleop_protocol::operator_to_robot::Command {
            enable: false,
            ..forward(seq, micros(), 0.0)
        })?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let driving = async {
        loop {
            seq += 1;
            raw.command(forward(seq, micros(), 0.5))?;
            tokio::time::sleep(Duration::from_millis(20)).await;
            if clock.elapsed() > Duration::from_secs(4) {
                return anyhow::Ok(());
            }
        }
    };
    let moved = until(&robot, "moved 0.3 m", Duration::from_secs(4), |t| {
        t.truth
            .is_some_and(|p| (p.translation.vector - start.translation.vector).norm() > 0.3)
    });
    let (sent, reached) = tokio::join!(driving, moved);
    sent?;
    let reached = reached?;
    assert!(!reached.feedback.status.has(Status::BASE_FAULT));
    // The odometry (from the CAN encoders and gyro) follows the base.
    let odometry = reached.feedback.pose;
    let truth = reached.truth.expect("the simulated base knows the truth");
    let off = ((odometry[0] - truth.translation.x).powi(2) + (odometry[1] - truth.translation.y).powi(2)).sqrt();
    assert!(off < 0.05, "odometry {odometry:?}, truth {truth:?}");

    raw.close();
    let report = robot.shutdown().await.expect("the loop ran");
    let base = report.base.expect("the CAN backend reports at the end");
    assert!(base.counters.frames_received > 100, "{:?}", base.counters);
    assert!(base.counters.frames_sent > 100, "{:?}", base.counters);
    assert_eq!(base.counters.decode_errors, 0);
    Ok(())
}
