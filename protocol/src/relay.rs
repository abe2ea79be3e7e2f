//! The core of `netem-relay`: a UDP relay for QUIC that impairs each
//! direction, as a pure state machine on explicit time.
//!
//! Every client address gets its own mapping, as a NAT would give it its
//! own upstream port: a [`Netem`] for client → upstream (`up`) and one for
//! upstream → client (`down`), seeded from the relay's seed and the
//! mapping's index, so a run with the same seed and the same arrival order
//! impairs the same packets. A mapping no client packet has refreshed for
//! [`RelayConfig::idle_timeout_s`] expires. The sockets, the clock and the
//! timers are [`udp`]'s.
//!
//! ```
//! use teleop_protocol::relay::{Arrival, Delivery, Relay, RelayConfig};
//! let mut relay = Relay::new(RelayConfig::default()).expect("no trace to read");
//! let client = "192.0.2.1:5000".parse().unwrap();
//! assert_eq!(relay.from_client(0.0, client, vec![1, 2, 3]), Arrival::New { index: 0 });
//! let mut out = Vec::new();
//! relay.deliver(0.0, &mut out);
//! assert_eq!(out, vec![Delivery::ToUpstream { client, bytes: vec![1, 2, 3] }]);
//! ```

pub mod udp;

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;

use serde::Serialize;

use crate::netem::socket::derive_seed;
use crate::netem::{Netem, NetemSpec, Stats};

/// What the relay does to each direction, and its table's limits. Specs
/// that name a trace must come from [`NetemSpec::load`] (the models are
/// made as clients appear, so [`Relay::new`] refuses an unread trace up
/// front).
#[derive(Debug, Clone, PartialEq)]
pub struct RelayConfig {
    /// Client → upstream (operator → robot when operators dial through it).
    pub up: NetemSpec,
    /// Upstream → client.
    pub down: NetemSpec,
    /// Seeds every mapping's models.
    pub seed: u64,
    /// A mapping without a client packet for this long expires (s).
    pub idle_timeout_s: f64,
    /// Most mappings held at once; packets from further clients are
    /// refused, so spoofed source addresses cannot exhaust the sockets.
    pub max_mappings: usize,
}

impl Default for RelayConfig {
    /// No impairment, 30 s idle timeout (QUIC's keep-alives, every 250 ms
    /// here, keep a live session's mapping open), 1024 mappings.
    fn default() -> RelayConfig {
        RelayConfig {
            up: NetemSpec::none(),
            down: NetemSpec::none(),
            seed: 1,
            idle_timeout_s: 30.0,
            max_mappings: 1024,
        }
    }
}

/// What became of a client's packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// A new mapping was made for it: the glue opens its upstream socket.
    New {
        /// The mapping's index, from 0 in order of creation.
        index: u64,
    },
    /// It joined its client's mapping.
    Known {
        /// The mapping's index.
        index: u64,
    },
    /// The table is full: dropped.
    Refused,
}

/// A packet the models released.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Delivery {
    /// Send to the upstream from `client`'s mapping's socket.
    ToUpstream {
        /// Whose mapping.
        client: SocketAddr,
        /// The datagram.
        bytes: Vec<u8>,
    },
    /// Send to `client` from the listening socket.
    ToClient {
        /// Where to.
        client: SocketAddr,
        /// The datagram.
        bytes: Vec<u8>,
    },
}

/// Counts since the relay started, each direction summed over mappings.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RelayReport {
    /// Client → upstream.
    pub up: Stats,
    /// Upstream → client.
    pub down: Stats,
    /// Mappings made.
    pub mappings_opened: u64,
    /// Mappings expired.
    pub mappings_expired: u64,
    /// Client packets refused because the table was full.
    pub refused: u64,
    /// Upstream packets for a mapping that no longer exists.
    pub orphaned: u64,
    /// The open mappings and the [`RECENT_EXPIRED`] most recently expired
    /// ones, in order of creation (`up`, `down` and `mappings_expired`
    /// count every mapping, however old).
    pub mappings: Vec<MappingReport>,
}

/// Expired mappings a [`RelayReport`] lists one by one; older ones are in
/// its totals only, so a long run's table stays small.
pub const RECENT_EXPIRED: usize = 64;

