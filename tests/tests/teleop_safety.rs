//! What the robot does with sessions and datagrams it should not trust, end
//! to end over loopback QUIC: a second controller, observers, garbage,
//! truncated, oversized and non-finite messages, duplicated, reordered and
//! late commands, and a shutdown under a stick still pushed. Protects
//! against a daemon that applies anything but the newest valid command
//! from the lease holder, or drops the session for it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use operator_station::drive::DriveError;
use robot_daemon::core::supervisor::StopReason;
use robot_daemon::serve::RobotHandle;
use teleop_protocol::MAX_DATAGRAM_BYTES;
use teleop_protocol::Role;
use teleop_protocol::codec;
use teleop_protocol::operator_to_robot as up;
use teleop_protocol::quic::{read_message, write_message};
use teleop_protocol::robot_to_operator::{self as down, Reject, Status};
use teleop_tests::{OPEN_FLOOR, Pki, RawSession, Recorder, forward, settings, speed, start_robot, until};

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

    // An observer's commands are dropped at the network edge (counted) and
    // move nothing.
    let t0 = Instant::now();
    for seq in 1..=20 {
        observer.command(forward(seq, micros(t0), 0.5))?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let now = until(&robot, "the observer's commands counted", CONTROL_WAIT, |t| {
        t.feedback.counters.dropped >= 20
    })
    .await?;
    assert_eq!(now.feedback.counters.commands_applied, 0);
    assert_eq!(speed(&now), 0.0);
    assert!(observer.is_open(), "the observer was dropped for sending commands");

    // The lease is free again once its holder leaves.
    first.close();
    until(&robot, "the lease free", CONTROL_WAIT, |t| {
        !t.feedback.status.has(Status::CONTROLLED)
    })
    .await?;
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
    let before = until(&robot, "the bad input counted", CONTROL_WAIT, |t| {
        t.feedback.counters.undecodable + t.feedback.counters.commands_rejected >= 5
    })
    .await?;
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
    let rejected_before = before.feedback.counters.commands_rejected;
    let f = until(&robot, "the valid commands handled", CONTROL_WAIT, |t| {
        let c = &t.feedback.counters;
        c.commands_applied + c.commands_rejected - rejected_before >= 50
    })
    .await?
    .feedback;
    let log = recorder.finish().await;
    let top = log.iter().map(speed).fold(0.0, f64::max);
    assert!(
        top > 0.3 && top <= 0.5 + 1e-9,
        "top speed {top:.3} for a 0.5 m/s command"
    );
    // Every valid command was applied, or (on a loaded machine, delayed
    // past command_timeout between stamp and arrival) refused as late;
    // none vanished.
    let late = f.counters.commands_rejected - rejected_before;
    assert_eq!(f.counters.commands_applied + late, 50, "{:?}", f.counters);
    assert!(f.counters.commands_applied >= 40, "{:?}", f.counters);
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
        // One stamp for the three: the stale ones are never fresher.
        let now = micros(t0);
        raw.command(forward(seq, now, 0.4))?;
        // A duplicate of it, and an older one that asks to reverse.
        raw.command(forward(seq, now, 0.4))?;
        raw.command(backward(seq - 1, now))?;
        stale_sent += 2;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    // Newer seq, but sent a second before the rest: late, not applied.
    let late_sent = micros(t0).saturating_sub(1_000_000);
    raw.command(backward(1000, late_sent))?;
    stale_sent += 1;
    let f = until(&robot, "every command handled", CONTROL_WAIT, |t| {
        t.feedback.counters.commands_applied + t.feedback.counters.commands_rejected >= 25 + stale_sent
    })
    .await?
    .feedback;
    let log = recorder.finish().await;

    // Every stale one refused; a fresh one may also be refused as late on
    // a loaded machine, but none vanished and none stale was applied.
    assert!(f.counters.commands_rejected >= stale_sent, "{:?}", f.counters);
    assert_eq!(
        f.counters.commands_applied + f.counters.commands_rejected,
        25 + stale_sent,
        "{:?}",
        f.counters
    );
    assert!(f.counters.commands_applied >= 20, "{:?}", f.counters);
    assert!(log.iter().all(|t| t.feedback.twist[0] >= 0.0), "the robot reversed");
    let echoed: Vec<u64> = log.iter().filter_map(|t| t.feedback.echo.map(|e| e.seq)).collect();
    assert!(echoed.windows(2).all(|w| w[0] <= w[1]), "echoed seq went backwards");
    assert!(echoed.iter().all(|s| s % 2 == 0), "an odd (stale) seq was applied");
    assert!(log.iter().map(speed).fold(0.0, f64::max) > 0.2, "never drove");
    raw.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

/// The next control message from the robot on `session`, within `within`.
async fn answer(raw: &mut RawSession, within: Duration) -> anyhow::Result<down::Control> {
    let m = tokio::time::timeout(within, read_message::<down::Control>(&mut raw.session.recv)).await??;
    m.ok_or_else(|| anyhow::anyhow!("the robot finished the control stream"))
}

/// Sends `message` on the control stream.
async fn control(raw: &mut RawSession, message: &up::Control) -> anyhow::Result<()> {
    Ok(write_message(&mut raw.session.send, message).await?)
}

/// A controller that keeps the stick forward at 0.5 m/s, a command every
/// 20 ms, until stopped; counts what it sent.
struct Pusher {
    sent: Arc<AtomicU64>,
    stop: tokio::sync::watch::Sender<bool>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Pusher {
    fn start(connection: quinn::Connection, t0: Instant) -> Pusher {
        Pusher::start_after(connection, t0, 0)
    }

    /// A pusher whose first command has seq `last + 1`.
    fn start_after(connection: quinn::Connection, t0: Instant, last: u64) -> Pusher {
        let sent = Arc::new(AtomicU64::new(last));
        let (stop, mut stopped) = tokio::sync::watch::channel(false);
        let count = sent.clone();
        let task = tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(20));
            let mut seq = last;
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = stopped.changed() => return Ok(()),
                }
                seq += 1;
                let bytes = codec::encode(
                    &up::Datagram::Command(forward(seq, micros(t0), 0.5)),
                    MAX_DATAGRAM_BYTES,
                )?;
                connection.send_datagram(bytes.into())?;
                count.store(seq, Ordering::Relaxed);
            }
        });
        Pusher { sent, stop, task }
    }

    fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// Stops the pusher and returns the seq of the last command it sent:
    /// read before the task ends, a command could still follow it.
    async fn finish(self) -> anyhow::Result<u64> {
        let _ = self.stop.send(true);
        self.task.await??;
        Ok(self.sent.load(Ordering::Relaxed))
    }
}

