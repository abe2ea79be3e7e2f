//! Shared setup for the end-to-end tests: certificates in a temporary
//! directory, a robot daemon on loopback with the simulator, a raw
//! controller that can send any bytes, and a recorder of the robot's own
//! telemetry.

pub mod lab;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use robot_daemon::serve::config::{ServeConfig, ServeSettings};
use robot_daemon::serve::control::Telemetry;
use robot_daemon::serve::{self, RobotHandle};
use teleop_protocol::codec;
use teleop_protocol::operator_to_robot::{self as up, Command};
use teleop_protocol::quic::Identity;
use teleop_protocol::robot_to_operator::{self as down, Feedback};
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role};
use tokio::sync::watch;

use operator_station::drive::{self, Dial, Session};

/// A shipped scenario by file stem, e.g. `fig11`.
pub fn scenario(stem: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../sim-robot/scenarios")
        .join(format!("{stem}.toml"))
}

/// An open floor 20 m across with the robot in the middle facing +x: for
/// tests about stopping, where obstacles would only get in the way.
pub const OPEN_FLOOR: &str = r#"
name = "open-floor"
duration_s = 3600.0
seed = 1

[robot]
start = [0.0, 0.0]
heading_deg = 0.0

[operator]
waypoints = [[8.0, 0.0]]
speed_mps = 0.5
goal_tolerance_m = 0.2

[[obstacle]]
circle = { center = [0.0, 10.0], radius = 0.3 }
"#;

/// Certificates made by `certs init` in a temporary directory: a robot
/// `robot` and operators `operator` and `second`.
pub struct Pki {
    dir: tempfile::TempDir,
}

impl Pki {
    /// Makes them.
    pub fn new() -> anyhow::Result<Pki> {
        let dir = tempfile::tempdir()?;
        let certs = dir.path().join("certs");
        teleop_protocol::certs::init_dir(&certs, "robot", &["operator".into(), "second".into()])?;
        Ok(Pki { dir })
    }

    /// The certificate directory.
    pub fn dir(&self) -> PathBuf {
        self.dir.path().join("certs")
    }

    /// Peer `name`'s identity.
    pub fn identity(&self, name: &str) -> anyhow::Result<Identity> {
        Ok(Identity::load(&self.dir(), name)?)
    }

