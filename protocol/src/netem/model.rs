//! The impairment state machine: Linux netem's enqueue and dequeue
//! (`net/sched/sch_netem.c`) on explicit time.
//!
//! Per offered packet, in the kernel's order: duplicate? lost? (a duplicate
//! that is also lost leaves one copy); the copy, made before corruption, goes
//! through the model again as its own packet but cannot be duplicated; corrupt
//! one bit; tail-drop at `limit`; then either `reorder` sends it at once or it
//! gets a delay (and, with `rate`, waits behind the last queued packet) and
//! joins a queue ordered by due time, so jitter reorders packets as netem does.
//!
//! Leaving is modelled as the kernel does it, at the instants the kernel
//! looks: at every enqueue and whenever its watchdog would fire. A packet
//! leaves the queue at the first such instant at which it is due and, with
//! `slot`, a slot is open; it then waits in a hand-off buffer until
//! [`Netem::dequeue`] collects it. So what the model does depends only on what
//! was offered when, never on how often the caller polls.
//!
//! Randomness: one ChaCha8 stream per feature, all from one seed, so enabling
//! loss does not change the sequence of delay draws (lost packets just take
//! none). Correlation is netem's `get_crandom`: each uniform draw is
//! `u = ρ·u_prev + (1−ρ)·fresh`, which gives lag-1 autocorrelation ρ but also
//! narrows the spread, so a correlated `loss 20% 25%` loses about 10%, as in
//! the kernel (tc-netem(8) calls the loss correlation deprecated for this).

use std::cmp::Ordering;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::spec::{self, Distribution, NetemSpec, SlotInterval};
use super::trace::{Row, Trace};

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

/// Counts since the model was made. Copies count like packets, so
/// `offered + duplicated == lost + dropped + delivered + len()`.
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
    /// Had a bit flipped by `corrupt`.
    pub corrupted: u64,
    /// Handed out by `dequeue`.
    pub delivered: u64,
}

/// One direction of an impaired link.
#[derive(Debug)]
pub struct Netem<P> {
    delay: DelayModel,
    trace: Option<TraceReplay>,
    loss: LossModel,
    duplicate: Option<Chance>,
    corrupt: Option<Chance>,
    reorder: Option<ReorderModel>,
    rate: Option<RateModel>,
    slot: Option<SlotModel>,
    limit: usize,
    /// netem's tfifo: packets by due time, FIFO on ties.
    queue: BTreeMap<Due, P>,
    /// Packets that have left the queue, with the instant they left.
    ready: VecDeque<(f64, P)>,
    next_seq: u64,
    /// The latest instant processed.
    clock_s: f64,
    stats: Stats,
}

