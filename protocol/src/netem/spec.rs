//! The netem impairment string: what `tc qdisc add ... netem` takes, parsed
//! once into checked values.
//!
//! The grammar is iproute2's (`tc-netem(8)`, `tc/q_netem.c`): clauses in any
//! order, optional positional arguments recognised by starting like a number.
//!
//! ```text
//! delay TIME [JITTER [CORRELATION]]   distribution {uniform|normal|pareto|paretonormal}
//! loss [random] PERCENT [CORRELATION] | loss state P13 [P31 [P32 [P23 [P14]]]]
//!                                     | loss gemodel P [R [1-H [1-K]]]
//! duplicate PERCENT [CORRELATION]     corrupt PERCENT [CORRELATION]
//! reorder PERCENT [CORRELATION] [gap DISTANCE]
//! rate RATE [PACKETOVERHEAD [CELLSIZE [CELLOVERHEAD]]]
//! slot MIN_DELAY [MAX_DELAY] [packets N] [bytes B]
//! slot distribution {uniform|normal|pareto|paretonormal} DELAY JITTER [packets N] [bytes B]
//! limit PACKETS   seed N   trace FILE [loop]
//! ```
//!
//! Times take `us`, `ms` or `s`; percentages need `%`; rates take tc's units
//! (`bit`, `kbit`, `mbit`, `gbit`, `kibit`…, and `bps`, `kbps`, `mbps` for
//! *bytes* per second, as in tc). `trace` is ours, not netem's.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use super::trace::{Trace, TraceError};

/// The default queue limit (packets), as iproute2 sets it.
const DEFAULT_LIMIT: u32 = 1000;

/// A whole impairment, as `tc qdisc ... netem` would take it.
///
/// Its [`Display`](fmt::Display) is a canonical string that parses back to an
/// equal spec; equality compares what the string says (a loaded trace's rows
/// are not compared, only its file name and `loop`).
#[derive(Debug, Clone, PartialEq)]
pub struct NetemSpec {
    pub(crate) delay: Option<Delay>,
    pub(crate) loss: Option<Loss>,
    pub(crate) duplicate: Option<Chance>,
    pub(crate) corrupt: Option<Chance>,
    pub(crate) reorder: Option<Reorder>,
    pub(crate) rate: Option<Rate>,
    pub(crate) slot: Option<Slot>,
    pub(crate) limit: u32,
    pub(crate) seed: Option<u64>,
    pub(crate) trace: Option<TraceSource>,
}

impl Default for NetemSpec {
    fn default() -> NetemSpec {
        NetemSpec {
            delay: None,
            loss: None,
            duplicate: None,
            corrupt: None,
            reorder: None,
            rate: None,
            slot: None,
            limit: DEFAULT_LIMIT,
            seed: None,
            trace: None,
        }
    }
}

impl NetemSpec {
    /// No impairment at all.
    pub fn none() -> NetemSpec {
        NetemSpec::default()
    }

    /// Whether it changes nothing. `limit` and `seed` alone change nothing:
    /// without a delay no packet waits, so the queue never fills.
    pub fn is_none(&self) -> bool {
        self.delay.is_none()
            && self.loss.is_none()
            && self.duplicate.is_none()
            && self.corrupt.is_none()
            && self.reorder.is_none()
            && self.rate.is_none()
            && self.slot.is_none()
            && self.trace.is_none()
    }

    /// Parses `text` and reads the trace file it names, if any: what the
    /// binaries call for `--netem-up` and `--netem-down`. The only function
    /// here that does I/O.
    pub fn load(text: &str) -> Result<NetemSpec, NetemError> {
        let mut spec: NetemSpec = text.parse()?;
        if let Some(source) = &mut spec.trace {
            source.data = Some(Arc::new(Trace::read(std::path::Path::new(&source.path))?));
        }
        Ok(spec)
    }

    /// [`NetemSpec::load`] for an optional flag or field: none when absent.
    pub fn load_optional(text: Option<&str>) -> Result<NetemSpec, NetemError> {
        text.map_or(Ok(NetemSpec::none()), NetemSpec::load)
    }

    /// The `seed` the string fixes, if it does; it overrides the seed given
    /// to [`Netem::new`](super::Netem::new).
    pub fn seed(&self) -> Option<u64> {
        self.seed
    }

    /// The trace file named by `trace FILE`, if any.
    pub fn trace_path(&self) -> Option<&str> {
        self.trace.as_ref().map(|t| t.path.as_str())
    }

    /// Whether the trace it names (if any) has been read, so that
    /// [`Netem::new`](super::Netem::new) can use it.
    pub fn trace_loaded(&self) -> bool {
        self.trace.as_ref().is_none_or(|t| t.data.is_some())
    }

    /// Attaches trace rows without reading the named file.
    #[cfg(test)]
    pub(crate) fn attach_trace(&mut self, trace: Trace) {
        if let Some(source) = &mut self.trace {
            source.data = Some(Arc::new(trace));
        }
    }
}

impl serde::Serialize for NetemSpec {
    /// As its canonical string, so a report says what `tc` would be told.
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// Why [`NetemSpec::load`] failed.
#[derive(Debug, thiserror::Error)]
pub enum NetemError {
    /// The impairment string is malformed.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// The trace file it names cannot be read or is malformed.
    #[error(transparent)]
    Trace(#[from] TraceError),
}

/// A bad impairment string, pointing at the bad token.
///
/// Displays as the message, then the string with carets under the token:
///
/// ```text
/// loss 2x%: expected a percentage like 2%
///   delay 80ms loss 2x%
///                   ^^^
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseError {
    message: String,
    input: String,
    token_index: usize,
    byte_offset: usize,
    byte_len: usize,
}

impl ParseError {
    /// What is wrong and what to write instead.
    pub fn message(&self) -> &str {
        &self.message
    }

    /// Index of the bad token among the whitespace-separated tokens.
    pub fn token_index(&self) -> usize {
        self.token_index
    }

    /// Byte offset of the bad token in the string.
    pub fn byte_offset(&self) -> usize {
        self.byte_offset
    }
}

impl std::error::Error for ParseError {}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Whitespace becomes spaces so a tab or newline cannot shift the caret.
        let line: String = self
            .input
            .chars()
            .map(|c| if c.is_whitespace() { ' ' } else { c })
            .collect();
        let column = self.input.get(..self.byte_offset).map_or(0, |s| s.chars().count());
        let width = self
            .input
            .get(self.byte_offset..self.byte_offset + self.byte_len)
            .map_or(1, |s| s.chars().count().max(1));
        write!(
            f,
            "{}\n  {}\n  {}{}",
            self.message,
            line,
            " ".repeat(column),
            "^".repeat(width)
        )
    }
}

