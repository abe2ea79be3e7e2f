//! The view stream's framing over a real QUIC connection on loopback: what
//! `read_view` accepts, what it refuses and whether it can read on after.
//! Protects against a robot (or anyone holding a certificate) that crashes
//! the operator with a bad picture or scene, and against a window too small
//! for a whole frame.

use std::net::SocketAddr;
use std::time::Duration;

use teleop_protocol::certs::Authority;
use teleop_protocol::codec::{self, DecodeError};
use teleop_protocol::quic::{Identity, StreamError, read_view, write_framed, write_view};
use teleop_protocol::robot_to_operator::{CameraFrame, ImageFormat, InvalidView, Outline, Scene, View};
use teleop_protocol::{MAX_OUTLINES, MAX_VIEW_BYTES};

fn frame(seq: u64, len: usize) -> View {
    View::Frame(CameraFrame {
        seq,
        taken_us: 1_000 * seq,
        width: 160,
        height: 96,
        fov_rad: 1.0,
        format: ImageFormat::Png,
        data: vec![0x5a; len],
    })
}

fn scene(obstacles: Vec<Outline>) -> View {
    View::Scene(Scene {
        t_us: 7,
        truth: [1.0, 2.0, 0.5],
        obstacles,
    })
}

fn circle() -> Outline {
    Outline::Circle {
        centre: [1.0, 1.0],
        radius: 0.3,
    }
}

/// A robot-side and an operator-side connection on loopback.
async fn pair() -> (quinn::Endpoint, quinn::Connection, quinn::Endpoint, quinn::Connection) {
    let ca = Authority::new("test-ca").unwrap();
    let loopback = SocketAddr::from(([127, 0, 0, 1], 0));
    let robot = Identity::issued(&ca, "robot").unwrap().endpoint(loopback).unwrap();
    let operator = Identity::issued(&ca, "operator").unwrap().endpoint(loopback).unwrap();
    let addr = robot.local_addr().unwrap();
    let (accepted, dialled) = tokio::join!(async { robot.accept().await.unwrap().await.unwrap() }, async {
        operator.connect(addr, "robot").unwrap().await.unwrap()
    },);
    (robot, accepted, operator, dialled)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn read_view_refuses_bad_messages_and_reads_on_until_the_framing_is_lost() {
    let (_robot, from_robot, _operator, to_operator) = pair().await;
    let mut send = from_robot.open_uni().await.unwrap();
    // The largest frame that fits: the stream window must hold it whole.
    let big = {
        let overhead = codec::encode(&frame(1, 0), MAX_VIEW_BYTES).unwrap().len();
        frame(1, MAX_VIEW_BYTES - overhead - 4)
    };
    write_view(&mut send, &big).await.unwrap();
    // Undecodable: a framed body that is no View.
    write_framed(&mut send, &[3, 0, 0, 0, 0xff, 0xff, 0xff]).await.unwrap();
    // Decodes, but out of bounds.
    let nan = scene(vec![Outline::Circle {
        centre: [f32::NAN, 0.0],
        radius: 0.3,
    }]);
    write_view(&mut send, &nan).await.unwrap();
    write_view(&mut send, &scene(vec![circle(); MAX_OUTLINES + 1]))
        .await
        .unwrap();
    let walls = scene(vec![Outline::Polygon {
        points: vec![[0.0, 0.0], [1.0, 0.0]],
    }]);
    write_view(&mut send, &walls).await.unwrap();
    // A length over the limit: nothing after it can be read.
    write_framed(&mut send, &((MAX_VIEW_BYTES as u32 + 1).to_le_bytes()))
        .await
        .unwrap();

    let mut recv = tokio::time::timeout(Duration::from_secs(5), to_operator.accept_uni())
        .await
        .unwrap()
        .unwrap();
    let mut next = async || {
        tokio::time::timeout(Duration::from_secs(5), read_view(&mut recv))
            .await
            .unwrap()
    };
    assert_eq!(next().await.unwrap(), Some(big));
    assert!(matches!(
        next().await,
        Err(StreamError::Decode(DecodeError::Malformed(_)))
    ));
    assert!(matches!(
        next().await,
        Err(StreamError::Invalid(InvalidView::OutOfRange { .. }))
    ));
    assert!(matches!(
        next().await,
        Err(StreamError::Invalid(InvalidView::TooManyOutlines { .. }))
    ));
    assert_eq!(next().await.unwrap(), Some(walls));
    assert!(matches!(
        next().await,
        Err(StreamError::Decode(DecodeError::TooLarge { .. }))
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unread_view_stream_blocks_its_writer_after_about_one_window() {
    let (_robot, from_robot, _operator, to_operator) = pair().await;
    let mut send = from_robot.open_uni().await.unwrap();
    let chunk = teleop_protocol::quic::frame_view(&frame(1, 8 * 1024)).unwrap();
    let mut written = 0usize;
    // The operator never reads: the writer must stall, not buffer forever.
    let stalled = tokio::time::timeout(Duration::from_secs(2), async {
        loop {
            write_framed(&mut send, &chunk).await.unwrap();
            written += chunk.len();
        }
    })
    .await;
    assert!(stalled.is_err(), "the writer never stalled");
    let window = teleop_protocol::quic::STREAM_WINDOW as usize;
    assert!(
        written >= window / 2 && written <= 4 * window,
        "{written} bytes written into a {window}-byte window"
    );
    // The connection is still fine: a datagram passes.
    from_robot.send_datagram(vec![1, 2, 3].into()).unwrap();
    let got = tokio::time::timeout(Duration::from_secs(5), to_operator.read_datagram())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&got[..], &[1, 2, 3]);
}
