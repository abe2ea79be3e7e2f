//! The control loop thread: every T1, drain the inboxes, read the backend,
//! step the supervisor, drive the base, and every feedback period send the
//! feedback datagram to every session. It sleeps to absolute deadlines on
//! its own OS thread (tokio's timer is 1 ms-granular) and does not wait for
//! the network: the inboxes are drained with `try_recv` (at most
//! [`MAX_MESSAGES_PER_TICK`] a period), and `send_datagram` only queues
//! (quinn drops the oldest datagram when its small buffer is full); it
//! takes quinn's connection lock for that, which quinn holds only briefly.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use serde::Serialize;
use teleop_protocol::codec;
use teleop_protocol::operator_to_robot::{Command, SetParams};
use teleop_protocol::robot_to_operator::{self as down, Feedback, Reject, Welcome};
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role};
use teleop_record::RecordStats;
use tokio::sync::{oneshot, watch};

use crate::backend::{Backend, BaseHealth};
use crate::core::session::SessionId;
use crate::core::supervisor::{StopReason, Supervisor};
use crate::serve::record::{LoopRecorder, LoopState};

/// The robot's clock: seconds since the daemon started. Every timestamp on
/// the robot side (arrivals, scans, feedback) is on it.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    start: Instant,
}

impl Clock {
    /// A clock starting now.
    pub fn start() -> Clock {
        Clock { start: Instant::now() }
    }

    /// Seconds since the start.
    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// The instant `s` seconds after the start.
    fn at(&self, s: f64) -> Instant {
        self.start + Duration::from_secs_f64(s.max(0.0))
    }
}

/// What the network side tells the loop.
#[derive(Debug)]
pub enum Inbound {
    /// A session said hello; the loop answers on `reply`.
    Join {
        /// The session.
        session: SessionId,
        /// Role asked for.
        role: Role,
        /// Client name.
        name: String,
        /// The operator's wire version.
        version: u16,
        /// Where to send its feedback.
        connection: quinn::Connection,
        /// The answer.
        reply: oneshot::Sender<Result<Welcome, Reject>>,
    },
    /// A session ended.
    Leave {
        /// The session.
        session: SessionId,
    },
    /// A decoded command datagram.
    Command {
        /// From whom.
        session: SessionId,
        /// The command.
        command: Command,
        /// When it arrived (robot clock, s).
        arrived_s: f64,
    },
    /// A datagram or message that did not decode.
    Undecodable,
    /// A parameter change; the loop answers with the control message to send.
    SetParams {
        /// From whom.
        session: SessionId,
        /// The change.
        params: SetParams,
        /// The answer.
        reply: oneshot::Sender<down::Control>,
    },
    /// E-stop from any session.
    EStop {
        /// From whom.
        session: SessionId,
    },
    /// E-stop reset; the loop answers with `Refused` or nothing.
    ResetEStop {
        /// From whom.
        session: SessionId,
        /// The refusal, if refused.
        reply: oneshot::Sender<Option<String>>,
    },
    /// Stop the robot and end the loop.
    Shutdown,
}

/// The robot's state, published every servo period for in-process users
/// (tests, the demo) through a `watch` channel that never blocks the loop.
#[derive(Debug, Clone)]
pub struct Telemetry {
    /// Robot clock (s).
    pub t_s: f64,
    /// The feedback as it would be sent now.
    pub feedback: Feedback,
    /// Why it is braking, if it is.
    pub stop: Option<StopReason>,
    /// The true pose, when the backend knows it.
    pub truth: Option<nalgebra::Isometry2<f64>>,
    /// The base's faults and counters, when the backend watches them (CAN).
    pub base: Option<BaseHealth>,
}

/// Loop timing and traffic, printed when the daemon stops.
#[derive(Debug, Clone, Serialize)]
pub struct LoopReport {
    /// Servo periods run.
    pub ticks: u64,
    /// Periods that started more than a period late.
    pub overruns: u64,
    /// Lateness of each period's start (µs): p50, p99, max.
    pub start_lateness_us: Percentiles,
    /// From a new command's arrival to the servo period that first applied
    /// it (µs): p50, p99, max.
    pub command_to_wheels_us: Percentiles,
    /// Feedback datagrams queued.
    pub feedback_sent: u64,
    /// Feedback datagrams quinn refused (connection gone, too large).
    pub feedback_failed: u64,
    /// Final counters.
    pub counters: down::Counters,
    /// The base's faults and counters at the end, when the backend watches
    /// them (CAN).
    pub base: Option<BaseHealth>,
    /// The recording's final counts, with `--record`.
    pub record: Option<RecordStats>,
}

/// Three points of a latency distribution.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: u64,
    /// 99th percentile.
    pub p99: u64,
    /// Largest.
    pub max: u64,
    /// Samples.
    pub count: u64,
}

impl Percentiles {
    /// From a histogram.
    pub fn of(h: &Histogram<u64>) -> Percentiles {
        Percentiles {
            p50: h.value_at_quantile(0.5),
            p99: h.value_at_quantile(0.99),
            max: h.max(),
            count: h.len(),
        }
    }
}

