//! What the robot does with sessions and datagrams it should not trust, end
//! to end over loopback QUIC: a second controller, observers, garbage,
//! truncated, oversized and non-finite messages, duplicated, reordered and
//! late commands. Protects against a daemon that applies anything but the
//! newest valid command from the lease holder, or drops the session for it.

use std::time::{Duration, Instant};

use operator_station::drive::DriveError;
use robot_daemon::serve::RobotHandle;
use teleop_protocol::Role;
use teleop_protocol::codec;
use teleop_protocol::operator_to_robot as up;
use teleop_protocol::robot_to_operator::{Reject, Status};
use teleop_tests::{OPEN_FLOOR, Pki, RawSession, Recorder, forward, settings, speed, start_robot};

async fn open_floor_robot(pki: &Pki) -> anyhow::Result<RobotHandle> {
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    start_robot(pki, &settings(&path, |_| {})?)
}

/// Microseconds on a clock started by the test: the operator's clock.
fn micros(start: Instant) -> u64 {
    start.elapsed().as_micros() as u64
}

const FEEDBACK_WAIT: Duration = Duration::from_secs(2);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_controller_is_refused_naming_the_holder_and_may_observe() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let first = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;

    let refused = RawSession::open(&pki, &robot, "second", Role::Controller).await.err();
    match refused.as_ref().and_then(|e| e.downcast_ref::<DriveError>()) {
        Some(DriveError::Rejected(Reject::LeaseHeld { holder })) => assert_eq!(holder, "operator"),
        other => panic!("expected LeaseHeld, got {other:?}"),
    }

    let observer = RawSession::open(&pki, &robot, "second", Role::Observer).await?;
    assert_eq!(observer.session.welcome.role, Role::Observer);
    let f = observer.feedback(FEEDBACK_WAIT).await?;
    assert!(f.status.has(Status::CONTROLLED), "{:?}", f.status);
    assert_eq!(f.ranges.len(), 16);

    // An observer's commands are refused and move nothing.
    let t0 = Instant::now();
    for seq in 1..=20 {
        observer.command(forward(seq, micros(t0), 0.5))?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let now = robot.telemetry.borrow().clone();
    assert!(
        now.feedback.counters.commands_rejected >= 20,
        "{:?}",
        now.feedback.counters
    );
    assert_eq!(now.feedback.counters.commands_applied, 0);
    assert_eq!(speed(&now), 0.0);
    assert!(observer.is_open(), "the observer was dropped for sending commands");

    // The lease is free again once its holder leaves.
    first.close();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let next = RawSession::open(&pki, &robot, "second", Role::Controller).await?;
    assert_eq!(next.session.welcome.role, Role::Controller);
    next.close();
    observer.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_truncated_oversized_and_nan_are_counted_and_ignored() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let raw = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let recorder = Recorder::start(&robot);
    let t0 = Instant::now();

    let valid = codec::encode(&up::Datagram::Command(forward(1, micros(t0), 0.5)), 1024)?;
    let mut oversized = valid.clone();
    oversized.resize(1100, 0);
    assert!(raw.session.connection.max_datagram_size().unwrap_or(0) >= 1100);
    raw.bytes(vec![0xff; 7])?;
    raw.bytes(valid[..valid.len() - 3].to_vec())?;
    raw.bytes(oversized)?;
    let mut nan = forward(2, micros(t0), 0.5);
    nan.v_d[1] = f64::NAN;
    raw.command(nan)?;
    let mut huge = forward(3, micros(t0), 0.5);
    huge.v_d[0] = 1e9;
    raw.command(huge)?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let before = robot.telemetry.borrow().clone();
    assert_eq!(
        before.feedback.counters.undecodable, 3,
        "{:?}",
        before.feedback.counters
    );
    assert_eq!(
        before.feedback.counters.commands_rejected, 2,
        "{:?}",
        before.feedback.counters
    );
    assert_eq!(speed(&before), 0.0, "moved on bad input");
    assert!(raw.is_open(), "session dropped for bad input");

    // Valid commands still work on the same session.
    for seq in 10..60 {
        raw.command(forward(seq, micros(t0), 0.5))?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    raw.feedback(FEEDBACK_WAIT).await?;
    let f = robot.telemetry.borrow().feedback.clone();
    let log = recorder.finish().await;
    let top = log.iter().map(speed).fold(0.0, f64::max);
    assert!(
        top > 0.3 && top <= 0.5 + 1e-9,
        "top speed {top:.3} for a 0.5 m/s command"
    );
    assert_eq!(f.counters.commands_applied, 50);
    raw.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicated_reordered_and_late_commands_are_never_applied() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let raw = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let recorder = Recorder::start(&robot);
    let t0 = Instant::now();

    let backward = |seq: u64, sent: u64| up::Command {
        v_d: [-0.4, 0.0],
        x_d: [-0.02, 0.0],
        ..forward(seq, sent, 0.4)
    };
    let mut stale_sent = 0;
    for seq in (100..150).step_by(2) {
        raw.command(forward(seq, micros(t0), 0.4))?;
        // A duplicate of it, and an older one that asks to reverse.
        raw.command(forward(seq, micros(t0), 0.4))?;
        raw.command(backward(seq - 1, micros(t0)))?;
        stale_sent += 2;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    // Newer seq, but sent a second before the rest: late, not applied.
    let late_sent = micros(t0).saturating_sub(1_000_000);
    raw.command(backward(1000, late_sent))?;
    stale_sent += 1;
    tokio::time::sleep(Duration::from_millis(100)).await;
    raw.feedback(FEEDBACK_WAIT).await?;
    let f = robot.telemetry.borrow().feedback.clone();
    let log = recorder.finish().await;

    assert_eq!(f.counters.commands_rejected, stale_sent, "{:?}", f.counters);
    assert_eq!(f.counters.commands_applied, 25);
    assert!(log.iter().all(|t| t.feedback.twist[0] >= 0.0), "the robot reversed");
    let echoed: Vec<u64> = log.iter().filter_map(|t| t.feedback.echo.map(|e| e.seq)).collect();
    assert!(echoed.windows(2).all(|w| w[0] <= w[1]), "echoed seq went backwards");
    assert!(echoed.iter().all(|s| s % 2 == 0), "an odd (stale) seq was applied");
    assert!(log.iter().map(speed).fold(0.0, f64::max) > 0.2, "never drove");
    raw.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}
