//! The relay's glue: the listening socket, one connected upstream socket
//! per mapping, the tokio clock and timers around a [`Relay`].
//!
//! One task owns the table and every model; each upstream socket has a
//! reader task that hands its datagrams over a bounded channel (dropped and
//! counted when the relay is behind). The task never waits on a send for
//! longer than [`WRITABLE_WAIT`] per batch of released packets: a full
//! socket buffer drops the packet and counts it, and once a wait has run
//! out the rest of the batch is not waited for again. Client packets,
//! upstream packets and the sweep for idle mappings take turns, so a flood
//! from clients cannot starve the other two.
//!
//! [`WRITABLE_WAIT`]: crate::netem::socket::WRITABLE_WAIT

use std::collections::HashMap;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde::Serialize;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio::time::Instant;

use super::{Arrival, Delivery, Relay, RelayConfig, RelayReport};
use crate::netem::socket::{SendBatch, instant_at};

/// Longest a new client's upstream socket is given to become writable.
const FRESH_SOCKET_WAIT: std::time::Duration = std::time::Duration::from_millis(200);

/// What a run did: the table's counts and the glue's drops.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RunReport {
    /// Where it listened.
    pub listen: Option<SocketAddr>,
    /// Where it relayed to.
    pub upstream: Option<SocketAddr>,
    /// Seconds it ran.
    pub duration_s: f64,
    /// The models' and the table's counts.
    #[serde(flatten)]
    pub relay: RelayReport,
    /// Released packets a full socket refused: dropped.
    pub send_dropped: u64,
    /// Released packets a socket refused with another error: dropped.
    pub send_failed: u64,
    /// Upstream packets dropped because the relay task was behind.
    pub inbox_dropped: u64,
    /// Upstream sockets that could not be opened (their client's packet
    /// and mapping were dropped).
    pub open_failed: u64,
}

/// How often idle mappings are looked for.
const SWEEP_PERIOD: Duration = Duration::from_secs(1);
/// Upstream datagrams waiting for the relay task, all mappings together.
const INBOX: usize = 4096;
/// Largest UDP payload.
const MAX_DATAGRAM: usize = 64 * 1024;

/// Relays between clients on `listen` and `upstream` as `config` says until
/// `shutdown` completes, then returns the counts. Call inside tokio. A spec
/// that names a trace must come from [`NetemSpec::load`](crate::netem::NetemSpec::load)
/// (an `InvalidInput` error otherwise, see [`Relay::new`]).
pub async fn run(
    listen: UdpSocket,
    upstream: SocketAddr,
    config: RelayConfig,
    shutdown: impl Future<Output = ()>,
) -> io::Result<RunReport> {
    let mut relay = Relay::new(config).map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
    let start = Instant::now();
    let now_s = || start.elapsed().as_secs_f64();
    let mut sockets: HashMap<SocketAddr, Upstream> = HashMap::new();
    let (inbox_tx, mut inbox) = mpsc::channel::<(SocketAddr, Vec<u8>)>(INBOX);
    let inbox_dropped = Arc::new(AtomicU64::new(0));
    let mut report = RunReport {
        listen: listen.local_addr().ok(),
        upstream: Some(upstream),
        ..RunReport::default()
    };
    let mut buf = vec![0u8; MAX_DATAGRAM];
    let mut next_sweep = start + SWEEP_PERIOD;
    let mut due = Vec::new();
    tokio::pin!(shutdown);
    loop {
        let wake = relay.next_due_s().map(|t| instant_at(start, t));
        // Not biased: tokio polls the branches in a random order, so the
        // inbox gets its turn however busy the listening socket is.
        tokio::select! {
            () = &mut shutdown => break,
            received = listen.recv_from(&mut buf) => match received {
                Ok((n, client)) => {
                    let bytes = buf.get(..n).unwrap_or_default().to_vec();
                    if let Arrival::New { index } = relay.from_client(now_s(), client, bytes) {
                        match Upstream::open(upstream, client, inbox_tx.clone(), inbox_dropped.clone()).await {
                            Ok(u) => {
                                tracing::info!(%client, index, local = ?u.socket.local_addr().ok(), "new mapping");
                                sockets.insert(client, u);
                            }
                            Err(e) => {
                                tracing::warn!(%client, error = %e, "cannot open an upstream socket");
                                report.open_failed += 1;
                                relay.close(client);
                            }
                        }
                    }
                }
                // An ICMP error for an earlier send, or a signal: not fatal.
                Err(e) => tracing::debug!(error = %e, "receive on the listening socket"),
            },
            Some((client, bytes)) = inbox.recv() => {
                relay.from_upstream(now_s(), client, bytes);
            }
            () = sleep_until(wake) => {}
            () = tokio::time::sleep_until(next_sweep) => {}
        }
        // Checked on every turn, not only when the sweep's timer wins the
        // select: a steady stream of packets cannot keep mappings alive
        // past their idle timeout.
        if Instant::now() >= next_sweep {
            for client in relay.expire(now_s()) {
                tracing::info!(%client, "mapping expired");
                sockets.remove(&client);
            }
            next_sweep = Instant::now() + SWEEP_PERIOD;
        }
        relay.deliver(now_s(), &mut due);
        let mut batch = SendBatch::default();
        for delivery in due.drain(..) {
            let sent = match &delivery {
                Delivery::ToUpstream { client, bytes } => match sockets.get(client) {
                    Some(u) => {
                        batch
                            .send(|| u.socket.try_send(bytes).map(drop), || u.socket.writable())
                            .await
                    }
                    None => Ok(()),
                },
                Delivery::ToClient { client, bytes } => {
                    batch
                        .send(|| listen.try_send_to(bytes, *client).map(drop), || listen.writable())
                        .await
                }
            };
            match sent {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => report.send_dropped += 1,
                Err(e) => {
                    tracing::debug!(error = %e, "relay send failed");
                    report.send_failed += 1;
                }
            }
        }
    }
    report.duration_s = now_s();
    report.relay = relay.report();
    report.inbox_dropped = inbox_dropped.load(Ordering::Relaxed);
    Ok(report)
}