impl FromStr for NetemSpec {
    type Err = ParseError;

    fn from_str(text: &str) -> Result<NetemSpec, ParseError> {
        Parser::new(text).parse()
    }
}

impl fmt::Display for NetemSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts: Vec<String> = Vec::new();
        if let Some(d) = &self.delay {
            let mut s = format!("delay {}", Time(d.base_ns));
            if d.jitter_ns > 0 || d.correlation.0 > 0.0 {
                s += &format!(" {}", Time(d.jitter_ns));
            }
            if d.correlation.0 > 0.0 {
                s += &format!(" {}", d.correlation);
            }
            if d.distribution != Distribution::Uniform {
                s += &format!(" distribution {}", d.distribution.name());
            }
            parts.push(s);
        }
        match &self.loss {
            None => {}
            Some(Loss::Random { p, correlation }) => {
                let mut s = format!("loss {p}");
                if correlation.0 > 0.0 {
                    s += &format!(" {correlation}");
                }
                parts.push(s);
            }
            Some(Loss::State {
                p13,
                p31,
                p32,
                p23,
                p14,
            }) => {
                parts.push(format!("loss state {p13} {p31} {p32} {p23} {p14}"));
            }
            Some(Loss::GilbertElliott {
                p,
                r,
                one_minus_h,
                one_minus_k,
            }) => {
                parts.push(format!("loss gemodel {p} {r} {one_minus_h} {one_minus_k}"));
            }
        }
        for (name, chance) in [("duplicate", &self.duplicate), ("corrupt", &self.corrupt)] {
            if let Some(c) = chance {
                let mut s = format!("{name} {}", c.p);
                if c.correlation.0 > 0.0 {
                    s += &format!(" {}", c.correlation);
                }
                parts.push(s);
            }
        }
        if let Some(r) = &self.reorder {
            let mut s = format!("reorder {}", r.p);
            if r.correlation.0 > 0.0 {
                s += &format!(" {}", r.correlation);
            }
            if r.gap > 1 {
                s += &format!(" gap {}", r.gap);
            }
            parts.push(s);
        }
        if let Some(r) = &self.rate {
            let mut s = format!("rate {}", BitRate(r.bits_per_s));
            let cells = r.cell_size != 0 || r.cell_overhead != 0;
            if r.packet_overhead != 0 || cells {
                s += &format!(" {}", r.packet_overhead);
            }
            if cells {
                s += &format!(" {} {}", r.cell_size, r.cell_overhead);
            }
            parts.push(s);
        }
        if let Some(slot) = &self.slot {
            let mut s = match slot.interval {
                SlotInterval::Uniform { min_ns, max_ns } if min_ns == max_ns => format!("slot {}", Time(min_ns)),
                SlotInterval::Uniform { min_ns, max_ns } => format!("slot {} {}", Time(min_ns), Time(max_ns)),
                SlotInterval::Distribution {
                    distribution,
                    delay_ns,
                    jitter_ns,
                } => format!(
                    "slot distribution {} {} {}",
                    distribution.name(),
                    Time(delay_ns),
                    Time(jitter_ns)
                ),
            };
            if let Some(n) = slot.packets {
                s += &format!(" packets {n}");
            }
            if let Some(n) = slot.bytes {
                s += &format!(" bytes {n}");
            }
            parts.push(s);
        }
        if self.limit != DEFAULT_LIMIT {
            parts.push(format!("limit {}", self.limit));
        }
        if let Some(seed) = self.seed {
            parts.push(format!("seed {seed}"));
        }
        if let Some(t) = &self.trace {
            parts.push(if t.looped {
                format!("trace {} loop", t.path)
            } else {
                format!("trace {}", t.path)
            });
        }
        if parts.is_empty() {
            f.write_str("none")
        } else {
            f.write_str(&parts.join(" "))
        }
    }
}

/// A percentage as written (0 to 100), kept as written so it prints back
/// exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Pct(pub(crate) f64);

impl Pct {
    /// As a probability.
    pub(crate) fn prob(self) -> f64 {
        self.0 / 100.0
    }
}

impl fmt::Display for Pct {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // f64's Display is the shortest string that parses back to it.
        write!(f, "{}%", self.0)
    }
}

/// Which table netem draws jitter from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Distribution {
    /// Uniform in ±jitter (netem's default, no table).
    Uniform,
    /// iproute2's `normal.dist`.
    Normal,
    /// iproute2's `pareto.dist`.
    Pareto,
    /// iproute2's `paretonormal.dist`.
    ParetoNormal,
}

impl Distribution {
    fn name(self) -> &'static str {
        match self {
            Distribution::Uniform => "uniform",
            Distribution::Normal => "normal",
            Distribution::Pareto => "pareto",
            Distribution::ParetoNormal => "paretonormal",
        }
    }

    fn from_name(name: &str) -> Option<Distribution> {
        Some(match name {
            "uniform" => Distribution::Uniform,
            "normal" => Distribution::Normal,
            "pareto" => Distribution::Pareto,
            "paretonormal" => Distribution::ParetoNormal,
            _ => return None,
        })
    }
}

/// `delay TIME [JITTER [CORRELATION]] [distribution D]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Delay {
    pub(crate) base_ns: u64,
    pub(crate) jitter_ns: u64,
    pub(crate) correlation: Pct,
    pub(crate) distribution: Distribution,
}

/// The loss model.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Loss {
    /// `loss [random] P [CORRELATION]`.
    Random { p: Pct, correlation: Pct },
    /// `loss state P13 P31 P32 P23 P14`: the 4-state Markov (GI) model.
    State {
        p13: Pct,
        p31: Pct,
        p32: Pct,
        p23: Pct,
        p14: Pct,
    },
    /// `loss gemodel P R 1-H 1-K`: Gilbert–Elliott.
    GilbertElliott {
        p: Pct,
        r: Pct,
        one_minus_h: Pct,
        one_minus_k: Pct,
    },
}

/// `duplicate` or `corrupt`: a probability and its correlation.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Chance {
    pub(crate) p: Pct,
    pub(crate) correlation: Pct,
}

