//! `deploy/netns-demo.sh` end to end: the robot daemon, the operator
//! station and `netem-relay` in three network namespaces, the session
//! through the relay's impairment.
//!
//! Protects against a demo script that no longer runs against the
//! binaries' flags, a relay that breaks a real session across namespaces,
//! and a script that leaves namespaces (or processes) behind.
//!
//! Needs `ip netns` (root): where a namespace cannot be made the test
//! prints `SKIPPED: <why>` to stderr and passes without running. It uses
//! the debug binaries next to this test's own executable, which `cargo
//! test --workspace` builds (the packages have integration tests). The
//! script's output goes to files, not pipes, so a failing script that
//! prints a lot cannot block on a full pipe while the test waits for it.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The binaries the script runs.
const BINARIES: [&str; 3] = ["robot-daemon", "operator-station", "netem-relay"];
/// Longest the script may take before the test stops it and fails.
const SCRIPT_TIMEOUT: Duration = Duration::from_secs(60);

#[test]
fn the_netns_demo_drives_through_the_relay_and_leaves_nothing_behind() -> anyhow::Result<()> {
    if let Err(why) = namespaces_work() {
        eprintln!("SKIPPED: deploy_netns: cannot make a network namespace here: {why}");
        return Ok(());
    }
    let bin_dir = debug_bin_dir()?;
    for b in BINARIES {
        anyhow::ensure!(
            bin_dir.join(b).is_file(),
            "{b} is not in {}: build it with `cargo build -p robot-daemon -p operator-station -p teleop-protocol` \
             (`cargo test --workspace` builds all three)",
            bin_dir.display()
        );
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/netns-demo.sh");
    let out = tempfile::tempdir()?;
    let logs = tempfile::tempdir()?;
    let (stdout_path, stderr_path) = (logs.path().join("stdout"), logs.path().join("stderr"));
    let mut child = Command::new("bash")
        .arg(&script)
        .args([
            "--netem-up",
            "delay 20ms 2ms loss 1%",
            "--netem-down",
            "delay 20ms 2ms loss 1%",
        ])
        .args(["--seed", "3", "--duration", "8", "--out"])
        .arg(out.path())
        .env("BIN_DIR", &bin_dir)
        .stdout(File::create(&stdout_path)?)
        .stderr(File::create(&stderr_path)?)
        .spawn()?;
    let started = Instant::now();
    let stderr = || std::fs::read_to_string(&stderr_path).unwrap_or_else(|e| format!("(no stderr: {e})"));
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if started.elapsed() > SCRIPT_TIMEOUT {
            // SIGTERM first: the script's trap tears the namespaces down.
            let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
            std::thread::sleep(Duration::from_secs(5));
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!("netns-demo.sh took longer than {SCRIPT_TIMEOUT:?}:\n{}", stderr());
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let stderr = stderr();
    anyhow::ensure!(status.success(), "netns-demo.sh failed ({status}):\n{stderr}");

    let read = |name: &str| -> anyhow::Result<serde_json::Value> {
        let path = out.path().join(name);
        let text = std::fs::read_to_string(&path).map_err(|e| anyhow::anyhow!("{}: {e}\n{stderr}", path.display()))?;
        Ok(serde_json::from_str(&text)?)
    };
    let drive = read("drive.json")?;
    let count = |v: &serde_json::Value, field: &str| v[field].as_u64().unwrap_or(0);
    // 8 s at 20 commands and 50 feedbacks a second.
    assert!(count(&drive, "commands_applied") > 50, "{drive:#}");
    assert!(count(&drive, "feedback_received") > 100, "{drive:#}");
    let relay = read("relay.json")?;
    assert_eq!(count(&relay, "mappings_opened"), 1, "{relay:#}");
    assert!(relay["up"]["delivered"].as_u64() > Some(100), "{relay:#}");
    assert!(relay["down"]["delivered"].as_u64() > Some(100), "{relay:#}");

    let made = std::fs::read_to_string(out.path().join("namespaces"))?;
    let left = netns_list()?;
    for ns in made.lines().filter(|l| !l.is_empty()) {
        assert!(
            !left.lines().any(|l| l.split_whitespace().next() == Some(ns)),
            "{ns} is still there:\n{left}"
        );
    }
    Ok(())
}

/// Whether `ip netns add` works here: makes and deletes a probe.
fn namespaces_work() -> Result<(), String> {
    let probe = format!("tlop-probe-{}", std::process::id());
    let add = Command::new("ip")
        .args(["netns", "add", &probe])
        .output()
        .map_err(|e| format!("cannot run `ip`: {e}"))?;
    if !add.status.success() {
        return Err(format!(
            "`ip netns add` failed: {}",
            String::from_utf8_lossy(&add.stderr).trim()
        ));
    }
    let del = Command::new("ip")
        .args(["netns", "del", &probe])
        .output()
        .map_err(|e| format!("cannot run `ip`: {e}"))?;
    if !del.status.success() {
        return Err(format!(
            "`ip netns del {probe}` failed: {}",
            String::from_utf8_lossy(&del.stderr).trim()
        ));
    }
    Ok(())
}

/// `target/debug`: this test runs from `target/debug/deps`.
fn debug_bin_dir() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    exe.parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .ok_or_else(|| anyhow::anyhow!("no target directory above {}", exe.display()))
}

fn netns_list() -> anyhow::Result<String> {
    let out = Command::new("ip").args(["netns", "list"]).output()?;
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}
