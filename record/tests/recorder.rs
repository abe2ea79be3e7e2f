//! The recorder against real and failing sinks: what it writes reads back
//! with the `mcap` crate, a full queue drops instead of blocking, a full
//! disk stops the recording without a panic and says so, and a process
//! killed mid-recording leaves a file readable up to its last second.
//!
//! Protects against a recorder that stalls a control loop, panics or
//! spins on a full disk, or loses a whole session to a crash.

use std::io::{Cursor, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant, SystemTime};

use serde::{Deserialize, Serialize};
use teleop_record::mcap::{self, MessageStream};
use teleop_record::{RecordOptions, Recorder, foxglove, teleop};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Tick {
    t_s: f64,
    n: u64,
}

fn tick_schema() -> teleop_record::Schema {
    teleop_record::Schema::new(
        "test.Tick",
        &teleop_record::schema::object(
            "test.Tick",
            "a test message",
            &[
                ("t_s", teleop_record::schema::number("s")),
                ("n", teleop_record::schema::count("n")),
            ],
        ),
    )
}

/// Every message of a file, up to its last whole chunk, and whether the
/// stream ended on an error (a truncated file) rather than cleanly.
fn read_all(bytes: &[u8]) -> (Vec<mcap::Message<'static>>, bool) {
    let mut messages = Vec::new();
    let Ok(stream) = MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into()) else {
        return (messages, true);
    };
    for m in stream {
        match m {
            Ok(m) => messages.push(m),
            Err(_) => return (messages, true),
        }
    }
    (messages, false)
}

#[test]
fn what_is_logged_reads_back_with_the_mcap_crate() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("round.mcap");
    let recorder = Recorder::create(&path, RecordOptions::default()).unwrap();
    let ticks = recorder.channel("/test/tick", &tick_schema());
    let poses = recorder.channel("/test/pose", &foxglove::pose_in_frame());
    let clock = recorder.session_clock(0.0);
    for n in 0..100u64 {
        let t_s = n as f64 * 0.01;
        ticks.log(clock.at(t_s), &Tick { t_s, n });
        if n % 10 == 0 {
            poses.log(
                clock.at(t_s),
                &teleop::pose(t_s, clock.at(t_s), "odom", [n as f64, 0.0, 0.0]),
            );
        }
    }
    let stats = recorder.finish();
    assert_eq!(
        (stats.written, stats.dropped, stats.error.as_deref()),
        (110, 0, None),
        "{stats}"
    );
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(stats.bytes, bytes.len() as u64);
    let again = recorder.finish();
    assert_eq!(again, stats, "finish is idempotent");

    let (messages, truncated) = read_all(&bytes);
    assert!(!truncated, "a finished file reads to its end");
    assert_eq!(messages.len(), 110);
    let ticks: Vec<_> = messages.iter().filter(|m| m.channel.topic == "/test/tick").collect();
    assert_eq!(ticks.len(), 100);
    let mut last = 0;
    for (i, m) in ticks.iter().enumerate() {
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            ("test.Tick", "jsonschema")
        );
        assert_eq!(m.channel.message_encoding, "json");
        let tick: Tick = serde_json::from_slice(&m.data).unwrap();
        assert_eq!(tick.n, i as u64);
        assert!(m.log_time >= last, "log times are in order");
        assert_eq!(m.log_time, m.publish_time);
        last = m.log_time;
    }
    let pose = messages.iter().find(|m| m.channel.topic == "/test/pose").unwrap();
    let schema = pose.channel.schema.as_ref().unwrap();
    assert_eq!(schema.name, "foxglove.PoseInFrame");
    let value: serde_json::Value = serde_json::from_slice(&pose.data).unwrap();
    let schema_value: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
    teleop_record::schema::conforms(&schema_value, &value).unwrap();

    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(summary.stats.unwrap().message_count, 110);
    // The wall clock of log times is the real one, to a minute.
    let now = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    assert!(now.abs_diff(last) < 60_000_000_000);
}

/// A sink whose writes wait while its gate is shut: a stalled disk.
struct Gated {
    inner: Cursor<Vec<u8>>,
    open: Arc<(Mutex<bool>, Condvar)>,
}

impl Write for Gated {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let (open, changed) = &*self.open;
        let mut is_open = open.lock().unwrap();
        while !*is_open {
            is_open = changed.wait(is_open).unwrap();
        }
        self.inner.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Gated {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(to)
    }
}

#[test]
fn a_full_queue_drops_and_counts_and_never_blocks() {
    let open = Arc::new((Mutex::new(true), Condvar::new()));
    let sink = Gated {
        inner: Cursor::new(Vec::new()),
        open: open.clone(),
    };
    let options = RecordOptions {
        queue: 8,
        ..RecordOptions::default()
    };
    let recorder = Recorder::to_sink(sink, Path::new("stalled"), options).unwrap();
    *open.0.lock().unwrap() = false;
    let channel = recorder.channel("/test/tick", &tick_schema());
    const LOGGED: u64 = 200;
    // Logged on another thread: were `log` to wait for the stalled writer,
    // this test would fail on the timeout instead of hanging.
    let (done, logged) = std::sync::mpsc::channel();
    let logger = channel.clone();
    std::thread::spawn(move || {
        let clock = logger.recorder().session_clock(0.0);
        for n in 0..LOGGED {
            logger.log(clock.at(n as f64), &Tick { t_s: n as f64, n });
        }
        let _ = done.send(());
    });
    logged
        .recv_timeout(Duration::from_secs(20))
        .expect("log() returned while the writer was stalled");
    let stalled = recorder.status();
    assert!(
        stalled.dropped >= LOGGED - 8 - 1,
        "at most the queue and one in hand are kept: {stalled}"
    );
    {
        let (is_open, changed) = &*open;
        *is_open.lock().unwrap() = true;
        changed.notify_all();
    }
    let stats = recorder.finish();
    assert_eq!(stats.written + stats.dropped, LOGGED, "{stats}");
    assert_eq!(stats.dropped, stalled.dropped);
    assert!(stats.error.is_none(), "{stats}");
}

