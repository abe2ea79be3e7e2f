//! Sessions over an impaired link, on loopback QUIC: the impairment beneath
//! quinn (`ImpairedSocket`, what `--netem-up`/`--netem-down` switch on) on
//! the operator's and the robot's side, and the `netem-relay` core between
//! them.
//!
//! Protects against a session that cannot survive a lossy or slow path
//! (handshake, keep-alives, datagrams), an impairment that does not impair
//! (loss and delay measured end to end, not taken from the model), the
//! directions swapped between the two sides, a relay that loses track of
//! either direction, and a bad spec that panics instead of naming itself.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use operator_station::config::DriveConfig;
use operator_station::drive::{self, Dial};
use robot_daemon::serve::RobotHandle;
use robot_daemon::serve::config::ServeConfig;
use teleop_protocol::netem::{ImpairmentHandle, LinkImpairment, NetemSpec};
use teleop_protocol::relay::RelayConfig;
use teleop_protocol::robot_to_operator::{self as down, Feedback};
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role, codec, micros};
use teleop_tests::{OPEN_FLOOR, Pki, RawSession, dial, forward, settings, start_robot};

/// The GPP's command period in the default profile.
const COMMAND_PERIOD: Duration = Duration::from_millis(50);

fn spec(text: &str) -> NetemSpec {
    text.parse().unwrap_or_else(|e| panic!("{text}: {e}"))
}

/// A robot on an open floor, its link impaired as `tweak` says.
fn robot(pki: &Pki, tweak: impl FnOnce(&mut ServeConfig)) -> anyhow::Result<RobotHandle> {
    let path = pki.scratch("open.toml");
    std::fs::write(&path, OPEN_FLOOR)?;
    start_robot(pki, &settings(&path, tweak)?)
}

/// Opens a controller session to `to` from an endpoint impaired as
/// `impairment` says.
async fn open_impaired(
    pki: &Pki,
    to: Dial,
    impairment: &LinkImpairment,
) -> anyhow::Result<(RawSession, Option<ImpairmentHandle>)> {
    let (endpoint, handle) = pki
        .identity("operator")?
        .endpoint_impaired(SocketAddr::from(([127, 0, 0, 1], 0)), impairment)?;
    let session = drive::open(&endpoint, &to, Role::Controller, "operator").await?;
    Ok((RawSession::from_session(session, endpoint), handle))
}

/// What a held session saw in one window of time.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    feedback: u64,
    max_seq: Option<u64>,
    applied: Option<u64>,
}

/// What a held session saw.
#[derive(Debug)]
struct Held {
    windows: Vec<Window>,
    commands_sent: u64,
    feedback: u64,
    first_seq: Option<u64>,
    last: Option<Feedback>,
    /// Command → feedback round trips without the robot's hold (ms).
    rtt_ms: Vec<f64>,
    open: bool,
}

impl std::fmt::Display for Held {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let windows: Vec<String> = self
            .windows
            .iter()
            .map(|w| format!("{}fb/seq {:?}/applied {:?}", w.feedback, w.max_seq, w.applied))
            .collect();
        write!(
            f,
            "{} commands sent, {} feedback, loss up {:.3} down {:.3}, RTT p50 {:.1} ms over {} samples, {}; windows [{}]",
            self.commands_sent,
            self.feedback,
            self.loss_up(),
            self.loss_down(),
            self.rtt_p50_ms(),
            self.rtt_ms.len(),
            if self.open { "open" } else { "closed" },
            windows.join(", ")
        )
    }
}

impl Held {
    /// Feedback lost: gaps in its seq.
    fn loss_down(&self) -> f64 {
        match self.down_samples() {
            0 => f64::NAN,
            n => 1.0 - self.feedback as f64 / n as f64,
        }
    }

    /// Feedback the robot sent between the first and the last received.
    fn down_samples(&self) -> u64 {
        match (self.first_seq, self.last.as_ref()) {
            (Some(first), Some(last)) if last.seq > first => last.seq - first + 1,
            _ => 0,
        }
    }