impl<P: Payload> Netem<P> {
    /// A link impaired as `spec` says, its randomness seeded by `seed` (or
    /// by the spec's own `seed`, which wins).
    ///
    /// # Panics
    ///
    /// If `spec` names a trace that was not read: build such specs with
    /// [`NetemSpec::load`], not `parse`.
    pub fn new(spec: &NetemSpec, seed: u64) -> Netem<P> {
        let seed = spec.seed.unwrap_or(seed);
        let rng = |s: Stream| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(s as u64);
            r
        };
        let trace = spec.trace.as_ref().map(|t| TraceReplay {
            rows: t.data.clone().unwrap_or_else(|| {
                panic!(
                    "netem spec names trace {} but it was not read; build the spec with NetemSpec::load",
                    t.path
                )
            }),
            looped: t.looped,
            origin_s: None,
            rng: rng(Stream::TraceLoss),
        });
        let delay = {
            let mut r = rng(Stream::Delay);
            let (base_s, jitter_s, rho, distribution) =
                spec.delay.as_ref().map_or((0.0, 0.0, 0.0, Distribution::Uniform), |d| {
                    (
                        seconds(d.base_ns),
                        seconds(d.jitter_ns),
                        d.correlation.prob(),
                        d.distribution,
                    )
                });
            DelayModel {
                base_s,
                jitter_s,
                distribution,
                correlated: Correlated::new(rho, &mut r),
                rng: r,
            }
        };
        let loss = match &spec.loss {
            None => LossModel::None,
            Some(spec::Loss::Random { p, correlation }) => {
                LossModel::Random(Chance::new(p.prob(), correlation.prob(), rng(Stream::Loss)))
            }
            Some(spec::Loss::State {
                p13,
                p31,
                p32,
                p23,
                p14,
            }) => LossModel::FourState {
                p13: p13.prob(),
                p31: p31.prob(),
                p32: p32.prob(),
                p23: p23.prob(),
                p14: p14.prob(),
                state: FourState::TxInGap,
                rng: rng(Stream::Loss),
            },
            Some(spec::Loss::GilbertElliott {
                p,
                r,
                one_minus_h,
                one_minus_k,
            }) => LossModel::GilbertElliott {
                p: p.prob(),
                r: r.prob(),
                loss_bad: one_minus_h.prob(),
                loss_good: one_minus_k.prob(),
                bad: false,
                rng: rng(Stream::Loss),
            },
        };
        let chance = |c: &Option<spec::Chance>, s| {
            c.as_ref()
                .map(|c| Chance::new(c.p.prob(), c.correlation.prob(), rng(s)))
        };
        let slot = spec.slot.as_ref().map(|s| {
            let mut slot = SlotModel {
                interval: match s.interval {
                    SlotInterval::Uniform { min_ns, max_ns } => SlotDraw::Uniform {
                        min_s: seconds(min_ns),
                        max_s: seconds(max_ns),
                    },
                    SlotInterval::Distribution {
                        distribution,
                        delay_ns,
                        jitter_ns,
                    } => SlotDraw::Table {
                        distribution,
                        delay_s: seconds(delay_ns),
                        jitter_s: seconds(jitter_ns),
                    },
                },
                max_packets: s.packets.map_or(i64::MAX, i64::from),
                max_bytes: s.bytes.map_or(i64::MAX, i64::from),
                // The kernel opens the first slot when configured, before any
                // packet: any time before the first packet is due acts alike.
                next_s: f64::NEG_INFINITY,
                packets_left: 0,
                bytes_left: 0,
                pending_s: 0.0,
                rng: rng(Stream::Slot),
            };
            slot.pending_s = slot.draw();
            slot.packets_left = slot.max_packets;
            slot.bytes_left = slot.max_bytes;
            slot
        });
        Netem {
            delay,
            trace,
            loss,
            duplicate: chance(&spec.duplicate, Stream::Duplicate),
            corrupt: chance(&spec.corrupt, Stream::Corrupt),
            reorder: spec.reorder.as_ref().map(|r| ReorderModel {
                chance: Chance::new(r.p.prob(), r.correlation.prob(), rng(Stream::Reorder)),
                gap: u64::from(r.gap),
                counter: 0,
            }),
            rate: spec.rate.as_ref().map(|r| RateModel {
                bits_per_s: r.bits_per_s as f64,
                packet_overhead: i64::from(r.packet_overhead),
                cell_size: i64::from(r.cell_size),
                cell_overhead: i64::from(r.cell_overhead),
            }),
            slot,
            limit: usize::try_from(spec.limit).unwrap_or(usize::MAX),
            queue: BTreeMap::new(),
            ready: VecDeque::new(),
            next_seq: 0,
            clock_s: f64::NEG_INFINITY,
            stats: Stats::default(),
        }
    }

    /// Offers `packet` at `now_s`. Times should not go backwards; if they
    /// do, the model treats the packet as offered at the latest time seen.
    pub fn enqueue(&mut self, now_s: f64, packet: P) -> Verdict {
        let now = now_s.max(self.clock_s);
        self.advance(now);
        self.stats.offered += 1;
        let row = self.trace.as_mut().and_then(|t| t.row(now));
        let verdict = self.admit(now, packet, false, row);
        // The kernel runs the queue right after every enqueue.
        self.poll(now);
        verdict
    }

    /// The next packet due at or before `now_s`, if any, in due-time order
    /// (FIFO among equal times).
    pub fn dequeue(&mut self, now_s: f64) -> Option<P> {
        if now_s.is_nan() {
            return None;
        }
        self.advance(now_s);
        match self.ready.front() {
            Some(&(left_s, _)) if left_s <= now_s => {
                self.stats.delivered += 1;
                self.ready.pop_front().map(|(_, p)| p)
            }
            _ => None,
        }
    }

    /// When the next packet may leave (s), if one is held: its due time, or
    /// later if `slot` holds it back. `dequeue` at this time returns it.
    pub fn next_due_s(&self) -> Option<f64> {
        if let Some(&(left_s, _)) = self.ready.front() {
            return Some(left_s);
        }
        let due = self.queue.first_key_value()?.0.t_s;
        Some(match &self.slot {
            None => due,
            // The slot went by before the packet is due: the kernel draws the
            // next one when it looks, at the due time.
            Some(slot) if slot.next_s < due => due + slot.pending_s,
            Some(slot) => slot.next_s,
        })
    }

    /// Packets held, waiting or ready to collect. (`limit` counts only those
    /// waiting: the kernel has already sent the ready ones.)
    pub fn len(&self) -> usize {
        self.queue.len() + self.ready.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty() && self.ready.is_empty()
    }

    /// The counts so far.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// netem_enqueue for one packet (`copy`: a duplicate on its second pass).
    fn admit(&mut self, now: f64, packet: P, copy: bool, row: Option<Row>) -> Verdict {
        let mut count = 1;
        if !copy && self.duplicate.as_mut().is_some_and(Chance::hit) {
            count += 1;
        }
        if self.loss_event(row) {
            count -= 1;
        }
        if count == 0 {
            self.stats.lost += 1;
            return Verdict::Lost;
        }
        let duplicate = (count > 1).then(|| packet.clone());
        let mut packet = packet;
        if let Some(corrupt) = &mut self.corrupt
            && corrupt.hit()
        {
            let bits = packet.wire_len().saturating_mul(8);
            if bits > 0 {
                packet.flip_bit(corrupt.rng.random_range(0..bits));
                self.stats.corrupted += 1;
            }
        }
        if self.queue.len() >= self.limit {
            let extra = u64::from(duplicate.is_some());
            self.stats.duplicated += extra;
            self.stats.dropped += 1 + extra;
            return Verdict::Dropped;
        }
        let mut copies = 1;
        if let Some(dup) = duplicate {
            self.stats.duplicated += 1;
            // As the kernel: the copy is offered before the original is placed
            // (and so may take the queue one past its limit).
            if let Verdict::Queued { .. } = self.admit(now, dup, true, row) {
                copies += 1;
            }
        }
        self.place(now, packet, row);
        Verdict::Queued { copies }
    }

    /// Whether the loss model, and then the trace, lose this packet. Both
    /// draw every time so that neither shifts the other's stream.
    fn loss_event(&mut self, row: Option<Row>) -> bool {
        let model = self.loss.lost();
        let trace = match (&mut self.trace, row) {
            (Some(t), Some(row)) if row.loss > 0.0 => t.rng.random::<f64>() < row.loss,
            _ => false,
        };
        model || trace
    }

    /// Reorder, or delay (and rate) and queue.
    fn place(&mut self, now: f64, packet: P, row: Option<Row>) {
        if let Some(r) = &mut self.reorder {
            if r.counter + 1 >= r.gap && r.chance.hit() {
                r.counter = 0;
                self.stats.reordered += 1;
                self.ready.push_back((now, packet));
                return;
            }
            r.counter += 1;
        }
        let base_s = row.map_or(self.delay.base_s, |r| r.delay_s);
        let mut delay = self.delay.draw(base_s).max(0.0);
        let due = match &self.rate {
            None => now + delay,
            Some(rate) => {
                let serialise = rate.packet_time_s(packet.wire_len());
                match self.queue.last_key_value() {
                    // The last queued packet is the reference point: the time
                    // it still waits counts against this packet's delay.
                    Some((last, _)) => {
                        delay = (delay - (last.t_s - now)).max(0.0);
                        last.t_s + delay + serialise
                    }
                    None => now + delay + serialise,
                }
            }
        };
        self.queue.insert(
            Due {
                t_s: due,
                seq: self.next_seq,
            },
            packet,
        );
        self.next_seq += 1;
    }

    /// Runs every kernel look (watchdog firing) up to `now`.
    fn advance(&mut self, now: f64) {
        while let Some(at) = self.watchdog_s() {
            if at > now {
                break;
            }
            self.poll(at);
        }
        self.clock_s = self.clock_s.max(now);
    }

    /// When the kernel's watchdog would next fire.
    fn watchdog_s(&self) -> Option<f64> {
        let due = self.queue.first_key_value()?.0.t_s;
        Some(self.slot.as_ref().map_or(due, |s| due.max(s.next_s)))
    }

    /// netem_dequeue, called until it returns nothing, at instant `t`.
    fn poll(&mut self, t: f64) {
        while let Some((first, _)) = self.queue.first_key_value() {
            let due = first.t_s;
            if let Some(slot) = &mut self.slot {
                if slot.next_s < due {
                    slot.open_next(t);
                }
                if !(due <= t && slot.next_s <= t) {
                    return;
                }
            } else if due > t {
                return;
            }
            let Some((_, packet)) = self.queue.pop_first() else {
                return;
            };
            if let Some(slot) = &mut self.slot {
                slot.packets_left -= 1;
                slot.bytes_left -= i64::try_from(packet.wire_len()).unwrap_or(i64::MAX);
                if slot.packets_left <= 0 || slot.bytes_left <= 0 {
                    slot.open_next(t);
                }
            }
            self.ready.push_back((t, packet));
        }
    }
}

