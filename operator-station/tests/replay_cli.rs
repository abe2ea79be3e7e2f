//! `operator-station replay` as a user meets it: the summary of a recording
//! on stdout, the two plots written where `--plots` says with their paths
//! printed, `--json` that parses, a crashed recording read with a warning,
//! and a file that is not MCAP (or not there) refused by name with exit 2,
//! never a panic. The recording is written here with the `mcap` crate in
//! the contract's topics and JSON fields, not by the recorder.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::process::{Command, Output};

use mcap::records::MessageHeader;
use serde_json::{Value, json};

fn run(args: &[&str]) -> (Output, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_operator-station"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("cannot run operator-station {args:?}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out, stdout, stderr)
}

/// Five seconds of an operator-side recording: feedback at 10 Hz, the
/// stick at 20 Hz, a scene; watchdog for the last second. With `finish`
/// false the writer dies after closing the first chunk.
fn write_recording(path: &Path, finish: bool) {
    let mut writer = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(File::create(path).expect("create the fixture")))
        .expect("writer");
    let mut channels = BTreeMap::new();
    let mut sequence = 0;
    let mut log = |writer: &mut mcap::Writer<_>, topic: &str, schema: &str, t_s: f64, mut message: Value| {
        let channel_id = *channels.entry(topic.to_string()).or_insert_with(|| {
            let schema = writer
                .add_schema(schema, "jsonschema", br#"{"type":"object"}"#)
                .expect("schema");
            writer
                .add_channel(schema, topic, "json", &BTreeMap::new())
                .expect("channel")
        });
        message["t_s"] = json!(t_s);
        sequence += 1;
        let log_time = 1_000_000_000 + (t_s * 1e9) as u64;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time: log_time,
        };
        writer
            .write_to_known_channel(&header, &serde_json::to_vec(&message).expect("json"))
            .expect("message");
    };
    log(
        &mut writer,
        "/operator/scene",
        "teleop.Scene",
        0.0,
        json!({"truth": [0.0, 0.0, 0.0], "obstacles": [{"circle": {"centre": [1.5, 0.5], "radius": 0.3}}]}),
    );
    for i in 0..50u32 {
        let t = f64::from(i) * 0.1;
        let status = if i >= 40 { 1 } else { 0 };
        let feedback = json!({
            "robot_time_us": i * 100_000, "force": [0.0, -2.5], "pose": [0.4 * t, 0.0, 0.0], "twist": [0.4, 0.0],
            "ranges": [], "collision_vectors": [[0.0, -0.5]], "status": status, "flags": [],
            "counters": {"commands_applied": i, "commands_rejected": 0, "contacts": 0}, "echo": null
        });
        log(&mut writer, "/operator/feedback", "teleop.Feedback", t, feedback);
        for dt in [0.0, 0.05] {
            let stick = json!({"x_m": [0.8, 0.0], "deadman": true});
            log(&mut writer, "/operator/stick", "teleop.Stick", t + dt, stick);
        }
        if i == 25 {
            writer.flush().expect("close the chunk");
            if !finish {
                // The process dies: the open chunk keeps its placeholder header.
                for j in 0..5 {
                    let stick = json!({"x_m": [0.0, 0.0], "deadman": false});
                    log(&mut writer, "/operator/stick", "teleop.Stick", t + f64::from(j), stick);
                }
                drop(writer.into_inner());
                return;
            }
        }
    }
    writer.finish().expect("finish");
}

#[test]
fn replay_prints_the_summary_and_writes_both_plots() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("session.mcap");
    write_recording(&file, true);
    let plots = dir.path().join("plots");
    let (out, stdout, stderr) = run(&["replay", file.to_str().unwrap(), "--plots", plots.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    for text in [
        "session.mcap: 5.0 s, 151 messages on 3 channels",
        "/operator/feedback",
        "teleop.Stick",
        "20.0 Hz",
        "2.5 N at 0.0 s",
        "1.96 m (odometry)",
        // The last feedback's flags last until no next one: 40…48, not 49.
        "watchdog          0.9 s, once",
    ] {
        assert!(stdout.contains(text), "{text:?} in\n{stdout}");
    }
    assert!(!stdout.contains("warning"), "{stdout}");
    for (name, inside) in [("fig19.svg", "joystick X_m"), ("trajectory.svg", "repulsion vector")] {
        let path = plots.join(name);
        assert!(stdout.contains(&format!("wrote {}", path.display())), "{stdout}");
        let svg = std::fs::read_to_string(&path).expect("the plot");
        assert!(svg.starts_with("<svg") && svg.contains(inside), "{name}");
    }
}

#[test]
fn replay_json_parses_and_plot_paths_go_to_stderr() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("session.mcap");
    write_recording(&file, true);
    let plots = dir.path().join("plots");
    let (out, stdout, stderr) = run(&[
        "replay",
        file.to_str().unwrap(),
        "--json",
        "--plots",
        plots.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let json: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    assert_eq!(json["messages"], 151);
    assert_eq!(json["feedback"]["received"], 50);
    assert_eq!(json["flags"][0]["episodes"], 1);
    assert!(stderr.contains("fig19.svg"), "{stderr}");
}

#[test]
fn replay_reads_a_crashed_recording_with_a_warning() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("crashed.mcap");
    write_recording(&file, false);
    let (out, stdout, stderr) = run(&["replay", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stdout.contains("crashed.mcap is truncated"), "{stdout}");
    assert!(stdout.contains("last whole chunk"), "{stdout}");
    assert!(stdout.contains("/operator/feedback"), "{stdout}");
}

#[test]
fn replay_refuses_a_file_that_is_not_mcap_or_not_there() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("trace.csv");
    std::fs::write(&csv, "t,x\n0,1\n").expect("write");
    let (out, stdout, stderr) = run(&["replay", csv.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{stdout}");
    assert!(
        stderr.contains(&format!("{} is not an MCAP file", csv.display())),
        "{stderr}"
    );
    assert!(stderr.contains("--record FILE.mcap"), "{stderr}");
    let missing = dir.path().join("missing.mcap");
    let (out, _, stderr) = run(&["replay", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr.contains(&format!("cannot read {}", missing.display())),
        "{stderr}"
    );
}