    /// Commands lost: those the robot handled (applied, or refused as late
    /// on a loaded machine: they arrived) against the newest seq it echoed
    /// (seqs start at 1).
    fn loss_up(&self) -> f64 {
        match (self.up_samples(), self.last.as_ref()) {
            (0, _) | (_, None) => f64::NAN,
            (n, Some(f)) => 1.0 - (f.counters.commands_applied + f.counters.commands_rejected) as f64 / n as f64,
        }
    }

    /// Commands sent up to the newest one the robot echoed.
    fn up_samples(&self) -> u64 {
        self.last.as_ref().and_then(|f| f.echo).map_or(0, |e| e.seq)
    }

    fn rtt_p50_ms(&self) -> f64 {
        let mut v = self.rtt_ms.clone();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    }

    /// Every window had feedback, a newer feedback seq and more commands
    /// applied than the one before.
    fn assert_alive_throughout(&self) {
        assert!(self.open, "the connection closed: {self}");
        let mut prev = Window::default();
        for (i, w) in self.windows.iter().enumerate() {
            assert!(w.feedback > 0, "no feedback in window {i}: {self}");
            assert!(w.max_seq > prev.max_seq, "feedback seq stalled in window {i}: {self}");
            assert!(w.applied > prev.applied, "no command applied in window {i}: {self}");
            prev = *w;
        }
    }
}

/// Drives `raw` gently forward for `duration`, a command every
/// [`COMMAND_PERIOD`], recording the feedback in windows of `window`.
async fn hold(raw: &RawSession, duration: Duration, window: Duration) -> anyhow::Result<Held> {
    let start = Instant::now();
    let windows = duration.as_secs_f64() / window.as_secs_f64();
    let mut held = Held {
        windows: vec![Window::default(); windows.ceil() as usize],
        commands_sent: 0,
        feedback: 0,
        first_seq: None,
        last: None,
        rtt_ms: Vec::new(),
        open: true,
    };
    let mut tick = tokio::time::interval(COMMAND_PERIOD);
    // After a stall, no burst of commands packed into one packet: each is
    // its own packet, so losses stay independent.
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let connection = &raw.session.connection;
    loop {
        tokio::select! {
            _ = tick.tick() => {
                if start.elapsed() >= duration {
                    break;
                }
                held.commands_sent += 1;
                raw.command(forward(held.commands_sent, micros(start.elapsed().as_secs_f64()), 0.2))?;
            }
            bytes = connection.read_datagram() => {
                let Ok(bytes) = bytes else {
                    held.open = false;
                    break;
                };
                let now = start.elapsed();
                let down::Datagram::Feedback(f) = codec::decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES)?;
                if let Some(e) = f.echo {
                    let rtt_us = micros(now.as_secs_f64()).saturating_sub(e.sent_at_us).saturating_sub(e.hold_us);
                    held.rtt_ms.push(rtt_us as f64 / 1e3);
                }
                let i = ((now.as_secs_f64() / window.as_secs_f64()) as usize).min(held.windows.len() - 1);
                let w = &mut held.windows[i];
                w.feedback += 1;
                w.max_seq = w.max_seq.max(Some(f.seq));
                w.applied = w.applied.max(Some(f.counters.commands_applied));
                held.feedback += 1;
                held.first_seq = Some(held.first_seq.map_or(f.seq, |s| s.min(f.seq)));
                if held.last.as_ref().is_none_or(|l| f.seq > l.seq) {
                    held.last = Some(f);
                }
            }
        }
    }
    held.open &= raw.is_open();
    Ok(held)
}

/// A model's loss: (lost fraction, packets offered).
fn loss_fraction(handle: &Option<ImpairmentHandle>, egress: bool) -> (f64, u64) {
    let stats = handle.as_ref().map(|h| h.stats());
    match stats.and_then(|s| if egress { s.egress } else { s.ingress }) {
        Some(s) if s.offered > 0 => (s.lost as f64 / s.offered as f64, s.offered),
        _ => (f64::NAN, 0),
    }
}