/// `reorder P [CORRELATION] [gap N]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reorder {
    pub(crate) p: Pct,
    pub(crate) correlation: Pct,
    /// iproute2 sets 1 when no gap is given: every packet may go ahead.
    pub(crate) gap: u32,
}

/// `rate RATE [PACKETOVERHEAD [CELLSIZE [CELLOVERHEAD]]]`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Rate {
    pub(crate) bits_per_s: u64,
    pub(crate) packet_overhead: i32,
    pub(crate) cell_size: u32,
    pub(crate) cell_overhead: i32,
}

/// How long until the next slot opens.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SlotInterval {
    /// Uniform in `[min, max]`.
    Uniform { min_ns: u64, max_ns: u64 },
    /// `delay + jitter·z`, z from the distribution.
    Distribution {
        distribution: Distribution,
        delay_ns: u64,
        jitter_ns: u64,
    },
}

/// `slot …`: delivery in bursts.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Slot {
    pub(crate) interval: SlotInterval,
    /// Packets per slot; `None` is no limit.
    pub(crate) packets: Option<u32>,
    /// Bytes per slot; `None` is no limit.
    pub(crate) bytes: Option<u32>,
}

/// `trace FILE [loop]`, and the rows once read.
#[derive(Debug, Clone)]
pub(crate) struct TraceSource {
    pub(crate) path: String,
    pub(crate) looped: bool,
    pub(crate) data: Option<Arc<Trace>>,
}

impl PartialEq for TraceSource {
    /// The string's view: the same file and mode, whether or not read yet.
    fn eq(&self, other: &TraceSource) -> bool {
        self.path == other.path && self.looped == other.looped
    }
}

/// A duration printed exactly in the largest unit it reaches.
struct Time(u64);

impl fmt::Display for Time {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ns = u128::from(self.0);
        let (unit, name) = match ns {
            n if n >= 1_000_000_000 => (1_000_000_000, "s"),
            n if n >= 1_000_000 || n == 0 => (1_000_000, "ms"),
            _ => (1_000, "us"),
        };
        write!(f, "{}{name}", exact_decimal(ns, unit))
    }
}

/// A rate printed exactly in the largest SI bit unit it reaches.
struct BitRate(u64);

impl fmt::Display for BitRate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let bits = u128::from(self.0);
        let (unit, name) = match bits {
            n if n >= 1_000_000_000 => (1_000_000_000, "gbit"),
            n if n >= 1_000_000 => (1_000_000, "mbit"),
            n if n >= 1_000 => (1_000, "kbit"),
            _ => (1, "bit"),
        };
        write!(f, "{}{name}", exact_decimal(bits, unit))
    }
}

/// `value / unit` as a decimal with no trailing zeros (`1500/1000` → `1.5`).
fn exact_decimal(value: u128, unit: u128) -> String {
    let whole = value / unit;
    let mut rest = value % unit;
    if rest == 0 {
        return whole.to_string();
    }
    let mut s = format!("{whole}.");
    let mut scale = unit;
    while rest > 0 {
        scale /= 10;
        // `unit` is a power of ten, so `scale` reaches 1 exactly when `rest` is spent.
        let digit = rest / scale;
        rest %= scale;
        s.push(char::from(b'0' + digit as u8));
    }
    s
}

/// One whitespace-separated token and where it starts.
#[derive(Clone, Copy)]
struct Token<'a> {
    text: &'a str,
    offset: usize,
}

struct Parser<'a> {
    input: &'a str,
    tokens: Vec<Token<'a>>,
    pos: usize,
}

/// Keywords a clause can start with, for the "unknown keyword" message.
const KEYWORDS: &str = "delay, distribution, loss, duplicate, corrupt, reorder, gap, rate, slot, limit, seed, trace";

impl<'a> Parser<'a> {
    fn new(input: &'a str) -> Parser<'a> {
        let mut tokens = Vec::new();
        let mut start = None;
        for (i, c) in input.char_indices() {
            match (c.is_whitespace(), start) {
                (true, Some(s)) => {
                    tokens.push(Token {
                        text: &input[s..i],
                        offset: s,
                    });
                    start = None;
                }
                (false, None) => start = Some(i),
                _ => {}
            }
        }
        if let Some(s) = start {
            tokens.push(Token {
                text: &input[s..],
                offset: s,
            });
        }
        Parser { input, tokens, pos: 0 }
    }

    fn error(&self, index: usize, message: impl Into<String>) -> ParseError {
        let (byte_offset, byte_len) = match self.tokens.get(index) {
            Some(t) => (t.offset, t.text.len()),
            None => (self.input.len(), 0),
        };
        ParseError {
            message: message.into(),
            input: self.input.to_owned(),
            token_index: index,
            byte_offset,
            byte_len,
        }
    }

    fn text(&self, index: usize) -> &'a str {
        self.tokens.get(index).map_or("", |t| t.text)
    }

    /// Takes the next token, or fails pointing at the keyword that wanted it.
    fn take(&mut self, keyword: usize, what: &str) -> Result<(usize, &'a str), ParseError> {
        match self.tokens.get(self.pos) {
            Some(t) => {
                self.pos += 1;
                Ok((self.pos - 1, t.text))
            }
            None => Err(self.error(keyword, format!("{} needs {what} after it", self.text(keyword)))),
        }
    }

    /// Whether the next token looks like a number, so it is an optional
    /// positional argument rather than the next clause (tc's NEXT_IS_NUMBER,
    /// widened to signs and dots so that `-5ms` is reported, not skipped).
    fn next_is_number(&self) -> bool {
        self.tokens
            .get(self.pos)
            .and_then(|t| t.text.chars().next())
            .is_some_and(|c| c.is_ascii_digit() || matches!(c, '-' | '+' | '.'))
    }

    fn next_is(&self, word: &str) -> bool {
        self.tokens.get(self.pos).is_some_and(|t| t.text == word)
    }

