//! `netem-relay`: a UDP relay for QUIC that impairs each direction with a
//! netem spec. Clients send to `--listen`; each client address gets its own
//! socket towards `--upstream`. On Ctrl-C or SIGTERM it prints its counts as
//! JSON (and writes them to `--report`). The relay itself is
//! `teleop_protocol::relay`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use teleop_protocol::netem::NetemSpec;
use teleop_protocol::relay::RelayConfig;
use teleop_protocol::relay::udp;

#[derive(Parser)]
#[command(
    version,
    about = "A UDP relay that impairs each direction as Linux netem would",
    after_help = "Example: netem-relay --listen 0.0.0.0:4434 --upstream 10.0.0.2:4433 \
                  --up \"delay 40ms 5ms loss 1%\" --down \"delay 40ms 5ms loss 1%\""
)]
struct Args {
    /// Address clients send to.
    #[arg(long)]
    listen: std::net::SocketAddr,
    /// Address every client's packets are relayed to.
    #[arg(long)]
    upstream: std::net::SocketAddr,
    /// Impairment of client → upstream packets (a netem spec) [default: none].
    #[arg(long, value_name = "SPEC")]
    up: Option<String>,
    /// Impairment of upstream → client packets (a netem spec) [default: none].
    #[arg(long, value_name = "SPEC")]
    down: Option<String>,
    /// Seed of every mapping's models.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A client mapping with no packet from its client for this long expires (s).
    #[arg(long, default_value_t = 30.0)]
    idle_timeout_s: f64,
    /// Also write the counts (JSON) to this file at exit.
    #[arg(long)]
    report: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .init();
    let config = match settle(&args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&args, config) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The relay's configuration from the flags, or what is wrong with them.
fn settle(args: &Args) -> Result<RelayConfig, String> {
    let spec = |flag: &str, text: &Option<String>| match text {
        None => Ok(NetemSpec::none()),
        Some(text) => NetemSpec::load(text).map_err(|e| format!("{flag}: {e}")),
    };
    if !(args.idle_timeout_s.is_finite() && args.idle_timeout_s > 0.0) {
        return Err("--idle-timeout-s: must be a positive number of seconds".into());
    }
    Ok(RelayConfig {
        up: spec("--up", &args.up)?,
        down: spec("--down", &args.down)?,
        seed: args.seed,
        idle_timeout_s: args.idle_timeout_s,
        ..RelayConfig::default()
    })
}

fn run(args: &Args, config: RelayConfig) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(async {
        let listen = tokio::net::UdpSocket::bind(args.listen)
            .await
            .with_context(|| format!("cannot bind UDP {}", args.listen))?;
        let mut terminate = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("cannot wait for SIGTERM")?;
        let bound = listen.local_addr().unwrap_or(args.listen);
        tracing::info!(
            listen = %bound,
            upstream = %args.upstream,
            up = %config.up,
            down = %config.down,
            seed = config.seed,
            "relaying"
        );
        let shutdown = async move {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = terminate.recv() => {}
            }
        };
        udp::run(listen, args.upstream, config, shutdown)
            .await
            .context("relay failed")
    })?;
    let json = serde_json::to_string_pretty(&report).context("encoding the report")?;
    println!("{json}");
    if let Some(path) = &args.report {
        std::fs::write(path, &json).with_context(|| format!("cannot write the report to {}", path.display()))?;
    }
    tracing::info!(
        up_delivered = report.relay.up.delivered,
        down_delivered = report.relay.down.delivered,
        "relay stopped"
    );
    Ok(())
}