/// Independent random streams, one per feature.
#[derive(Clone, Copy)]
enum Stream {
    Delay = 1,
    Loss = 2,
    Duplicate = 3,
    Corrupt = 4,
    Reorder = 5,
    Slot = 6,
    TraceLoss = 7,
}

fn seconds(ns: u64) -> f64 {
    ns as f64 / 1e9
}

/// A queue position: due time, then arrival order.
#[derive(Debug, Clone, Copy)]
struct Due {
    t_s: f64,
    seq: u64,
}

impl Ord for Due {
    fn cmp(&self, other: &Due) -> Ordering {
        self.t_s.total_cmp(&other.t_s).then(self.seq.cmp(&other.seq))
    }
}

impl PartialOrd for Due {
    fn partial_cmp(&self, other: &Due) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Due {
    fn eq(&self, other: &Due) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Due {}

/// netem's get_crandom, in f64 instead of 32-bit fixed point.
#[derive(Debug)]
struct Correlated {
    rho: f64,
    last: f64,
}

impl Correlated {
    fn new(rho: f64, rng: &mut ChaCha8Rng) -> Correlated {
        Correlated {
            rho,
            last: rng.random(),
        }
    }

    /// A uniform in [0, 1), correlated with the previous one by `rho`.
    fn next(&mut self, rng: &mut ChaCha8Rng) -> f64 {
        let fresh: f64 = rng.random();
        if self.rho == 0.0 {
            return fresh;
        }
        self.last = self.rho * self.last + (1.0 - self.rho) * fresh;
        self.last
    }
}

/// A probability with netem's correlation (random loss, duplicate, corrupt,
/// reorder).
#[derive(Debug)]
struct Chance {
    p: f64,
    correlated: Correlated,
    rng: ChaCha8Rng,
}

impl Chance {
    fn new(p: f64, rho: f64, mut rng: ChaCha8Rng) -> Chance {
        Chance {
            p,
            correlated: Correlated::new(rho, &mut rng),
            rng,
        }
    }

    fn hit(&mut self) -> bool {
        // The kernel draws nothing when the probability is zero.
        self.p > 0.0 && self.correlated.next(&mut self.rng) < self.p
    }
}

/// Base delay, jitter and its shape (netem's tabledist).
#[derive(Debug)]
struct DelayModel {
    base_s: f64,
    jitter_s: f64,
    distribution: Distribution,
    correlated: Correlated,
    rng: ChaCha8Rng,
}

impl DelayModel {
    fn draw(&mut self, base_s: f64) -> f64 {
        if self.jitter_s == 0.0 {
            return base_s;
        }
        let u = self.correlated.next(&mut self.rng);
        jittered(base_s, self.jitter_s, self.distribution, u)
    }
}

/// `base ± jitter` shaped by `distribution`, from one uniform `u`.
///
/// The kernel reduces its 32-bit draw modulo the jitter range (uniform) or
/// the table size, which scrambles the correlation; mapping `u` directly
/// keeps it, which is what tc-netem(8) promises.
fn jittered(base_s: f64, jitter_s: f64, distribution: Distribution, u: f64) -> f64 {
    match distribution {
        Distribution::Uniform => base_s - jitter_s + 2.0 * jitter_s * u,
        table => base_s + jitter_s * table_value(table, u),
    }
}

/// The largest value iproute2's 16-bit tables can hold (they store z·8192).
const TABLE_MAX: f64 = 32767.0 / 8192.0;
/// The smallest.
const TABLE_MIN: f64 = -32768.0 / 8192.0;

/// The value at quantile `u` of iproute2's distribution tables, computed
/// from the generators (`netem/normal.c`, `pareto.c`, `paretonormal.c`)
/// rather than looked up, including their clipping to the 16-bit range.
///
/// Only `normal` has mean 0 and sd 1. `pareto` is Pareto with shape 3,
/// shifted by its mean 1.5 and scaled by 4/3 (its sd is 1.15 before the
/// clip), then clipped at 4: mean −0.033, sd 0.82. `paretonormal` adds a
/// quarter of the normal and three quarters of that Pareto at the *same*
/// quantile: mean −0.025, sd 0.83.
fn table_value(distribution: Distribution, u: f64) -> f64 {
    let normal = || inverse_normal_cdf(u).clamp(TABLE_MIN, TABLE_MAX);
    let pareto = || ((4.0 / 3.0) * ((1.0 - u).powf(-1.0 / 3.0) - 1.5)).min(TABLE_MAX);
    match distribution {
        Distribution::Uniform => 2.0 * u - 1.0,
        Distribution::Normal => normal(),
        Distribution::Pareto => pareto(),
        Distribution::ParetoNormal => (0.25 * normal() + 0.75 * pareto()).clamp(TABLE_MIN, TABLE_MAX),
    }
}

/// The standard normal quantile (Acklam's rational approximation, relative
/// error below 1.2e-9, far finer than netem's tables).
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.38357751867269e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    const LOW: f64 = 0.02425;
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// The 4-state model's states (sch_netem.c's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FourState {
    TxInGap,
    TxInBurst,
    LostInBurst,
    LostInGap,
}

#[derive(Debug)]
enum LossModel {
    None,
    Random(Chance),
    FourState {
        p13: f64,
        p31: f64,
        p32: f64,
        p23: f64,
        p14: f64,
        state: FourState,
        rng: ChaCha8Rng,
    },
    GilbertElliott {
        p: f64,
        r: f64,
        loss_bad: f64,
        loss_good: f64,
        bad: bool,
        rng: ChaCha8Rng,
    },
}

impl LossModel {
    fn lost(&mut self) -> bool {
        match self {
            LossModel::None => false,
            LossModel::Random(chance) => chance.hit(),
            // loss_4state: one draw picks the next state; states 3 and 4 lose.
            LossModel::FourState {
                p13,
                p31,
                p32,
                p23,
                p14,
                state,
                rng,
            } => {
                let u: f64 = rng.random();
                let (next, lost) = match *state {
                    FourState::TxInGap if u < *p14 => (FourState::LostInGap, true),
                    FourState::TxInGap if u < *p14 + *p13 => (FourState::LostInBurst, true),
                    FourState::TxInGap => (FourState::TxInGap, false),
                    FourState::TxInBurst if u < *p23 => (FourState::LostInBurst, true),
                    FourState::TxInBurst => (FourState::TxInBurst, false),
                    FourState::LostInBurst if u < *p32 => (FourState::TxInBurst, false),
                    FourState::LostInBurst if u < *p32 + *p31 => (FourState::TxInGap, false),
                    FourState::LostInBurst => (FourState::LostInBurst, true),
                    FourState::LostInGap => (FourState::TxInGap, false),
                };
                *state = next;
                lost
            }
            // loss_gilb_ell: the first draw moves the state, the second decides
            // the loss with the probability of the state the packet found.
            LossModel::GilbertElliott {
                p,
                r,
                loss_bad,
                loss_good,
                bad,
                rng,
            } => {
                let was_bad = *bad;
                let leave = if was_bad { *r } else { *p };
                if rng.random::<f64>() < leave {
                    *bad = !was_bad;
                }
                rng.random::<f64>() < if was_bad { *loss_bad } else { *loss_good }
            }
        }
    }
}

#[derive(Debug)]
struct ReorderModel {
    chance: Chance,
    gap: u64,
    /// Packets delayed since the last one sent ahead.
    counter: u64,
}

/// Serialisation at a fixed rate (netem's packet_time_ns).
#[derive(Debug)]
struct RateModel {
    bits_per_s: f64,
    packet_overhead: i64,
    cell_size: i64,
    cell_overhead: i64,
}

impl RateModel {
    fn packet_time_s(&self, len: usize) -> f64 {
        // Negative overheads stop at zero (the kernel's u64 would wrap).
        let mut bytes = (i64::try_from(len)
            .unwrap_or(i64::MAX)
            .saturating_add(self.packet_overhead))
        .max(0);
        if self.cell_size > 0 {
            let cells = (bytes + self.cell_size - 1) / self.cell_size;
            bytes = (cells * (self.cell_size + self.cell_overhead)).max(0);
        }
        bytes as f64 * 8.0 / self.bits_per_s
    }
}

#[derive(Debug)]
enum SlotDraw {
    Uniform {
        min_s: f64,
        max_s: f64,
    },
    Table {
        distribution: Distribution,
        delay_s: f64,
        jitter_s: f64,
    },
}

/// Slotted delivery (netem's slot state and get_slot_next).
#[derive(Debug)]
struct SlotModel {
    interval: SlotDraw,
    max_packets: i64,
    max_bytes: i64,
    /// When the current slot opens (or opened).
    next_s: f64,
    packets_left: i64,
    bytes_left: i64,
    /// The interval the next `open_next` will use, drawn ahead so that
    /// `next_due_s` can say when a held packet leaves.
    pending_s: f64,
    rng: ChaCha8Rng,
}

impl SlotModel {
    fn draw(&mut self) -> f64 {
        let u: f64 = self.rng.random();
        match self.interval {
            SlotDraw::Uniform { min_s, max_s } => min_s + (max_s - min_s) * u,
            SlotDraw::Table {
                distribution,
                delay_s,
                jitter_s,
            } => jittered(delay_s, jitter_s, distribution, u).max(0.0),
        }
    }

