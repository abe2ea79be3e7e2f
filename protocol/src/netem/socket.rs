//! The impairment beneath quinn: an [`AsyncUdpSocket`] that passes every
//! datagram through a [`Netem`] each way.
//!
//! This is glue in the sense of the house style: every decision (lose,
//! delay, duplicate, reorder, corrupt, rate-limit) comes from the pure
//! model; this module copies bytes in and out of it, reads the tokio clock
//! and arms timers.
//!
//! - **Egress** (`try_send`): each datagram quinn hands over is copied into
//!   the egress model and `try_send` returns `Ok(())` whatever the model
//!   decides (a lost packet is gone, as on a wire). A tokio task sleeps
//!   until the model's next due time and sends what is due through the real
//!   socket's `try_send`. tokio learns that a socket is writable from its
//!   reactor, so a new socket (or one that was full a moment ago) says
//!   `WouldBlock` until the reactor has looked: the task then waits for
//!   writability at most [`WRITABLE_WAIT`] and tries once more; if the
//!   socket is still full the packet is dropped and counted
//!   ([`ImpairmentStats::send_dropped`]), as a full buffer loses packets on
//!   a real link too, and the rest of that batch is not waited for again.
//!   When the socket is dropped, the task sends what falls due within
//!   [`CLOSE_GRACE`] (the endpoint's last `CONNECTION_CLOSE` among it) and
//!   then ends, dropping what a long delay or a slow rate still holds, so
//!   neither the task nor the real socket outlives the endpoint for longer.
//! - **Ingress** (`poll_recv`): everything the real socket holds is read
//!   (GRO batches split at their `stride`), offered to the ingress model with
//!   its [`RecvMeta`], and what is due is handed to quinn; when nothing is
//!   due a stored [`Sleep`] is armed for the next due time, so the endpoint
//!   driver is woken then; if that time has already come (the clock moved on
//!   while the socket was read), the packet is handed over at once.
//!
//! Model time is seconds since the socket was made, on the tokio clock (so
//! a paused tokio clock pauses the link too). A direction whose spec is
//! [`NetemSpec::none`] is not modelled at all: its calls go straight to the
//! real socket, without a copy or a task; and with both directions none,
//! [`crate::quic::Identity::endpoint_impaired`] makes a plain endpoint.
//!
//! `Endpoint::rebind` replaces the socket with a plain one; rebinding an
//! impaired endpoint ends its impairment.

use std::fmt;
use std::future::Future;
use std::io::{self, IoSliceMut};
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::Duration;

use quinn::udp::{EcnCodepoint, RecvMeta, Transmit};
use quinn::{AsyncUdpSocket, Runtime, UdpPoller};
use serde::Serialize;
use tokio::sync::Notify;
use tokio::time::{Instant, Sleep};

use super::{Netem, NetemSpec, Payload, Stats};

/// The impairment of one endpoint's link: what leaves it and what reaches
/// it. `up` is operator → robot and `down` robot → operator; use
/// [`LinkImpairment::operator`] or [`LinkImpairment::robot`] to get the
/// directions right.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkImpairment {
    /// Applied to every datagram this endpoint sends.
    pub egress: NetemSpec,
    /// Applied to every datagram this endpoint receives.
    pub ingress: NetemSpec,
    /// Seeds both models (each direction derives its own stream from it).
    pub seed: u64,
}

impl LinkImpairment {
    /// The seed when `--netem-seed` is not given, on both binaries: runs
    /// are reproducible by default.
    pub const DEFAULT_SEED: u64 = 1;

    /// No impairment.
    pub fn none() -> LinkImpairment {
        LinkImpairment::default()
    }

    /// The operator station's side: it sends `up` and receives `down`.
    pub fn operator(up: NetemSpec, down: NetemSpec, seed: u64) -> LinkImpairment {
        LinkImpairment {
            egress: up,
            ingress: down,
            seed,
        }
    }

    /// The robot's side: it sends `down` and receives `up`.
    pub fn robot(up: NetemSpec, down: NetemSpec, seed: u64) -> LinkImpairment {
        LinkImpairment {
            egress: down,
            ingress: up,
            seed,
        }
    }