const CONTROL_WAIT: Duration = Duration::from_secs(5);
const MOTION_WAIT: Duration = Duration::from_secs(10);

/// Protects against an e-stop that only the controller may press, that
/// lets commands still moving in the network start the robot again, or
/// that anyone but the controller may release.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_observers_estop_holds_the_robot_still_until_the_controller_resets_it() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let mut controller = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let mut observer = RawSession::open(&pki, &robot, "second", Role::Observer).await?;
    let t0 = Instant::now();
    let pusher = Pusher::start(controller.session.connection.clone(), t0);

    until(&robot, "driving at 0.5 m/s", MOTION_WAIT, |t| speed(t) > 0.45).await?;
    let braking = Recorder::start(&robot);
    control(&mut observer, &up::Control::EStop).await?;
    let latched = until(&robot, "e-stopped", CONTROL_WAIT, |t| {
        t.feedback.status.has(Status::ESTOP)
    })
    .await?;
    assert_eq!(latched.stop, Some(StopReason::EStop));
    until(&robot, "still", CONTROL_WAIT, |t| speed(t) == 0.0).await?;

    // A second of commands with the deadman held, all applied, none obeyed.
    let (sent, applied) = (
        pusher.sent(),
        robot.telemetry.borrow().feedback.counters.commands_applied,
    );
    let still = Recorder::start(&robot);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let window = still.finish().await;
    let log = braking.finish().await;
    let f = robot.telemetry.borrow().feedback.clone();
    assert!(
        pusher.sent() >= sent + 10,
        "the controller stopped pushing: {} → {}",
        sent,
        pusher.sent()
    );
    assert!(
        f.counters.commands_applied >= applied + 10,
        "commands did not reach the robot: {applied} → {}",
        f.counters.commands_applied
    );
    assert!(window.len() > 10, "{} samples in a second", window.len());
    for t in &window {
        assert!(t.feedback.status.has(Status::ESTOP), "unlatched at {:.3} s", t.t_s);
        assert_eq!(speed(t), 0.0, "moved at {:.3} s while e-stopped", t.t_s);
    }
    // From the latch on, the speed only fell.
    let from = log
        .iter()
        .position(|t| t.feedback.status.has(Status::ESTOP))
        .expect("the e-stop was recorded");
    let speeds: Vec<f64> = log[from..].iter().map(speed).collect();
    assert!(
        speeds.windows(2).all(|w| w[1] <= w[0] + 1e-9),
        "sped up while e-stopped: {speeds:?}"
    );

    // An observer may not release it.
    control(&mut observer, &up::Control::ResetEStop).await?;
    match answer(&mut observer, CONTROL_WAIT).await? {
        down::Control::Refused { reason } => assert!(reason.contains("controller"), "{reason}"),
        other => panic!("an observer's reset was answered with {other:?}"),
    }
    let after = Recorder::start(&robot);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let window = after.finish().await;
    assert!(!window.is_empty());
    for t in &window {
        assert!(t.feedback.status.has(Status::ESTOP), "an observer unlatched it");
        assert_eq!(speed(t), 0.0, "moved after an observer's reset");
    }

    // The controller's reset is not refused (the pong comes first), but the
    // stick it kept pushed does not move the robot: the deadman must be let
    // go once after a reset.
    control(&mut controller, &up::Control::ResetEStop).await?;
    control(
        &mut controller,
        &up::Control::Ping(up::Ping {
            id: 7,
            sent_at_us: micros(t0),
        }),
    )
    .await?;
    match answer(&mut controller, CONTROL_WAIT).await? {
        down::Control::Pong(p) => assert_eq!(p.id, 7),
        other => panic!("the controller's reset was answered with {other:?}"),
    }
    until(&robot, "released", CONTROL_WAIT, |t| {
        !t.feedback.status.has(Status::ESTOP)
    })
    .await?;
    let pushed = Recorder::start(&robot);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let window = pushed.finish().await;
    assert!(
        window.iter().all(|t| speed(t) == 0.0),
        "moved on a stick held through the e-stop"
    );
    let last = pusher.finish().await?;
    // Released again and again until the robot applies one: a release alone
    // may be refused as late on a loaded machine.
    let mut seq = last;
    let released = loop {
        anyhow::ensure!(seq < last + 50, "none of 50 releases of the deadman was applied");
        seq += 1;
        controller.command(up::Command {
            enable: false,
            ..forward(seq, micros(t0), 0.0)
        })?;
        let applied = until(&robot, "deadman let go", Duration::from_millis(100), |t| {
            t.feedback.echo.is_some_and(|e| e.seq > last)
        });
        if let Ok(t) = applied.await {
            break t;
        }
    };
    let pusher = Pusher::start_after(controller.session.connection.clone(), t0, seq);
    let moving = until(&robot, "driving again", MOTION_WAIT, |t| speed(t) > 0.3).await?;
    assert!(moving.t_s > released.t_s);
    assert!(speed(&moving) <= 0.5 + 1e-9);

    pusher.finish().await?;
    observer.close();
    controller.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}