/// Asserts that `measured`, the fraction lost of `n` packets each lost with
/// probability `p`, is within 4 standard deviations of `p`: what `n`
/// supports, with a false failure about once in 15 000 runs.
fn assert_binomial(what: &str, measured: f64, p: f64, n: u64, context: &dyn std::fmt::Display) {
    assert!(n >= 100, "{what}: only {n} samples: {context}");
    let tolerance = 4.0 * (p * (1.0 - p) / n as f64).sqrt();
    assert!(
        (measured - p).abs() <= tolerance,
        "{what} {measured:.3} over {n} samples, not {p} ± {tolerance:.3}: {context}"
    );
}

/// (a) 30 % loss each way, both in the operator's socket: the session
/// handshakes, stays up for 10 s, and every 2 s feedback arrives and
/// commands are applied; the loss measured end to end is 30 % within what
/// its sample size allows (±0.13 for ~190 commands, ±0.08 for ~480
/// feedbacks).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_survives_30_percent_loss_each_way() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = robot(&pki, |_| {})?;
    let impairment = LinkImpairment::operator(spec("loss 30%"), spec("loss 30%"), 7);
    let (raw, handle) = open_impaired(&pki, dial(&robot), &impairment).await?;
    let held = hold(&raw, Duration::from_secs(10), Duration::from_secs(2)).await?;
    eprintln!("held: {held}");
    raw.close();
    robot.shutdown().await.expect("loop ran");

    held.assert_alive_throughout();
    // 20 commands and 50 feedbacks a second, each its own packet, each
    // lost at random with p = 0.3.
    assert_binomial("uplink loss", held.loss_up(), 0.3, held.up_samples(), &held);
    assert_binomial("downlink loss", held.loss_down(), 0.3, held.down_samples(), &held);
    // The models saw every QUIC packet (acks and keep-alives too).
    let stats = handle.as_ref().map(|h| h.stats()).expect("impaired");
    eprintln!("impairment: {stats}");
    let ((model_up, n_up), (model_down, n_down)) = (loss_fraction(&handle, true), loss_fraction(&handle, false));
    assert_binomial("egress model loss", model_up, 0.3, n_up, &stats);
    assert_binomial("ingress model loss", model_down, 0.3, n_down, &stats);
    Ok(())
}

/// (b) 250 ms each way, on the robot's socket for down and the operator's
/// for up (both `--netem-*` paths): the session lives for 10 s and the
/// round trip is the 500 ms the two delays add up to.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_holds_a_500_ms_round_trip() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = robot(&pki, |c| c.netem_down = Some("delay 250ms".into()))?;
    assert!(
        robot.impairment.is_some(),
        "the robot's --netem-down made no impairment"
    );
    let impairment = LinkImpairment::operator(spec("delay 250ms"), NetemSpec::none(), 7);
    let (raw, handle) = open_impaired(&pki, dial(&robot), &impairment).await?;
    let held = hold(&raw, Duration::from_secs(10), Duration::from_secs(2)).await?;
    eprintln!("held: {held}");
    let quinn_rtt = raw.session.connection.rtt();
    eprintln!("quinn's RTT: {quinn_rtt:?}");
    raw.close();
    let robot_stats = robot.impairment.clone();
    robot.shutdown().await.expect("loop ran");

    held.assert_alive_throughout();
    // 500 ms of model delay plus processing; 100 ms of margin for a
    // loaded machine (the median ignores the odd stall).
    let p50 = held.rtt_p50_ms();
    assert!((480.0..600.0).contains(&p50), "RTT p50 {p50:.1} ms: {held}");
    assert!(
        (Duration::from_millis(480)..Duration::from_millis(700)).contains(&quinn_rtt),
        "quinn's RTT {quinn_rtt:?}"
    );
    // Delay loses nothing (2 % for the commands and feedback in flight at
    // either end of the window).
    assert!(held.loss_down() < 0.02 && held.loss_up() < 0.02, "{held}");
    let op = handle.map(|h| h.stats()).expect("impaired");
    let rb = robot_stats.map(|h| h.stats()).expect("impaired");
    assert!(
        op.ingress.is_none() && rb.ingress.is_none(),
        "only egress was impaired: {op} / {rb}"
    );
    // Every command and every feedback went through an egress model, each
    // in its own packet but for the odd two sent at once.
    let applied = held.last.as_ref().map_or(0, |f| f.counters.commands_applied);
    assert!(
        op.egress.is_some_and(|s| s.delivered as f64 >= 0.9 * applied as f64),
        "{applied} commands applied: {op}"
    );
    assert!(
        rb.egress
            .is_some_and(|s| s.delivered as f64 >= 0.9 * held.feedback as f64),
        "{} feedback received: {rb}",
        held.feedback
    );
    Ok(())
}