    fn parse(mut self) -> Result<NetemSpec, ParseError> {
        let mut spec = NetemSpec::default();
        // Where each clause was, for "given twice" and cross-clause errors.
        let mut seen: Vec<(&'static str, usize)> = Vec::new();
        let mut distribution: Option<(Distribution, usize)> = None;
        let mut standalone_gap: Option<(u32, usize)> = None;

        if self.tokens.len() == 1 && self.tokens[0].text == "none" {
            return Ok(spec);
        }
        while let Some(&tok) = self.tokens.get(self.pos) {
            let at = self.pos;
            self.pos += 1;
            let clause: &'static str = match tok.text {
                "delay" | "latency" => "delay",
                "distribution" => "distribution",
                "loss" | "drop" => "loss",
                "duplicate" => "duplicate",
                "corrupt" => "corrupt",
                "reorder" => "reorder",
                "gap" => "gap",
                "rate" => "rate",
                "slot" => "slot",
                "limit" => "limit",
                "seed" => "seed",
                "trace" => "trace",
                "none" => return Err(self.error(at, "none: means no impairment and must stand alone")),
                "ecn" => {
                    return Err(self.error(
                        at,
                        "ecn: not modelled (these packets carry no IP header to mark); remove it",
                    ));
                }
                other => {
                    return Err(self.error(at, format!("{other}: unknown keyword; expected one of {KEYWORDS}")));
                }
            };
            if let Some(&(_, first)) = seen.iter().find(|(c, _)| *c == clause) {
                let first = self.text(first);
                return Err(self.error(at, format!("{}: given twice (first as {first}); keep one", tok.text)));
            }
            seen.push((clause, at));
            match clause {
                "delay" => {
                    let (i, t) = self.take(at, "a time, like delay 80ms")?;
                    let base_ns = self.time(i, t, "delay")?;
                    let mut jitter_ns = 0;
                    let mut correlation = Pct(0.0);
                    if self.next_is_number() {
                        let (i, t) = self.take(at, "a jitter")?;
                        jitter_ns = self.time(i, t, "delay jitter")?;
                        if self.next_is_number() {
                            let (i, t) = self.take(at, "a correlation")?;
                            correlation = self.percent(i, t, "delay correlation")?;
                        }
                    }
                    spec.delay = Some(Delay {
                        base_ns,
                        jitter_ns,
                        correlation,
                        distribution: Distribution::Uniform,
                    });
                }
                "distribution" => {
                    let (i, t) = self.take(at, "a name: uniform, normal, pareto or paretonormal")?;
                    let d = self.distribution(i, t, "distribution")?;
                    distribution = Some((d, at));
                }
                "loss" => spec.loss = Some(self.loss(at)?),
                "duplicate" | "corrupt" => {
                    let (i, t) = self.take(at, "a percentage, like 1%")?;
                    let p = self.percent(i, t, clause)?;
                    let mut correlation = Pct(0.0);
                    if self.next_is_number() {
                        let (i, t) = self.take(at, "a correlation")?;
                        correlation = self.percent(i, t, &format!("{clause} correlation"))?;
                    }
                    let chance = Some(Chance { p, correlation });
                    if clause == "duplicate" {
                        spec.duplicate = chance;
                    } else {
                        spec.corrupt = chance;
                    }
                }
                "reorder" => {
                    let (i, t) = self.take(at, "a percentage, like reorder 25%")?;
                    let p = self.percent(i, t, "reorder")?;
                    let mut correlation = Pct(0.0);
                    if self.next_is_number() {
                        let (i, t) = self.take(at, "a correlation")?;
                        correlation = self.percent(i, t, "reorder correlation")?;
                    }
                    let mut gap = 1;
                    if self.next_is("gap") {
                        let g = self.pos;
                        self.pos += 1;
                        seen.push(("gap", g));
                        let (i, t) = self.take(g, "a packet count, like gap 5")?;
                        gap = self.integer(i, t, "gap", 1, u64::from(u32::MAX))? as u32;
                    }
                    spec.reorder = Some(Reorder { p, correlation, gap });
                }
                "gap" => {
                    let (i, t) = self.take(at, "a packet count, like gap 5")?;
                    let gap = self.integer(i, t, "gap", 1, u64::from(u32::MAX))? as u32;
                    standalone_gap = Some((gap, at));
                }
                "rate" => spec.rate = Some(self.rate(at)?),
                "slot" => spec.slot = Some(self.slot(at)?),
                "limit" => {
                    let (i, t) = self.take(at, "a packet count, like limit 1000")?;
                    spec.limit = self.integer(i, t, "limit", 1, u64::from(u32::MAX))? as u32;
                }
                "seed" => {
                    let (i, t) = self.take(at, "a number, like seed 7")?;
                    spec.seed = Some(self.integer(i, t, "seed", 0, u64::MAX)?);
                }
                "trace" => {
                    let (_, path) = self.take(at, "a CSV file name, like trace ping.csv")?;
                    let looped = self.next_is("loop");
                    if looped {
                        self.pos += 1;
                    }
                    spec.trace = Some(TraceSource {
                        path: path.to_owned(),
                        looped,
                        data: None,
                    });
                }
                _ => unreachable!("every clause name above is handled"),
            }
        }

        let at = |name: &str| seen.iter().find(|(c, _)| *c == name).map(|&(_, i)| i);
        if let (Some(d), Some(t)) = (at("delay"), at("trace")) {
            return Err(self.error(
                d.max(t),
                "trace and delay both set the base delay; keep one (the trace's delay_ms column replaces delay)",
            ));
        }
        if let Some((d, i)) = distribution {
            match &mut spec.delay {
                Some(delay) if delay.jitter_ns > 0 => delay.distribution = d,
                _ => {
                    return Err(self.error(
                        i,
                        "distribution: needs a delay with jitter to shape, like delay 80ms 20ms distribution normal",
                    ));
                }
            }
        }
        if let Some((gap, i)) = standalone_gap {
            match &mut spec.reorder {
                Some(r) => r.gap = gap,
                None => return Err(self.error(i, "gap: needs reorder, like reorder 100% gap 5")),
            }
        }
        if let (Some(i), None, None) = (at("reorder"), &spec.delay, &spec.trace) {
            return Err(self.error(
                i,
                "reorder: needs a delay to send packets ahead of; add e.g. delay 10ms",
            ));
        }
        Ok(spec)
    }