/// Longest the loop brakes for at shutdown before it gives up waiting for
/// the base to be still (s).
const SHUTDOWN_BRAKE_LIMIT_S: f64 = 5.0;

/// At-rest feedbacks sent at shutdown, one a feedback period, before the
/// loop ends: one lost on the way must not leave an operator's last word
/// from the robot saying it moves.
const AT_REST_FEEDBACKS: u32 = 3;

/// Longest the loop waits, once it has ended, for its last feedback to
/// leave: quinn drops the datagrams still queued when the endpoint closes.
const FLUSH_LIMIT: Duration = Duration::from_millis(250);

struct Peer {
    connection: quinn::Connection,
    seq: u64,
    /// Datagram send buffer space with nothing queued: taken at the join,
    /// before any feedback.
    empty_space: usize,
}

impl Peer {
    fn new(connection: quinn::Connection) -> Peer {
        let empty_space = connection.datagram_send_buffer_space();
        Peer {
            connection,
            seq: 0,
            empty_space,
        }
    }

    /// Whether feedback is still queued for a connection that is up.
    fn sending(&self) -> bool {
        self.connection.close_reason().is_none() && self.connection.datagram_send_buffer_space() < self.empty_space
    }
}

/// Waits, at most [`FLUSH_LIMIT`], until no peer has feedback queued.
fn flush(peers: &HashMap<SessionId, Peer>) {
    let limit = Instant::now() + FLUSH_LIMIT;
    while Instant::now() < limit && peers.values().any(Peer::sending) {
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Most inbox messages handled in one servo period: a flood is spread over
/// periods instead of stretching one.
pub const MAX_MESSAGES_PER_TICK: usize = 256;

/// What the loop reads from the network side.
pub struct Inboxes {
    /// Command datagrams (dropped by the sender when full).
    pub datagrams: Receiver<Inbound>,
    /// Session events (never dropped).
    pub events: tokio::sync::mpsc::Receiver<Inbound>,
    /// The edge's counters, copied into every feedback.
    pub net: Arc<crate::serve::net::NetCounters>,
}

/// Runs the loop until a [`Inbound::Shutdown`] has brought the robot to rest
/// (or the event inbox's senders are all gone), then halts the base and
/// finishes the recording, if there is one.
pub fn run(
    mut supervisor: Supervisor,
    mut backend: Box<dyn Backend>,
    mut inboxes: Inboxes,
    clock: Clock,
    telemetry: watch::Sender<Telemetry>,
    mut record: Option<LoopRecorder>,
) -> LoopReport {
    let period = supervisor.config().profile.servo_period_s;
    let feedback_every = (supervisor.config().feedback_period_s / period).round().max(1.0) as u64;
    let new_histogram =
        || Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).expect("static histogram bounds are valid");
    let mut lateness = new_histogram();
    let mut to_wheels = new_histogram();
    let mut peers: HashMap<SessionId, Peer> = HashMap::new();
    let (mut sent, mut failed) = (0u64, 0u64);
    let mut shutdown_at: Option<f64> = None;
    let mut at_rest_sent: u32 = 0;
    let mut tick: u64 = 0;
    let mut deadline_s = clock.now_s();

    loop {
        let now = Instant::now();
        let due = clock.at(deadline_s);
        if due > now {
            std::thread::sleep(due - now);
        }
        let now_s = clock.now_s();
        let late_s = now_s - deadline_s;
        let _ = lateness.record((late_s * 1e6).max(1.0) as u64);
        if late_s > period {
            supervisor.overrun();
            // Skip the periods that are lost instead of running them back to back.
            deadline_s = now_s;
        }
        deadline_s += period;

        let mut handled = 0;
        while handled < MAX_MESSAGES_PER_TICK {
            let message = match inboxes.events.try_recv() {
                Ok(m) => m,
                Err(tokio::sync::mpsc::error::TryRecvError::Empty) => match inboxes.datagrams.try_recv() {
                    Ok(m) => m,
                    Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
                },
                // The handle is gone without a shutdown: stop as if asked.
                Err(tokio::sync::mpsc::error::TryRecvError::Disconnected) => Inbound::Shutdown,
            };
            handled += 1;
            if let Inbound::Shutdown = message {
                supervisor.shutdown();
                shutdown_at.get_or_insert(now_s);
                if inboxes.events.is_closed() {
                    break;
                }
            } else {
                handle(&mut supervisor, &mut peers, message, record.as_mut(), now_s);
            }
        }
        supervisor.edge_counts(
            inboxes.net.dropped.load(Ordering::Relaxed),
            inboxes.net.handshakes_failed.load(Ordering::Relaxed),
        );

        let sensors = backend.sense(now_s);
        let step = supervisor.tick(now_s, &sensors);
        if let Some(record) = record.as_mut() {
            record.scan(now_s, sensors.scan);
        }
        backend.actuate(&step.drive, now_s);
        if let Some(arrived) = step.first_applied_at_s {
            let _ = to_wheels.record(((now_s - arrived) * 1e6).max(1.0) as u64);
        }

        let feedback = supervisor.feedback(now_s);
        let at_rest = shutdown_at.is_some() && supervisor.is_still();
        let gave_up = shutdown_at.is_some_and(|t| now_s - t > SHUTDOWN_BRAKE_LIMIT_S);
        let feedback_due = tick.is_multiple_of(feedback_every) || gave_up || (at_rest && at_rest_sent == 0);
        if feedback_due {
            send_feedback(&mut peers, &feedback, &mut sent, &mut failed);
            at_rest_sent += u32::from(at_rest);
        }
        let finished = gave_up || at_rest_sent >= AT_REST_FEEDBACKS;
        let (truth, base) = (backend.truth(), backend.health());
        if let Some(record) = record.as_mut() {
            record.tick(&LoopState {
                now_s,
                planned: supervisor.last_plan().filter(|_| step.planned),
                feedback: feedback_due.then_some(&feedback),
                truth,
                counters: feedback.counters,
                controller: feedback.status.has(down::Status::CONTROLLED),
                sessions: peers.len(),
                stop: step.stop,
                base: base.as_ref(),
            });
        }
        telemetry.send_replace(Telemetry {
            t_s: now_s,
            feedback,
            stop: step.stop,
            truth,
            base,
        });
        tick += 1;
        if finished {
            break;
        }
    }
    backend.halt(clock.now_s());
    flush(&peers);
    let base = backend.health();
    if let Some(b) = &base {
        tracing::info!(faults = ?b.faults, counters = ?b.counters, "CAN base at the end");
    }
    let record = record.map(|r| {
        let stats = r.finish();
        tracing::info!(%stats, "recording finished");
        stats
    });
    LoopReport {
        ticks: tick,
        overruns: supervisor.counters().overruns,
        start_lateness_us: Percentiles::of(&lateness),
        command_to_wheels_us: Percentiles::of(&to_wheels),
        feedback_sent: sent,
        feedback_failed: failed,
        counters: supervisor.counters(),
        base,
        record,
    }
}

fn handle(
    supervisor: &mut Supervisor,
    peers: &mut HashMap<SessionId, Peer>,
    message: Inbound,
    record: Option<&mut LoopRecorder>,
    now_s: f64,
) {
    match message {
        Inbound::Join {
            session,
            role,
            name,
            version,
            connection,
            reply,
        } => {
            let answer = supervisor.join(session, role, &name, version);
            if answer.is_ok() {
                peers.insert(session, Peer::new(connection));
            }
            if reply.send(answer).is_err() {
                // The session task is gone before it heard back.
                supervisor.leave(session);
                peers.remove(&session);
            }
        }
        Inbound::Leave { session } => {
            supervisor.leave(session);
            peers.remove(&session);
        }
        Inbound::Command {
            session,
            command,
            arrived_s,
        } => {
            let result = supervisor.command(session, &command, arrived_s);
            if let Err(why) = &result {
                tracing::debug!(session = %hex(session), %why, "command refused");
            }
            if let Some(record) = record {
                record.command(now_s, session, &command, arrived_s, result.as_ref().err());
            }
        }
        Inbound::Undecodable => supervisor.undecodable(),
        Inbound::SetParams { session, params, reply } => {
            let answer = match supervisor.set_params(session, &params) {
                Ok((method, gains)) => {
                    tracing::info!(session = %hex(session), %method, ?gains, "parameters changed");
                    down::Control::ParamsApplied { method, gains }
                }
                Err(refusal) => down::Control::Refused {
                    reason: refusal.to_string(),
                },
            };
            let _ = reply.send(answer);
        }
        Inbound::EStop { session } => {
            tracing::warn!(session = %hex(session), "e-stop latched");
            supervisor.estop();
        }
        Inbound::ResetEStop { session, reply } => {
            let answer = supervisor.reset_estop(session).err().map(|r| r.to_string());
            if answer.is_none() {
                tracing::info!(session = %hex(session), "e-stop reset");
            }
            let _ = reply.send(answer);
        }
        Inbound::Shutdown => supervisor.shutdown(),
    }
}

fn send_feedback(peers: &mut HashMap<SessionId, Peer>, feedback: &Feedback, sent: &mut u64, failed: &mut u64) {
    let mut gone = Vec::new();
    for (&session, peer) in peers.iter_mut() {
        peer.seq += 1;
        let message = down::Datagram::Feedback(Feedback {
            seq: peer.seq,
            ..feedback.clone()
        });
        let bytes = match codec::encode(&message, MAX_DATAGRAM_BYTES) {
            Ok(b) => b,
            Err(e) => {
                tracing::error!(session = %hex(session), error = %e, "feedback does not fit a datagram");
                *failed += 1;
                continue;
            }
        };
        match peer.connection.send_datagram(bytes.into()) {
            Ok(()) => *sent += 1,
            Err(quinn::SendDatagramError::ConnectionLost(_)) => gone.push(session),
            Err(e) => {
                tracing::warn!(session = %hex(session), error = %e, "feedback datagram refused");
                *failed += 1;
            }
        }
    }
    for session in gone {
        peers.remove(&session);
    }
}

/// A session id as the session spans print it.
pub fn hex(session: SessionId) -> String {
    format!("{session:012x}")
}
