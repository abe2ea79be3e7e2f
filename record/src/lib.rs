//! MCAP recording of a session, for Foxglove and for offline analysis.
//!
//! A [`Recorder`] is a cheap handle on a writer thread that owns the file.
//! Loops hand it messages through a bounded queue: [`Channel::log`]
//! serializes once and never waits (a full queue drops the message and
//! counts it), so a control loop never stalls on the disk. The writer
//! closes the current chunk and flushes the file at least every
//! [`RecordOptions::flush_period`], so a crash loses at most that much; a
//! write error (a full disk) is logged once with the path, ends the
//! recording (later messages are dropped at the cost of one atomic load)
//! and stays readable in [`Recorder::status`]. [`Recorder::finish`] writes
//! the summary.
//!
//! Messages are JSON (`json` message encoding) described by JSON Schemas
//! (`jsonschema` schema encoding): Foxglove's well-known schemas
//! ([`foxglove`]) where one fits, `teleop.*` ones ([`teleop`], and the
//! robot's and operator's own) otherwise. Log times are nanoseconds since
//! the Unix epoch: the wall clock read once at the start plus the monotonic
//! clock since, so they never jump back when the wall clock is adjusted.

pub mod foxglove;
pub mod schema;
pub mod teleop;

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

/// The `mcap` crate this one writes with, for readers of its files.
pub use mcap;
pub use schema::Schema;
use serde::{Deserialize, Serialize};

/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// The schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// How a recording is written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordOptions {
    /// Messages the queue holds before [`Channel::log`] drops. Only a
    /// writer slower than the loops fills it; 4096 is tens of seconds of a
    /// session's ~200 messages per second.
    pub queue: usize,
    /// Longest time between flushes (the chunk closed and the file
    /// flushed): what a crash may lose. Half a second keeps the promised
    /// second with room for a loaded machine.
    pub flush_period: Duration,
    /// Uncompressed bytes after which a chunk closes before its flush is
    /// due (a burst of camera frames).
    pub chunk_bytes: u64,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            queue: 4096,
            flush_period: Duration::from_millis(500),
            chunk_bytes: 1 << 20,
        }
    }
}

/// A recording could not start.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file cannot be created.
    #[error("cannot create the recording {path}: {source} (check that its directory exists and is writable)")]
    Create {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The MCAP header cannot be written.
    #[error("cannot start the recording {path}: {source}")]
    Start {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        source: mcap::McapError,
    },
    /// The writer thread cannot be spawned.
    #[error("cannot start the recorder thread: {0}")]
    Thread(std::io::Error),
}

/// What a recording has done so far.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecordStats {
    /// The file (or the name given to another sink).
    pub path: PathBuf,
    /// Messages handed to the MCAP writer. Those of the last flush period
    /// are lost if the process dies, those of the failed chunk on an error.
    pub written: u64,
    /// Messages dropped because the queue was full.
    pub dropped: u64,
    /// Bytes in the file.
    pub bytes: u64,
    /// Why the recording stopped early, if it did.
    pub error: Option<String>,
}

impl std::fmt::Display for RecordStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let path = self.path.display();
        match &self.error {
            None => write!(f, "recorded {} messages", self.written)?,
            Some(e) => write!(f, "recording FAILED ({e}) after {} messages", self.written)?,
        }
        write!(
            f,
            " to {path}: {} kB, {} dropped (queue full)",
            self.bytes.div_ceil(1000),
            self.dropped
        )
    }
}

/// A log time: nanoseconds since the Unix epoch on the recorder's clock
/// (wall clock at the start plus monotonic time since).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize)]
pub struct LogTime(pub u64);

impl LogTime {
    /// The same instant as Foxglove's `{sec, nsec}`.
    pub fn timestamp(self) -> foxglove::Timestamp {
        foxglove::Timestamp {
            sec: (self.0 / 1_000_000_000).min(u32::MAX as u64) as u32,
            nsec: (self.0 % 1_000_000_000) as u32,
        }
    }
}

/// Maps a session clock (seconds since some start, as the robot's and the
/// operator's loops keep them) onto log times, so messages stamped with the
/// loop's own `now_s` get a log time without another clock read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionClock {
    zero: LogTime,
}

impl SessionClock {
    /// The clock whose second 0 is at `zero`.
    pub fn starting_at(zero: LogTime) -> SessionClock {
        SessionClock { zero }
    }

    /// The log time of session second `t_s` (clamped at the clock's start).
    pub fn at(&self, t_s: f64) -> LogTime {
        let ns = if t_s.is_finite() {
            (t_s * 1e9).max(0.0) as u64
        } else {
            0
        };
        LogTime(self.zero.0.saturating_add(ns))
    }
}