/// A [`RelayConfig`] the relay cannot use.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// A direction's spec names a trace file that was not read.
    #[error("the relay's {direction} spec names trace {path}, which was not read: make the spec with NetemSpec::load")]
    UnreadTrace {
        /// `up` or `down`.
        direction: &'static str,
        /// The trace file the spec names.
        path: String,
    },
}

/// One mapping's counts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MappingReport {
    /// Its index.
    pub index: u64,
    /// The client's address.
    pub client: SocketAddr,
    /// Client → upstream.
    pub up: Stats,
    /// Upstream → client.
    pub down: Stats,
    /// Whether it is still open.
    pub open: bool,
}

/// The relay's table: one pair of models per client.
#[derive(Debug)]
pub struct Relay {
    config: RelayConfig,
    mappings: HashMap<SocketAddr, Mapping>,
    next_index: u64,
    expired: Expired,
    refused: u64,
    orphaned: u64,
}

/// The mappings that have expired: totals, and the most recent few.
#[derive(Debug, Default)]
struct Expired {
    count: u64,
    up: Stats,
    down: Stats,
    recent: VecDeque<MappingReport>,
}

#[derive(Debug)]
struct Mapping {
    index: u64,
    up: Netem<Vec<u8>>,
    down: Netem<Vec<u8>>,
    last_seen_s: f64,
}

/// Seed streams of a mapping's two directions.
const UP_STREAM: u64 = 0;
const DOWN_STREAM: u64 = 1;

