//! A whole demo recorded to MCAP, then read by an independent reader: the
//! PyPI `mcap` package through `tests/python/check_mcap.py` (channels,
//! schema names and encodings, counts and rates, time order). Without
//! Python's `mcap` the Python half is skipped, loudly, unless
//! `TELEOP_REQUIRE_MCAP=1` (set by `.ci/run`), which makes it a failure.
//!
//! Protects against recordings that Foxglove and analysis scripts cannot
//! read, topics that go missing or silent, and a full disk that takes the
//! session down with the recording.

use std::path::{Path, PathBuf};
use std::process::Command;

use operator_station::demo::{self, DemoOptions, DemoOutcome};
use robot_daemon::serve::config::ServeConfig;
use teleop_record::mcap::MessageStream;

async fn demo_recorded(record: PathBuf, seconds: f64) -> DemoOutcome {
    demo::run(DemoOptions {
        robot: ServeConfig::default(),
        input: "route".into(),
        status_line: false,
        time_limit_s: Some(seconds),
        devices: Default::default(),
        interrupt: None,
        web_listen: None,
        record: Some(record),
    })
    .await
    .expect("the demo runs")
}

/// Whether Python can import `mcap`; panics when it must and cannot.
fn python_mcap() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import mcap"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        let required = std::env::var("TELEOP_REQUIRE_MCAP").is_ok_and(|v| v == "1");
        assert!(
            !required,
            "TELEOP_REQUIRE_MCAP=1 but `python3 -c \"import mcap\"` fails: `python3 -m pip install mcap`"
        );
        eprintln!(
            "\n*** SKIPPED the Python check of the recording: `python3 -c \"import mcap\"` fails \
             (`python3 -m pip install mcap` to run it; TELEOP_REQUIRE_MCAP=1 makes this a failure) ***\n"
        );
    }
    ok
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_demo_reads_back_with_the_python_mcap_package() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.mcap");
    let outcome = demo_recorded(path.clone(), 6.0).await;
    let stats = outcome.record.expect("the outcome has the recording's counts");
    assert_eq!((stats.dropped, stats.error.as_deref()), (0, None), "{stats}");
    assert!(outcome.operator.commands_sent > 50, "{:?}", outcome.operator);

    // The Rust reader first: both sides' topics in one file.
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(stats.bytes, bytes.len() as u64);
    let mut topics = std::collections::BTreeSet::new();
    for m in MessageStream::new(&bytes).unwrap() {
        topics.insert(m.unwrap().channel.topic.clone());
    }
    for t in [
        "/robot/command",
        "/robot/dap",
        "/robot/sonar",
        "/operator/command",
        "/operator/torque",
        "/robot/camera",
        "/operator/camera",
        "/operator/scene",
    ] {
        assert!(topics.contains(t), "{t} missing from {topics:?}");
    }
    eprintln!("{stats}: {:.0} B/s", stats.bytes as f64 / 6.0);

    if !python_mcap() {
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_mcap.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&path)
        .args(["--expect-robot", "--expect-operator", "--expect-sim"])
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}{stderr}");
    assert!(out.status.success(), "check_mcap.py failed:\n{stdout}{stderr}");
    assert!(stdout.contains("all passed"), "{stdout}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_stops_the_recording_and_not_the_demo() {
    let full = PathBuf::from("/dev/full");
    if !full.exists() {
        eprintln!("SKIPPED: no /dev/full on this machine");
        return;
    }
    let outcome = demo_recorded(full, 3.0).await;
    let stats = outcome.record.expect("the recording's counts");
    let error = stats.error.expect("writing /dev/full fails");
    assert!(
        error.contains("/dev/full") && error.contains("No space left"),
        "{error}"
    );
    assert_eq!(outcome.robot.record.and_then(|r| r.error), Some(error));
    // The session went on to its time limit.
    assert!(outcome.operator.duration_s > 2.5, "{:?}", outcome.operator);
    assert!(outcome.operator.commands_sent > 40 && outcome.operator.feedback_received > 100);
}