/// A rate limiter for topics recorded at a fixed rate from a faster loop
/// (link state at 10 Hz from a 100 Hz loop): due once per period on
/// average, whatever the loop's jitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Every {
    period_s: f64,
    next_s: Option<f64>,
}

impl Every {
    /// Due every `period_s`, first at the first call.
    pub fn new(period_s: f64) -> Every {
        Every { period_s, next_s: None }
    }

    /// Whether a message is due at `now_s`; if so, the next one is one
    /// period after this one was (or after now, when more than a period
    /// behind: a stalled loop does not burst).
    pub fn due(&mut self, now_s: f64) -> bool {
        match self.next_s {
            Some(next) if now_s < next => false,
            Some(next) if now_s - next < self.period_s => {
                self.next_s = Some(next + self.period_s);
                true
            }
            _ => {
                self.next_s = Some(now_s + self.period_s);
                true
            }
        }
    }
}

/// A handle on a recording; clones share it. Every method is safe to call
/// from any thread, and only [`Recorder::channel`] and
/// [`Recorder::finish`] may wait (for the queue to drain).
#[derive(Clone)]
pub struct Recorder {
    shared: Arc<Shared>,
    queue: SyncSender<Entry>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").field("path", &self.shared.path).finish()
    }
}

/// One topic of a recording, with its schema; cheap to clone.
#[derive(Debug, Clone)]
pub struct Channel {
    recorder: Recorder,
    id: u16,
}

impl Recorder {
    /// Records to a new file at `path` (an existing one is replaced).
    pub fn create(path: &Path, options: RecordOptions) -> Result<Recorder, RecordError> {
        let file = std::fs::File::create(path).map_err(|source| RecordError::Create {
            path: path.into(),
            source,
        })?;
        Recorder::to_sink(BufWriter::new(file), path, options)
    }

    /// Records into any seekable sink; `name` stands for it in messages
    /// and [`RecordStats::path`].
    pub fn to_sink<W: Write + Seek + Send + 'static>(
        sink: W,
        name: &Path,
        options: RecordOptions,
    ) -> Result<Recorder, RecordError> {
        let start = Instant::now();
        let wall = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos().min(u64::MAX as u128) as u64);
        let shared = Arc::new(Shared {
            path: name.into(),
            wall_at_start: LogTime(wall),
            start,
            stopped: AtomicBool::new(false),
            written: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            warned_full: AtomicBool::new(false),
            bytes: AtomicU64::new(0),
            error: OnceLock::new(),
            next_channel: AtomicU16::new(0),
            writer: Mutex::new(None),
        });
        let mcap = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_bytes))
            // The writer thread compresses; no zstd worker pool besides it.
            .compression_threads(0)
            .library(concat!("teleop-record ", env!("CARGO_PKG_VERSION")))
            .create(Counted {
                inner: sink,
                position: 0,
                shared: shared.clone(),
            })
            .map_err(|source| RecordError::Start {
                path: name.into(),
                source,
            })?;
        let (queue, entries) = sync_channel(options.queue.max(1));
        let writer = WriterThread {
            mcap: Some(mcap),
            channels: Vec::new(),
            dirty: false,
            shared: shared.clone(),
        };
        let period = options.flush_period.max(Duration::from_millis(1));
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || writer.run(entries, period))
            .map_err(RecordError::Thread)?;
        *lock(&shared.writer) = Some(handle);
        Ok(Recorder { shared, queue })
    }

    /// Declares a topic. Blocks while the queue is full, so declare at
    /// setup, not in a loop.
    pub fn channel(&self, topic: &str, schema: &Schema) -> Channel {
        let id = self.shared.next_channel.fetch_add(1, Ordering::Relaxed);
        // An error means the recording has ended: the channel's messages
        // are then dropped like every other.
        let _ = self.queue.send(Entry::Declare {
            id,
            topic: topic.to_owned(),
            schema: schema.clone(),
        });
        Channel {
            recorder: self.clone(),
            id,
        }
    }

    /// The log time now.
    pub fn now(&self) -> LogTime {
        let since = self.shared.start.elapsed().as_nanos().min(u64::MAX as u128) as u64;
        LogTime(self.shared.wall_at_start.0.saturating_add(since))
    }

    /// The [`SessionClock`] of a clock that reads `now_s` now.
    pub fn session_clock(&self, now_s: f64) -> SessionClock {
        let now = self.now();
        let back = if now_s.is_finite() {
            (now_s * 1e9).max(0.0) as u64
        } else {
            0
        };
        SessionClock::starting_at(LogTime(now.0.saturating_sub(back)))
    }

    /// Whether messages are still taken (not finished, no write error).
    pub fn is_recording(&self) -> bool {
        !self.shared.stopped.load(Ordering::Relaxed)
    }

    /// Counts so far, and the error if the recording stopped on one.
    pub fn status(&self) -> RecordStats {
        let s = &self.shared;
        RecordStats {
            path: s.path.clone(),
            written: s.written.load(Ordering::Relaxed),
            dropped: s.dropped.load(Ordering::Relaxed),
            bytes: s.bytes.load(Ordering::Relaxed),
            error: s.error.get().cloned(),
        }
    }

    /// Ends the recording: writes what is queued, then the summary, and
    /// returns the final counts. Later messages are dropped; calling it
    /// again (from any clone) returns the same counts.
    pub fn finish(&self) -> RecordStats {
        let mut writer = lock(&self.shared.writer);
        if let Some(handle) = writer.take() {
            self.shared.stopped.store(true, Ordering::Relaxed);
            // Waits only while the writer drains the queue; an error means
            // it has stopped already.
            let _ = self.queue.send(Entry::Finish);
            if handle.join().is_err() {
                self.shared.fail("the recorder thread panicked".into());
            }
        }
        drop(writer);
        self.status()
    }

    fn push(&self, channel: u16, time: LogTime, data: Vec<u8>) {
        match self.queue.try_send(Entry::Message { channel, time, data }) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                if !self.shared.warned_full.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        path = %self.shared.path.display(),
                        "the recording queue is full: messages are being dropped (the disk is too slow?)"
                    );
                }
            }
        }
    }
}