impl Relay {
    /// An empty table, or an error if a direction's spec names a trace
    /// that was not read (its models could not be made).
    pub fn new(config: RelayConfig) -> Result<Relay, RelayError> {
        for (direction, spec) in [("up", &config.up), ("down", &config.down)] {
            if let Some(path) = spec.trace_path()
                && !spec.trace_loaded()
            {
                return Err(RelayError::UnreadTrace {
                    direction,
                    path: path.to_owned(),
                });
            }
        }
        Ok(Relay {
            config,
            mappings: HashMap::new(),
            next_index: 0,
            expired: Expired::default(),
            refused: 0,
            orphaned: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &RelayConfig {
        &self.config
    }

    /// A packet from `client` at `now_s`: into its mapping's `up` model,
    /// making the mapping if it is new.
    pub fn from_client(&mut self, now_s: f64, client: SocketAddr, bytes: Vec<u8>) -> Arrival {
        let arrival = match self.mappings.get(&client) {
            Some(m) => Arrival::Known { index: m.index },
            None if self.mappings.len() >= self.config.max_mappings => {
                self.refused += 1;
                return Arrival::Refused;
            }
            None => {
                let index = self.next_index;
                self.next_index += 1;
                let seed = derive_seed(self.config.seed, index);
                // Netem::new cannot panic: Relay::new refused unread traces.
                self.mappings.insert(
                    client,
                    Mapping {
                        index,
                        up: Netem::new(&self.config.up, derive_seed(seed, UP_STREAM)),
                        down: Netem::new(&self.config.down, derive_seed(seed, DOWN_STREAM)),
                        last_seen_s: now_s,
                    },
                );
                Arrival::New { index }
            }
        };
        if let Some(m) = self.mappings.get_mut(&client) {
            m.last_seen_s = now_s;
            m.up.enqueue(now_s, bytes);
        }
        arrival
    }

    /// A packet from the upstream to `client`'s mapping at `now_s`: into its
    /// `down` model. `false` (and counted) if the mapping is gone. Only
    /// client packets keep a mapping alive, as in most NATs.
    pub fn from_upstream(&mut self, now_s: f64, client: SocketAddr, bytes: Vec<u8>) -> bool {
        match self.mappings.get_mut(&client) {
            Some(m) => {
                m.down.enqueue(now_s, bytes);
                true
            }
            None => {
                self.orphaned += 1;
                false
            }
        }
    }

    /// Appends every packet due at `now_s` to `out`.
    pub fn deliver(&mut self, now_s: f64, out: &mut Vec<Delivery>) {
        for (client, m) in &mut self.mappings {
            while let Some(bytes) = m.up.dequeue(now_s) {
                out.push(Delivery::ToUpstream { client: *client, bytes });
            }
            while let Some(bytes) = m.down.dequeue(now_s) {
                out.push(Delivery::ToClient { client: *client, bytes });
            }
        }
    }

    /// When the next packet is due (s), if any is held.
    pub fn next_due_s(&self) -> Option<f64> {
        self.mappings
            .values()
            .flat_map(|m| [m.up.next_due_s(), m.down.next_due_s()])
            .flatten()
            .reduce(f64::min)
    }

    /// Removes the mappings idle at `now_s` and returns their clients (the
    /// glue closes their sockets). Packets they still held are dropped.
    pub fn expire(&mut self, now_s: f64) -> Vec<SocketAddr> {
        let timeout = self.config.idle_timeout_s;
        let idle: Vec<SocketAddr> = self
            .mappings
            .iter()
            .filter(|(_, m)| now_s - m.last_seen_s >= timeout)
            .map(|(c, _)| *c)
            .collect();
        for client in &idle {
            if let Some(m) = self.mappings.remove(client) {
                self.expired.push(m.report(*client, false));
            }
        }
        idle
    }

    /// Removes `client`'s mapping at once (its upstream socket could not be
    /// opened).
    pub fn close(&mut self, client: SocketAddr) {
        if let Some(m) = self.mappings.remove(&client) {
            self.expired.push(m.report(client, false));
        }
    }

    /// Mappings open.
    pub fn len(&self) -> usize {
        self.mappings.len()
    }

    /// Whether no mapping is open.
    pub fn is_empty(&self) -> bool {
        self.mappings.is_empty()
    }

    /// The counts so far.
    pub fn report(&self) -> RelayReport {
        let mut report = RelayReport {
            up: self.expired.up,
            down: self.expired.down,
            mappings_opened: self.next_index,
            mappings_expired: self.expired.count,
            refused: self.refused,
            orphaned: self.orphaned,
            mappings: Vec::with_capacity(self.expired.recent.len() + self.mappings.len()),
        };
        report.mappings.extend(self.expired.recent.iter().cloned());
        for (client, m) in &self.mappings {
            let open = m.report(*client, true);
            add(&mut report.up, &open.up);
            add(&mut report.down, &open.down);
            report.mappings.push(open);
        }
        report.mappings.sort_by_key(|m| m.index);
        report
    }
}

impl Expired {
    /// Counts `m` and keeps it among the recent, forgetting the oldest.
    fn push(&mut self, m: MappingReport) {
        self.count += 1;
        add(&mut self.up, &m.up);
        add(&mut self.down, &m.down);
        if self.recent.len() >= RECENT_EXPIRED {
            self.recent.pop_front();
        }
        self.recent.push_back(m);
    }
}

impl Mapping {
    fn report(&self, client: SocketAddr, open: bool) -> MappingReport {
        MappingReport {
            index: self.index,
            client,
            up: self.up.stats(),
            down: self.down.stats(),
            open,
        }
    }
}

/// `total += s`, field by field.
fn add(total: &mut Stats, s: &Stats) {
    total.offered += s.offered;
    total.lost += s.lost;
    total.dropped += s.dropped;
    total.duplicated += s.duplicated;
    total.reordered += s.reordered;
    total.corrupted += s.corrupted;
    total.delivered += s.delivered;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([192, 0, 2, 1], port))
    }

    #[test]
    fn each_client_gets_its_own_mapping_and_packets_go_the_right_way() {
        let mut relay = Relay::new(RelayConfig::default()).unwrap();
        assert_eq!(relay.from_client(0.0, addr(1), vec![1]), Arrival::New { index: 0 });
        assert_eq!(relay.from_client(0.1, addr(2), vec![2]), Arrival::New { index: 1 });
        assert_eq!(relay.from_client(0.2, addr(1), vec![3]), Arrival::Known { index: 0 });
        assert!(relay.from_upstream(0.3, addr(2), vec![4]));
        let mut out = Vec::new();
        relay.deliver(1.0, &mut out);
        out.sort_by_key(|d| match d {
            Delivery::ToUpstream { bytes, .. } | Delivery::ToClient { bytes, .. } => bytes[0],
        });
        assert_eq!(
            out,
            vec![
                Delivery::ToUpstream {
                    client: addr(1),
                    bytes: vec![1]
                },
                Delivery::ToUpstream {
                    client: addr(2),
                    bytes: vec![2]
                },
                Delivery::ToUpstream {
                    client: addr(1),
                    bytes: vec![3]
                },
                Delivery::ToClient {
                    client: addr(2),
                    bytes: vec![4]
                },
            ]
        );
        assert_eq!(relay.next_due_s(), None);
        let r = relay.report();
        assert_eq!(
            (r.up.offered, r.up.delivered, r.down.offered, r.down.delivered),
            (3, 3, 1, 1)
        );
        assert_eq!(r.mappings_opened, 2);
        assert_eq!(r.mappings.iter().map(|m| m.index).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(r.mappings[0].up.offered, 2);
    }

    #[test]
    fn idle_mappings_expire_and_their_late_replies_are_orphans() {
        let mut relay = Relay::new(RelayConfig {
            idle_timeout_s: 30.0,
            ..RelayConfig::default()
        })
        .unwrap();
        relay.from_client(0.0, addr(1), vec![1]);
        relay.from_client(10.0, addr(2), vec![2]);
        // Replies do not keep a mapping open.
        relay.from_upstream(25.0, addr(1), vec![3]);
        assert_eq!(relay.expire(29.9), Vec::<SocketAddr>::new());
        assert_eq!(relay.expire(30.0), vec![addr(1)]);
        assert_eq!(relay.len(), 1);
        assert!(!relay.from_upstream(31.0, addr(1), vec![4]));
        // The same client again is a new mapping, with a new index.
        assert_eq!(relay.from_client(32.0, addr(1), vec![5]), Arrival::New { index: 2 });
        let r = relay.report();
        assert_eq!((r.mappings_opened, r.mappings_expired, r.orphaned), (3, 1, 1));
        assert_eq!(r.mappings.iter().filter(|m| m.open).count(), 2);
        assert_eq!(r.up.offered, 3);
    }

    #[test]
    fn a_full_table_refuses_new_clients_but_serves_known_ones() {
        let mut relay = Relay::new(RelayConfig {
            max_mappings: 1,
            ..RelayConfig::default()
        })
        .unwrap();
        relay.from_client(0.0, addr(1), vec![1]);
        assert_eq!(relay.from_client(0.0, addr(2), vec![2]), Arrival::Refused);
        assert_eq!(relay.from_client(0.0, addr(1), vec![3]), Arrival::Known { index: 0 });
        relay.close(addr(1));
        assert!(relay.is_empty());
        let r = relay.report();
        assert_eq!((r.refused, r.up.offered, r.mappings_expired), (1, 2, 1));
    }

    /// A long run with many clients coming and going: the report lists the
    /// open mappings and the recent expired ones, and counts them all.
    #[test]
    fn expired_mappings_are_counted_but_only_the_recent_are_listed() {
        let mut relay = Relay::new(RelayConfig {
            idle_timeout_s: 1.0,
            ..RelayConfig::default()
        })
        .unwrap();
        let n = 3 * RECENT_EXPIRED as u16;
        for port in 0..n {
            relay.from_client(f64::from(port), addr(port), vec![1]);
            relay.expire(f64::from(port) + 0.5);
        }
        let r = relay.report();
        assert_eq!(r.mappings_opened, u64::from(n));
        // The newest is still open; every other has expired.
        assert_eq!(r.mappings_expired, u64::from(n) - 1);
        assert_eq!(r.up.offered, u64::from(n), "the totals count every mapping");
        assert_eq!(r.mappings.len(), RECENT_EXPIRED + 1);
        let indices: Vec<u64> = r.mappings.iter().map(|m| m.index).collect();
        let newest = u64::from(n) - 1;
        assert_eq!(indices, (newest - RECENT_EXPIRED as u64..=newest).collect::<Vec<_>>());
        assert!(r.mappings.last().is_some_and(|m| m.open));
    }

    /// The pure core never reaches `Netem::new`'s panic: a spec whose trace
    /// was not read is refused when the relay is made.
    #[test]
    fn a_trace_that_was_not_read_is_refused_up_front() {
        let e = Relay::new(RelayConfig {
            down: "trace /nonexistent/t.csv".parse().unwrap(),
            ..RelayConfig::default()
        })
        .unwrap_err();
        assert!(
            matches!(&e, RelayError::UnreadTrace { direction: "down", path } if path == "/nonexistent/t.csv"),
            "{e}"
        );
        assert!(e.to_string().contains("NetemSpec::load"), "{e}");
    }
}
