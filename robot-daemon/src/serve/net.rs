//! The robot's network side (tokio + quinn): accept or dial connections,
//! run each session's handshake, read its datagrams and control stream, and
//! pass everything to the control loop. Nothing here decides anything; the
//! supervisor does.
//!
//! Two bounded inboxes: command datagrams go with `try_send` and are
//! dropped (and counted) when the loop is behind, since a newer command is
//! on its way; session events (join, leave, e-stop, parameters) are awaited
//! into theirs, so none is ever lost, and a peer that floods the control
//! stream only slows its own stream. Observers' command datagrams are
//! dropped here, so that they cannot crowd out the controller's.

use std::hash::{BuildHasher, RandomState};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::time::Duration;

use teleop_protocol::codec::{self, DecodeError};
use teleop_protocol::operator_to_robot::{self as up, Hello};
use teleop_protocol::quic::{StreamError, read_message, write_message};
use teleop_protocol::robot_to_operator::{self as down, Pong, Reject};
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role};
use tokio::sync::oneshot;
use tracing::Instrument;

use super::control::{Clock, Inbound};
use crate::core::session::SessionId;
use teleop_protocol::micros;

/// How long a new connection has to open its control stream and say hello.
pub const HELLO_TIMEOUT: Duration = Duration::from_secs(5);

/// Pause between attempts when dialling an operator station.
pub const REDIAL_DELAY: Duration = Duration::from_secs(1);

/// What every session task shares.
#[derive(Clone)]
pub struct Shared {
    /// The loop's datagram inbox.
    pub datagrams: SyncSender<Inbound>,
    /// The loop's event inbox.
    pub events: tokio::sync::mpsc::Sender<Inbound>,
    /// The robot's clock.
    pub clock: Clock,
    /// Connections refused in the TLS handshake, and dropped datagrams.
    pub counters: Arc<NetCounters>,
    /// What each session's view stream sends, when there is a simulator.
    pub view: Option<super::view::ViewFeed>,
    ids: Arc<(RandomState, AtomicU64)>,
}

/// Counts of things that never reach the supervisor.
#[derive(Debug, Default)]
pub struct NetCounters {
    /// Handshakes that failed (no certificate, wrong CA, wrong ALPN, ...).
    pub handshakes_failed: AtomicU64,
    /// Datagrams dropped before the loop: observers' commands, or the
    /// datagram inbox was full.
    pub dropped: AtomicU64,
}

impl Shared {
    /// Shared state around the loop's two inboxes.
    pub fn new(
        datagrams: SyncSender<Inbound>,
        events: tokio::sync::mpsc::Sender<Inbound>,
        clock: Clock,
        counters: Arc<NetCounters>,
    ) -> Shared {
        Shared {
            datagrams,
            events,
            clock,
            counters,
            view: None,
            ids: Arc::new((RandomState::new(), AtomicU64::new(0))),
        }
    }

    /// This with every session sent `view` on a view stream.
    pub fn with_view(self, view: Option<super::view::ViewFeed>) -> Shared {
        Shared { view, ..self }
    }

    fn next_session(&self) -> SessionId {
        let n = self.ids.1.fetch_add(1, Ordering::Relaxed);
        // Unpredictable ids, so logs of two daemons never mix them up.
        self.ids.0.hash_one(n) >> 16
    }