impl Channel {
    /// Records `message` as JSON at `time`. Never waits: a full queue drops
    /// it (counted), a stopped recording ignores it before serializing.
    pub fn log<T: Serialize + ?Sized>(&self, time: LogTime, message: &T) {
        if !self.recorder.is_recording() {
            return;
        }
        match serde_json::to_vec(message) {
            Ok(data) => self.recorder.push(self.id, time, data),
            Err(e) => {
                self.recorder.shared.dropped.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(error = %e, "a message could not be serialized for the recording");
            }
        }
    }

    /// Records JSON serialized already.
    pub fn log_json(&self, time: LogTime, json: Vec<u8>) {
        if self.recorder.is_recording() {
            self.recorder.push(self.id, time, json);
        }
    }

    /// The recording this channel belongs to.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }
}

/// What producers send the writer.
enum Entry {
    Declare { id: u16, topic: String, schema: Schema },
    Message { channel: u16, time: LogTime, data: Vec<u8> },
    Finish,
}

struct Shared {
    path: PathBuf,
    wall_at_start: LogTime,
    start: Instant,
    stopped: AtomicBool,
    written: AtomicU64,
    dropped: AtomicU64,
    warned_full: AtomicBool,
    bytes: AtomicU64,
    error: OnceLock<String>,
    next_channel: AtomicU16,
    writer: Mutex<Option<JoinHandle<()>>>,
}

