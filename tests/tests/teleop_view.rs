//! The view stream end to end on loopback QUIC: the simulated robot's
//! camera frames and scene reach a session at the configured rate and
//! latency, `drive` fills the operator's shared view with them, and a
//! session that never reads its view stream costs the robot nothing but
//! that session's frames. Protects against a camera that shows the present
//! (the seed's operators saw the past), a scene that misses obstacles, and
//! a picture that queues without bound or holds up the control loop.

use std::time::{Duration, Instant};

use operator_station::drive::{DriveOptions, drive};
use operator_station::haptics::TerminalIndicator;
use operator_station::input::ScriptInput;
use operator_station::link::HapticConfig;
use operator_station::view::SharedView;
use robot_daemon::serve::RobotHandle;
use robot_daemon::serve::view::ViewReport;
use sim_robot::scenario::Scenario;
use teleop_protocol::Role;
use teleop_protocol::quic::read_view;
use teleop_protocol::robot_to_operator::{CameraFrame, ImageFormat, Scene, View};
use teleop_tests::{Pki, RawSession, dial, scenario, settings, start_robot};

const WAIT: Duration = Duration::from_secs(5);

fn view_report(robot: &RobotHandle) -> ViewReport {
    robot
        .view
        .as_ref()
        .expect("a simulated robot has a view")
        .counters
        .report()
}

/// Every view message `connection` gets for `for_s`, burst after burst (a
/// unidirectional stream each), with its arrival on the robot's clock (same
/// process) and the burst it came in.
async fn read_bursts(
    connection: &quinn::Connection,
    robot: &RobotHandle,
    for_s: f64,
) -> anyhow::Result<Vec<(f64, usize, View)>> {
    let mut messages = Vec::new();
    let listen = Instant::now();
    let mut burst = 0;
    while listen.elapsed().as_secs_f64() < for_s {
        let mut recv = tokio::time::timeout(WAIT, connection.accept_uni()).await??;
        while let Some(view) = tokio::time::timeout(WAIT, read_view(&mut recv)).await?? {
            messages.push((robot.clock.now_s(), burst, view));
        }
        burst += 1;
    }
    Ok(messages)
}