    /// A datagram's message: dropped and counted if the loop is behind.
    fn datagram(&self, message: Inbound) {
        match self.datagrams.try_send(message) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.drop_one(),
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    fn drop_one(&self) {
        self.counters.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// A session event: waits for room, never dropped (an error only once
    /// the loop has ended).
    async fn event(&self, message: Inbound) {
        let _ = self.events.send(message).await;
    }
}

/// Accepts connections until the endpoint closes.
pub async fn listen(endpoint: quinn::Endpoint, shared: Shared) {
    while let Some(incoming) = endpoint.accept().await {
        let shared = shared.clone();
        tokio::spawn(async move {
            let remote = incoming.remote_address();
            match incoming.await {
                Ok(connection) => run_session(connection, shared).await,
                Err(e) => {
                    shared.counters.handshakes_failed.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(%remote, error = %e, "connection refused in the handshake");
                }
            }
        });
    }
}

/// Dials a listening operator station at `addr` (certificate name
/// `server_name`), runs the session, and dials again when it ends, until
/// the endpoint closes.
pub async fn dial(endpoint: quinn::Endpoint, addr: SocketAddr, server_name: String, shared: Shared) {
    loop {
        let attempt = match endpoint.connect(addr, &server_name) {
            Ok(connecting) => connecting.await.map_err(|e| e.to_string()),
            Err(quinn::ConnectError::EndpointStopping) => return,
            Err(e) => Err(e.to_string()),
        };
        match attempt {
            Ok(connection) => run_session(connection, shared.clone()).await,
            Err(e) => {
                shared.counters.handshakes_failed.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(%addr, error = %e, "cannot reach the operator station; retrying");
            }
        }
        tokio::time::sleep(REDIAL_DELAY).await;
    }
}

async fn run_session(connection: quinn::Connection, shared: Shared) {
    let session = shared.next_session();
    let span = tracing::info_span!("session", id = format_args!("{session:012x}"));
    session_inner(connection, shared, session).instrument(span).await
}

async fn session_inner(connection: quinn::Connection, shared: Shared, session: SessionId) {
    let remote = connection.remote_address();
    let opened = tokio::time::timeout(HELLO_TIMEOUT, async {
        let (send, mut recv) = connection.accept_bi().await.map_err(|e| e.to_string())?;
        let hello = read_message::<up::Control>(&mut recv)
            .await
            .map_err(|e| e.to_string())?;
        Ok::<_, String>((send, recv, hello))
    })
    .await;
    let (mut send, recv, hello) = match opened {
        Ok(Ok((send, recv, Some(up::Control::Hello(hello))))) => (send, recv, hello),
        other => {
            tracing::warn!(%remote, outcome = ?other.map(|r| r.map(|(_, _, m)| m)), "no hello; closing");
            let reject = Reject::NoHello {
                timeout_s: HELLO_TIMEOUT.as_secs_f64(),
            };
            refuse(&connection, None, reject).await;
            return;
        }
    };
    let Hello {
        version,
        role,
        client_name,
    } = hello;
    let client_name = teleop_protocol::printable_name(&client_name);
    // Who it is, as the CA vouches: the name the lease and the logs use.
    let certified = teleop_protocol::quic::peer_name(&connection).unwrap_or_else(|| "?".into());
    let (reply, answer) = oneshot::channel();
    shared
        .event(Inbound::Join {
            session,
            role,
            name: certified.clone(),
            version,
            connection: connection.clone(),
            reply,
        })
        .await;
    let welcome = match answer.await {
        Ok(Ok(welcome)) => welcome,
        Ok(Err(reject)) => {
            tracing::info!(%remote, client = %client_name, certificate = %certified, %role, %reject, "session refused");
            refuse(&connection, Some(send), reject).await;
            return;
        }
        Err(_) => {
            refuse(&connection, Some(send), Reject::ShuttingDown).await;
            return;
        }
    };
    let role = welcome.role;
    if write_message(&mut send, &down::Control::Welcome(welcome))
        .await
        .is_err()
    {
        shared.event(Inbound::Leave { session }).await;
        return;
    }
    tracing::info!(%remote, client = %client_name, certificate = %certified, %role, "session open");

    let datagrams = tokio::spawn(read_datagrams(connection.clone(), shared.clone(), session, role));
    // It ends by itself once the connection closes.
    if let Some(feed) = shared.view.clone() {
        tokio::spawn(super::view::serve_session(connection.clone(), feed).in_current_span());
    }
    let why = control(send, recv, &shared, session).await;
    datagrams.abort();
    shared.event(Inbound::Leave { session }).await;
    connection.close(0u32.into(), b"session over");
    tracing::info!(%remote, client = %client_name, reason = %why, "session closed");
}

/// Sends `reject` on the control stream (when there is one) and closes.
async fn refuse(connection: &quinn::Connection, send: Option<quinn::SendStream>, reject: Reject) {
    if let Some(mut send) = send {
        let _ = write_message(&mut send, &down::Control::Reject(reject.clone())).await;
        let _ = send.finish();
        // Give the reject time to arrive before the close overtakes it.
        let _ = tokio::time::timeout(Duration::from_millis(500), send.stopped()).await;
    }
    connection.close(1u32.into(), reject.to_string().as_bytes());
}

async fn read_datagrams(connection: quinn::Connection, shared: Shared, session: SessionId, role: Role) {
    while let Ok(bytes) = connection.read_datagram().await {
        let arrived_s = shared.clock.now_s();
        if role == Role::Observer {
            shared.drop_one();
            continue;
        }
        match codec::decode::<up::Datagram>(&bytes, MAX_DATAGRAM_BYTES) {
            Ok(up::Datagram::Command(command)) => shared.datagram(Inbound::Command {
                session,
                command,
                arrived_s,
            }),
            Err(e) => {
                tracing::debug!(error = %e, len = bytes.len(), "undecodable datagram");
                shared.datagram(Inbound::Undecodable);
            }
        }
    }
}

/// Serves the control stream until it or the connection ends; returns why.
async fn control(
    mut send: quinn::SendStream,
    mut recv: quinn::RecvStream,
    shared: &Shared,
    session: SessionId,
) -> String {
    loop {
        let message = match read_message::<up::Control>(&mut recv).await {
            Ok(Some(m)) => m,
            Ok(None) => return "operator finished the control stream".into(),
            Err(StreamError::Decode(DecodeError::TooLarge { len, max })) => {
                shared.event(Inbound::Undecodable).await;
                // The stream cannot be resynchronised past a bad length.
                return format!("control message of {len} bytes over the {max}-byte limit");
            }
            Err(StreamError::Decode(e)) => {
                tracing::warn!(error = %e, "undecodable control message");
                shared.event(Inbound::Undecodable).await;
                continue;
            }
            Err(e) => return e.to_string(),
        };
        let answer = match message {
            up::Control::Ping(ping) => Some(down::Control::Pong(Pong {
                id: ping.id,
                ping_sent_at_us: ping.sent_at_us,
                robot_time_us: micros(shared.clock.now_s()),
            })),
            up::Control::EStop => {
                shared.event(Inbound::EStop { session }).await;
                None
            }
            up::Control::ResetEStop => {
                let (reply, answer) = oneshot::channel();
                shared.event(Inbound::ResetEStop { session, reply }).await;
                match answer.await {
                    Ok(Some(reason)) => Some(down::Control::Refused { reason }),
                    _ => None,
                }
            }
            up::Control::SetParams(params) => {
                let (reply, answer) = oneshot::channel();
                shared.event(Inbound::SetParams { session, params, reply }).await;
                answer.await.ok()
            }
            up::Control::Hello(_) => Some(down::Control::Refused {
                reason: "the session is already open".into(),
            }),
        };
        if let Some(answer) = answer
            && let Err(e) = write_message(&mut send, &answer).await
        {
            return e.to_string();
        }
    }
}