    fn loss(&mut self, at: usize) -> Result<Loss, ParseError> {
        let (i, t) = self.take(at, "a percentage, like loss 1%")?;
        match t {
            "state" => {
                let (i, t) = self.take(at, "p13, like loss state 1%")?;
                let p13 = self.percent(i, t, "loss state p13")?;
                // iproute2's defaults: the Bernoulli model with p13 alone.
                let mut v = [p13, Pct(100.0 - p13.0), Pct(0.0), Pct(100.0), Pct(0.0)];
                for (k, name) in ["p31", "p32", "p23", "p14"].into_iter().enumerate() {
                    if !self.next_is_number() {
                        break;
                    }
                    let (i, t) = self.take(at, name)?;
                    v[k + 1] = self.percent(i, t, &format!("loss state {name}"))?;
                }
                let [p13, p31, p32, p23, p14] = v;
                if p13.0 + p14.0 > 100.0 {
                    return Err(self.error(
                        at,
                        "loss state: p13 + p14 is the chance of leaving state 1 and cannot exceed 100%",
                    ));
                }
                if p31.0 + p32.0 > 100.0 {
                    return Err(self.error(
                        at,
                        "loss state: p31 + p32 is the chance of leaving state 3 and cannot exceed 100%",
                    ));
                }
                Ok(Loss::State {
                    p13,
                    p31,
                    p32,
                    p23,
                    p14,
                })
            }
            "gemodel" => {
                let (i, t) = self.take(at, "p, like loss gemodel 1%")?;
                let p = self.percent(i, t, "loss gemodel p")?;
                // iproute2's defaults: r = 1 - p, 1-h = 100%, 1-k = 0%.
                let mut v = [p, Pct(100.0 - p.0), Pct(100.0), Pct(0.0)];
                for (k, name) in ["r", "1-h", "1-k"].into_iter().enumerate() {
                    if !self.next_is_number() {
                        break;
                    }
                    let (i, t) = self.take(at, name)?;
                    v[k + 1] = self.percent(i, t, &format!("loss gemodel {name}"))?;
                }
                let [p, r, one_minus_h, one_minus_k] = v;
                Ok(Loss::GilbertElliott {
                    p,
                    r,
                    one_minus_h,
                    one_minus_k,
                })
            }
            _ => {
                let (i, t) = if t == "random" {
                    self.take(at, "a percentage, like loss random 1%")?
                } else {
                    (i, t)
                };
                let p = self.percent(i, t, "loss")?;
                let mut correlation = Pct(0.0);
                if self.next_is_number() {
                    let (i, t) = self.take(at, "a correlation")?;
                    correlation = self.percent(i, t, "loss correlation")?;
                }
                Ok(Loss::Random { p, correlation })
            }
        }
    }

    fn rate(&mut self, at: usize) -> Result<Rate, ParseError> {
        let (i, t) = self.take(at, "a rate, like rate 10mbit")?;
        let bits_per_s = self.bit_rate(i, t)?;
        let mut rate = Rate {
            bits_per_s,
            packet_overhead: 0,
            cell_size: 0,
            cell_overhead: 0,
        };
        if self.next_is_number() {
            let (i, t) = self.take(at, "a packet overhead")?;
            rate.packet_overhead = self.signed(i, t, "rate packet overhead (bytes)")?;
            if self.next_is_number() {
                let (i, t) = self.take(at, "a cell size")?;
                rate.cell_size = self.integer(i, t, "rate cell size (bytes)", 0, u64::from(u32::MAX))? as u32;
                if self.next_is_number() {
                    let (i, t) = self.take(at, "a cell overhead")?;
                    rate.cell_overhead = self.signed(i, t, "rate cell overhead (bytes)")?;
                }
            }
        }
        Ok(rate)
    }

    fn slot(&mut self, at: usize) -> Result<Slot, ParseError> {
        let interval = if self.next_is("distribution") {
            self.pos += 1;
            let (i, t) = self.take(at, "a distribution: uniform, normal, pareto or paretonormal")?;
            let distribution = self.distribution(i, t, "slot distribution")?;
            let (i, t) = self.take(at, "a delay, like slot distribution normal 10ms 2ms")?;
            let delay_ns = self.time(i, t, "slot delay")?;
            let (i, t) = self.take(at, "a jitter, like slot distribution normal 10ms 2ms")?;
            let jitter_ns = self.time(i, t, "slot jitter")?;
            if jitter_ns == 0 {
                return Err(self.error(
                    i,
                    format!("slot jitter {t}: must be above zero (for fixed slots write slot 10ms)"),
                ));
            }
            SlotInterval::Distribution {
                distribution,
                delay_ns,
                jitter_ns,
            }
        } else {
            let (i, t) = self.take(at, "a time, like slot 10ms or slot distribution normal 10ms 2ms")?;
            let min_ns = self.time(i, t, "slot")?;
            let mut max_ns = min_ns;
            if self.next_is_number() {
                let (i, t) = self.take(at, "a maximum")?;
                max_ns = self.time(i, t, "slot maximum")?;
                if max_ns < min_ns {
                    return Err(self.error(i, format!("slot maximum {t}: is below the minimum; write slot MIN MAX")));
                }
            }
            if max_ns == 0 {
                return Err(self.error(at, "slot: needs an interval above zero, like slot 10ms"));
            }
            SlotInterval::Uniform { min_ns, max_ns }
        };
        let mut slot = Slot {
            interval,
            packets: None,
            bytes: None,
        };
        if self.next_is("packets") {
            let k = self.pos;
            self.pos += 1;
            let (i, t) = self.take(k, "a count, like packets 4")?;
            slot.packets = Some(self.integer(i, t, "slot packets", 1, i32::MAX as u64)? as u32);
        }
        if self.next_is("bytes") {
            let k = self.pos;
            self.pos += 1;
            let (i, t) = self.take(k, "a count, like bytes 1500")?;
            slot.bytes = Some(self.integer(i, t, "slot bytes", 1, i32::MAX as u64)? as u32);
        }
        Ok(slot)
    }

    fn distribution(&self, i: usize, t: &str, what: &str) -> Result<Distribution, ParseError> {
        Distribution::from_name(t).ok_or_else(|| {
            self.error(
                i,
                format!("{what} {t}: unknown; write uniform, normal, pareto or paretonormal"),
            )
        })
    }

    fn time(&self, i: usize, t: &str, what: &str) -> Result<u64, ParseError> {
        let hint = "like 80ms, 1500us or 0.5s";
        if t.starts_with('-') {
            return Err(self.error(i, format!("{what} {t}: cannot be negative")));
        }
        let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
        let (number, unit) = t.split_at(split);
        let unit_ns: u128 = match unit {
            "s" | "sec" | "secs" => 1_000_000_000,
            "ms" | "msec" | "msecs" => 1_000_000,
            "us" | "usec" | "usecs" => 1_000,
            "" => return Err(self.error(i, format!("{what} {t}: needs a unit (us, ms or s), {hint}"))),
            _ => return Err(self.error(i, format!("{what} {t}: expected a time {hint}"))),
        };
        let Some((mantissa, frac_digits)) = decimal(number) else {
            return Err(self.error(i, format!("{what} {t}: expected a time {hint}")));
        };
        scale_exact(mantissa, frac_digits, unit_ns)
            .and_then(|ns| u64::try_from(ns).ok())
            .ok_or_else(|| self.error(i, format!("{what} {t}: too large or finer than a nanosecond")))
    }