/// A mapping's connected socket and its reader task.
struct Upstream {
    socket: Arc<UdpSocket>,
    reader: tokio::task::JoinHandle<()>,
}

impl Upstream {
    async fn open(
        upstream: SocketAddr,
        client: SocketAddr,
        inbox: mpsc::Sender<(SocketAddr, Vec<u8>)>,
        dropped: Arc<AtomicU64>,
    ) -> io::Result<Upstream> {
        let any: SocketAddr = if upstream.is_ipv6() {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        } else {
            (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
        };
        let socket = Arc::new(UdpSocket::bind(any).await?);
        socket.connect(upstream).await?;
        // A fresh socket refuses sends until the reactor has seen it
        // writable; wait for that once here (bounded, once per client)
        // rather than drop the client's first packet on a loaded machine.
        let _ = tokio::time::timeout(FRESH_SOCKET_WAIT, socket.writable()).await;
        let reader = tokio::spawn(read_upstream(socket.clone(), client, inbox, dropped));
        Ok(Upstream { socket, reader })
    }
}

impl Drop for Upstream {
    fn drop(&mut self) {
        self.reader.abort();
    }
}

async fn read_upstream(
    socket: Arc<UdpSocket>,
    client: SocketAddr,
    inbox: mpsc::Sender<(SocketAddr, Vec<u8>)>,
    dropped: Arc<AtomicU64>,
) {
    let mut buf = vec![0u8; MAX_DATAGRAM];
    loop {
        match socket.recv(&mut buf).await {
            Ok(n) => {
                let bytes = buf.get(..n).unwrap_or_default().to_vec();
                if inbox.try_send((client, bytes)).is_err() {
                    dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            // The upstream is not listening (ICMP port unreachable): it may
            // come back; keep reading.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
            Err(e) => {
                tracing::debug!(%client, error = %e, "upstream socket closed");
                return;
            }
        }
    }
}

async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at).await,
        None => std::future::pending().await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A client, the relay and an echo server on loopback: what the client
    /// sends comes back through both models, and the counts say so.
    #[tokio::test]
    async fn datagrams_are_relayed_both_ways_and_counted() {
        let echo = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let echo_addr = echo.local_addr().unwrap();
        tokio::spawn(async move {
            let mut buf = [0u8; 2048];
            while let Ok((n, from)) = echo.recv_from(&mut buf).await {
                let _ = echo.send_to(&buf[..n], from).await;
            }
        });
        let listen = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let relay_addr = listen.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let config = RelayConfig {
            up: "delay 5ms".parse().unwrap(),
            down: "delay 5ms".parse().unwrap(),
            ..RelayConfig::default()
        };
        let relay = tokio::spawn(run(listen, echo_addr, config, async {
            let _ = stopped.await;
        }));
        let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        client.connect(relay_addr).await.unwrap();
        let mut buf = [0u8; 2048];
        for i in 0..10u8 {
            client.send(&[i; 50]).await.unwrap();
            let n = tokio::time::timeout(Duration::from_secs(5), client.recv(&mut buf))
                .await
                .expect("an echo within 5 s")
                .unwrap();
            assert_eq!(&buf[..n], &[i; 50]);
        }
        let _ = stop.send(());
        let report = relay.await.unwrap().unwrap();
        assert_eq!(report.relay.up.delivered, 10);
        assert_eq!(report.relay.down.delivered, 10);
        assert_eq!(report.relay.mappings_opened, 1);
        assert_eq!(
            (report.send_dropped, report.send_failed, report.inbox_dropped),
            (0, 0, 0)
        );
    }
}