impl Shared {
    /// Stops the recording on its first error, which is logged once.
    fn fail(&self, why: String) {
        self.stopped.store(true, Ordering::Relaxed);
        let path = self.path.display();
        if self.error.set(why.clone()).is_ok() {
            tracing::error!(path = %path, error = %why, "recording stopped; the session goes on without it");
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // The guarded data is an Option of a join handle: still valid after a panic.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// A channel as the writer knows it.
#[derive(Clone, Copy)]
struct Declared {
    id: u16,
    sequence: u32,
}

struct WriterThread<W: Write + Seek> {
    mcap: Option<mcap::Writer<Counted<W>>>,
    channels: Vec<Option<Declared>>,
    dirty: bool,
    shared: Arc<Shared>,
}

impl<W: Write + Seek> WriterThread<W> {
    fn run(mut self, entries: Receiver<Entry>, period: Duration) {
        let mut next_flush = Instant::now() + period;
        loop {
            let wait = next_flush.saturating_duration_since(Instant::now());
            let result = match entries.recv_timeout(wait) {
                Ok(Entry::Finish) | Err(RecvTimeoutError::Disconnected) => break,
                Ok(entry) => self.apply(entry),
                Err(RecvTimeoutError::Timeout) => Ok(()),
            };
            let now = Instant::now();
            let result = result.and_then(|()| {
                if now < next_flush {
                    return Ok(());
                }
                next_flush = now + period;
                self.flush()
            });
            if let Err(e) = result {
                self.fail(e);
                return;
            }
        }
        if let Err(e) = self.close() {
            self.fail(e);
        }
    }

    fn apply(&mut self, entry: Entry) -> Result<(), WriteError> {
        let Some(mcap) = self.mcap.as_mut() else {
            return Ok(());
        };
        match entry {
            Entry::Declare { id, topic, schema } => {
                let schema_id = mcap.add_schema(schema.name, SCHEMA_ENCODING, schema.text.as_bytes())?;
                let channel = mcap.add_channel(schema_id, &topic, MESSAGE_ENCODING, &BTreeMap::new())?;
                let slot = usize::from(id);
                if self.channels.len() <= slot {
                    self.channels.resize(slot + 1, None);
                }
                self.channels[slot] = Some(Declared {
                    id: channel,
                    sequence: 0,
                });
            }
            Entry::Message { channel, time, data } => {
                // Declarations precede their channel's messages in the queue.
                let Some(Some(declared)) = self.channels.get_mut(usize::from(channel)) else {
                    return Ok(());
                };
                declared.sequence = declared.sequence.wrapping_add(1);
                let header = mcap::records::MessageHeader {
                    channel_id: declared.id,
                    sequence: declared.sequence,
                    log_time: time.0,
                    publish_time: time.0,
                };
                mcap.write_to_known_channel(&header, &data)?;
                self.shared.written.fetch_add(1, Ordering::Relaxed);
                self.dirty = true;
            }
            Entry::Finish => {}
        }
        Ok(())
    }

    /// Closes the chunk and flushes the file, when anything was written.
    fn flush(&mut self) -> Result<(), WriteError> {
        if let (true, Some(mcap)) = (self.dirty, self.mcap.as_mut()) {
            mcap.flush()?;
            self.dirty = false;
        }
        Ok(())
    }

    /// Writes the summary and flushes.
    fn close(&mut self) -> Result<(), WriteError> {
        if let Some(mut mcap) = self.mcap.take() {
            mcap.finish()?;
            mcap.into_inner().flush().map_err(mcap::McapError::from)?;
        }
        Ok(())
    }

    fn fail(&mut self, e: WriteError) {
        self.shared
            .fail(format!("cannot write {}: {}", self.shared.path.display(), e.0));
        // Dropping the writer tries the summary once more; its errors are
        // moot now.
        self.mcap = None;
    }
}

/// An MCAP write error, shown by its innermost cause (the OS's words).
struct WriteError(String);

impl From<mcap::McapError> for WriteError {
    fn from(e: mcap::McapError) -> Self {
        match e {
            mcap::McapError::Io(io) => WriteError(io.to_string()),
            other => WriteError(other.to_string()),
        }
    }
}

/// The sink, counting the file's size for [`RecordStats::bytes`].
struct Counted<W> {
    inner: W,
    position: u64,
    shared: Arc<Shared>,
}

impl<W: Write> Write for Counted<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.position += n as u64;
        self.shared.bytes.fetch_max(self.position, Ordering::Relaxed);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl<W: Seek> Seek for Counted<W> {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.position = self.inner.seek(to)?;
        Ok(self.position)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_keeps_its_rate_through_jitter_and_skips_after_a_stall() {
        let mut every = Every::new(0.1);
        // A 20 Hz loop ticking slightly early and late: 10 Hz on average.
        let ticks: Vec<f64> = (0..40)
            .map(|k| k as f64 * 0.05 + if k % 2 == 0 { -0.002 } else { 0.002 })
            .collect();
        let due = ticks.iter().filter(|&&t| every.due(t.max(0.0))).count();
        assert!((19..=21).contains(&due), "{due}");
        let mut every = Every::new(0.1);
        assert!(every.due(0.0) && !every.due(0.05) && every.due(5.0) && !every.due(5.05) && every.due(5.1));
    }

    #[test]
    fn log_times_map_session_seconds_and_split_into_foxglove_time() {
        let clock = SessionClock::starting_at(LogTime(1_700_000_000_000_000_000));
        assert_eq!(clock.at(1.5), LogTime(1_700_000_001_500_000_000));
        assert_eq!(clock.at(-3.0), LogTime(1_700_000_000_000_000_000));
        assert_eq!(clock.at(f64::NAN), LogTime(1_700_000_000_000_000_000));
        let t = LogTime(1_700_000_001_500_000_007).timestamp();
        assert_eq!((t.sec, t.nsec), (1_700_000_001, 500_000_007));
    }
}
