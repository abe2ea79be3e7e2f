//! `operator-station drive`: the session glue. Dials the robot (or accepts
//! its call), says hello, then runs three things until the input is done or
//! the link is gone:
//!
//! - the GPP thread, every T3 on absolute deadlines: reads the input, sends
//!   the command datagram, renders the torque and the status line;
//! - a datagram reader that hands each feedback to the [`Link`];
//! - the control stream: e-stop, parameters, and a ping every second for
//!   the clock offset.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use teleop_protocol::codec::{self, DecodeError};
use teleop_protocol::netem::{ImpairmentHandle, LinkImpairment};
use teleop_protocol::operator_to_robot::{self as up, Hello, Ping};
use teleop_protocol::quic::{Identity, StreamError, TlsError, read_message, read_view, write_message};
use teleop_protocol::robot_to_operator::{self as down, Reject, Status, Welcome};
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role, WIRE_VERSION};
use tokio::sync::mpsc;
use tracing::Instrument;

use crate::delay::DelayShaping;
use crate::haptics::HapticSink;
use crate::input::{Action, InputSource, Stick};
use crate::link::{DriveReport, HapticConfig, Link, LinkStatus, Torque};
use crate::record::{GppRecorder, OperatorRecorder};
use crate::view::SharedView;
use crate::web::Dashboard;
use teleop_protocol::micros;

/// Who dials whom. The roles in the session do not depend on it.
#[derive(Debug, Clone)]
pub enum Dial {
    /// Dial the robot at `addr`; its certificate must name `server_name`.
    Connect {
        /// The robot's address.
        addr: SocketAddr,
        /// The robot's certificate name.
        server_name: String,
    },
    /// Wait for the robot to dial us on `addr` (robots behind NAT).
    Listen {
        /// Where to listen.
        addr: SocketAddr,
    },
}

/// Everything `drive` needs.
pub struct DriveOptions {
    /// Who dials whom.
    pub dial: Dial,
    /// Our certificate and the CA.
    pub identity: Identity,
    /// Our name, for the robot's logs and its refusals.
    pub client_name: String,
    /// Controller or observer.
    pub role: Role,
    /// Where X_m comes from.
    pub input: Box<dyn InputSource>,
    /// Where τ_b goes.
    pub haptic: Box<dyn HapticSink>,
    /// K_b, saturation and fade.
    pub haptics: HapticConfig,
    /// Print a live status line on stderr.
    pub status_line: bool,
    /// End the session after this long (s), whatever the input says.
    pub time_limit_s: Option<f64>,
    /// The delay-aware remedy, if on.
    pub delay_shaping: Option<DelayShaping>,
    /// What the operator sees (camera, scene), from the view stream; pass
    /// one you keep to show it.
    pub view: SharedView,
    /// The dashboard that shows the session (`--ui web`).
    pub dashboard: Option<Dashboard>,
    /// Record the operator's topics here (the caller finishes it).
    pub record: Option<teleop_record::Recorder>,
}

/// A session could not be held.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// Certificates or socket.
    #[error(transparent)]
    Tls(#[from] TlsError),
    /// The robot could not be reached or the handshake failed.
    #[error(
        "cannot connect to {addr}: {why} (check that the peer runs, that its UDP port is open, and that both \
         certificates come from the same CA)"
    )]
    Connect {
        /// Whom we dialled or where we listened.
        addr: String,
        /// What went wrong.
        why: String,
    },
    /// The robot refused the session.
    #[error("the robot refused the session: {0}")]
    Rejected(Reject),
    /// The robot broke the protocol during the handshake.
    #[error("handshake with the robot failed: {0}")]
    Handshake(String),
}

/// How long the handshake may take.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);
/// Disabled commands sent at the end so the robot brakes at once instead of
/// waiting for its watchdog.
const FAREWELL_COMMANDS: u32 = 3;
/// Longest the session waits at the end for the robot to echo its last
/// command.
const LAST_FEEDBACK_WAIT: Duration = Duration::from_millis(500);
/// Status line refresh period.
const STATUS_PERIOD: Duration = Duration::from_millis(100);

/// An open session: the connection, its control stream and the welcome.
pub struct Session {
    /// The QUIC connection.
    pub connection: quinn::Connection,
    /// Control stream, operator to robot.
    pub send: quinn::SendStream,
    /// Control stream, robot to operator.
    pub recv: quinn::RecvStream,
    /// What the robot said.
    pub welcome: Welcome,
}