    fn percent(&self, i: usize, t: &str, what: &str) -> Result<Pct, ParseError> {
        let bad = || self.error(i, format!("{what} {t}: expected a percentage like 2%"));
        if t.starts_with('-') {
            return Err(self.error(i, format!("{what} {t}: cannot be negative; write 0% to 100%")));
        }
        let number = t.strip_suffix('%').ok_or_else(bad)?;
        decimal(number).ok_or_else(bad)?;
        let value: f64 = number.parse().map_err(|_| bad())?;
        if value > 100.0 {
            return Err(self.error(i, format!("{what} {t}: above 100%; write 0% to 100%")));
        }
        Ok(Pct(value))
    }

    fn bit_rate(&self, i: usize, t: &str) -> Result<u64, ParseError> {
        let hint = "like 10mbit (bit, kbit, mbit, gbit, or bps, kbps, mbps for bytes per second)";
        let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
        let (number, unit) = t.split_at(split);
        // tc's table, matched without case as tc does: `kbps` is kilobytes.
        let scale: u128 = match unit.to_ascii_lowercase().as_str() {
            "bit" => 1,
            "kbit" => 1_000,
            "mbit" => 1_000_000,
            "gbit" => 1_000_000_000,
            "tbit" => 1_000_000_000_000,
            "kibit" => 1 << 10,
            "mibit" => 1 << 20,
            "gibit" => 1 << 30,
            "tibit" => 1 << 40,
            "bps" => 8,
            "kbps" => 8_000,
            "mbps" => 8_000_000,
            "gbps" => 8_000_000_000,
            "tbps" => 8_000_000_000_000,
            "kibps" => 8 << 10,
            "mibps" => 8 << 20,
            "gibps" => 8 << 30,
            "tibps" => 8 << 40,
            "" => return Err(self.error(i, format!("rate {t}: needs a unit, {hint}"))),
            _ => return Err(self.error(i, format!("rate {t}: unknown unit, {hint}"))),
        };
        let Some((mantissa, frac_digits)) = decimal(number) else {
            return Err(self.error(i, format!("rate {t}: expected a rate {hint}")));
        };
        match scale_exact(mantissa, frac_digits, scale).and_then(|b| u64::try_from(b).ok()) {
            Some(0) => Err(self.error(i, format!("rate {t}: must be above zero"))),
            Some(bits) => Ok(bits),
            None => Err(self.error(i, format!("rate {t}: too large or finer than 1 bit/s"))),
        }
    }

    fn integer(&self, i: usize, t: &str, what: &str, min: u64, max: u64) -> Result<u64, ParseError> {
        match t.parse::<u64>() {
            Ok(v) if (min..=max).contains(&v) => Ok(v),
            Ok(_) => Err(self.error(i, format!("{what} {t}: must be from {min} to {max}"))),
            Err(_) => Err(self.error(i, format!("{what} {t}: expected a whole number, like {}", min.max(5)))),
        }
    }

    fn signed(&self, i: usize, t: &str, what: &str) -> Result<i32, ParseError> {
        t.parse::<i32>().map_err(|_| {
            self.error(
                i,
                format!("{what} {t}: expected a whole number of bytes, like 20 or -14"),
            )
        })
    }
}