    /// Whether neither direction is impaired.
    pub fn is_none(&self) -> bool {
        self.egress.is_none() && self.ingress.is_none()
    }

    /// The seed of the egress model, derived from [`LinkImpairment::seed`]
    /// (a model of the same spec with this seed draws what the socket's
    /// does, as the lab's simulated link mode needs).
    pub fn egress_seed(&self) -> u64 {
        derive_seed(self.seed, EGRESS_STREAM)
    }

    /// The seed of the ingress model, derived from [`LinkImpairment::seed`].
    pub fn ingress_seed(&self) -> u64 {
        derive_seed(self.seed, INGRESS_STREAM)
    }
}

/// Counts of an impaired socket, each direction's from its model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ImpairmentStats {
    /// What the egress model did (`None`: egress not impaired).
    pub egress: Option<Stats>,
    /// What the ingress model did (`None`: ingress not impaired).
    pub ingress: Option<Stats>,
    /// Datagrams the egress model released that the real socket refused
    /// with `WouldBlock` (its send buffer was full): dropped.
    pub send_dropped: u64,
    /// Datagrams the real socket refused with another error: dropped.
    pub send_failed: u64,
    /// Received datagrams larger than quinn's buffer: dropped (quinn sizes
    /// its buffers for the largest datagram it accepts, so this stays 0).
    pub recv_oversized: u64,
}

impl fmt::Display for ImpairmentStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let side = |f: &mut fmt::Formatter<'_>, name: &str, s: &Option<Stats>| match s {
            None => write!(f, "{name} not impaired"),
            Some(s) => write!(
                f,
                "{name} offered {} lost {} dropped {} duplicated {} reordered {} corrupted {} delivered {}",
                s.offered, s.lost, s.dropped, s.duplicated, s.reordered, s.corrupted, s.delivered
            ),
        };
        side(f, "egress", &self.egress)?;
        f.write_str("; ")?;
        side(f, "ingress", &self.ingress)?;
        write!(
            f,
            "; sends dropped at the socket {}, failed {}; oversized receives {}",
            self.send_dropped, self.send_failed, self.recv_oversized
        )
    }
}

/// A cloneable window on an [`ImpairedSocket`]'s counts, which stays
/// readable after the endpoint is gone (for the binaries' exit logs).
#[derive(Debug, Clone)]
pub struct ImpairmentHandle {
    shared: Arc<Shared>,
}

impl ImpairmentHandle {
    /// The counts so far.
    pub fn stats(&self) -> ImpairmentStats {
        let s = &self.shared;
        ImpairmentStats {
            egress: s.egress.as_ref().map(|e| lock(&e.model).stats()),
            ingress: s.ingress.as_ref().map(|i| lock(i).model.stats()),
            send_dropped: s.send_dropped.load(Ordering::Relaxed),
            send_failed: s.send_failed.load(Ordering::Relaxed),
            recv_oversized: s.recv_oversized.load(Ordering::Relaxed),
        }
    }
}

/// A UDP socket whose traffic passes through a [`Netem`] each way; give it
/// to `quinn::Endpoint::new_with_abstract_socket`.
pub struct ImpairedSocket {
    inner: Arc<dyn AsyncUdpSocket>,
    shared: Arc<Shared>,
}

impl ImpairedSocket {
    /// Wraps `socket` (made non-blocking by tokio) with `impairment`. Call
    /// inside a tokio runtime: the egress task is spawned on it.
    pub fn new(
        socket: std::net::UdpSocket,
        impairment: &LinkImpairment,
    ) -> io::Result<(Arc<ImpairedSocket>, ImpairmentHandle)> {
        if tokio::runtime::Handle::try_current().is_err() {
            return Err(io::Error::other("no tokio runtime: make impaired sockets inside tokio"));
        }
        let inner = quinn::TokioRuntime.wrap_udp_socket(socket)?;
        ImpairedSocket::wrap(inner, impairment)
    }