/// Dials (or accepts) and opens a session with `role`: the handshake alone,
/// for `drive` and for tools and tests that want the raw session.
pub async fn open(
    endpoint: &quinn::Endpoint,
    dial: &Dial,
    role: Role,
    client_name: &str,
) -> Result<Session, DriveError> {
    let connection = tokio::time::timeout(HANDSHAKE_TIMEOUT, connect(endpoint, dial))
        .await
        .map_err(|_| DriveError::Connect {
            addr: describe(dial),
            why: format!("no answer within {} s", HANDSHAKE_TIMEOUT.as_secs()),
        })??;
    let handshake = async {
        let (mut send, mut recv) = connection.open_bi().await.map_err(|e| e.to_string())?;
        let hello = up::Control::Hello(Hello {
            version: WIRE_VERSION,
            role,
            client_name: client_name.to_owned(),
        });
        write_message(&mut send, &hello).await.map_err(|e| e.to_string())?;
        let answer = read_message::<down::Control>(&mut recv)
            .await
            .map_err(|e| e.to_string())?;
        Ok::<_, String>((send, recv, answer))
    };
    let (send, recv, answer) = match tokio::time::timeout(HANDSHAKE_TIMEOUT, handshake).await {
        Ok(Ok(x)) => x,
        Ok(Err(why)) => {
            // A TLS refusal arrives as the connection closing right after connect.
            let why = connection.close_reason().map_or(why, |r| r.to_string());
            return Err(DriveError::Connect {
                addr: describe(dial),
                why,
            });
        }
        Err(_) => return Err(DriveError::Handshake("no welcome within the timeout".into())),
    };
    match answer {
        Some(down::Control::Welcome(welcome)) => {
            check_welcome(&welcome).map_err(DriveError::Handshake)?;
            Ok(Session {
                connection,
                send,
                recv,
                welcome,
            })
        }
        Some(down::Control::Reject(Reject::LeaseHeld { holder })) => Err(DriveError::Rejected(Reject::LeaseHeld {
            holder: teleop_protocol::printable_name(&holder),
        })),
        Some(down::Control::Reject(reject)) => Err(DriveError::Rejected(reject)),
        other => Err(DriveError::Handshake(format!("expected a welcome, got {other:?}"))),
    }
}

/// The robot's welcome is input too: periods and limits the GPP will use
/// must be numbers it can run with.
fn check_welcome(w: &Welcome) -> Result<(), String> {
    let p = &w.periods;
    for (name, v, max) in [
        ("gpp period", p.gpp_s, 10.0),
        ("feedback period", p.feedback_s, 10.0),
        ("top speed", w.limits.max_speed_mps, 20.0),
    ] {
        if !(v.is_finite() && v > 0.0 && v <= max) {
            return Err(format!("the robot's {name} is {v}, outside (0, {max}]"));
        }
    }
    Ok(())
}

async fn connect(endpoint: &quinn::Endpoint, dial: &Dial) -> Result<quinn::Connection, DriveError> {
    let fail = |why: String| DriveError::Connect {
        addr: describe(dial),
        why,
    };
    match dial {
        Dial::Connect { addr, server_name } => endpoint
            .connect(*addr, server_name)
            .map_err(|e| fail(e.to_string()))?
            .await
            .map_err(|e| fail(e.to_string())),
        Dial::Listen { .. } => loop {
            let incoming = endpoint.accept().await.ok_or_else(|| fail("endpoint closed".into()))?;
            let remote = incoming.remote_address();
            match incoming.await {
                Ok(c) => return Ok(c),
                Err(e) => tracing::warn!(%remote, error = %e, "refused a connection in the handshake"),
            }
        },
    }
}

fn describe(dial: &Dial) -> String {
    match dial {
        Dial::Connect { addr, server_name } => format!("{server_name} at {addr}"),
        Dial::Listen { addr } => format!("robots dialling {addr}"),
    }
}

/// Runs a whole session and returns its report.
pub async fn drive(options: DriveOptions) -> Result<DriveReport, DriveError> {
    drive_impaired(options, &LinkImpairment::none()).await.0
}