fn seconds(us: u64) -> f64 {
    us as f64 / 1e6
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_gets_frames_at_the_camera_rate_taken_latency_ago_and_the_scene() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = scenario("cluttered-room");
    let (hz, latency_s) = (5.0, 0.3);
    let robot = start_robot(
        &pki,
        &settings(&path, |c| {
            c.camera_hz = Some(hz);
            c.camera_latency_s = Some(latency_s);
        })?,
    )?;
    let raw = RawSession::open(&pki, &robot, "operator", Role::Observer).await?;
    let bursts = read_bursts(&raw.session.connection, &robot, 3.0).await?;
    raw.close();
    // A burst holds at most one scene and one frame, scene first.
    for b in 0..bursts.last().map_or(0, |m| m.1 + 1) {
        let kinds: Vec<bool> = bursts
            .iter()
            .filter(|m| m.1 == b)
            .map(|m| matches!(m.2, View::Scene(_)))
            .collect();
        assert!(
            matches!(kinds.as_slice(), [true] | [false] | [true, false]),
            "burst {b}: {kinds:?} (true = scene)"
        );
    }
    let messages: Vec<(f64, View)> = bursts.into_iter().map(|(at, _, v)| (at, v)).collect();
    robot.shutdown().await.expect("loop ran");

    assert!(
        matches!(messages.first(), Some((_, View::Scene(_)))),
        "the scene comes first"
    );
    let frames: Vec<(f64, &CameraFrame)> = messages
        .iter()
        .filter_map(|(at, v)| match v {
            View::Frame(f) => Some((*at, f)),
            View::Scene(_) => None,
        })
        .collect();
    let scenes: Vec<&Scene> = messages
        .iter()
        .filter_map(|(_, v)| match v {
            View::Scene(s) => Some(s),
            View::Frame(_) => None,
        })
        .collect();

    // About 5 frames a second, each taken at least the latency before it
    // arrived (and not much more on loopback).
    assert!((10..=20).contains(&frames.len()), "{} frames in 3 s", frames.len());
    let (first, last) = (frames[0].1, frames[frames.len() - 1].1);
    let period = seconds(last.taken_us - first.taken_us) / (last.seq - first.seq) as f64;
    assert!((period - 1.0 / hz).abs() < 0.05, "a frame every {period:.3} s");
    for (arrived_s, f) in &frames {
        let lag = arrived_s - seconds(f.taken_us);
        assert!(
            lag >= latency_s,
            "frame {} arrived {lag:.3} s after it was taken",
            f.seq
        );
        assert!(
            lag < latency_s + 1.0,
            "frame {} arrived {lag:.3} s after it was taken",
            f.seq
        );
        assert_eq!((f.width, f.height, f.format), (160, 96, ImageFormat::Png));
        assert!((f64::from(f.fov_rad) - 60f64.to_radians()).abs() < 1e-6);
        assert_eq!(&f.data[..8], b"\x89PNG\r\n\x1a\n");
    }
    assert!(frames.windows(2).all(|w| w[0].1.seq < w[1].1.seq));

    // The scene at 1 Hz, with every obstacle of the scenario.
    let obstacles = Scenario::load(&path)?.world().obstacles().len();
    assert!(scenes.len() >= 3, "{} scenes in 3 s", scenes.len());
    for s in &scenes {
        assert_eq!(s.obstacles.len(), obstacles);
        assert!(s.truth.iter().all(|v| v.is_finite()));
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drive_fills_the_shared_view_with_frames_and_the_scene() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = scenario("cluttered-room");
    let robot = start_robot(&pki, &settings(&path, |_| {})?)?;
    let view = SharedView::default();
    drive(DriveOptions {
        dial: dial(&robot),
        identity: pki.identity("operator")?,
        client_name: "operator".into(),
        role: Role::Observer,
        input: Box::new(ScriptInput::parse(
            "t_s,x,y,deadman\n0,0,0,0\n2.5,0,0,0\n",
            "-".as_ref(),
        )?),
        haptic: Box::new(TerminalIndicator::default()),
        haptics: HapticConfig::default(),
        status_line: false,
        time_limit_s: Some(10.0),
        delay_shaping: None,
        view: view.clone(),
        dashboard: None,
        record: None,
    })
    .await?;
    robot.shutdown().await.expect("loop ran");

    let v = view.lock();
    // 2.5 s at the default 5 Hz, the first 0.2 s late.
    assert!(v.frames >= 6, "{} frames", v.frames);
    assert_eq!(v.refused, 0);
    let (frame, frame_at) = v.frame.as_ref().expect("a frame");
    let (scene, scene_at) = v.scene.as_ref().expect("a scene");
    assert!(frame.seq >= v.frames, "seq {} after {} frames", frame.seq, v.frames);
    assert!(*frame_at > 1.5 && *frame_at < 4.0, "newest frame at {frame_at:.2} s");
    assert!(*scene_at > 0.0 && *scene_at < 4.0, "newest scene at {scene_at:.2} s");
    assert_eq!(scene.obstacles.len(), Scenario::load(&path)?.world().obstacles().len());
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_that_never_reads_its_view_skips_frames_and_slows_nothing() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let path = scenario("cluttered-room");
    // The fastest camera.
    let robot = start_robot(&pki, &settings(&path, |c| c.camera_hz = Some(30.0))?)?;
    // This one never accepts its view bursts.
    let deaf = RawSession::open(&pki, &robot, "operator", Role::Observer).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let blocked = view_report(&robot);

    // For two more seconds: it still gets its feedback at the full rate,
    // and a second session still gets its frames.
    let reader = RawSession::open(&pki, &robot, "second", Role::Observer).await?;
    let connection = reader.session.connection.clone();
    let started = Instant::now();
    let reading = tokio::spawn(async move {
        let mut frames = 0u32;
        while started.elapsed() < Duration::from_secs(2) {
            let mut recv = tokio::time::timeout(WAIT, connection.accept_uni()).await??;
            while let Some(view) = tokio::time::timeout(WAIT, read_view(&mut recv)).await?? {
                frames += u32::from(matches!(view, View::Frame(_)));
            }
        }
        Ok::<_, anyhow::Error>(frames)
    });
    // Feedback sent in these two seconds (quinn holds the earlier ones too).
    let mut feedback = 0u32;
    let from_s = robot.clock.now_s();
    loop {
        let sent_s = seconds(deaf.feedback(WAIT).await?.robot_time_us);
        if sent_s > from_s + 2.0 {
            break;
        }
        feedback += u32::from(sent_s >= from_s);
    }
    let read = reading.await??;
    let later = view_report(&robot);
    deaf.close();
    reader.close();
    let report = robot.shutdown().await.expect("loop ran");

    // 50 Hz feedback, less what a loaded machine delays.
    assert!(feedback >= 80, "{feedback} feedbacks in 2 s");
    assert!(read >= 30, "the reading session got {read} frames in 2 s at 30 Hz");
    // The deaf session got its first burst and nothing after: its writer
    // waits for the burst to be read while the camera goes on (the reading
    // session's frames are all there is).
    let taken = later.frames_taken - blocked.frames_taken;
    let sent = later.frames_sent - blocked.frames_sent;
    assert!(taken >= 40, "{taken} frames taken in 2 s at 30 Hz");
    assert!(
        sent <= u64::from(read) + 5,
        "{sent} frames sent in 2 s, {read} of them to the reading session"
    );
    assert!(blocked.frames_sent <= 1, "{blocked:?}");
    assert!(blocked.frames_taken >= 30, "{blocked:?}");
    // And the control loop kept its time: its median start within half a
    // 10 ms period (overruns alone would count a loaded machine's hiccups).
    assert!(
        report.start_lateness_us.p50 < 5_000,
        "loop start lateness {:?}, {} overruns in {} periods",
        report.start_lateness_us,
        report.overruns,
        report.ticks
    );
    assert_eq!(report.feedback_failed, 0);
    Ok(())
}