/// Digits with at most one `.`: the mantissa and how many digits follow the dot.
fn decimal(s: &str) -> Option<(u128, u32)> {
    let (int, frac) = s.split_once('.').unwrap_or((s, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    if !int.bytes().chain(frac.bytes()).all(|b| b.is_ascii_digit()) {
        return None;
    }
    let mut mantissa: u128 = 0;
    for b in int.bytes().chain(frac.bytes()) {
        mantissa = mantissa.checked_mul(10)?.checked_add(u128::from(b - b'0'))?;
    }
    Some((mantissa, u32::try_from(frac.len()).ok()?))
}

/// `mantissa / 10^frac_digits * unit` if that is a whole number.
fn scale_exact(mantissa: u128, frac_digits: u32, unit: u128) -> Option<u128> {
    let scaled = mantissa.checked_mul(unit)?;
    let divisor = 10u128.checked_pow(frac_digits)?;
    (scaled % divisor == 0).then_some(scaled / divisor)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> NetemSpec {
        match s.parse() {
            Ok(spec) => spec,
            Err(e) => panic!("{s:?} should parse:\n{e}"),
        }
    }

    fn error(s: &str) -> ParseError {
        match s.parse::<NetemSpec>() {
            Ok(spec) => panic!("{s:?} should not parse, got {spec}"),
            Err(e) => e,
        }
    }

    /// Display parses back to an equal spec and is a fixed point.
    fn round_trip(s: &str) -> String {
        let spec = parse(s);
        let canonical = spec.to_string();
        let again = parse(&canonical);
        assert_eq!(spec, again, "{s:?} printed as {canonical:?}");
        assert_eq!(canonical, again.to_string());
        canonical
    }

    #[test]
    fn empty_and_none_mean_nothing() {
        for s in ["", "   ", "none", " none\t"] {
            let spec = parse(s);
            assert!(spec.is_none());
            assert_eq!(spec, NetemSpec::none());
            assert_eq!(spec.to_string(), "none");
        }
        assert!(parse("limit 10 seed 3").is_none());
        assert!(!parse("delay 1ms").is_none());
    }

    #[test]
    fn delay_forms() {
        let d = parse("delay 80ms").delay.unwrap();
        assert_eq!(
            (d.base_ns, d.jitter_ns, d.correlation, d.distribution),
            (80_000_000, 0, Pct(0.0), Distribution::Uniform)
        );
        let d = parse("delay 0.5s 1500us 25%").delay.unwrap();
        assert_eq!(
            (d.base_ns, d.jitter_ns, d.correlation),
            (500_000_000, 1_500_000, Pct(25.0))
        );
        let d = parse("distribution pareto delay 100ms 20ms").delay.unwrap();
        assert_eq!(d.distribution, Distribution::Pareto);
        assert_eq!(parse("latency 1sec 2msec").delay.unwrap().jitter_ns, 2_000_000);
        assert_eq!(
            round_trip("delay 80ms 20ms 25% distribution normal"),
            "delay 80ms 20ms 25% distribution normal"
        );
        assert_eq!(round_trip("delay 1500us"), "delay 1.5ms");
        assert_eq!(round_trip("delay 0.0005ms"), "delay 0.5us");
        assert_eq!(round_trip("delay 2s 0ms 10%"), "delay 2s 0ms 10%");
        assert_eq!(round_trip("delay 10ms 1ms distribution uniform"), "delay 10ms 1ms");
        round_trip("delay 10ms 5ms distribution paretonormal");
    }

    #[test]
    fn loss_forms() {
        assert_eq!(
            parse("loss 2%").loss,
            Some(Loss::Random {
                p: Pct(2.0),
                correlation: Pct(0.0)
            })
        );
        assert_eq!(
            parse("loss random 2.5% 25%").loss,
            Some(Loss::Random {
                p: Pct(2.5),
                correlation: Pct(25.0)
            })
        );
        assert_eq!(parse("drop 1%").loss, parse("loss 1%").loss);
        assert_eq!(
            parse("loss state 1%").loss,
            Some(Loss::State {
                p13: Pct(1.0),
                p31: Pct(99.0),
                p32: Pct(0.0),
                p23: Pct(100.0),
                p14: Pct(0.0)
            })
        );
        assert_eq!(
            parse("loss state 1% 30% 10% 50% 0.5%").loss,
            Some(Loss::State {
                p13: Pct(1.0),
                p31: Pct(30.0),
                p32: Pct(10.0),
                p23: Pct(50.0),
                p14: Pct(0.5)
            })
        );
        assert_eq!(
            parse("loss gemodel 1%").loss,
            Some(Loss::GilbertElliott {
                p: Pct(1.0),
                r: Pct(99.0),
                one_minus_h: Pct(100.0),
                one_minus_k: Pct(0.0)
            })
        );
        assert_eq!(
            parse("loss gemodel 1% 30% 90% 0.1%").loss,
            Some(Loss::GilbertElliott {
                p: Pct(1.0),
                r: Pct(30.0),
                one_minus_h: Pct(90.0),
                one_minus_k: Pct(0.1)
            })
        );
        assert_eq!(round_trip("loss 2%"), "loss 2%");
        assert_eq!(round_trip("loss random 2% 25%"), "loss 2% 25%");
        assert_eq!(round_trip("loss state 0.1%"), "loss state 0.1% 99.9% 0% 100% 0%");
        assert_eq!(round_trip("loss gemodel 1% 30%"), "loss gemodel 1% 30% 100% 0%");
    }

    #[test]
    fn other_clauses() {
        let s = parse("duplicate 1% 10% corrupt 0.1% delay 10ms reorder 25% 50% gap 5 limit 50 seed 9");
        assert_eq!(
            s.duplicate,
            Some(Chance {
                p: Pct(1.0),
                correlation: Pct(10.0)
            })
        );
        assert_eq!(
            s.corrupt,
            Some(Chance {
                p: Pct(0.1),
                correlation: Pct(0.0)
            })
        );
        assert_eq!(
            s.reorder,
            Some(Reorder {
                p: Pct(25.0),
                correlation: Pct(50.0),
                gap: 5
            })
        );
        assert_eq!(s.limit, 50);
        assert_eq!(s.seed(), Some(9));
        assert_eq!(parse("delay 10ms reorder 25%").reorder.unwrap().gap, 1);
        assert_eq!(parse("gap 3 delay 10ms reorder 100%").reorder.unwrap().gap, 3);
        assert_eq!(round_trip("delay 10ms reorder 25% gap 1"), "delay 10ms reorder 25%");
        assert_eq!(
            round_trip("reorder 25% 50% gap 5 delay 10ms"),
            "delay 10ms reorder 25% 50% gap 5"
        );
        assert_eq!(
            round_trip("limit 50 seed 9 corrupt 0.1% duplicate 1% 10%"),
            "duplicate 1% 10% corrupt 0.1% limit 50 seed 9"
        );
        assert_eq!(round_trip("limit 1000"), "none");
    }

    #[test]
    fn rate_forms() {
        let bits = |s: &str| parse(s).rate.unwrap().bits_per_s;
        assert_eq!(bits("rate 10mbit"), 10_000_000);
        assert_eq!(bits("rate 1.5kbit"), 1_500);
        assert_eq!(bits("rate 100bps"), 800);
        assert_eq!(bits("rate 1kbps"), 8_000);
        assert_eq!(bits("rate 1KBps"), 8_000);
        assert_eq!(bits("rate 2mbps"), 16_000_000);
        assert_eq!(bits("rate 1kibit"), 1_024);
        assert_eq!(bits("rate 1gbit"), 1_000_000_000);
        let r = parse("rate 5kbit 20 100 5").rate.unwrap();
        assert_eq!((r.packet_overhead, r.cell_size, r.cell_overhead), (20, 100, 5));
        assert_eq!(parse("rate 5kbit -14").rate.unwrap().packet_overhead, -14);
        assert_eq!(round_trip("rate 1500kbit"), "rate 1.5mbit");
        assert_eq!(round_trip("rate 1kibit"), "rate 1.024kbit");
        assert_eq!(round_trip("rate 5kbit 20 100 5"), "rate 5kbit 20 100 5");
        assert_eq!(round_trip("rate 5kbit 0 48"), "rate 5kbit 0 48 0");
        assert_eq!(round_trip("rate 5kbit -14"), "rate 5kbit -14");
    }

    #[test]
    fn slot_forms() {
        let s = parse("slot 10ms").slot.unwrap();
        assert_eq!(
            s.interval,
            SlotInterval::Uniform {
                min_ns: 10_000_000,
                max_ns: 10_000_000
            }
        );
        let s = parse("slot 10ms 30ms packets 4 bytes 3000").slot.unwrap();
        assert_eq!(
            s.interval,
            SlotInterval::Uniform {
                min_ns: 10_000_000,
                max_ns: 30_000_000
            }
        );
        assert_eq!((s.packets, s.bytes), (Some(4), Some(3000)));
        let s = parse("slot distribution pareto 10ms 2ms bytes 1500").slot.unwrap();
        assert_eq!(
            s.interval,
            SlotInterval::Distribution {
                distribution: Distribution::Pareto,
                delay_ns: 10_000_000,
                jitter_ns: 2_000_000
            }
        );
        assert_eq!((s.packets, s.bytes), (None, Some(1500)));
        assert_eq!(round_trip("slot 10ms 10ms"), "slot 10ms");
        assert_eq!(
            round_trip("slot 10ms 30ms packets 4 bytes 3000"),
            "slot 10ms 30ms packets 4 bytes 3000"
        );
        assert_eq!(
            round_trip("slot distribution normal 10ms 2ms packets 2"),
            "slot distribution normal 10ms 2ms packets 2"
        );
    }

    #[test]
    fn trace_forms() {
        let s = parse("trace ping.csv loop loss 1%");
        assert_eq!(s.trace_path(), Some("ping.csv"));
        assert!(s.trace.as_ref().unwrap().looped);
        assert!(!s.trace_loaded());
        assert_eq!(round_trip("trace ping.csv loop loss 1%"), "loss 1% trace ping.csv loop");
        assert_eq!(round_trip("trace a/b.csv"), "trace a/b.csv");
        assert_eq!(round_trip("trace x.csv reorder 10%"), "reorder 10% trace x.csv");
    }

    #[test]
    fn everything_round_trips() {
        round_trip(
            "seed 1 trace t.csv loop slot 1ms 2ms packets 3 rate 1mbit 4 53 5 reorder 1% 2% gap 3 \
             corrupt 0.01% 1% duplicate 3% loss gemodel 1% 2% 3% 4% limit 7",
        );
        let spec = parse("delay 80ms 20ms 25% distribution normal loss 2%");
        let json = serde_json::to_string(&spec).unwrap();
        assert_eq!(json, r#""delay 80ms 20ms 25% distribution normal loss 2%""#);
    }

    /// The caret line under the message, for checking where it points.
    fn caret_line(e: &ParseError) -> String {
        e.to_string().lines().nth(2).unwrap().to_owned()
    }

    #[test]
    fn errors_point_at_the_bad_token() {
        let e = error("delay 80ms loss 2x%");
        assert_eq!(e.message(), "loss 2x%: expected a percentage like 2%");
        assert_eq!((e.token_index(), e.byte_offset()), (3, 16));
        assert_eq!(
            e.to_string(),
            "loss 2x%: expected a percentage like 2%\n  delay 80ms loss 2x%\n                  ^^^"
        );

        let cases: &[(&str, usize, &str)] = &[
            ("delay 80", 1, "needs a unit"),
            ("delay 80ms 10", 2, "needs a unit"),
            ("delay -5ms", 1, "cannot be negative"),
            ("delay 80ms -5ms", 2, "cannot be negative"),
            ("delay 80ms 5ms 2", 3, "expected a percentage"),
            ("delay 80ms 5ms 120%", 3, "above 100%"),
            ("delay 0.0000000001s", 1, "finer than a nanosecond"),
            ("delay", 0, "delay needs a time"),
            ("loss", 0, "loss needs a percentage"),
            ("loss 101%", 1, "above 100%"),
            ("loss 2", 1, "expected a percentage like 2%"),
            ("loss 0.25", 1, "expected a percentage like 2%"),
            ("loss 1e2%", 1, "expected a percentage"),
            ("loss state 60% 10% 0% 100% 50%", 0, "p13 + p14"),
            ("loss gemodel 1% x", 3, "unknown keyword"),
            ("delay 1ms delay 2ms", 2, "given twice"),
            ("loss 1% drop 2%", 2, "given twice"),
            ("rate 0kbit", 1, "above zero"),
            ("rate 10", 1, "needs a unit"),
            ("rate 10mbyte", 1, "unknown unit"),
            ("rate 0.5bit", 1, "finer than 1 bit/s"),
            ("rate 1mbit 1.5", 2, "whole number"),
            ("slot 10ms 5ms", 2, "below the minimum"),
            ("slot 0ms", 0, "above zero"),
            ("slot distribution normal 10ms 0ms", 4, "above zero"),
            ("slot distribution weird 1ms 1ms", 2, "unknown"),
            ("slot 10ms packets 0", 3, "from 1"),
            ("limit 0", 1, "from 1"),
            ("limit many", 1, "whole number"),
            ("seed -1", 1, "whole number"),
            ("reorder 25%", 0, "needs a delay"),
            ("gap 5 delay 1ms", 0, "needs reorder"),
            ("distribution normal delay 10ms", 0, "needs a delay with jitter"),
            ("delay 10ms distribution gauss", 3, "unknown"),
            ("delay 10ms trace t.csv", 2, "trace and delay"),
            ("trace t.csv delay 10ms", 2, "trace and delay"),
            ("delay 10ms jitter 5ms", 2, "unknown keyword"),
            ("ecn loss 1%", 0, "not modelled"),
            ("none delay 1ms", 0, "stand alone"),
            ("delay 1ms 2ms 3% distribution", 4, "needs a name"),
        ];
        for &(input, index, needle) in cases {
            let e = error(input);
            assert_eq!(e.token_index(), index, "{input:?}: {e}");
            assert!(
                e.message().contains(needle),
                "{input:?}: {:?} lacks {needle:?}",
                e.message()
            );
            let caret = caret_line(&e);
            let tokens: Vec<&str> = input.split_whitespace().collect();
            let column = caret.find('^').unwrap() - 2;
            let expected: usize = tokens[..index].iter().map(|t| t.len() + 1).sum();
            assert_eq!(column, expected, "{input:?}:\n{e}");
            assert_eq!(caret.trim().len(), tokens[index].len(), "{input:?}:\n{e}");
        }
    }

    #[test]
    fn caret_survives_tabs_and_wide_characters() {
        let e = error("delay\t80ms\nloss é");
        assert_eq!(e.token_index(), 3);
        assert_eq!(caret_line(&e), format!("  {}^", " ".repeat(16)));
        assert_eq!(e.to_string().lines().nth(1).unwrap(), "  delay 80ms loss é");
    }

    #[test]
    fn exact_decimal_prints_without_float_error() {
        assert_eq!(exact_decimal(1_500_000, 1_000_000), "1.5");
        assert_eq!(exact_decimal(80_000_000, 1_000_000), "80");
        assert_eq!(exact_decimal(1, 1_000_000_000), "0.000000001");
        assert_eq!(Time(100_000_001).to_string(), "100.000001ms");
        assert_eq!(Time(0).to_string(), "0ms");
    }
}
