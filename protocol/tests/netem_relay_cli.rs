//! The `netem-relay` binary: relays UDP both ways between a client and an
//! upstream, and on SIGTERM exits 0 with its counts written as JSON.
//! Protects against a relay that loses its report on the way out, and bad
//! flags that panic instead of saying what is wrong.

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const RELAY: &str = env!("CARGO_BIN_EXE_netem-relay");

/// Kills the relay if the test fails before it exits.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn relays_both_ways_and_writes_its_counts_on_sigterm() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let report_path = dir.path().join("relay.json");
    let echo = UdpSocket::bind("127.0.0.1:0")?;
    let upstream = echo.local_addr()?;
    std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while let Ok((n, from)) = echo.recv_from(&mut buf) {
            let _ = echo.send_to(&buf[..n], from);
        }
    });
    let mut child = Reaped(
        Command::new(RELAY)
            .args(["--listen", "127.0.0.1:0", "--upstream", &upstream.to_string()])
            .args(["--up", "delay 5ms", "--down", "delay 5ms", "--seed", "3"])
            .arg("--report")
            .arg(&report_path)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?,
    );
    // The first log line names the bound address.
    let stderr = child.0.stderr.take().expect("piped");
    let mut lines = BufReader::new(stderr).lines();
    let listen: SocketAddr = loop {
        let line = lines
            .next()
            .ok_or_else(|| anyhow::anyhow!("relay exited before listening"))??;
        if let Some(rest) = line.split("listen=").nth(1) {
            break rest.split_whitespace().next().unwrap_or_default().parse()?;
        }
    };
    std::thread::spawn(move || for _ in lines {});

    let client = UdpSocket::bind("127.0.0.1:0")?;
    client.set_read_timeout(Some(Duration::from_secs(5)))?;
    client.connect(listen)?;
    let mut buf = [0u8; 2048];
    for i in 0..5u8 {
        client.send(&[i; 40])?;
        let n = client.recv(&mut buf)?;
        assert_eq!(&buf[..n], &[i; 40]);
    }

    let status = Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status()?;
    assert!(status.success());
    let exit = child.0.wait()?;
    assert!(exit.success(), "relay exited with {exit}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report_path)?)?;
    assert_eq!(report["up"]["delivered"], 5, "{report:#}");
    assert_eq!(report["down"]["delivered"], 5, "{report:#}");
    assert_eq!(report["mappings_opened"], 1, "{report:#}");
    Ok(())
}

#[test]
fn bad_flags_exit_2_with_a_message_not_a_panic() -> anyhow::Result<()> {
    for args in [
        vec!["--listen", "nowhere", "--upstream", "127.0.0.1:1"],
        vec![
            "--listen",
            "127.0.0.1:0",
            "--upstream",
            "127.0.0.1:1",
            "--idle-timeout-s",
            "0",
        ],
    ] {
        let out = Command::new(RELAY).args(&args).output()?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            stderr.contains("--listen") || stderr.contains("--idle-timeout-s"),
            "{stderr}"
        );
    }
    Ok(())
}
