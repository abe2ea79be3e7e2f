//! `robot-daemon can-monitor`, the bring-up tool, from the real binary:
//! against the simulated base it names every periodic frame of the map and
//! sees no errors; a missing interface is a clear error, not a panic.

use std::process::Command;

fn monitor(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_robot-daemon"))
        .arg("can-monitor")
        .args(args)
        .output()
        .expect("robot-daemon runs")
}

#[test]
fn the_simulated_base_shows_every_periodic_frame_and_no_errors() {
    let out = monitor(&["--sim", "--seconds", "0.5", "--summary-only"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    for name in [
        "ENCODERS",
        "DRIVE_STATUS",
        "GYRO",
        "COMPASS",
        "SONAR_SCAN_DONE",
        "BUMPERS",
        "HEARTBEAT",
    ] {
        assert!(stdout.contains(name), "{name} missing:\n{stdout}");
    }
    assert!(stdout.contains("No bus errors."), "{stdout}");
    assert!(!stdout.contains("Never heard"), "{stdout}");
    assert!(!stdout.contains("REFUSED"), "{stdout}");
}

#[test]
fn every_frame_is_listed_unless_asked_for_the_summary_only() {
    let out = monitor(&["--sim", "--seconds", "0.2"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    let decoded = stdout
        .lines()
        .filter(|l| l.contains("Encoders { right: 0, left: 0 }"))
        .count();
    assert!(decoded >= 2, "{stdout}");
}

#[test]
fn a_missing_interface_names_it_and_how_to_bring_one_up() {
    let out = monitor(&["--interface", "nosuchcan7", "--seconds", "0.1"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("nosuchcan7") && stderr.contains("ip link set"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}
