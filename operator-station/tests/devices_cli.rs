//! The device commands as a user meets them on a machine without the
//! device: `devices` says there is nothing and how to check, and every
//! command given a joystick that is not there names it and exits non-zero
//! without a panic. (This machine has no /dev/input; on one with devices the
//! listing branch is checked instead.)

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_operator-station"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap_or_else(|e| panic!("cannot run operator-station {args:?}: {e}"))
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn has_event_devices() -> bool {
    std::fs::read_dir("/dev/input").is_ok_and(|d| {
        d.filter_map(Result::ok)
            .any(|e| e.file_name().to_string_lossy().starts_with("event"))
    })
}

#[test]
fn devices_says_there_are_none_and_how_to_check() {
    let out = run(&["devices"]);
    let (stdout, stderr) = text(&out);
    assert!(!stderr.contains("panicked"), "{stderr}");
    if has_event_devices() {
        // A developer machine: every device is listed, openable or not.
        assert_eq!(out.status.code(), Some(0), "{stderr}");
        assert!(stdout.contains("/dev/input/event"), "{stdout}");
    } else {
        assert_eq!(out.status.code(), Some(1), "nothing listed is exit 1: {stdout}{stderr}");
        assert!(stdout.is_empty(), "{stdout}");
        assert!(stderr.contains("no input devices found"), "{stderr}");
        assert!(stderr.contains("ls -l /dev/input"), "{stderr}");
        assert!(stderr.contains("deploy/99-teleop-joystick.rules"), "{stderr}");
        if !Path::new("/dev/input").exists() {
            assert!(stderr.contains("there is no /dev/input"), "{stderr}");
        }
    }
}

/// Each command refuses a device that is not there, naming it, with exit 2.
#[test]
fn a_missing_joystick_is_named_and_nothing_panics() {
    let name = "nonexistent-teleop-joystick";
    let path = "/nonexistent/input/event99";
    let cases: [&[&str]; 6] = [
        &["test-force", name],
        &["test-force", path, "--direction", "-90", "--level", "0.2"],
        &["devices", "--calibrate", name, "--seconds", "1"],
        &["demo", "--input", "evdev:nonexistent-teleop-joystick", "--quiet"],
        &[
            "drive",
            "--connect",
            "127.0.0.1:9",
            "--input",
            "evdev:nonexistent-teleop-joystick",
            "--quiet",
        ],
        &[
            "drive",
            "--connect",
            "127.0.0.1:9",
            "--input",
            "evdev:/nonexistent/input/event99",
            "--quiet",
        ],
    ];
    for args in cases {
        let out = run(args);
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stdout}{stderr}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
        let wanted = if args.iter().any(|a| a.contains('/')) {
            path
        } else {
            name
        };
        assert!(
            stderr.contains(&format!("no input device matches `{wanted}`")),
            "{args:?}: {stderr}"
        );
        assert!(stderr.contains("operator-station devices"), "{args:?}: {stderr}");
        assert!(!stderr.contains("Playing a force"), "nothing was played: {stderr}");
    }
}

#[test]
fn test_force_refuses_a_bad_joystick_table() {
    let dir = tempfile::tempdir().expect("temp dir");
    let config = dir.path().join("operator.toml");
    std::fs::write(
        &config,
        "connect = \"127.0.0.1:9\"\n[joystick]\ndeadman = \"BTN_TRIGER\"\n",
    )
    .expect("write");
    let out = run(&["test-force", "any", "--config", &config.to_string_lossy()]);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("BTN_TRIGER") && stderr.contains("operator.toml"),
        "{stderr}"
    );
}
