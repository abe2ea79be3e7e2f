//! The operator's dashboard in a real browser: the demo with `--input web`
//! (`dashboard-demo`, this crate's own binary, which cargo builds with
//! this test from the workspace as it is) with the page open in headless
//! Chromium, driven by `tests/browser/dashboard.mjs` (playwright-core):
//! the page connects and the state flows, ArrowUp held drives the robot
//! forward and its release stops it, Space e-stops it (and it stays still
//! with the key still down), R resets it to ready; a gamepad drives only
//! while its page is in front; a second page that holds a key and closes
//! stops the robot; an e-stop with no link says "E-STOP NOT SENT".
//! Screenshots go to `TARGET/dashboard.png` and
//! `TARGET/dashboard-driving.png`.
//!
//! Protects against a page that does not load or connect, a server that
//! stops sending, a keyboard that does not drive or does not let go, an
//! e-stop button or key that does not stop the robot or fails silently, a
//! hidden page or a closed one that keeps driving, and page errors.
//!
//! Needs node, Chromium (`/usr/bin/chromium` or `$CHROMIUM`) and `npm ci`
//! in `tests/browser`; without them the test prints `SKIPPED: <why>` and
//! passes, unless `TELEOP_REQUIRE_BROWSER=1` (as `.ci/run` sets), when it
//! fails.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// How long the demo may take to print the dashboard's address.
const START_TIMEOUT: Duration = Duration::from_secs(60);
/// How long the browser script may take (it needs about 30 s).
const SCRIPT_TIMEOUT: Duration = Duration::from_secs(150);
/// The demo ends by itself after this long (s), whatever happens here.
const DEMO_TIME_LIMIT_S: u32 = 180;

/// Kills a child process when the test ends, however it ends.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_dashboard_drives_the_demo_robot_in_a_real_browser() -> anyhow::Result<()> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let browser_dir = root.join("tests/browser");
    if let Err(why) = browser_ready(&browser_dir) {
        if std::env::var("TELEOP_REQUIRE_BROWSER").as_deref() == Ok("1") {
            anyhow::bail!("TELEOP_REQUIRE_BROWSER=1 but the browser test cannot run: {why}");
        }
        eprintln!("SKIPPED: dashboard_browser: {why} (set TELEOP_REQUIRE_BROWSER=1 to make this a failure)");
        return Ok(());
    }
    // Built by cargo for this test, from this workspace: never stale.
    let exe = Path::new(env!("CARGO_BIN_EXE_dashboard-demo"));
    let target = exe
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| anyhow::anyhow!("no target directory above {}", exe.display()))?;
    let shot = target.join("dashboard.png");

    let mut demo = Reaped(
        Command::new(exe)
            .arg(DEMO_TIME_LIMIT_S.to_string())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()?,
    );
    let stderr = demo.0.stderr.take().expect("piped");
    let (url_tx, url_rx) = mpsc::channel();
    // Reads the demo's log to the end (so it never blocks on a full pipe),
    // handing over the dashboard's address and keeping the rest.
    let log = std::thread::spawn(move || {
        let mut kept = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(url) = line.trim().strip_prefix("dashboard: ") {
                let _ = url_tx.send(url.to_owned());
            }
            kept.push_str(&line);
            kept.push('\n');
        }
        kept
    });
    let url = match url_rx.recv_timeout(START_TIMEOUT) {
        Ok(url) => url,
        Err(e) => {
            let why = match e {
                mpsc::RecvTimeoutError::Timeout => format!("printed no `dashboard: URL` within {START_TIMEOUT:?}"),
                mpsc::RecvTimeoutError::Disconnected => "exited without printing `dashboard: URL`".to_owned(),
            };
            drop(demo);
            let log = log.join().unwrap_or_default();
            anyhow::bail!("`{}` {why}; its log:\n{log}", exe.display());
        }
    };

    let mut script = Reaped(
        Command::new("node")
            .arg(browser_dir.join("dashboard.mjs"))
            .arg(&url)
            .arg(&shot)
            .current_dir(&browser_dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?,
    );
    let out = drain(script.0.stdout.take().expect("piped"));
    let err = drain(script.0.stderr.take().expect("piped"));
    let started = Instant::now();
    let status = loop {
        if let Some(status) = script.0.try_wait()? {
            break Some(status);
        }
        if started.elapsed() > SCRIPT_TIMEOUT {
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    drop(script);
    let (out, err) = (out.join().unwrap_or_default(), err.join().unwrap_or_default());
    print!("{out}");
    eprint!("{err}");
    drop(demo);
    let demo_log = log.join().unwrap_or_default();
    match status {
        Some(s) if s.success() => {}
        Some(s) => anyhow::bail!("the browser script failed ({s}): {err}\nthe demo's log:\n{demo_log}"),
        None => anyhow::bail!("the browser script took longer than {SCRIPT_TIMEOUT:?}\nthe demo's log:\n{demo_log}"),
    }
    anyhow::ensure!(shot.is_file(), "no screenshot at {}", shot.display());
    println!("dashboard screenshot: {}", shot.display());
    Ok(())
}

/// Node, Chromium and playwright-core are there, or what is missing.
fn browser_ready(browser_dir: &Path) -> Result<(), String> {
    let chromium = std::env::var_os("CHROMIUM").map_or_else(|| PathBuf::from("/usr/bin/chromium"), PathBuf::from);
    if !chromium.is_file() {
        return Err(format!(
            "no Chromium at {} (apt-get install chromium, or set CHROMIUM)",
            chromium.display()
        ));
    }
    match Command::new("node").arg("--version").output() {
        Ok(o) if o.status.success() => {}
        _ => return Err("no `node` on PATH (apt-get install nodejs npm)".into()),
    }
    let module = browser_dir.join("node_modules/playwright-core");
    if !module.is_dir() {
        return Err(format!(
            "no {} (run `npm ci` in {})",
            module.display(),
            browser_dir.display()
        ));
    }
    Ok(())
}

/// Reads `pipe` to the end on a thread.
fn drain(mut pipe: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut text = String::new();
        let _ = pipe.read_to_string(&mut text);
        text
    })
}
