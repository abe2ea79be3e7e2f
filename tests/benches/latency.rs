//! Latency of the teleoperation link between two processes on loopback, in
//! one run, against two baselines of the same payload size:
//!
//! 1. **teleop**: a robot daemon (the real `serve` with the simulator, the
//!    built-in room) in a child process; this process opens a controller
//!    session and sends commands at 100 Hz. For every feedback that echoes a
//!    new command, the network round trip is `now − echo.sent_at − echo.hold`,
//!    as `operator_station::link::Link::on_feedback` computes it. The child's
//!    loop report gives the robot-side latency from a command's arrival to
//!    the servo period that first applies it, and `/proc/PID/stat` its CPU.
//! 2. **quinn-echo**: a bare quinn endpoint with the same TLS and transport
//!    settings in a child process echoes every datagram back.
//! 3. **udp-echo**: a std `UdpSocket` in a child process echoes every packet.
//!
//! Both echoes carry datagrams the size of an encoded command at 100 Hz.
//! Prints one JSON object (and writes it to `target/latency.json`):
//!
//! ```text
//! cargo bench -p teleop-tests --bench latency      # LATENCY_SECONDS=N per mode, default 20
//! ```
//!
//! The binary re-executes itself with `--peer robot|quinn-echo|udp-echo
//! --certs DIR` to be the second process, which prints its address, serves
//! until its stdin closes, then prints a JSON line and exits.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ExitCode, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use operator_station::drive::{self, Dial};
use robot_daemon::serve;
use robot_daemon::serve::config::ServeConfig;
use serde_json::{Value, json};
use teleop_protocol::codec;
use teleop_protocol::operator_to_robot as up;
use teleop_protocol::quic::Identity;
use teleop_protocol::robot_to_operator as down;
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role};
use teleop_tests::{Pki, forward};
use tokio::sync::oneshot;

/// Commands (and echo probes) per second.
const RATE_HZ: f64 = 100.0;
/// Seconds per mode unless `LATENCY_SECONDS` says otherwise.
const DEFAULT_SECONDS: f64 = 20.0;
/// Forward speed the commands ask for (m/s): the robot creeps through the room.
const SPEED_MPS: f64 = 0.05;
/// How long a child may take to print its address.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(20);
/// How long a child may take to stop (the robot brakes first, at most 5 s).
const SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(20);
/// How long to wait for the QUIC handshake of the bare echo.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// After the last send, how long to keep reading late answers.
const DRAIN: Duration = Duration::from_millis(300);
/// Silence longer than this while sending is a failure, not a measurement.
const STALL: Duration = Duration::from_secs(5);
/// Loopback, any port.
const LOOPBACK: SocketAddr = SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 0);