    /// A scratch file path inside the temporary directory.
    pub fn scratch(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

/// Robot settings on loopback (ephemeral port) for a scenario file, with
/// `tweak` applied to the configuration first.
pub fn settings(scenario: &Path, tweak: impl FnOnce(&mut ServeConfig)) -> anyhow::Result<ServeSettings> {
    let mut config = ServeConfig {
        listen: Some(SocketAddr::from(([127, 0, 0, 1], 0))),
        scenario: Some(scenario.into()),
        ..ServeConfig::default()
    };
    tweak(&mut config);
    Ok(config.settle()?)
}

/// Starts a robot daemon in this process.
pub fn start_robot(pki: &Pki, settings: &ServeSettings) -> anyhow::Result<RobotHandle> {
    Ok(serve::start(
        settings,
        &pki.identity("robot")?,
        serve::backend(settings)?,
    )?)
}

/// The robot's address, for dialling.
pub fn dial(robot: &RobotHandle) -> Dial {
    Dial::Connect {
        addr: robot.local_addr.expect("the test robot listens"),
        server_name: "robot".into(),
    }
}

/// A session opened by hand: sends whatever bytes a test wants.
pub struct RawSession {
    /// The session.
    pub session: Session,
    endpoint: quinn::Endpoint,
}

impl RawSession {
    /// Opens a session to `robot` as `name` with `role`.
    pub async fn open(pki: &Pki, robot: &RobotHandle, name: &str, role: Role) -> anyhow::Result<RawSession> {
        let endpoint = pki.identity(name)?.endpoint(SocketAddr::from(([127, 0, 0, 1], 0)))?;
        let session = drive::open(&endpoint, &dial(robot), role, name).await?;
        Ok(RawSession { session, endpoint })
    }

    /// Wraps a session the caller opened on `endpoint`.
    pub fn from_session(session: Session, endpoint: quinn::Endpoint) -> RawSession {
        RawSession { session, endpoint }
    }

    /// Sends a command datagram.
    pub fn command(&self, command: Command) -> anyhow::Result<()> {
        self.bytes(codec::encode(&up::Datagram::Command(command), MAX_DATAGRAM_BYTES)?)
    }

    /// Sends raw bytes as a datagram.
    pub fn bytes(&self, bytes: Vec<u8>) -> anyhow::Result<()> {
        Ok(self.session.connection.send_datagram(bytes.into())?)
    }

    /// The oldest feedback datagram not yet read (quinn buffers them), within `timeout`.
    pub async fn feedback(&self, timeout: Duration) -> anyhow::Result<Feedback> {
        let bytes = tokio::time::timeout(timeout, self.session.connection.read_datagram()).await??;
        match codec::decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES)? {
            down::Datagram::Feedback(f) => Ok(f),
        }
    }

    /// Every feedback until the robot closes the session (what came before
    /// the close is read first), with `between` called before each read of
    /// at most 20 ms; an error if it is still open after `within`.
    pub async fn feedback_until_closed(
        &self,
        within: Duration,
        mut between: impl FnMut(&RawSession) -> anyhow::Result<()>,
    ) -> anyhow::Result<Vec<Feedback>> {
        let deadline = std::time::Instant::now() + within;
        let mut all = Vec::new();
        loop {
            anyhow::ensure!(std::time::Instant::now() < deadline, "the session outlived {within:?}");
            between(self)?;
            match self.feedback(Duration::from_millis(20)).await {
                Ok(f) => all.push(f),
                Err(_) if !self.is_open() => return Ok(all),
                Err(_) => continue,
            }
        }
    }

    /// Whether the connection is still up.
    pub fn is_open(&self) -> bool {
        self.session.connection.close_reason().is_none()
    }

    /// Closes it.
    pub fn close(self) {
        self.session.connection.close(0u32.into(), b"test done");
        self.endpoint.close(0u32.into(), b"test done");
    }
}

/// A command with the stick forward at `v` m/s and the deadman held.
pub fn forward(seq: u64, sent_at_us: u64, v: f64) -> Command {
    Command {
        seq,
        sent_at_us,
        x_d: [v * 0.05, 0.0],
        v_d: [v, 0.0],
        enable: true,
    }
}

/// Every telemetry update the robot publishes, collected until stopped.
pub struct Recorder {
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<Vec<Telemetry>>,
}

impl Recorder {
    /// Starts recording `robot`'s telemetry.
    pub fn start(robot: &RobotHandle) -> Recorder {
        let mut rx = robot.telemetry.clone();
        let (stop, mut stopped) = watch::channel(false);
        let task = tokio::spawn(async move {
            let mut log = Vec::new();
            loop {
                tokio::select! {
                    changed = rx.changed() => {
                        if changed.is_err() { break; }
                        log.push(rx.borrow_and_update().clone());
                    }
                    _ = stopped.changed() => break,
                }
            }
            log
        });
        Recorder { stop, task }
    }

    /// Stops and returns the log.
    pub async fn finish(self) -> Vec<Telemetry> {
        let _ = self.stop.send(true);
        self.task.await.unwrap_or_default()
    }
}

/// Speed |u| of a telemetry sample (m/s).
pub fn speed(t: &Telemetry) -> f64 {
    t.feedback.twist[0].abs()
}

/// Waits, with no polling, for the robot's telemetry to satisfy `ok`; on a
/// timeout the error shows the robot's speed, status, stop reason and base
/// health then.
pub async fn until(
    robot: &RobotHandle,
    what: &str,
    within: Duration,
    ok: impl FnMut(&Telemetry) -> bool,
) -> anyhow::Result<Telemetry> {
    let mut rx = robot.telemetry.clone();
    match tokio::time::timeout(within, rx.wait_for(ok)).await {
        Ok(t) => Ok(t?.clone()),
        Err(_) => {
            let now = robot.telemetry.borrow().clone();
            anyhow::bail!(
                "not {what} within {within:?}: u = {:.3} m/s, status {:?}, stop {:?}, base {:?}",
                now.feedback.twist[0],
                now.feedback.status,
                now.stop,
                now.base
            )
        }
    }
}