    /// Wraps an already-async socket with `impairment`; inside tokio.
    pub fn wrap(
        inner: Arc<dyn AsyncUdpSocket>,
        impairment: &LinkImpairment,
    ) -> io::Result<(Arc<ImpairedSocket>, ImpairmentHandle)> {
        let runtime = tokio::runtime::Handle::try_current()
            .map_err(|_| io::Error::other("no tokio runtime for the impairment"))?;
        for spec in [&impairment.egress, &impairment.ingress] {
            unread_trace(spec)?;
        }
        let egress = (!impairment.egress.is_none()).then(|| Egress {
            model: Mutex::new(Netem::new(&impairment.egress, impairment.egress_seed())),
            wake: Notify::new(),
            closing: AtomicBool::new(false),
        });
        let ingress = (!impairment.ingress.is_none()).then(|| {
            Mutex::new(Ingress {
                model: Netem::new(&impairment.ingress, impairment.ingress_seed()),
                timer: Box::pin(tokio::time::sleep(Duration::ZERO)),
                slots: vec![0; SLOTS * SLOT_BYTES],
                metas: [RecvMeta::default(); SLOTS],
            })
        });
        let shared = Arc::new(Shared {
            start: Instant::now(),
            egress,
            ingress,
            send_dropped: AtomicU64::new(0),
            send_failed: AtomicU64::new(0),
            recv_oversized: AtomicU64::new(0),
        });
        if shared.egress.is_some() {
            runtime.spawn(send_due(shared.clone(), inner.clone()));
        }
        let handle = ImpairmentHandle { shared: shared.clone() };
        Ok((Arc::new(ImpairedSocket { inner, shared }), handle))
    }
}

/// An error if `spec` names a trace file that was not read (the spec was
/// parsed, not [`NetemSpec::load`]ed), which [`Netem::new`] cannot use.
pub(crate) fn unread_trace(spec: &NetemSpec) -> io::Result<()> {
    match spec.trace_path() {
        Some(path) if !spec.trace_loaded() => Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("the netem spec names trace {path}, which was not read: make the spec with NetemSpec::load"),
        )),
        _ => Ok(()),
    }
}

/// A seed for stream `stream` of `seed` (SplitMix64 of both), so that
/// models seeded from one user seed draw unrelated numbers.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    splitmix(seed ^ splitmix(stream))
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl fmt::Debug for ImpairedSocket {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ImpairedSocket")
            .field("inner", &self.inner)
            .field("egress", &self.shared.egress.is_some())
            .field("ingress", &self.shared.ingress.is_some())
            .finish()
    }
}

impl Drop for ImpairedSocket {
    fn drop(&mut self) {
        // The egress task sends what falls due within CLOSE_GRACE (the
        // endpoint's last CONNECTION_CLOSE among it), then ends.
        if let Some(egress) = &self.shared.egress {
            egress.closing.store(true, Ordering::Release);
            egress.wake.notify_one();
        }
    }
}

impl AsyncUdpSocket for ImpairedSocket {
    fn create_io_poller(self: Arc<Self>) -> Pin<Box<dyn UdpPoller>> {
        // Only a pass-through egress ever reports WouldBlock, and then it is
        // the real socket's.
        self.inner.clone().create_io_poller()
    }

    fn try_send(&self, transmit: &Transmit) -> io::Result<()> {
        let Some(egress) = &self.shared.egress else {
            return self.inner.try_send(transmit);
        };
        let now_s = self.shared.now_s();
        {
            let mut model = lock(&egress.model);
            // max_transmit_segments is 1, so quinn sends one datagram per
            // transmit; a segmented one is split all the same.
            let segment = transmit.segment_size.unwrap_or(transmit.contents.len()).max(1);
            for contents in transmit.contents.chunks(segment) {
                model.enqueue(
                    now_s,
                    Outgoing {
                        destination: transmit.destination,
                        ecn: transmit.ecn,
                        src_ip: transmit.src_ip,
                        contents: contents.to_vec(),
                    },
                );
            }
        }
        egress.wake.notify_one();
        Ok(())
    }