fn main() -> ExitCode {
    // `cargo bench` passes `--bench`; anything but our own flags is ignored.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let result = match flag("--peer") {
        Some(mode) => match flag("--certs") {
            Some(certs) => peer(&mode, Path::new(&certs)),
            None => Err(anyhow::anyhow!("--peer {mode} needs --certs DIR")),
        },
        None => bench(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("latency: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The parent: runs the three modes one after another and reports.
fn bench() -> anyhow::Result<()> {
    let seconds = match std::env::var("LATENCY_SECONDS") {
        Ok(s) => s
            .trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 1.0)
            .with_context(|| format!("LATENCY_SECONDS=`{s}`: give a number of seconds, at least 1"))?,
        Err(_) => DEFAULT_SECONDS,
    };
    let pki = Pki::new().context("cannot make certificates in a temporary directory")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    // A command from the middle of the run: seq and send time are varints.
    let middle = (seconds * RATE_HZ / 2.0) as u64;
    let command_bytes = codec::encode(
        &up::Datagram::Command(forward(middle, middle * 10_000, SPEED_MPS)),
        MAX_DATAGRAM_BYTES,
    )?
    .len();
    if command_bytes < PROBE_HEADER {
        bail!("an encoded command is {command_bytes} bytes, under the {PROBE_HEADER}-byte probe header");
    }
    let load_before = loadavg();

    eprintln!("latency: teleop, {seconds} s at {RATE_HZ} Hz");
    let teleop = {
        let mut robot = PeerProcess::spawn("robot", &pki.dir())?;
        let run = runtime.block_on(teleop(&pki, &robot, seconds))?;
        let report = robot.finish()?;
        (run, report)
    };
    eprintln!("latency: quinn-echo, {seconds} s at {RATE_HZ} Hz, {command_bytes}-byte datagrams");
    let quinn = {
        let mut echo = PeerProcess::spawn("quinn-echo", &pki.dir())?;
        let run = runtime.block_on(quinn_echo(&pki, &echo, seconds, command_bytes))?;
        let report = echo.finish()?;
        (run, report)
    };
    eprintln!("latency: udp-echo, {seconds} s at {RATE_HZ} Hz, {command_bytes}-byte datagrams");
    let udp = {
        let mut echo = PeerProcess::spawn("udp-echo", &pki.dir())?;
        let run = udp_echo(&echo, seconds, command_bytes)?;
        let report = echo.finish()?;
        (run, report)
    };

    let out = report(seconds, command_bytes, teleop, quinn, udp, load_before)?;
    let text = serde_json::to_string_pretty(&out)?;
    println!("{text}");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/latency.json");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(&path, text + "\n").with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("latency: written to {}", path.display());
    Ok(())
}

/// One mode's measurement, parent side.
struct Run {
    /// Round trips (µs).
    rtt: Samples,
    /// Datagrams sent.
    sent: u64,
    /// The child's CPU time over the measurement / wall time.
    cpu_fraction: f64,
    /// Anything mode-specific.
    extra: Value,
}

/// The teleop mode: a controller session against the daemon in `robot`.
async fn teleop(pki: &Pki, robot: &PeerProcess, seconds: f64) -> anyhow::Result<Run> {
    let endpoint = pki.identity("operator")?.endpoint(LOOPBACK)?;
    let dial = Dial::Connect {
        addr: robot.addr,
        server_name: "robot".into(),
    };
    let session = drive::open(&endpoint, &dial, Role::Controller, "bench")
        .await
        .context("cannot open a controller session with the robot daemon")?;
    let servo_period_s = session.welcome.periods.servo_s;
    let connection = session.connection.clone();
    let clock = Instant::now();
    let cpu = CpuMeter::start(robot.pid)?;

    let pacer = {
        let connection = connection.clone();
        tokio::task::spawn_blocking(move || {
            pace(seconds, clock, |seq, sent_at_us| {
                let bytes = codec::encode(
                    &up::Datagram::Command(forward(seq, sent_at_us, SPEED_MPS)),
                    MAX_DATAGRAM_BYTES,
                )?;
                connection
                    .send_datagram(bytes.into())
                    .context("cannot send a command datagram")
            })
        })
    };
    let mut rtt = Samples::default();
    let mut hold = Samples::default();
    let mut raw = Samples::default();
    let (mut echoed, mut received, mut newest_seq, mut negative, mut undecodable) = (0u64, 0u64, 0u64, 0u64, 0u64);
    let mut feedback_bytes = Samples::default();
    let mut last: Option<down::Feedback> = None;
    let sent = receive(&connection, pacer, |bytes| {
        let now_us = micros(clock.elapsed());
        let down::Datagram::Feedback(f) = match codec::decode::<down::Datagram>(bytes, MAX_DATAGRAM_BYTES) {
            Ok(d) => d,
            Err(_) => {
                undecodable += 1;
                return;
            }
        };
        received += 1;
        feedback_bytes.push(bytes.len() as u64);
        if f.seq <= newest_seq {
            return;
        }
        newest_seq = f.seq;
        // As `Link::on_feedback`: one sample per newly echoed command. A
        // feedback echoes only the newest applied command, so a servo period
        // that applies two commands yields one sample: count < sent.
        if let Some(echo) = f.echo
            && echo.seq > echoed
        {
            echoed = echo.seq;
            let round_trip = now_us as i64 - echo.sent_at_us as i64;
            let network = round_trip - echo.hold_us as i64;
            if network < 0 {
                negative += 1;
            } else {
                rtt.push(network as u64);
            }
            raw.push(round_trip.max(0) as u64);
            hold.push(echo.hold_us);
        }
        last = Some(f);
    })
    .await?;
    let cpu_fraction = cpu.fraction()?;
    session.connection.close(0u32.into(), b"bench done");
    endpoint.close(0u32.into(), b"bench done");
    let _ = tokio::time::timeout(Duration::from_millis(500), endpoint.wait_idle()).await;

    let counters = last.map(|f| f.counters).unwrap_or_default();
    Ok(Run {
        rtt,
        sent,
        cpu_fraction,
        extra: json!({
            "feedback_received": received,
            "feedback_lost": newest_seq.saturating_sub(received),
            "feedback_undecodable": undecodable,
            "commands_applied": counters.commands_applied,
            "commands_rejected": counters.commands_rejected,
            "negative_rtt_samples": negative,
            "hold_us": hold.summary(),
            "rtt_including_hold_us": raw.summary(),
            "feedback_bytes": { "min": feedback_bytes.min(), "max": feedback_bytes.max() },
            "servo_period_us": (servo_period_s * 1e6).round() as u64,
        }),
    })
}

/// The quinn-echo mode: `size`-byte datagrams to the bare echo in `echo`.
async fn quinn_echo(pki: &Pki, echo: &PeerProcess, seconds: f64, size: usize) -> anyhow::Result<Run> {
    let endpoint = pki.identity("operator")?.endpoint(LOOPBACK)?;
    let connecting = endpoint.connect(echo.addr, "robot")?;
    let connection = tokio::time::timeout(CONNECT_TIMEOUT, connecting)
        .await
        .with_context(|| {
            format!(
                "no QUIC handshake with the echo at {} within {CONNECT_TIMEOUT:?}",
                echo.addr
            )
        })?
        .with_context(|| format!("QUIC handshake with the echo at {} failed", echo.addr))?;
    let clock = Instant::now();
    let cpu = CpuMeter::start(echo.pid)?;
    let pacer = {
        let connection = connection.clone();
        tokio::task::spawn_blocking(move || {
            pace(seconds, clock, |seq, sent_at_us| {
                connection
                    .send_datagram(probe(seq, sent_at_us, size).into())
                    .context("cannot send a datagram to the quinn echo")
            })
        })
    };
    let mut rtt = Samples::default();
    let mut malformed = 0u64;
    let sent = receive(&connection, pacer, |bytes| match read_probe(bytes) {
        Some((_, sent_at_us)) => rtt.push(micros(clock.elapsed()).saturating_sub(sent_at_us)),
        None => malformed += 1,
    })
    .await?;
    let cpu_fraction = cpu.fraction()?;
    connection.close(0u32.into(), b"bench done");
    endpoint.close(0u32.into(), b"bench done");
    let _ = tokio::time::timeout(Duration::from_millis(500), endpoint.wait_idle()).await;
    Ok(Run {
        extra: json!({ "lost": sent.saturating_sub(rtt.len()), "malformed": malformed }),
        rtt,
        sent,
        cpu_fraction,
    })
}

/// The udp-echo mode: `size`-byte packets to the plain socket in `echo`.
fn udp_echo(echo: &PeerProcess, seconds: f64, size: usize) -> anyhow::Result<Run> {
    let socket = UdpSocket::bind(LOOPBACK).context("cannot bind a UDP socket on loopback")?;
    socket
        .connect(echo.addr)
        .with_context(|| format!("cannot connect UDP to {}", echo.addr))?;
    socket.set_read_timeout(Some(Duration::from_millis(20)))?;
    let sender = socket.try_clone()?;
    let clock = Instant::now();
    let cpu = CpuMeter::start(echo.pid)?;
    let pacer = std::thread::spawn(move || {
        pace(seconds, clock, |seq, sent_at_us| {
            sender
                .send(&probe(seq, sent_at_us, size))
                .map(drop)
                .context("cannot send a UDP packet to the echo")
        })
    });
    let mut rtt = Samples::default();
    let mut malformed = 0u64;
    let mut buf = vec![0u8; 2048];
    let mut last_heard = Instant::now();
    let mut drain_until: Option<Instant> = None;
    loop {
        if drain_until.is_none() && pacer.is_finished() {
            drain_until = Some(Instant::now() + DRAIN);
        }
        if drain_until.is_some_and(|t| Instant::now() >= t) {
            break;
        }
        match socket.recv(&mut buf) {
            Ok(n) => {
                last_heard = Instant::now();
                match read_probe(&buf[..n]) {
                    Some((_, sent_at_us)) => rtt.push(micros(clock.elapsed()).saturating_sub(sent_at_us)),
                    None => malformed += 1,
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                if drain_until.is_none() && last_heard.elapsed() > STALL {
                    bail!("no UDP echo from {} for {STALL:?}", echo.addr);
                }
            }
            Err(e) => return Err(e).context(format!("UDP receive from {}", echo.addr)),
        }
    }
    let sent = match pacer.join() {
        Ok(r) => r?,
        Err(_) => bail!("the UDP sender thread panicked"),
    };
    let cpu_fraction = cpu.fraction()?;
    Ok(Run {
        extra: json!({ "lost": sent.saturating_sub(rtt.len()), "malformed": malformed }),
        rtt,
        sent,
        cpu_fraction,
    })
}

/// The JSON report.
fn report(
    seconds: f64,
    command_bytes: usize,
    (teleop, robot): (Run, Value),
    (quinn, _): (Run, Value),
    (udp, _): (Run, Value),
    load_before: Option<String>,
) -> anyhow::Result<Value> {
    let ratio = |a: u64, b: u64| {
        if b == 0 {
            None
        } else {
            Some(round3(a as f64 / b as f64))
        }
    };
    let (t50, t99) = (teleop.rtt.quantile(0.5), teleop.rtt.quantile(0.99));
    let (q50, q99) = (quinn.rtt.quantile(0.5), quinn.rtt.quantile(0.99));
    let (u50, u99) = (udp.rtt.quantile(0.5), udp.rtt.quantile(0.99));
    let within = |r: Option<f64>, limit: f64| r.map(|r| r <= limit);
    let to_wheels = robot
        .pointer("/loop/command_to_wheels_us")
        .cloned()
        .context("the robot's loop report has no command_to_wheels_us")?;
    let to_wheels_p99 = to_wheels.get("p99").and_then(Value::as_u64);
    let servo_period_us = teleop.extra["servo_period_us"].as_u64();
    let mode = |run: &Run| {
        let mut v = run.rtt.summary();
        v["sent"] = json!(run.sent);
        v["peer_cpu_percent_of_one_core"] = json!(round3(run.cpu_fraction * 100.0));
        if let (Value::Object(v), Value::Object(extra)) = (&mut v, &run.extra) {
            v.extend(extra.clone());
        }
        v
    };
    Ok(json!({
        "what": "Command→Feedback network round trip (RTT − hold) vs a bare quinn datagram echo vs a raw UDP echo, two processes on 127.0.0.1",
        "seconds_per_mode": seconds,
        "rate_hz": RATE_HZ,
        "payload_bytes": {
            "command_and_echo_probes": command_bytes,
            "feedback": teleop.extra["feedback_bytes"].clone(),
        },
        "teleop": mode(&teleop),
        "quinn_echo": mode(&quinn),
        "udp_echo": mode(&udp),
        "ratios": {
            "teleop_over_quinn": { "p50": ratio(t50, q50), "p99": ratio(t99, q99) },
            "teleop_over_udp": { "p50": ratio(t50, u50), "p99": ratio(t99, u99) },
            "quinn_over_udp": { "p50": ratio(q50, u50), "p99": ratio(q99, u99) },
        },
        "goals": {
            "teleop_within_1_5x_quinn": {
                "p50": within(ratio(t50, q50), 1.5),
                "p99": within(ratio(t99, q99), 1.5),
            },
            "teleop_within_3x_udp": {
                "p50": within(ratio(t50, u50), 3.0),
                "p99": within(ratio(t99, u99), 3.0),
            },
            "command_to_wheels_p99_within_one_servo_period": match (to_wheels_p99, servo_period_us) {
                (Some(p), Some(t)) => Some(p <= t),
                _ => None,
            },
        },
        "robot": {
            "command_to_wheels_us": to_wheels,
            "servo_period_us": servo_period_us,
            "daemon_cpu_percent_of_one_core": round3(teleop.cpu_fraction * 100.0),
            "loop_report": robot["loop"].clone(),
        },
        "machine": {
            "nproc": std::thread::available_parallelism().map(|n| n.get()).ok(),
            "cpu_model": cpu_model(),
            "loadavg_before": load_before,
            "loadavg_after": loadavg(),
        },
    }))
}

/// Calls `send(seq, sent_at_us)` at [`RATE_HZ`] for `seconds` on absolute
/// deadlines (seq from 1, send time on `clock`), as the GPP thread does;
/// returns how many it sent.
fn pace(seconds: f64, clock: Instant, mut send: impl FnMut(u64, u64) -> anyhow::Result<()>) -> anyhow::Result<u64> {
    let count = (seconds * RATE_HZ).round() as u64;
    let start = Instant::now();
    for i in 0..count {
        let due = start + Duration::from_secs_f64(i as f64 / RATE_HZ);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        send(i + 1, micros(clock.elapsed()))?;
    }
    Ok(count)
}

/// Hands every datagram on `connection` to `on_datagram` until `pacer` is
/// done and [`DRAIN`] has passed; returns what the pacer returned.
async fn receive(
    connection: &quinn::Connection,
    mut pacer: tokio::task::JoinHandle<anyhow::Result<u64>>,
    mut on_datagram: impl FnMut(&[u8]),
) -> anyhow::Result<u64> {
    let mut sent = None;
    let mut drain_until: Option<tokio::time::Instant> = None;
    loop {
        let wait = match drain_until {
            Some(t) => t.saturating_duration_since(tokio::time::Instant::now()),
            None => STALL,
        };
        if drain_until.is_some() && wait.is_zero() {
            break;
        }
        tokio::select! {
            done = &mut pacer, if sent.is_none() => {
                sent = Some(done.context("the sender thread panicked")??);
                drain_until = Some(tokio::time::Instant::now() + DRAIN);
            }
            read = tokio::time::timeout(wait, connection.read_datagram()) => match read {
                Ok(Ok(bytes)) => on_datagram(&bytes),
                Ok(Err(e)) => bail!("connection to {} lost: {e}", connection.remote_address()),
                Err(_) if drain_until.is_none() => {
                    bail!("no datagram from {} for {STALL:?}", connection.remote_address())
                }
                Err(_) => break,
            },
        }
    }
    sent.context("stopped before the sender finished")
}

/// Bytes at the start of an echo probe: seq and send time, little-endian.
const PROBE_HEADER: usize = 16;

/// An echo probe of `size` bytes.
fn probe(seq: u64, sent_at_us: u64, size: usize) -> Vec<u8> {
    let mut bytes = vec![0u8; size.max(PROBE_HEADER)];
    bytes[..8].copy_from_slice(&seq.to_le_bytes());
    bytes[8..16].copy_from_slice(&sent_at_us.to_le_bytes());
    bytes
}

/// Seq and send time of an echoed probe.
fn read_probe(bytes: &[u8]) -> Option<(u64, u64)> {
    let seq = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?);
    let sent_at_us = u64::from_le_bytes(bytes.get(8..16)?.try_into().ok()?);
    Some((seq, sent_at_us))
}

/// Latency samples (µs) with exact nearest-rank percentiles: a run holds a
/// few thousand, so sorting them is cheaper than binning.
#[derive(Default)]
struct Samples(Vec<u64>);

impl Samples {
    fn push(&mut self, v: u64) {
        self.0.push(v);
    }

    fn len(&self) -> u64 {
        self.0.len() as u64
    }

    /// The nearest-rank `q` quantile; 0 when empty.
    fn quantile(&self, q: f64) -> u64 {
        let mut sorted = self.0.clone();
        sorted.sort_unstable();
        let rank = (q * sorted.len() as f64).ceil() as usize;
        sorted.get(rank.saturating_sub(1)).copied().unwrap_or(0)
    }

    fn min(&self) -> Option<u64> {
        self.0.iter().copied().min()
    }

    fn max(&self) -> Option<u64> {
        self.0.iter().copied().max()
    }

    fn summary(&self) -> Value {
        json!({
            "count": self.len(),
            "p50_us": self.quantile(0.5),
            "p99_us": self.quantile(0.99),
            "max_us": self.max().unwrap_or(0),
        })
    }
}

/// A child running one of the peers; killed if dropped before [`PeerProcess::finish`].
struct PeerProcess {
    mode: &'static str,
    child: Child,
    pid: u32,
    stdin: Option<ChildStdin>,
    lines: mpsc::Receiver<String>,
    addr: SocketAddr,
}

impl PeerProcess {
    /// Starts `current_exe --peer MODE --certs DIR` and waits for its address.
    fn spawn(mode: &'static str, certs: &Path) -> anyhow::Result<PeerProcess> {
        let exe = std::env::current_exe().context("cannot find this benchmark's executable")?;
        let mut child = std::process::Command::new(&exe)
            .args(["--peer", mode, "--certs"])
            .arg(certs)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {} --peer {mode}", exe.display()))?;
        let (tx, lines) = mpsc::channel();
        let stdout = child.stdout.take().context("the child's stdout is piped")?;
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut peer = PeerProcess {
            mode,
            pid: child.id(),
            stdin: child.stdin.take(),
            child,
            lines,
            addr: LOOPBACK,
        };
        let line = peer.line(STARTUP_TIMEOUT, "its address")?;
        peer.addr = line
            .trim()
            .parse()
            .with_context(|| format!("peer {mode} printed `{line}`, not an address"))?;
        Ok(peer)
    }

    /// The next line the child prints, within `timeout`.
    fn line(&self, timeout: Duration, what: &str) -> anyhow::Result<String> {
        match self.lines.recv_timeout(timeout) {
            Ok(line) => Ok(line),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                bail!("peer {} printed no {what} within {timeout:?}", self.mode)
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                bail!("peer {} exited before printing {what} (its error is above)", self.mode)
            }
        }
    }

    /// Closes its stdin (its signal to stop), reads its final JSON line and
    /// waits for it to exit.
    fn finish(&mut self) -> anyhow::Result<Value> {
        drop(self.stdin.take());
        let line = self.line(SHUTDOWN_TIMEOUT, "report")?;
        let report: Value =
            serde_json::from_str(&line).with_context(|| format!("peer {} printed `{line}`, not JSON", self.mode))?;
        let deadline = Instant::now() + SHUTDOWN_TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait()? {
                if !status.success() {
                    bail!("peer {} exited with {status}", self.mode);
                }
                return Ok(report);
            }
            if Instant::now() >= deadline {
                bail!("peer {} did not exit within {SHUTDOWN_TIMEOUT:?}", self.mode);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for PeerProcess {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// A process's CPU time (user + system) over an interval, from `/proc`.
struct CpuMeter {
    pid: u32,
    ticks_per_s: f64,
    cpu0_s: f64,
    wall0: Instant,
}

impl CpuMeter {
    fn start(pid: u32) -> anyhow::Result<CpuMeter> {
        let ticks_per_s = clock_ticks();
        Ok(CpuMeter {
            pid,
            ticks_per_s,
            cpu0_s: cpu_ticks(pid)? as f64 / ticks_per_s,
            wall0: Instant::now(),
        })
    }

    /// CPU seconds per wall second since the start.
    fn fraction(&self) -> anyhow::Result<f64> {
        let cpu = cpu_ticks(self.pid)? as f64 / self.ticks_per_s - self.cpu0_s;
        Ok(cpu / self.wall0.elapsed().as_secs_f64())
    }
}

/// utime + stime of `pid`, clock ticks: fields 14 and 15 of `/proc/PID/stat`,
/// counted after the command name, which may hold spaces and parentheses.
fn cpu_ticks(pid: u32) -> anyhow::Result<u64> {
    let path = format!("/proc/{pid}/stat");
    let stat = std::fs::read_to_string(&path).with_context(|| format!("cannot read {path}"))?;
    let after_name = stat
        .rfind(')')
        .map(|i| &stat[i + 1..])
        .with_context(|| format!("{path}: no `)` after the command name"))?;
    // The first field after the name is field 3 (state).
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let field = |n: usize| -> anyhow::Result<u64> {
        fields
            .get(n - 3)
            .and_then(|f| f.parse().ok())
            .with_context(|| format!("{path}: field {n} is not a tick count"))
    };
    Ok(field(14)? + field(15)?)
}

/// `getconf CLK_TCK`, or 100 (every Linux this runs on) if that fails.
fn clock_ticks() -> f64 {
    std::process::Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|t| *t > 0.0)
        .unwrap_or(100.0)
}

fn cpu_model() -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_owned())
}

fn loadavg() -> Option<String> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

fn round3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

/// The child: serves `mode` until its stdin closes (or reads `quit`).
fn peer(mode: &str, certs: &Path) -> anyhow::Result<()> {
    let (quit_flag, quit) = quit_signal();
    match mode {
        "robot" => tokio_runtime()?.block_on(robot_peer(certs, quit)),
        "quinn-echo" => tokio_runtime()?.block_on(quinn_echo_peer(certs, quit)),
        "udp-echo" => udp_echo_peer(&quit_flag),
        other => bail!("unknown --peer `{other}`: robot, quinn-echo or udp-echo"),
    }
}

/// As `robot-daemon serve` and `operator-station` run theirs.
fn tokio_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// A flag and a oneshot, both fired when stdin reaches its end or a `quit` line.
fn quit_signal() -> (Arc<AtomicBool>, oneshot::Receiver<()>) {
    let flag = Arc::new(AtomicBool::new(false));
    let (tx, rx) = oneshot::channel();
    let set = flag.clone();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            match line {
                Ok(l) if l.trim() == "quit" => break,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        set.store(true, Ordering::SeqCst);
        let _ = tx.send(());
    });
    (flag, rx)
}

/// Prints one line on stdout, flushed: the parent reads line by line.
fn say(line: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}

/// The real daemon with the simulator in the built-in room, feedback at [`RATE_HZ`].
async fn robot_peer(certs: &Path, quit: oneshot::Receiver<()>) -> anyhow::Result<()> {
    let settings = ServeConfig {
        listen: Some(LOOPBACK),
        feedback_hz: Some(RATE_HZ),
        certs: Some(PathBuf::from(certs)),
        ..ServeConfig::default()
    }
    .settle()?;
    let identity = Identity::load(certs, "robot")?;
    let robot = serve::start(&settings, &identity, serve::backend(&settings)?)?;
    let addr = robot.local_addr.context("the daemon listens on loopback")?;
    say(&addr.to_string())?;
    let _ = quit.await;
    let report = robot.shutdown().await.context("the control loop thread panicked")?;
    say(&serde_json::to_string(&json!({ "loop": report }))?)
}

/// A bare quinn endpoint, the daemon's TLS and transport settings: accepts
/// one connection and echoes every datagram.
async fn quinn_echo_peer(certs: &Path, quit: oneshot::Receiver<()>) -> anyhow::Result<()> {
    let endpoint = Identity::load(certs, "robot")?.endpoint(LOOPBACK)?;
    say(&endpoint.local_addr()?.to_string())?;
    let echoed = Arc::new(AtomicU64::new(0));
    let task = {
        let (endpoint, echoed) = (endpoint.clone(), echoed.clone());
        tokio::spawn(async move {
            let Some(incoming) = endpoint.accept().await else {
                return;
            };
            let Ok(connection) = incoming.await else { return };
            while let Ok(bytes) = connection.read_datagram().await {
                if connection.send_datagram(bytes).is_err() {
                    break;
                }
                echoed.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
    let _ = quit.await;
    task.abort();
    endpoint.close(0u32.into(), b"echo done");
    let _ = tokio::time::timeout(Duration::from_millis(500), endpoint.wait_idle()).await;
    say(&json!({ "echoed": echoed.load(Ordering::Relaxed) }).to_string())
}

/// A std UDP socket that sends every packet back to where it came from.
fn udp_echo_peer(quit: &AtomicBool) -> anyhow::Result<()> {
    let socket = UdpSocket::bind(LOOPBACK).context("cannot bind a UDP socket on loopback")?;
    socket.set_read_timeout(Some(Duration::from_millis(100)))?;
    say(&socket.local_addr()?.to_string())?;
    let mut buf = vec![0u8; 2048];
    let mut echoed = 0u64;
    while !quit.load(Ordering::SeqCst) {
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                socket.send_to(&buf[..n], from)?;
                echoed += 1;
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => return Err(e).context("UDP echo receive"),
        }
    }
    say(&json!({ "echoed": echoed }).to_string())
}