/// [`drive`] over a link impaired beneath QUIC as `impairment` says
/// (`--netem-up`/`--netem-down`), with a handle on the impairment's counts
/// (`None` when nothing is impaired) that stays readable whatever the
/// session's result.
pub async fn drive_impaired(
    options: DriveOptions,
    impairment: &LinkImpairment,
) -> (Result<DriveReport, DriveError>, Option<ImpairmentHandle>) {
    let bind = match &options.dial {
        Dial::Listen { addr } => *addr,
        Dial::Connect { addr, .. } if addr.is_ipv6() => SocketAddr::from(([0u16; 8], 0)),
        Dial::Connect { .. } => SocketAddr::from(([0, 0, 0, 0], 0)),
    };
    let (endpoint, handle) = match options.identity.endpoint_impaired(bind, impairment) {
        Ok(made) => made,
        Err(e) => return (Err(e.into()), None),
    };
    let report = drive_on(&endpoint, options).await;
    endpoint.close(0u32.into(), b"operator done");
    let _ = tokio::time::timeout(Duration::from_millis(500), endpoint.wait_idle()).await;
    (report, handle)
}

/// Runs a whole session on an endpoint the caller made (e.g. one already
/// listening for a robot to dial it); `options.identity` is not used.
pub async fn drive_on(endpoint: &quinn::Endpoint, options: DriveOptions) -> Result<DriveReport, DriveError> {
    let session = open(endpoint, &options.dial, options.role, &options.client_name).await?;
    let span = tracing::info_span!("session", id = format_args!("{:012x}", session.welcome.session_id));
    Ok(run(session, options).instrument(span).await)
}

async fn run(session: Session, options: DriveOptions) -> DriveReport {
    let Session {
        connection,
        send,
        recv,
        welcome,
    } = session;
    let clock = Instant::now();
    let now_s = move || clock.elapsed().as_secs_f64();
    tracing::info!(
        robot = %welcome.robot_name,
        role = %welcome.role,
        method = %welcome.method,
        input = %options.input.describe(),
        "session open"
    );
    let link = Arc::new(Mutex::new(
        Link::new(welcome, options.haptics, now_s()).with_delay_shaping(options.delay_shaping),
    ));

    let dashboard = options.dashboard.clone();
    if let Some(d) = &dashboard {
        d.attach(link.clone(), clock, options.view.clone());
    }

    let record = options.record.as_ref().map(|r| OperatorRecorder::new(r, now_s()));
    let reader = tokio::spawn(read_feedback(connection.clone(), link.clone(), clock, record.clone()).in_current_span());
    let viewer = tokio::spawn(
        read_view_stream(connection.clone(), options.view.clone(), clock, record.clone()).in_current_span(),
    );
    let (control_tx, control_rx) = mpsc::channel(CONTROL_QUEUED);
    let writer = tokio::spawn(write_control(send, control_rx, clock).in_current_span());
    let listener = tokio::spawn(read_control(recv, link.clone(), clock, dashboard.clone()).in_current_span());

    let gpp = {
        let (connection, link) = (connection.clone(), link.clone());
        let span = tracing::Span::current();
        let DriveOptions {
            input,
            haptic,
            role,
            status_line,
            time_limit_s,
            dashboard,
            ..
        } = options;
        std::thread::Builder::new().name("gpp".into()).spawn(move || {
            let _entered = span.enter();
            gpp_loop(GppLoop {
                connection,
                link,
                input,
                haptic,
                control: ControlOut::new(control_tx),
                role,
                status_line,
                time_limit_s,
                clock,
                dashboard,
                record: record.map(GppRecorder::new),
            })
        })
    };
    match gpp {
        Ok(handle) => {
            let _ = tokio::task::spawn_blocking(move || handle.join()).await;
        }
        Err(e) => tracing::error!(error = %e, "cannot start the GPP thread"),
    }
    // Let the robot's answer to the last command arrive, so the report's
    // counts are the robot's final ones; a refused last command is never
    // echoed, so the wait is bounded.
    let deadline = tokio::time::Instant::now() + LAST_FEEDBACK_WAIT;
    while !lock(&link).caught_up() && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    reader.abort();
    viewer.abort();
    listener.abort();
    let _ = writer.await;
    if let Some(d) = &dashboard {
        d.detach();
    }
    connection.close(0u32.into(), b"operator done");
    let report = lock(&link).report(now_s());
    tracing::info!(
        commands = report.commands_sent,
        feedback = report.feedback_received,
        rtt_p50_ms = report.rtt_ms.p50,
        "session closed"
    );
    report
}

struct GppLoop {
    connection: quinn::Connection,
    link: Arc<Mutex<Link>>,
    input: Box<dyn InputSource>,
    haptic: Box<dyn HapticSink>,
    control: ControlOut,
    role: Role,
    status_line: bool,
    time_limit_s: Option<f64>,
    clock: Instant,
    dashboard: Option<Dashboard>,
    record: Option<GppRecorder>,
}