/// (c) Through the relay: the operator dials the relay, which relays to the
/// robot with 20 ms each way; the session works and the relay counts the
/// packets of both directions in one mapping.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_runs_through_the_relay_and_it_counts_both_ways() -> anyhow::Result<()> {
    let pki = Pki::new()?;
    let robot = robot(&pki, |_| {})?;
    let robot_addr = robot.local_addr.expect("the test robot listens");
    let listen = tokio::net::UdpSocket::bind("127.0.0.1:0").await?;
    let relay_addr = listen.local_addr()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let config = RelayConfig {
        up: spec("delay 20ms"),
        down: spec("delay 20ms"),
        seed: 5,
        ..RelayConfig::default()
    };
    let relay = tokio::spawn(teleop_protocol::relay::udp::run(listen, robot_addr, config, async {
        let _ = stopped.await;
    }));
    let to = Dial::Connect {
        addr: relay_addr,
        server_name: "robot".into(),
    };
    let (raw, handle) = open_impaired(&pki, to, &LinkImpairment::none()).await?;
    assert!(handle.is_none(), "no impairment, no wrapper");
    let held = hold(&raw, Duration::from_secs(5), Duration::from_secs(1)).await?;
    eprintln!("held: {held}");
    raw.close();
    robot.shutdown().await.expect("loop ran");
    let _ = stop.send(());
    let report = relay.await??;
    eprintln!("relay: {report:?}");

    held.assert_alive_throughout();
    let p50 = held.rtt_p50_ms();
    assert!(
        (38.0..100.0).contains(&p50),
        "RTT p50 {p50:.1} ms through 2 × 20 ms: {held}"
    );
    assert!(held.loss_down() < 0.02 && held.loss_up() < 0.02, "{held}");
    let r = &report.relay;
    assert_eq!(r.mappings_opened, 1, "{report:?}");
    // 20 commands and 50 feedbacks a second, each its own packet but for
    // the odd two sent at once.
    assert!(
        r.up.delivered as f64 >= 0.9 * held.commands_sent as f64,
        "{} commands: {report:?}",
        held.commands_sent
    );
    assert!(
        r.down.delivered as f64 >= 0.9 * held.feedback as f64,
        "{} feedback: {report:?}",
        held.feedback
    );
    assert_eq!((report.send_dropped, report.send_failed), (0, 0), "{report:?}");
    Ok(())
}

/// A bad spec is refused by both binaries' configurations, naming the
/// field and the token, without a panic.
#[test]
fn bad_specs_are_refused_naming_the_field_and_the_token() {
    let e = DriveConfig {
        connect: Some("127.0.0.1:4433".parse().unwrap()),
        netem_up: Some("delay 40ms wobble 3".into()),
        ..DriveConfig::default()
    }
    .settle()
    .expect_err("`wobble` is no netem keyword")
    .to_string();
    eprintln!("{e}");
    assert!(e.contains("netem_up") && e.contains("wobble"), "{e}");
    let e = ServeConfig {
        netem_down: Some("delay 40ms wobble 3".into()),
        ..ServeConfig::default()
    }
    .settle()
    .expect_err("`wobble` is no netem keyword")
    .to_string();
    assert!(e.contains("netem_down") && e.contains("wobble"), "{e}");
}