    fn poll_recv(
        &self,
        cx: &mut Context,
        bufs: &mut [IoSliceMut<'_>],
        meta: &mut [RecvMeta],
    ) -> Poll<io::Result<usize>> {
        let Some(ingress) = &self.shared.ingress else {
            return self.inner.poll_recv(cx, bufs, meta);
        };
        let mut guard = lock(ingress);
        let state = &mut *guard;
        let now_s = self.shared.now_s();

        // Everything the real socket holds goes into the model first.
        let mut drained = false;
        for _ in 0..MAX_READS_PER_POLL {
            let received = {
                let mut chunks = state.slots.chunks_mut(SLOT_BYTES);
                // `slots` is SLOTS * SLOT_BYTES long: exactly SLOTS chunks.
                let mut iovs: [IoSliceMut<'_>; SLOTS] =
                    std::array::from_fn(|_| IoSliceMut::new(chunks.next().expect("SLOTS chunks")));
                self.inner.poll_recv(cx, &mut iovs, &mut state.metas)
            };
            match received {
                Poll::Ready(Ok(n)) => {
                    for (m, slot) in state.metas.iter().zip(state.slots.chunks(SLOT_BYTES)).take(n) {
                        let Some(filled) = slot.get(..m.len) else {
                            continue;
                        };
                        for data in datagrams(filled, m.stride) {
                            state.model.enqueue(
                                now_s,
                                Incoming {
                                    addr: m.addr,
                                    ecn: m.ecn,
                                    dst_ip: m.dst_ip,
                                    data: data.to_vec(),
                                },
                            );
                        }
                    }
                }
                // quinn skips ConnectionReset and stops on anything else,
                // as it would with the real socket; what is queued stays.
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => {
                    drained = true;
                    break;
                }
            }
        }

        // Then what is due goes to quinn: now (reading the socket took
        // time), and once more at the next due time if the clock has reached
        // it meanwhile, so that a due packet never waits for a timer.
        let mut now_s = self.shared.now_s();
        for _ in 0..2 {
            let filled = deliver_due(&mut state.model, now_s, bufs, meta, &self.shared.recv_oversized);
            if filled > 0 {
                return Poll::Ready(Ok(filled));
            }
            if !drained {
                // A flood: come back for the rest after quinn has had its turn.
                cx.waker().wake_by_ref();
                return Poll::Pending;
            }
            // The real socket will wake us for new datagrams; the timer for
            // the next one the model holds.
            let Some(due) = state.model.next_due_s() else {
                return Poll::Pending;
            };
            let at = self.shared.at(due);
            if at > Instant::now() {
                state.timer.as_mut().reset(at);
                if state.timer.as_mut().poll(cx).is_pending() {
                    return Poll::Pending;
                }
            }
            // Due by the clock: deliver now rather than a timer tick later.
            now_s = due.max(self.shared.now_s());
        }
        // The model named a due time and then released nothing at it, which
        // `next_due_s` promises not to do: retry in a tick rather than spin.
        state.timer.as_mut().reset(Instant::now() + RETRY);
        let _ = state.timer.as_mut().poll(cx);
        Poll::Pending
    }

    fn local_addr(&self) -> io::Result<SocketAddr> {
        self.inner.local_addr()
    }

    fn max_transmit_segments(&self) -> usize {
        match self.shared.egress {
            // One transmit is one datagram, so the model sees every packet.
            Some(_) => 1,
            None => self.inner.max_transmit_segments(),
        }
    }

    fn max_receive_segments(&self) -> usize {
        // quinn sizes its receive buffers by this; the impaired path hands
        // out one datagram per buffer, which is always allowed.
        self.inner.max_receive_segments()
    }

    fn may_fragment(&self) -> bool {
        self.inner.may_fragment()
    }
}

/// Receive slots per read of the real socket.
const SLOTS: usize = 4;
/// Bytes per slot: a GRO batch is at most 64 KiB, as is a single datagram.
const SLOT_BYTES: usize = 64 * 1024;
/// Reads of the real socket per `poll_recv` before yielding to quinn.
const MAX_READS_PER_POLL: usize = 16;
/// Longest a batch of sends (the egress task's, or the relay's) waits for
/// a full socket to become writable before it drops the packet.
pub const WRITABLE_WAIT: Duration = Duration::from_millis(2);
/// How long the egress task goes on sending after the socket is dropped:
/// long enough for a `CONNECTION_CLOSE` behind the usual delays, short
/// enough that a `delay 10s` or a slow `rate` does not keep the task and
/// the real socket alive long after the endpoint.
pub const CLOSE_GRACE: Duration = Duration::from_secs(1);
/// Wait before retrying if the model does not release a packet at the
/// time it said it was due (it should never happen).
const RETRY: Duration = Duration::from_millis(1);
/// Seed streams of the two directions.
const EGRESS_STREAM: u64 = 0;
const INGRESS_STREAM: u64 = 1;

struct Shared {
    start: Instant,
    egress: Option<Egress>,
    ingress: Option<Mutex<Ingress>>,
    send_dropped: AtomicU64,
    send_failed: AtomicU64,
    recv_oversized: AtomicU64,
}

impl fmt::Debug for Shared {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Shared")
            .field("egress", &self.egress.is_some())
            .field("ingress", &self.ingress.is_some())
            .finish_non_exhaustive()
    }
}

impl Shared {
    /// Model time: seconds since the socket was made.
    fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// The instant of model time `t_s`.
    fn at(&self, t_s: f64) -> Instant {
        instant_at(self.start, t_s)
    }
}

/// The instant `t_s` seconds after `start` (model or relay time): a time
/// that is not a number, or negative, is `start`; one beyond `Duration` is
/// [`FAR`] away.
pub(crate) fn instant_at(start: Instant, t_s: f64) -> Instant {
    match Duration::try_from_secs_f64(t_s) {
        Ok(d) => start.checked_add(d).unwrap_or_else(|| start + FAR),
        Err(_) if t_s > 0.0 => start + FAR,
        Err(_) => start,
    }
}

/// Far enough away to mean never.
pub(crate) const FAR: Duration = Duration::from_secs(365 * 24 * 3600);

/// The sends of one batch of released packets, through sockets that may be
/// full, so that the batch never waits on them for longer than
/// [`WRITABLE_WAIT`] in all.
///
/// tokio learns that a socket is writable from its reactor, so a new socket
/// (or one that was full a moment ago) says `WouldBlock` until the reactor
/// has looked: the first refused send waits for writability at most
/// [`WRITABLE_WAIT`] and tries once more. Once such a wait has run out, the
/// batch's later refused sends return `WouldBlock` at once, for the caller
/// to drop and count.
#[derive(Debug, Default)]
pub(crate) struct SendBatch {
    full: bool,
}

impl SendBatch {
    /// Sends with `try_send`; if that says `WouldBlock` and no wait of this
    /// batch has run out yet, waits for `writable` (bounded) and tries again.
    pub(crate) async fn send<W>(
        &mut self,
        mut try_send: impl FnMut() -> io::Result<()>,
        writable: impl FnOnce() -> W,
    ) -> io::Result<()>
    where
        W: Future<Output = io::Result<()>>,
    {
        let sent = try_send();
        if self.full || !would_block(&sent) {
            return sent;
        }
        let sent = match tokio::time::timeout(WRITABLE_WAIT, writable()).await {
            Ok(Ok(())) => try_send(),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(io::ErrorKind::WouldBlock.into()),
        };
        self.full = would_block(&sent);
        sent
    }
}

fn would_block(sent: &io::Result<()>) -> bool {
    matches!(sent, Err(e) if e.kind() == io::ErrorKind::WouldBlock)
}

struct Egress {
    model: Mutex<Netem<Outgoing>>,
    wake: Notify,
    closing: AtomicBool,
}

struct Ingress {
    model: Netem<Incoming>,
    timer: Pin<Box<Sleep>>,
    slots: Vec<u8>,
    metas: [RecvMeta; SLOTS],
}

/// A datagram on its way out, with everything quinn said about it.
#[derive(Debug, Clone)]
struct Outgoing {
    destination: SocketAddr,
    ecn: Option<EcnCodepoint>,
    src_ip: Option<IpAddr>,
    contents: Vec<u8>,
}

impl Payload for Outgoing {
    fn wire_len(&self) -> usize {
        self.contents.len()
    }