    fn open_next(&mut self, t: f64) {
        self.next_s = t + self.pending_s;
        self.pending_s = self.draw();
        self.packets_left = self.max_packets;
        self.bytes_left = self.max_bytes;
    }
}

/// Trace replay state.
#[derive(Debug)]
struct TraceReplay {
    rows: Arc<Trace>,
    looped: bool,
    /// When the first packet was offered: the trace's time zero.
    origin_s: Option<f64>,
    rng: ChaCha8Rng,
}

impl TraceReplay {
    fn row(&mut self, now: f64) -> Option<Row> {
        let origin = *self.origin_s.get_or_insert(now);
        self.rows.at(now - origin, self.looped)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(spec: &str, seed: u64) -> Netem<Vec<u8>> {
        Netem::new(&spec.parse().unwrap(), seed)
    }

    /// Delivers everything at its due time; (instant, payload) in order.
    fn drain(link: &mut Netem<Vec<u8>>) -> Vec<(f64, Vec<u8>)> {
        let mut out = Vec::new();
        while let Some(due) = link.next_due_s() {
            let p = link.dequeue(due).expect("dequeue at next_due_s returns a packet");
            out.push((due, p));
        }
        out
    }

    #[test]
    fn no_impairment_passes_packets_at_once() {
        let mut l = link("none", 1);
        assert_eq!(l.enqueue(1.0, vec![1]), Verdict::Queued { copies: 1 });
        assert_eq!(l.next_due_s(), Some(1.0));
        assert_eq!(l.dequeue(1.0), Some(vec![1]));
        assert!(l.is_empty());
        assert_eq!(l.dequeue(2.0), None);
    }

    #[test]
    fn fixed_delay_is_fifo_on_ties() {
        let mut l = link("delay 10ms", 1);
        for i in 0..5u8 {
            l.enqueue(0.0, vec![i]);
        }
        assert_eq!(l.dequeue(0.009), None);
        let out = drain(&mut l);
        assert_eq!(out.iter().map(|(_, p)| p[0]).collect::<Vec<_>>(), [0, 1, 2, 3, 4]);
        assert!(out.iter().all(|&(t, _)| (t - 0.01).abs() < 1e-12));
    }

    #[test]
    fn jitter_reorders_but_rate_keeps_order() {
        let order = |spec: &str| {
            let mut l = link(spec, 3);
            for i in 0..200u8 {
                l.enqueue(f64::from(i) * 0.001, vec![i]);
            }
            drain(&mut l).into_iter().map(|(_, p)| p[0]).collect::<Vec<_>>()
        };
        let sorted: Vec<u8> = (0..200).collect();
        assert_ne!(
            order("delay 50ms 20ms"),
            sorted,
            "jitter larger than the spacing reorders (tfifo)"
        );
        assert_eq!(
            order("delay 50ms 20ms rate 100mbit"),
            sorted,
            "with rate each packet waits behind the last"
        );
    }

    #[test]
    fn rate_chains_behind_the_last_packet() {
        // 1000 bytes at 1 mbit/s is 8 ms each.
        let mut l = link("rate 1mbit", 1);
        for _ in 0..3 {
            l.enqueue(0.0, vec![0; 1000]);
        }
        let times: Vec<f64> = drain(&mut l).into_iter().map(|(t, _)| t).collect();
        for (t, want) in times.iter().zip([0.008, 0.016, 0.024]) {
            assert!((t - want).abs() < 1e-12, "{times:?}");
        }
        // An idle link starts afresh: now + delay + serialisation.
        let mut l = link("delay 10ms rate 1mbit", 1);
        l.enqueue(0.0, vec![0; 1000]);
        l.enqueue(0.001, vec![0; 1000]);
        let times: Vec<f64> = drain(&mut l).into_iter().map(|(t, _)| t).collect();
        // Second: reference 0.018, delay 10 ms minus the 17 ms it already waits → 0, plus 8 ms.
        assert!(
            (times[0] - 0.018).abs() < 1e-12 && (times[1] - 0.026).abs() < 1e-12,
            "{times:?}"
        );
    }

    #[test]
    fn cells_and_overheads() {
        // tc-netem(8)'s ATM example: 50 bytes → 2 cells of 48 + 5 = 106 bytes.
        let r = RateModel {
            bits_per_s: 8.0,
            packet_overhead: 0,
            cell_size: 48,
            cell_overhead: 5,
        };
        assert_eq!(r.packet_time_s(50), 106.0);
        assert_eq!(r.packet_time_s(48), 53.0);
        let r = RateModel {
            bits_per_s: 8.0,
            packet_overhead: -14,
            cell_size: 0,
            cell_overhead: 0,
        };
        assert_eq!(r.packet_time_s(100), 86.0);
        assert_eq!(r.packet_time_s(10), 0.0);
        let r = RateModel {
            bits_per_s: 8.0,
            packet_overhead: 20,
            cell_size: 100,
            cell_overhead: 5,
        };
        assert_eq!(r.packet_time_s(80), 105.0);
        assert_eq!(r.packet_time_s(81), 210.0);
    }

    #[test]
    fn reorder_sends_at_once_ahead_of_the_queue() {
        let mut l = link("delay 10ms reorder 100% gap 3", 1);
        for i in 0..6u8 {
            l.enqueue(f64::from(i) * 0.001, vec![i]);
        }
        // Packets 0 and 1 are delayed, 2 goes at once (counter reached gap-1), and so on.
        let out = drain(&mut l);
        let order: Vec<u8> = out.iter().map(|(_, p)| p[0]).collect();
        assert_eq!(order, [2, 5, 0, 1, 3, 4]);
        assert_eq!(out[0].0, 0.002);
        assert_eq!(l.stats().reordered, 2);
    }

    #[test]
    fn duplicate_copy_is_made_before_corruption() {
        let mut l = link("duplicate 100% corrupt 100%", 1);
        assert_eq!(l.enqueue(0.0, vec![0; 8]), Verdict::Queued { copies: 2 });
        let out = drain(&mut l);
        assert_eq!(out.len(), 2);
        let flipped: Vec<u32> = out
            .iter()
            .map(|(_, p)| p.iter().map(|b| b.count_ones()).sum())
            .collect();
        // The copy took its own corrupt draw on its second pass, the original its own.
        assert_eq!(flipped, [1, 1]);
        assert_eq!(l.stats().duplicated, 1);
        assert_eq!(l.stats().corrupted, 2);
        let mut l = link("corrupt 100%", 1);
        l.enqueue(0.0, vec![]);
        assert_eq!(l.dequeue(0.0), Some(vec![]));
        assert_eq!(l.stats().corrupted, 0, "an empty payload has no bit to flip");
    }

    #[test]
    fn duplicated_and_lost_leaves_one_copy() {
        let mut l = link("duplicate 100% loss 100%", 1);
        assert_eq!(l.enqueue(0.0, vec![1]), Verdict::Queued { copies: 1 });
        assert_eq!(
            l.stats(),
            Stats {
                offered: 1,
                ..Stats::default()
            }
        );
        let mut l = link("loss 100%", 1);
        assert_eq!(l.enqueue(0.0, vec![1]), Verdict::Lost);
        assert!(l.is_empty());
    }

    #[test]
    fn tail_drop_at_limit() {
        let mut l = link("delay 1s limit 3", 1);
        let verdicts: Vec<Verdict> = (0..5).map(|i| l.enqueue(f64::from(i) * 0.01, vec![0])).collect();
        assert_eq!(verdicts[2], Verdict::Queued { copies: 1 });
        assert_eq!(verdicts[3], Verdict::Dropped);
        assert_eq!(l.len(), 3);
        // Once one has left, there is room again.
        assert!(l.dequeue(1.0).is_some());
        assert_eq!(l.enqueue(1.0, vec![0]), Verdict::Queued { copies: 1 });
        assert_eq!(l.stats().dropped, 2);
    }

    #[test]
    fn gilbert_elliott_decides_loss_in_the_state_the_packet_found() {
        // p = 100%: every packet moves the state; 1-h = 100%, 1-k = 0%. The
        // first packet finds GOOD (not lost) and moves to BAD; with r = 100%
        // the next finds BAD (lost) and moves back.
        let mut l = link("loss gemodel 100% 100% 100% 0%", 1);
        let v: Vec<bool> = (0..6).map(|_| l.enqueue(0.0, vec![0]) == Verdict::Lost).collect();
        assert_eq!(v, [false, true, false, true, false, true]);
    }

    #[test]
    fn four_state_transitions() {
        // p13 = 100%: from state 1 always to 3 (lost); p31 = 100%: back to 1 (sent).
        let mut l = link("loss state 100% 100%", 1);
        let v: Vec<bool> = (0..4).map(|_| l.enqueue(0.0, vec![0]) == Verdict::Lost).collect();
        assert_eq!(v, [true, false, true, false]);
        // p14 = 100% (isolated losses): 1 → 4 (lost) → 1 (sent).
        let mut l = link("loss state 0% 100% 0% 100% 100%", 1);
        let v: Vec<bool> = (0..4).map(|_| l.enqueue(0.0, vec![0]) == Verdict::Lost).collect();
        assert_eq!(v, [true, false, true, false]);
    }

    #[test]
    fn slot_waits_for_the_slot_and_counts_packets() {
        let mut l = link("slot 10ms packets 2", 1);
        for i in 0..5u8 {
            l.enqueue(0.0, vec![i]);
        }
        // First look at t=0: the configured slot lies before the packets, so
        // the next opens 10 ms on; two go per slot.
        let times: Vec<f64> = drain(&mut l).into_iter().map(|(t, _)| t).collect();
        assert_eq!(times, [0.01, 0.01, 0.02, 0.02, 0.03]);
    }

    /// A caller that polls often sees the same deliveries as one that polls
    /// only at `next_due_s`.
    #[test]
    fn polling_does_not_change_what_happens() {
        for (spec, spacing) in [
            ("delay 30ms 20ms slot 5ms 15ms packets 3", 0.002),
            // Sparse: each packet finds the slot gone by, so when the kernel
            // looks matters most.
            ("delay 50ms 10ms slot 10ms 20ms", 0.03),
            ("delay 5ms slot distribution pareto 10ms 5ms bytes 3000", 0.002),
            ("delay 20ms 10ms rate 2mbit reorder 10% duplicate 5%", 0.002),
        ] {
            let run = |poll_every: Option<f64>| {
                let mut l = link(spec, 11);
                let mut out = Vec::new();
                // The caller's clock: only moves forward.
                let mut t: f64 = 0.0;
                for i in 0..400u32 {
                    let send = f64::from(i) * spacing;
                    while let Some(due) = l.next_due_s().filter(|&d| d <= send) {
                        if let Some(step) = poll_every {
                            while t + step < due {
                                t += step;
                                assert_eq!(l.dequeue(t), None, "{spec}: nothing before next_due_s");
                            }
                        }
                        t = t.max(due);
                        out.push((due, l.dequeue(due).expect("due")));
                    }
                    t = t.max(send);
                    l.enqueue(send, i.to_le_bytes().repeat(100));
                }
                out.extend(drain(&mut l));
                (out, l.stats())
            };
            assert_eq!(run(None), run(Some(0.0007)), "{spec}");
        }
    }

    #[test]
    fn spec_seed_overrides() {
        let delays = |spec: &str, seed: u64| {
            let mut l = link(spec, seed);
            for i in 0..50u8 {
                l.enqueue(0.0, vec![i]);
            }
            drain(&mut l)
        };
        assert_eq!(delays("delay 10ms 5ms seed 4", 1), delays("delay 10ms 5ms seed 4", 2));
        assert_ne!(delays("delay 10ms 5ms", 1), delays("delay 10ms 5ms", 2));
    }

    #[test]
    fn conservation_of_packets() {
        let mut l = link(
            "delay 20ms 10ms loss 10% duplicate 20% reorder 10% limit 30 rate 1mbit",
            5,
        );
        for i in 0..3000u32 {
            let t = f64::from(i) * 0.0005;
            while l.dequeue(t).is_some() {}
            l.enqueue(t, vec![0; 200]);
            let s = l.stats();
            assert_eq!(
                s.offered + s.duplicated,
                s.lost + s.dropped + s.delivered + l.len() as u64
            );
        }
        let s = l.stats();
        assert!(
            s.lost > 0 && s.dropped > 0 && s.duplicated > 0 && s.reordered > 0,
            "{s:?}"
        );
    }

    #[test]
    fn trace_rows_replace_delay_and_add_loss() {
        let mut spec: NetemSpec = "trace t.csv".parse().unwrap();
        spec.attach_trace(Trace::parse("t_s,delay_ms,loss\n0,10,0\n1,20,1\n2,5,0\n", "t.csv").unwrap());
        let mut l: Netem<Vec<u8>> = Netem::new(&spec, 1);
        assert_eq!(l.enqueue(100.0, vec![0]), Verdict::Queued { copies: 1 });
        assert_eq!(l.enqueue(101.5, vec![1]), Verdict::Lost);
        assert_eq!(l.enqueue(102.0, vec![2]), Verdict::Queued { copies: 1 });
        let times: Vec<f64> = drain(&mut l).into_iter().map(|(t, _)| t).collect();
        assert_eq!(times.len(), 2);
        assert!(
            (times[0] - 100.01).abs() < 1e-9 && (times[1] - 102.005).abs() < 1e-9,
            "{times:?}"
        );
    }

    #[test]
    #[should_panic(expected = "NetemSpec::load")]
    fn unread_trace_panics_with_advice() {
        let _ = link("trace t.csv", 1);
    }

    #[test]
    fn inverse_normal_matches_reference_values() {
        // From Python's statistics.NormalDist().inv_cdf.
        for (p, x) in [
            (1e-9, -5.9978070150076865),
            (1e-5, -4.2648907939228256),
            (0.001, -3.090232306167813),
            (0.02425, -1.9729610513118845),
            (0.1, -1.2815515655446008),
            (0.3, -0.5244005127080407),
            (0.5, 0.0),
            (0.9, 1.2815515655446008),
            (0.999, 3.090232306167813),
            (0.9999999, 5.199337582290662),
        ] {
            let got = inverse_normal_cdf(p);
            assert!((got - x).abs() < 1e-8 * x.abs().max(1.0), "p={p}: {got} vs {x}");
        }
    }

    #[test]
    fn tables_match_the_generators_at_their_edges() {
        assert_eq!(table_value(Distribution::Pareto, 0.0), -2.0 / 3.0);
        assert_eq!(table_value(Distribution::Pareto, 0.9999), TABLE_MAX);
        assert_eq!(table_value(Distribution::Normal, 0.0), TABLE_MIN);
        assert_eq!(table_value(Distribution::Normal, 0.5), 0.0);
        // paretonormal.c at its first entry: normal ≈ −4, pareto −2/3 → −1.5.
        assert!((table_value(Distribution::ParetoNormal, 3.2e-5) - (-1.5)).abs() < 0.01);
    }
}