/// A sink that takes `room` bytes and then fails as a full disk does.
struct FillsUp {
    inner: Cursor<Vec<u8>>,
    room: usize,
}

impl Write for FillsUp {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.room == 0 {
            return Err(std::io::Error::from_raw_os_error(ENOSPC));
        }
        let n = buf.len().min(self.room);
        self.room -= n;
        self.inner.write(&buf[..n])
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for FillsUp {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(to)
    }
}

/// "No space left on device" on Linux.
const ENOSPC: i32 = 28;

#[test]
fn a_disk_that_fills_up_stops_the_recording_and_says_why() {
    let sink = FillsUp {
        inner: Cursor::new(Vec::new()),
        room: 4096,
    };
    let options = RecordOptions {
        chunk_bytes: 512,
        ..RecordOptions::default()
    };
    let recorder = Recorder::to_sink(sink, Path::new("the-small-disk.mcap"), options).unwrap();
    let channel = recorder.channel("/test/tick", &tick_schema());
    let clock = recorder.session_clock(0.0);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut n = 0u64;
    while recorder.is_recording() {
        assert!(
            Instant::now() < deadline,
            "no error after {n} messages: {}",
            recorder.status()
        );
        channel.log(clock.at(n as f64), &Tick { t_s: n as f64, n });
        n += 1;
        if n.is_multiple_of(100) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let failed = recorder.status();
    let error = failed.error.clone().expect("the error is kept");
    assert!(
        error.contains("the-small-disk.mcap") && error.contains("No space left on device"),
        "{error}"
    );
    // Producers now return at once and nothing more is counted.
    for _ in 0..1000 {
        channel.log(clock.at(0.0), &Tick { t_s: 0.0, n: 0 });
    }
    let stats = recorder.finish();
    assert_eq!((stats.written, stats.dropped), (failed.written, failed.dropped));
    assert_eq!(stats.error, Some(error));
    assert!(stats.to_string().contains("FAILED"), "{stats}");
}

#[test]
fn dev_full_is_reported_with_its_path() {
    let path = Path::new("/dev/full");
    if !path.exists() {
        eprintln!("SKIPPED: no /dev/full on this machine");
        return;
    }
    let recorder = Recorder::create(path, RecordOptions::default()).unwrap();
    let channel = recorder.channel("/test/tick", &tick_schema());
    let clock = recorder.session_clock(0.0);
    for n in 0..1000u64 {
        channel.log(clock.at(n as f64), &Tick { t_s: n as f64, n });
    }
    let stats = recorder.finish();
    let error = stats.error.expect("writing /dev/full fails");
    assert!(
        error.contains("/dev/full") && error.contains("No space left"),
        "{error}"
    );
}

const CHILD_FILE: &str = "TELEOP_RECORD_CHILD_FILE";

#[test]
#[ignore = "the recording process of a_killed_recorder_keeps_all_but_the_last_second"]
fn child_records_until_killed() {
    let path = PathBuf::from(std::env::var(CHILD_FILE).expect("run by its parent test"));
    let recorder = Recorder::create(&path, RecordOptions::default()).unwrap();
    let channel = recorder.channel("/test/tick", &tick_schema());
    let clock = recorder.session_clock(0.0);
    let start = Instant::now();
    let mut n = 0;
    // Its own limit, should the parent die without killing it.
    while start.elapsed() < Duration::from_secs(30) {
        let t_s = start.elapsed().as_secs_f64();
        channel.log(clock.at(t_s), &Tick { t_s, n });
        n += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn a_killed_recorder_keeps_all_but_the_last_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_records_until_killed", "--ignored", "--nocapture"])
        .env(CHILD_FILE, &path)
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while !path.exists() {
        assert!(Instant::now() < deadline, "the child never created {}", path.display());
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(2500));
    let killed_at = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    child.kill().unwrap(); // SIGKILL: no destructor, no flush
    child.wait().unwrap();

    let bytes = std::fs::read(&path).unwrap();
    let (messages, _truncated) = read_all(&bytes);
    let first = messages.first().expect("messages survive the kill").log_time;
    let last = messages.last().unwrap().log_time;
    let lost_s = killed_at.saturating_sub(last) as f64 * 1e-9;
    let kept_s = (last - first) as f64 * 1e-9;
    eprintln!(
        "killed after {kept_s:.2} s of messages kept; {lost_s:.2} s lost; {} messages, {} bytes",
        messages.len(),
        bytes.len()
    );
    assert!(lost_s < 1.0, "lost {lost_s:.2} s of messages to the kill");
    assert!(kept_s > 1.0, "kept only {kept_s:.2} s");
    let mut previous = 0;
    for m in &messages {
        let tick: Tick = serde_json::from_slice(&m.data).unwrap();
        assert!(tick.n >= previous, "messages read in order");
        previous = tick.n;
    }
}