    fn flip_bit(&mut self, bit: usize) {
        self.contents.flip_bit(bit);
    }
}

/// A datagram on its way in, with what the real socket said about it.
#[derive(Debug, Clone)]
struct Incoming {
    addr: SocketAddr,
    ecn: Option<EcnCodepoint>,
    dst_ip: Option<IpAddr>,
    data: Vec<u8>,
}

impl Payload for Incoming {
    fn wire_len(&self) -> usize {
        self.data.len()
    }

    fn flip_bit(&mut self, bit: usize) {
        self.data.flip_bit(bit);
    }
}

/// The egress task: sends what the model releases, when it releases it.
async fn send_due(shared: Arc<Shared>, inner: Arc<dyn AsyncUdpSocket>) {
    let Some(egress) = &shared.egress else {
        return;
    };
    let mut poller = inner.clone().create_io_poller();
    let mut due = Vec::new();
    // Once the socket is dropped: when the task ends at the latest.
    let mut close_by: Option<Instant> = None;
    loop {
        if close_by.is_none() && egress.closing.load(Ordering::Acquire) {
            close_by = Some(Instant::now() + CLOSE_GRACE);
        }
        let now_s = shared.now_s();
        let next = {
            let mut model = lock(&egress.model);
            while let Some(packet) = model.dequeue(now_s) {
                due.push(packet);
            }
            model.next_due_s()
        };
        let mut batch = SendBatch::default();
        for packet in due.drain(..) {
            let transmit = Transmit {
                destination: packet.destination,
                ecn: packet.ecn,
                contents: &packet.contents,
                segment_size: None,
                src_ip: packet.src_ip,
            };
            let poller = &mut poller;
            let sent = batch
                .send(
                    || inner.try_send(&transmit),
                    move || std::future::poll_fn(move |cx| poller.as_mut().poll_writable(cx)),
                )
                .await;
            match sent {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    shared.send_dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => {
                    shared.send_failed.fetch_add(1, Ordering::Relaxed);
                    tracing::debug!(error = %e, to = %packet.destination, "impaired send failed");
                }
            }
        }
        let deadline = match (next, close_by) {
            (None, None) => {
                egress.wake.notified().await;
                continue;
            }
            // Closed, and nothing more is due before the grace ran out:
            // what the model still holds is dropped with it.
            (None, Some(_)) => return,
            (Some(_), Some(by)) if Instant::now() >= by => return,
            (Some(t), by) => {
                let at = shared.at(t).max(Instant::now());
                by.map_or(at, |by| at.min(by))
            }
        };
        tokio::select! {
            _ = tokio::time::sleep_until(deadline) => {}
            _ = egress.wake.notified() => {}
        }
    }
}

/// Hands what `model` has due at `now_s` to quinn, one datagram per
/// buffer, and says how many; a datagram larger than its buffer is dropped
/// and counted in `oversized`.
fn deliver_due(
    model: &mut Netem<Incoming>,
    now_s: f64,
    bufs: &mut [IoSliceMut<'_>],
    meta: &mut [RecvMeta],
    oversized: &AtomicU64,
) -> usize {
    let mut filled = 0;
    let room = bufs.len().min(meta.len());
    while filled < room {
        let Some(packet) = model.dequeue(now_s) else {
            break;
        };
        let Some(dst) = bufs[filled].get_mut(..packet.data.len()) else {
            oversized.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        dst.copy_from_slice(&packet.data);
        meta[filled] = RecvMeta {
            addr: packet.addr,
            len: packet.data.len(),
            stride: packet.data.len(),
            ecn: packet.ecn,
            dst_ip: packet.dst_ip,
        };
        filled += 1;
    }
    filled
}

/// The datagrams of a receive buffer: one, or a GRO batch cut every
/// `stride` bytes (the last may be shorter).
fn datagrams(buf: &[u8], stride: usize) -> std::slice::Chunks<'_, u8> {
    let stride = if stride == 0 { buf.len().max(1) } else { stride };
    buf.chunks(stride)
}

/// A model's mutex; a panic elsewhere while holding it leaves a model
/// that is still safe to use.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gro_batches_split_at_the_stride_and_single_datagrams_stay_whole() {
        let buf: Vec<u8> = (0..10).collect();
        let parts: Vec<&[u8]> = datagrams(&buf, 4).collect();
        assert_eq!(parts, vec![&buf[0..4], &buf[4..8], &buf[8..10]]);
        assert_eq!(datagrams(&buf, 10).count(), 1);
        assert_eq!(datagrams(&buf, 0).count(), 1, "a zero stride means one datagram");
        assert_eq!(datagrams(&[], 1200).count(), 0);
    }