/// Protects against a shutdown whose one at-rest feedback, lost on the way,
/// would leave the operator's last word from the robot saying it moves:
/// the robot brakes under a stick still pushed, and several at-rest
/// feedbacks end the session.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shutdown_brakes_and_its_last_feedbacks_all_say_at_rest() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let controller = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let pusher = Pusher::start(controller.session.connection.clone(), Instant::now());
    until(&robot, "cruising", MOTION_WAIT, |t| speed(t) > 0.3).await?;

    let stopping = tokio::spawn(robot.shutdown());
    let feedback = controller.feedback_until_closed(MOTION_WAIT, |_| Ok(())).await?;
    stopping.await?.expect("loop ran");
    // Its commands fail once the session is closed.
    let _ = pusher.finish().await;

    let shutting: Vec<_> = feedback
        .iter()
        .filter(|f| f.status.has(Status::SHUTTING_DOWN))
        .collect();
    assert!(
        shutting.first().is_some_and(|f| f.twist[0] > 0.1),
        "not moving when the shutdown began: {:?}",
        shutting.first().map(|f| f.twist)
    );
    let last = &shutting[shutting.len().saturating_sub(3)..];
    assert_eq!(last.len(), 3, "{} feedbacks after the shutdown", shutting.len());
    for f in last {
        assert!(f.status.has(Status::STOPPED), "{:?}", f.status);
        assert!(
            f.twist[0].abs() < 1e-3 && f.twist[1].abs() < 1e-3,
            "moving in an at-rest feedback: {:?}",
            f.twist
        );
    }
    Ok(())
}