fn gpp_loop(mut g: GppLoop) {
    let period = Duration::from_secs_f64(lock(&g.link).gpp().period_s.max(1e-3));
    let mut deadline = Instant::now();
    let mut last_status = Instant::now();
    let mut stderr = std::io::stderr();
    if g.status_line {
        // CR LF: the keyboard source has the terminal in raw mode.
        let _ = write!(stderr, "Input: {}\r\n", g.input.describe());
    }
    loop {
        deadline += period;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else if now - deadline > period {
            deadline = now;
        }
        let now_s = g.clock.elapsed().as_secs_f64();
        if let Some(reason) = g.connection.close_reason() {
            tracing::warn!(%reason, "link to the robot closed");
            break;
        }
        // The motors push first; the hand (or the model of one) feels it.
        let (torque, view) = {
            let mut link = lock(&g.link);
            let torque = link.torque(now_s);
            let view = link.view(&torque);
            (torque, view)
        };
        g.haptic.render(&torque);
        let sample = g.input.sample(now_s, &view);
        let mut quit = sample.finished || g.time_limit_s.is_some_and(|limit| now_s >= limit);
        g.control.flush();
        for action in &sample.actions {
            match action {
                Action::Quit => quit = true,
                other => g.control.push(other),
            }
        }
        if quit {
            break;
        }
        let status = {
            let mut link = lock(&g.link);
            if g.role == Role::Controller {
                let command = link.command(now_s, &sample.stick);
                send_command(&g.connection, command);
                if let Some(r) = &g.record {
                    r.command(now_s, &command);
                }
            }
            if let Some(d) = &g.dashboard {
                d.on_period(&link, &torque, &sample.stick);
            }
            link.status(now_s)
        };
        if let Some(r) = g.record.as_mut() {
            let f_b = lock(&g.link).last_feedback().map_or([0.0; 2], |(f, _)| f.force);
            r.period(now_s, &sample.stick, &torque, f_b, &status);
        }
        if g.status_line && last_status.elapsed() >= STATUS_PERIOD {
            last_status = Instant::now();
            let _ = write!(stderr, "\r\x1b[K{}", status_line(&status, &torque, &sample.stick));
            let _ = stderr.flush();
        }
    }
    g.haptic.release();
    if g.role == Role::Controller && g.connection.close_reason().is_none() {
        for _ in 0..FAREWELL_COMMANDS {
            let now_s = g.clock.elapsed().as_secs_f64();
            let command = lock(&g.link).command(now_s, &Stick::default());
            send_command(&g.connection, command);
            if let Some(r) = &g.record {
                r.command(now_s, &command);
            }
            std::thread::sleep(period);
        }
    }
    if g.status_line {
        let _ = writeln!(stderr);
    }
    // Dropping the control sender ends the writer task.
}

fn send_command(connection: &quinn::Connection, command: up::Command) {
    match codec::encode(&up::Datagram::Command(command), MAX_DATAGRAM_BYTES) {
        Ok(bytes) => {
            if let Err(e) = connection.send_datagram(bytes.into()) {
                tracing::debug!(error = %e, "command not sent");
            }
        }
        Err(e) => tracing::error!(error = %e, "cannot encode a command"),
    }
}

async fn read_feedback(
    connection: quinn::Connection,
    link: Arc<Mutex<Link>>,
    clock: Instant,
    record: Option<OperatorRecorder>,
) {
    while let Ok(bytes) = connection.read_datagram().await {
        let now_s = clock.elapsed().as_secs_f64();
        match codec::decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES) {
            Ok(down::Datagram::Feedback(f)) => {
                if let Some(r) = &record {
                    r.feedback(now_s, &f);
                }
                lock(&link).on_feedback(now_s, f)
            }
            Err(e) => {
                tracing::debug!(error = %e, "undecodable datagram from the robot");
                lock(&link).on_undecodable();
            }
        }
    }
}