    #[test]
    fn model_time_maps_to_instants_without_panicking() {
        let start = Instant::now();
        assert_eq!(instant_at(start, 0.25), start + Duration::from_millis(250));
        assert_eq!(instant_at(start, -1.0), start);
        assert_eq!(instant_at(start, f64::NAN), start);
        assert_eq!(instant_at(start, f64::INFINITY), start + FAR);
    }

    #[tokio::test]
    async fn a_batch_waits_for_a_full_socket_once_then_drops_at_once() {
        let refused = || -> io::Result<()> { Err(io::ErrorKind::WouldBlock.into()) };
        let mut batch = SendBatch::default();
        let (mut tries, mut waits) = (0, 0);
        for _ in 0..3 {
            let sent = batch
                .send(
                    || {
                        tries += 1;
                        refused()
                    },
                    || {
                        waits += 1;
                        std::future::pending::<io::Result<()>>()
                    },
                )
                .await;
            assert!(would_block(&sent), "{sent:?}");
        }
        // The wait ran out (no second try), and later sends do not wait.
        assert_eq!((tries, waits), (3, 1), "one wait, then no more in this batch");
        // A socket with room still sends, and other errors pass through.
        assert!(batch.send(|| Ok(()), std::future::pending).await.is_ok());
        let failed = batch
            .send(|| Err(io::ErrorKind::ConnectionRefused.into()), std::future::pending)
            .await;
        assert_eq!(failed.unwrap_err().kind(), io::ErrorKind::ConnectionRefused);
        // A socket that becomes writable in time (a new one, say) sends on
        // the second try.
        let mut batch = SendBatch::default();
        let mut first = true;
        let sent = batch
            .send(
                || if std::mem::take(&mut first) { refused() } else { Ok(()) },
                || std::future::ready(Ok(())),
            )
            .await;
        assert!(sent.is_ok(), "{sent:?}");
    }

