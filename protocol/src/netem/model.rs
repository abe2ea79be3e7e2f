//! The impairment state machine. (Skeleton: passes packets through at once.)

use std::collections::VecDeque;

use serde::Serialize;

use super::spec::NetemSpec;

/// What the model carries: anything with a length in bytes that can have a
/// bit flipped and be copied.
pub trait Payload: Clone {
    /// Length on the wire (bytes), for the rate limiter.
    fn wire_len(&self) -> usize;
    /// Flips bit `bit` (counted from the first byte's lowest bit); `bit` is
    /// below `8 * wire_len()`.
    fn flip_bit(&mut self, bit: usize);
}

impl Payload for Vec<u8> {
    fn wire_len(&self) -> usize {
        self.len()
    }

    fn flip_bit(&mut self, bit: usize) {
        if let Some(byte) = self.get_mut(bit / 8) {
            *byte ^= 1 << (bit % 8);
        }
    }
}

/// What became of one offered packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Queued for delivery (`copies` is 2 when duplicated).
    Queued {
        /// Copies queued.
        copies: u8,
    },
    /// Lost by the loss model.
    Lost,
    /// Dropped: the queue was at its limit.
    Dropped,
}

/// Counts since the model was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Stats {
    /// Packets offered.
    pub offered: u64,
    /// Lost by the loss model.
    pub lost: u64,
    /// Dropped at the queue limit.
    pub dropped: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Sent ahead of the queue by `reorder`.
    pub reordered: u64,
    /// Delivered with a bit flipped.
    pub corrupted: u64,
    /// Handed out by `dequeue`.
    pub delivered: u64,
}

/// One direction of an impaired link.
#[derive(Debug)]
pub struct Netem<P> {
    queue: VecDeque<P>,
    stats: Stats,
}

impl<P: Payload> Netem<P> {
    /// A link impaired as `spec` says, its randomness seeded by `seed`.
    pub fn new(_spec: &NetemSpec, _seed: u64) -> Netem<P> {
        Netem {
            queue: VecDeque::new(),
            stats: Stats::default(),
        }
    }

    /// Offers `packet` at `now_s`.
    pub fn enqueue(&mut self, _now_s: f64, packet: P) -> Verdict {
        self.stats.offered += 1;
        self.queue.push_back(packet);
        Verdict::Queued { copies: 1 }
    }

    /// The next packet due at or before `now_s`, if any.
    pub fn dequeue(&mut self, _now_s: f64) -> Option<P> {
        let p = self.queue.pop_front()?;
        self.stats.delivered += 1;
        Some(p)
    }

    /// When the next packet is due (s), if one is queued.
    pub fn next_due_s(&self) -> Option<f64> {
        if self.queue.is_empty() { None } else { Some(0.0) }
    }

    /// Packets held.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// The counts so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }
}
