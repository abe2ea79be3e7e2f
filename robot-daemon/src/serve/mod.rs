//! `robot-daemon serve`: the control loop on its own thread, the network on
//! tokio, and a handle to stop them in order (robot at rest first).

pub mod config;
pub mod control;
pub mod net;
pub mod record;
pub mod view;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::mpsc::sync_channel;
use std::time::Duration;

use teleop_protocol::netem::{ImpairmentHandle, NetemSpec};
use teleop_protocol::quic::{Identity, TlsError};
use teleop_record::{RecordError, RecordOptions, Recorder};
use tokio::sync::watch;

use crate::backend::{Backend, SimBackend};
use crate::can::{CanBackend, SimCanBackend, SocketCanBus};
use crate::core::supervisor::{Supervisor, SupervisorConfig, SupervisorError};
use config::{BackendChoice, ServeSettings};
use control::{Clock, Inbound, LoopReport, Telemetry};
use net::{NetCounters, Shared};
use view::ViewFeed;

/// Command datagrams the loop's inbox holds before the network side drops
/// them (a newer command is always on its way).
const INBOX_CAPACITY: usize = 1024;
/// Session events the other inbox holds before their senders wait.
const EVENT_CAPACITY: usize = 256;

/// The daemon could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// TLS or the socket.
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// The supervisor refused the settings.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// The simulator's sonar configuration.
    #[error("scenario sonar: {0}")]
    Sonar(#[from] sim_robot::sonar::InvalidSonarConfig),
    /// The loop thread could not be spawned.
    #[error("cannot start the control loop thread: {0}")]
    Thread(std::io::Error),
    /// The camera's thread could not be spawned.
    #[error("cannot start the camera thread: {0}")]
    ViewThread(std::io::Error),
    /// The CAN interface cannot be opened.
    #[error(transparent)]
    CanOpen(#[from] crate::can::socket::OpenError),
    /// The CAN backend's configuration.
    #[error(transparent)]
    CanConfig(#[from] crate::can::CanConfigError),
    /// The simulated CAN base.
    #[error(transparent)]
    SimCan(#[from] crate::can::sim::SimCanError),
    /// The recording cannot start.
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// A running daemon.
pub struct RobotHandle {
    /// Where it listens, if it does.
    pub local_addr: Option<SocketAddr>,
    /// The robot's state every servo period.
    pub telemetry: watch::Receiver<Telemetry>,
    /// Counts of refused handshakes and inbox overflows.
    pub net: Arc<NetCounters>,
    /// The link impairment's counts, when `--netem-up`/`--netem-down`
    /// impair this robot's link.
    pub impairment: Option<ImpairmentHandle>,
    /// The robot's clock, on which telemetry and view messages are stamped.
    pub clock: Clock,
    /// The camera frames and scenes as they leave, and their counts; `None`
    /// with a real base.
    pub view: Option<ViewFeed>,
    /// The robot's topics on the recording, with `--record` (or a
    /// recorder given to [`start_recording`]): for tasks that record
    /// besides the loop (camera frames, scenes), and its live status.
    pub recording: Option<record::RobotRecorder>,
    endpoint: quinn::Endpoint,
    events: tokio::sync::mpsc::Sender<Inbound>,
    control: std::thread::JoinHandle<LoopReport>,
}

/// Builds the backend the settings name.
pub fn backend(settings: &ServeSettings) -> Result<Box<dyn Backend>, StartError> {
    match &settings.backend {
        BackendChoice::Sim { scenario, seed } => Ok(Box::new(SimBackend::new(
            scenario,
            *seed,
            settings.profile.dap_period_s,
        )?)),
        BackendChoice::Can { interface, config } => {
            let bus = SocketCanBus::open(interface)?;
            Ok(Box::new(CanBackend::new((**config).clone(), Box::new(bus))?))
        }
        BackendChoice::SimCan {
            scenario,
            seed,
            base,
            odometry,
        } => Ok(Box::new(SimCanBackend::new(
            scenario,
            *seed,
            (**base).clone(),
            *odometry,
        )?)),
    }
}

/// Starts the loop and the network with `identity`, recording to
/// `settings.record` if set; call inside tokio.
pub fn start(
    settings: &ServeSettings,
    identity: &Identity,
    backend: Box<dyn Backend>,
) -> Result<RobotHandle, StartError> {
    let recorder = match &settings.record {
        Some(path) => Some(Recorder::create(path, RecordOptions::default())?),
        None => None,
    };
    start_recording(settings, identity, backend, recorder)
}

/// [`start`] recording the robot's topics on `recorder` (one the caller
/// shares, as the demo does with the operator's), whatever
/// `settings.record` says. The loop finishes the recording when it ends.
pub fn start_recording(
    settings: &ServeSettings,
    identity: &Identity,
    backend: Box<dyn Backend>,
    recorder: Option<Recorder>,
) -> Result<RobotHandle, StartError> {
    let supervisor = Supervisor::new(SupervisorConfig {
        robot_name: settings.robot_name.clone(),
        profile: settings.profile.clone(),
        method: settings.method.clone(),
        command_timeout_s: settings.command_timeout_s,
        sonar_timeout_s: settings.sonar_timeout_s,
        brake_decel_mps2: settings.brake_decel_mps2,
        feedback_period_s: settings.feedback_period_s,
        wheel_base_m: backend.wheel_base_m(),
        layout: backend.layout(),
        autonomous_avoidance: settings.autonomous_avoidance,
    })?;
    if !settings.autonomous_avoidance {
        tracing::warn!("autonomous avoidance is off: obstacles are only fed back to the operator");
    }
    let bind = match (settings.listen, &settings.dial) {
        (Some(addr), _) => addr,
        (None, Some((dial, _))) if dial.is_ipv6() => SocketAddr::from(([0u16; 8], 0)),
        (None, _) => SocketAddr::from(([0, 0, 0, 0], 0)),
    };
    let (endpoint, impairment) = identity.endpoint_impaired(bind, &settings.impairment)?;
    if impairment.is_some() {
        let spec = |s: &NetemSpec| if s.is_none() { "none".to_owned() } else { s.to_string() };
        tracing::warn!(
            up = %spec(&settings.impairment.ingress),
            down = %spec(&settings.impairment.egress),
            seed = settings.impairment.seed,
            "the link is impaired in this process (--netem-up/--netem-down)"
        );
    }
    let local_addr = match settings.listen {
        Some(_) => endpoint.local_addr().ok(),
        None => None,
    };

    let clock = Clock::start();
    let recording = recorder.map(|r| record::RobotRecorder::new(&r, clock.now_s(), backend.layout()));
    if let Some(r) = &recording {
        tracing::info!(path = %r.recorder().status().path.display(), "recording the session");
    }
    let loop_record = recording.clone().map(record::LoopRecorder::new);
    let (datagrams, datagrams_rx) = sync_channel(INBOX_CAPACITY);
    let (events, events_rx) = tokio::sync::mpsc::channel(EVENT_CAPACITY);
    let net = Arc::new(NetCounters::default());
    let inboxes = control::Inboxes {
        datagrams: datagrams_rx,
        events: events_rx,
        net: net.clone(),
    };
    let (telemetry_tx, telemetry) = watch::channel(Telemetry {
        t_s: 0.0,
        feedback: supervisor.feedback(0.0),
        stop: None,
        truth: backend.truth(),
        base: backend.health(),
    });
    // The simulator's world on the view stream, rendered on a thread of its own.
    let view = match settings.backend.scenario() {
        Some(scenario) => Some(
            view::start(
                scenario.world(),
                settings.camera,
                telemetry.clone(),
                clock,
                recording.clone(),
            )
            .map_err(StartError::ViewThread)?,
        ),
        None => None,
    };
    tracing::info!(backend = %backend.describe(), method = %settings.method, profile = settings.profile.name, "robot daemon starting");
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || control::run(supervisor, backend, inboxes, clock, telemetry_tx, loop_record))
        .map_err(StartError::Thread)?;

    let shared = Shared::new(datagrams, events.clone(), clock, net.clone()).with_view(view.clone());
    if settings.listen.is_some() {
        tokio::spawn(net::listen(endpoint.clone(), shared.clone()));
    }
    if let Some((addr, name)) = &settings.dial {
        tokio::spawn(net::dial(endpoint.clone(), *addr, name.clone(), shared));
    }
    Ok(RobotHandle {
        local_addr,
        telemetry,
        net,
        impairment,
        clock,
        view,
        recording,
        endpoint,
        events,
        control,
    })
}

/// What `robot-daemon serve` does once started: runs until Ctrl-C (SIGINT)
/// or SIGTERM, brings the robot to rest, and returns the loop's report.
pub async fn until_signal(robot: RobotHandle) -> Result<LoopReport, ServeError> {
    let mut terminate =
        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).map_err(ServeError::Signal)?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.map_err(ServeError::Signal)?,
        _ = terminate.recv() => {}
    }
    tracing::info!("signal received: stopping the robot");
    let report = robot.shutdown().await.ok_or(ServeError::LoopPanicked)?;
    tracing::info!(
        ticks = report.ticks,
        overruns = report.overruns,
        "robot at rest; exiting"
    );
    Ok(report)
}

/// `serve` failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// It did not start.
    #[error(transparent)]
    Start(#[from] StartError),
    /// Signals cannot be awaited.
    #[error("cannot wait for Ctrl-C: {0}")]
    Signal(std::io::Error),
    /// The control loop thread panicked; the base may not have been stopped.
    #[error("the control loop thread panicked")]
    LoopPanicked,
}

/// How long the endpoint may take to tell peers it closes.
const CLOSE_GRACE: Duration = Duration::from_millis(500);

impl RobotHandle {
    /// The endpoint, e.g. to rebind its socket (tests of migration).
    pub fn endpoint(&self) -> &quinn::Endpoint {
        &self.endpoint
    }

    /// Brings the robot to rest, then closes every session: what Ctrl-C
    /// does. `None` if the loop thread had panicked.
    pub async fn shutdown(self) -> Option<LoopReport> {
        // An error means the loop has ended already.
        let _ = self.events.send(Inbound::Shutdown).await;
        let control = self.control;
        let report = tokio::task::spawn_blocking(move || control.join())
            .await
            .ok()
            .and_then(|r| r.ok());
        // The loop has waited for its last feedback to leave.
        self.endpoint.close(0u32.into(), b"robot daemon shutting down");
        let _ = tokio::time::timeout(CLOSE_GRACE, self.endpoint.wait_idle()).await;
        if let Some(view) = &self.view {
            tracing::info!(report = ?view.counters.report(), "view stream");
        }
        if let Some(impairment) = &self.impairment {
            // Egress is down, ingress up, on the robot.
            let s = impairment.stats();
            tracing::info!(stats = %s, "link impairment (egress = down, ingress = up)");
        }
        report
    }
}