fn gain(gains: &[(String, f64)], name: &str) -> Option<f64> {
    gains.iter().find(|(n, _)| n == name).map(|&(_, v)| v)
}

fn set(method: Option<&str>, gains: &[(&str, f64)]) -> up::Control {
    up::Control::SetParams(up::SetParams {
        method: method.map(Into::into),
        gains: gains.iter().map(|&(n, v)| (n.to_owned(), v)).collect(),
    })
}

/// Protects against parameter changes that an observer may make, that
/// apply in part when one of them is wrong, or whose refusal does not say
/// which gain was wrong.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn set_params_applies_the_controllers_valid_changes_and_refuses_the_rest() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = open_floor_robot(&pki).await?;
    let mut controller = RawSession::open(&pki, &robot, "operator", Role::Controller).await?;
    let mut observer = RawSession::open(&pki, &robot, "second", Role::Observer).await?;
    let before = controller.session.welcome.clone();
    assert_eq!(before.method, "collision-vector");
    let k_o = gain(&before.gains, "k_o").expect("k_o in the welcome");
    let k_r = gain(&before.gains, "k_r").expect("k_r in the welcome");
    let d_o = gain(&before.gains, "d_o").expect("d_o in the welcome");
    assert_ne!(k_o, 8.0);

    control(&mut controller, &set(Some("distance-rate"), &[("k_o", 8.0)])).await?;
    let applied = match answer(&mut controller, CONTROL_WAIT).await? {
        down::Control::ParamsApplied { method, gains } => {
            assert_eq!(method, "distance-rate");
            assert_eq!(gain(&gains, "k_o"), Some(8.0));
            assert_eq!(gain(&gains, "k_r"), Some(k_r), "an unnamed gain changed");
            gains
        }
        other => panic!("expected ParamsApplied, got {other:?}"),
    };

    // Each wrong request is refused naming what is wrong, and changes nothing,
    // not even the valid gain beside it.
    let wrong: [(up::Control, &str); 4] = [
        (set(None, &[("k_zz", 1.0)]), "k_zz"),
        (set(None, &[("d_o", -1.0)]), "d_o"),
        (set(None, &[("k_r", 3.0), ("d_o", -1.0)]), "d_o"),
        (set(Some("magnets"), &[("k_r", 3.0)]), "magnets"),
    ];
    for (request, named) in &wrong {
        control(&mut controller, request).await?;
        match answer(&mut controller, CONTROL_WAIT).await? {
            down::Control::Refused { reason } => assert!(reason.contains(named), "{request:?}: {reason}"),
            other => panic!("{request:?} was answered with {other:?}"),
        }
    }

    // An observer may not change anything.
    control(&mut observer, &set(Some("conventional"), &[("k_o", 1.0)])).await?;
    match answer(&mut observer, CONTROL_WAIT).await? {
        down::Control::Refused { reason } => assert!(reason.contains("controller"), "{reason}"),
        other => panic!("an observer's SetParams was answered with {other:?}"),
    }

    // An empty change reports what is in use: the first change only.
    control(&mut controller, &set(None, &[])).await?;
    match answer(&mut controller, CONTROL_WAIT).await? {
        down::Control::ParamsApplied { method, gains } => {
            assert_eq!(method, "distance-rate");
            assert_eq!(gains, applied);
            assert_eq!(gain(&gains, "d_o"), Some(d_o));
        }
        other => panic!("expected ParamsApplied, got {other:?}"),
    }
    // And a new session is welcomed with them.
    let late = RawSession::open(&pki, &robot, "second", Role::Observer).await?;
    assert_eq!(late.session.welcome.method, "distance-rate");
    assert_eq!(late.session.welcome.gains, applied);

    late.close();
    observer.close();
    controller.close();
    robot.shutdown().await.expect("loop ran");
    Ok(())
}