    /// A dropped socket's egress task ends within CLOSE_GRACE although its
    /// model holds a packet for 10 s, and the real port is freed with it.
    #[tokio::test]
    async fn a_dropped_socket_frees_its_port_without_waiting_out_a_long_delay() {
        let impairment = LinkImpairment {
            egress: "delay 10s".parse().unwrap(),
            ingress: NetemSpec::none(),
            seed: 1,
        };
        let real = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let addr = real.local_addr().unwrap();
        let (socket, stats) = ImpairedSocket::new(real, &impairment).unwrap();
        socket
            .try_send(&Transmit {
                destination: addr,
                ecn: None,
                contents: &[1; 100],
                segment_size: None,
                src_ip: None,
            })
            .unwrap();
        drop(socket);
        let dropped = Instant::now();
        let limit = CLOSE_GRACE + Duration::from_secs(4);
        while std::net::UdpSocket::bind(addr).is_err() {
            assert!(
                dropped.elapsed() < limit,
                "{addr} still bound {limit:?} after its socket was dropped: {}",
                stats.stats()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let egress = stats.stats().egress.unwrap();
        assert_eq!(
            (egress.offered, egress.delivered),
            (1, 0),
            "the held packet was dropped"
        );
    }

    #[test]
    fn directions_are_named_from_each_side() {
        let up: NetemSpec = "delay 10ms".parse().unwrap();
        let down: NetemSpec = "delay 20ms".parse().unwrap();
        let op = LinkImpairment::operator(up.clone(), down.clone(), 1);
        let robot = LinkImpairment::robot(up.clone(), down.clone(), 1);
        assert_eq!((&op.egress, &op.ingress), (&up, &down));
        assert_eq!((&robot.egress, &robot.ingress), (&down, &up));
        assert!(LinkImpairment::none().is_none());
        assert!(!op.is_none());
        assert_eq!(
            (op.egress_seed(), op.ingress_seed()),
            (derive_seed(1, 0), derive_seed(1, 1))
        );
        assert_ne!(op.egress_seed(), op.ingress_seed());
    }

    #[test]
    fn derived_seeds_differ_by_stream_and_by_seed() {
        let seeds = [
            derive_seed(1, 0),
            derive_seed(1, 1),
            derive_seed(2, 0),
            derive_seed(2, 1),
        ];
        for (i, a) in seeds.iter().enumerate() {
            for b in &seeds[i + 1..] {
                assert_ne!(a, b);
            }
        }
        assert_eq!(derive_seed(7, 3), derive_seed(7, 3));
    }

    /// Two impaired sockets on loopback, driven by hand: what one sends
    /// the other receives, whole, with the sender's address.
    #[tokio::test]
    async fn datagrams_pass_through_both_models_with_their_addresses() {
        let spec: NetemSpec = "delay 5ms".parse().unwrap();
        let impairment = LinkImpairment {
            egress: spec.clone(),
            ingress: spec,
            seed: 3,
        };
        let (a, a_stats) = ImpairedSocket::new(std::net::UdpSocket::bind("127.0.0.1:0").unwrap(), &impairment).unwrap();
        let (b, b_stats) = ImpairedSocket::new(std::net::UdpSocket::bind("127.0.0.1:0").unwrap(), &impairment).unwrap();
        assert_eq!((a.max_transmit_segments(), b.max_transmit_segments()), (1, 1));
        let from = a.local_addr().unwrap();
        let to = b.local_addr().unwrap();
        for i in 0..20u8 {
            let contents = vec![i; 100 + usize::from(i)];
            a.try_send(&Transmit {
                destination: to,
                ecn: None,
                contents: &contents,
                segment_size: None,
                src_ip: None,
            })
            .unwrap();
        }
        let mut got = Vec::new();
        let mut buf = vec![0u8; 2048];
        let deadline = Instant::now() + Duration::from_secs(10);
        while got.len() < 20 {
            let mut meta = [RecvMeta::default()];
            let n = tokio::time::timeout_at(
                deadline,
                std::future::poll_fn(|cx| {
                    let mut bufs = [IoSliceMut::new(&mut buf)];
                    b.poll_recv(cx, &mut bufs, &mut meta)
                }),
            )
            .await
            .unwrap_or_else(|_| panic!("{} of 20 within 10 s: {}", got.len(), a_stats.stats()))
            .unwrap();
            assert_eq!(n, 1);
            assert_eq!(meta[0].addr, from);
            assert_eq!(meta[0].stride, meta[0].len);
            got.push(buf[..meta[0].len].to_vec());
        }
        got.sort_by_key(|d| d[0]);
        for (i, d) in got.iter().enumerate() {
            assert_eq!(d, &vec![i as u8; 100 + i], "datagram {i} arrived altered");
        }
        let (sa, sb) = (a_stats.stats(), b_stats.stats());
        assert_eq!(sa.egress.map(|s| s.offered), Some(20));
        assert_eq!(sa.egress.map(|s| s.delivered), Some(20));
        assert_eq!(sb.ingress.map(|s| s.delivered), Some(20));
        assert_eq!(sb.egress.map(|s| s.offered), Some(0));
        assert_eq!((sa.send_dropped, sa.send_failed, sb.recv_oversized), (0, 0, 0));
    }

    #[tokio::test]
    async fn a_trace_that_was_not_read_is_an_error_not_a_panic() {
        let impairment = LinkImpairment {
            egress: "trace /nonexistent/t.csv".parse().unwrap(),
            ingress: NetemSpec::none(),
            seed: 1,
        };
        let e = ImpairedSocket::new(std::net::UdpSocket::bind("127.0.0.1:0").unwrap(), &impairment).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput, "{e}");
    }

    #[tokio::test]
    async fn an_unimpaired_direction_has_no_model() {
        let impairment = LinkImpairment {
            egress: "delay 5ms".parse().unwrap(),
            ingress: NetemSpec::none(),
            seed: 1,
        };
        let (socket, stats) =
            ImpairedSocket::new(std::net::UdpSocket::bind("127.0.0.1:0").unwrap(), &impairment).unwrap();
        let s = stats.stats();
        assert!(s.egress.is_some() && s.ingress.is_none(), "{s}");
        assert!(s.to_string().contains("ingress not impaired"), "{s}");
        drop(socket);
    }
}
