//! `robot-daemon certs init` and the errors `serve` gives without usable
//! certificates or configuration: files a user can copy, and messages that
//! name the file and what to do.

use std::process::Command;

fn robot_daemon() -> Command {
    Command::new(env!("CARGO_BIN_EXE_robot-daemon"))
}

#[test]
fn certs_init_writes_a_ca_the_robot_and_each_operator_and_refuses_to_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("certs");
    let run = robot_daemon()
        .args(["certs", "init", "--out"])
        .arg(&out)
        .args(["--operator", "alice", "--operator", "bob"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    for file in [
        "ca.pem",
        "ca.key",
        "robot.pem",
        "robot.key",
        "alice.pem",
        "alice.key",
        "bob.pem",
        "bob.key",
    ] {
        let text = std::fs::read_to_string(out.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(text.starts_with("-----BEGIN"), "{file} is not PEM");
    }
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(out.join("robot.key")).unwrap().permissions().mode();
    assert_eq!(mode & 0o077, 0, "private key readable by others: {mode:o}");
    // Each pair loads as an identity.
    teleop_protocol::quic::Identity::load(&out, "alice").unwrap();

    let again = robot_daemon()
        .args(["certs", "init", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
}

#[test]
fn serve_without_certificates_or_with_a_bad_config_says_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let run = robot_daemon()
        .args(["serve", "--listen", "127.0.0.1:0", "--certs"])
        .arg(dir.path().join("nowhere"))
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("nowhere/ca.pem") && err.contains("certs init"), "{err}");

    let config = dir.path().join("robot.toml");
    std::fs::write(&config, "comand_timeout_ms = 100\n").unwrap();
    let run = robot_daemon()
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("robot.toml") && err.contains("comand_timeout_ms"), "{err}");
}