/// Reads the robot's view bursts, one unidirectional stream each, into
/// `view`. A burst is dropped (and with it the robot's credit returned) as
/// soon as it is read, so the robot can send the next; a message that does
/// not decode or is out of bounds is counted and skipped, and one whose
/// length is over the limit ends its burst (the framing is lost), not the
/// next.
async fn read_view_stream(
    connection: quinn::Connection,
    view: SharedView,
    clock: Instant,
    record: Option<OperatorRecorder>,
) {
    while let Ok(mut recv) = connection.accept_uni().await {
        loop {
            let message = read_view(&mut recv).await;
            let now_s = clock.elapsed().as_secs_f64();
            match message {
                Ok(Some(down::View::Frame(frame))) => {
                    if let Some(r) = &record {
                        r.camera(now_s, &frame);
                    }
                    let mut v = view.lock();
                    v.frames += 1;
                    v.frame = Some((frame, now_s));
                }
                Ok(Some(down::View::Scene(scene))) => {
                    if let Some(r) = &record {
                        r.scene(now_s, &scene);
                    }
                    view.lock().scene = Some((scene, now_s));
                }
                Ok(None) => break,
                Err(StreamError::Decode(DecodeError::TooLarge { len, max })) => {
                    view.lock().refused += 1;
                    tracing::warn!(len, max, "view message over the limit; its burst is dropped");
                    break;
                }
                Err(e @ (StreamError::Decode(_) | StreamError::Invalid(_))) => {
                    view.lock().refused += 1;
                    tracing::debug!(error = %e, "view message refused");
                }
                Err(e) => {
                    tracing::debug!(error = %e, "view burst ended early");
                    break;
                }
            }
        }
    }
}

/// Ping period for the clock offset.
const PING_PERIOD: Duration = Duration::from_secs(1);

/// Control messages waiting for the control stream. The GPP thread never
/// waits for room ([`ControlOut`]); each period adds at most an e-stop,
/// the dashboard's resets and parameter changes (at most 64) and the
/// `--input` source's few, and pings are made by the writer itself.
const CONTROL_QUEUED: usize = 128;

/// The GPP thread's end of the control stream; never blocks. When the
/// queue is full (the stream is not keeping up), resets and parameter
/// changes are dropped and logged, and an e-stop is owed: sent first as
/// soon as there is room, with nothing queued before it meanwhile (a
/// reset must never overtake or cancel it).
struct ControlOut {
    tx: mpsc::Sender<up::Control>,
    estop_owed: bool,
}

impl ControlOut {
    fn new(tx: mpsc::Sender<up::Control>) -> ControlOut {
        ControlOut { tx, estop_owed: false }
    }

    /// Sends an owed e-stop if there is room now.
    fn flush(&mut self) {
        if self.estop_owed {
            match self.tx.try_send(up::Control::EStop) {
                Ok(()) | Err(mpsc::error::TrySendError::Closed(_)) => self.estop_owed = false,
                Err(mpsc::error::TrySendError::Full(_)) => {}
            }
        }
    }

    /// Queues what `action` asks the robot for (`Quit` is the caller's).
    fn push(&mut self, action: &Action) {
        let message = match action {
            Action::EStop => {
                tracing::warn!("e-stop requested");
                self.estop_owed = true;
                self.flush();
                if self.estop_owed {
                    tracing::warn!("the control stream is not keeping up: the e-stop goes as soon as it does");
                }
                return;
            }
            Action::ResetEStop => up::Control::ResetEStop,
            Action::SetParams(params) => up::Control::SetParams(params.clone()),
            Action::Quit => return,
        };
        self.flush();
        if self.estop_owed {
            tracing::warn!(?message, "dropped: an e-stop waits for the control stream");
            return;
        }
        match self.tx.try_send(message) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(message)) => {
                tracing::warn!(?message, "the control stream is not keeping up: dropped");
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }
}

async fn write_control(mut send: quinn::SendStream, mut outgoing: mpsc::Receiver<up::Control>, clock: Instant) {
    let mut ping = tokio::time::interval(PING_PERIOD);
    let mut id = 0u32;
    loop {
        let message = tokio::select! {
            m = outgoing.recv() => match m {
                Some(m) => m,
                None => break,
            },
            _ = ping.tick() => {
                id = id.wrapping_add(1);
                up::Control::Ping(Ping { id, sent_at_us: micros(clock.elapsed().as_secs_f64()) })
            }
        };
        if let Err(e) = write_message(&mut send, &message).await {
            tracing::warn!(error = %e, "control stream closed");
            return;
        }
    }
    let _ = send.finish();
}

async fn read_control(
    mut recv: quinn::RecvStream,
    link: Arc<Mutex<Link>>,
    clock: Instant,
    dashboard: Option<Dashboard>,
) {
    use crate::web::core::Answer;
    let tell = |answer: Answer| {
        if let Some(d) = &dashboard {
            d.on_answer(answer);
        }
    };
    loop {
        match read_message::<down::Control>(&mut recv).await {
            Ok(Some(down::Control::Pong(pong))) => lock(&link).on_pong(clock.elapsed().as_secs_f64(), &pong),
            Ok(Some(down::Control::Refused { reason })) => {
                tracing::warn!(%reason, "the robot refused a request");
                tell(Answer::Refused { reason });
            }
            Ok(Some(down::Control::ParamsApplied { method, gains })) => {
                tracing::info!(%method, ?gains, "parameters applied");
                tell(Answer::ParamsApplied { method, gains });
            }
            Ok(Some(other)) => tracing::warn!(message = ?other, "unexpected control message"),
            Ok(None) => return,
            Err(e) => {
                tracing::debug!(error = %e, "control stream ended");
                return;
            }
        }
    }
}

/// The link's mutex; a panic elsewhere while holding it leaves plain data
/// that is still safe to read.
fn lock(link: &Mutex<Link>) -> MutexGuard<'_, Link> {
    link.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The one-line live status: RTT, loss, command age, F_b and τ_b, watchdog.
pub fn status_line(s: &LinkStatus, t: &Torque, stick: &Stick) -> String {
    let ms = |v: Option<f64>| v.map_or("    -".to_string(), |v| format!("{v:5.1}"));
    let flags = s.status;
    let state = if flags.has(Status::ESTOP) {
        "E-STOP (r resets)"
    } else if flags.has(Status::SHUTTING_DOWN) {
        "robot shutting down"
    } else if s.feedback_age_s.is_none_or(|a| a > 0.5) {
        "NO FEEDBACK"
    } else if flags.has(Status::BASE_FAULT) {
        "BASE FAULT: robot braked (see its log)"
    } else if flags.has(Status::WATCHDOG) {
        "watchdog stop"
    } else if flags.has(Status::SONAR_STALE) {
        "sonar stale: turn only"
    } else if flags.has(Status::DEADMAN_RELEASED) {
        "deadman released"
    } else {
        "driving"
    };
    let tau = (t.tau[0].hypot(t.tau[1])).min(1.0);
    let bar: String = (0..10)
        .map(|i| if (i as f64) < tau * 10.0 { '#' } else { '.' })
        .collect();
    format!(
        "RTT {} ms | loss up {:4.1}% down {:4.1}% | cmd age {} ms | F_b {:5.1} N | tau [{bar}]{} | stick {:+.2} {:+.2} | {state}",
        ms(s.rtt_ms),
        s.loss_up * 100.0,
        s.loss_down * 100.0,
        ms(s.command_age_ms),
        s.force_n,
        if t.saturated { " SAT" } else { "" },
        stick.x_m.x,
        stick.x_m.y,
    )
}

/// The GPP thread's end of the control stream. Protects against an e-stop
/// lost to a full queue, a reset that overtakes it, and a GPP thread that
/// waits for a stalled stream.
#[cfg(test)]
mod tests {
    use teleop_protocol::operator_to_robot::SetParams;

    use super::*;

    fn params() -> Action {
        Action::SetParams(SetParams {
            method: Some("potential-field".into()),
            gains: Vec::new(),
        })
    }

    fn kinds(rx: &mut mpsc::Receiver<up::Control>) -> Vec<&'static str> {
        std::iter::from_fn(|| rx.try_recv().ok())
            .map(|m| match m {
                up::Control::EStop => "estop",
                up::Control::ResetEStop => "reset",
                up::Control::SetParams(_) => "params",
                _ => "other",
            })
            .collect()
    }

    #[test]
    fn a_full_control_queue_keeps_the_estop_and_lets_nothing_overtake_it() {
        let (tx, mut rx) = mpsc::channel(2);
        let mut out = ControlOut::new(tx);
        out.push(&params());
        out.push(&params());
        // Full: the e-stop is owed, never blocks, and a reset waits behind it.
        out.push(&Action::EStop);
        out.push(&Action::ResetEStop);
        assert!(out.estop_owed);
        assert_eq!(
            kinds(&mut rx),
            ["params", "params"],
            "the reset asked for while it waited is dropped"
        );
        // Room: the e-stop goes first.
        out.push(&params());
        assert_eq!(kinds(&mut rx), ["estop", "params"]);
        out.push(&Action::ResetEStop);
        assert_eq!(kinds(&mut rx), ["reset"]);
        // Room at the next period: flushed then.
        out.push(&params());
        out.push(&params());
        out.push(&Action::EStop);
        let _ = rx.try_recv();
        out.flush();
        assert!(!out.estop_owed);
        assert_eq!(kinds(&mut rx), ["params", "estop"]);
    }
}
