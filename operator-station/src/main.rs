//! The `operator-station` command line.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use operator_station::config::DriveConfig;
use operator_station::demo::{self, DemoOptions};
use operator_station::drive::{DriveOptions, drive_impaired};
use operator_station::haptics::TerminalIndicator;
use operator_station::input;
use robot_daemon::serve::config::ServeConfig;
use teleop_protocol::Role;
use teleop_protocol::netem::NetemSpec;
use teleop_protocol::quic::Identity;

#[derive(Parser)]
#[command(version, about = "The operator side of force-reflective teleoperation")]
struct Cli {
    /// Log lines as `text` or `json`; levels come from RUST_LOG (default warn
    /// while a status line is shown, info otherwise).
    #[arg(long, global = true, default_value = "text", value_parser = ["text", "json"])]
    log_format: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Drive a simulated robot in this process over loopback QUIC: the main job, nothing to set up.
    Demo(DemoArgs),
    /// Drive (or observe) a robot daemon over QUIC.
    Drive(Box<DriveArgs>),
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Stick source: `keyboard`, `route` (the scenario's route, no human),
    /// `model:careful|steady|hasty` (a simulated person with a narrow,
    /// delayed camera), `script:FILE.csv` (timed stick positions) or
    /// `route:SCENARIO.toml`.
    #[arg(long, default_value = "keyboard")]
    input: String,
    /// Scenario for the simulated robot [default: the built-in cluttered room].
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Avoidance method [default: collision-vector].
    #[arg(long)]
    method: Option<String>,
    /// Loop periods, gains and limits: `default` or `paper`.
    #[arg(long)]
    profile: Option<String>,
    /// End after this many seconds.
    #[arg(long)]
    time_limit: Option<f64>,
    /// Write the demo's outcome (operator and robot reports) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// No live status line.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
struct DriveArgs {
    /// Configuration file (TOML); flags override its fields. See deploy/operator.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    flags: DriveConfig,
    /// Write the session report (commands, feedback, RTT, loss, watchdog time, peak force) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// No live status line.
    #[arg(long)]
    quiet: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let quiet = match &cli.command {
        Command::Demo(a) => a.quiet,
        Command::Drive(a) => a.quiet,
    };
    init_logging(&cli.log_format, if quiet { "info" } else { "warn" }, !quiet);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Command::Demo(args) => demo_command(args).await,
            Command::Drive(args) => drive_command(*args).await,
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", causes(&e));
            ExitCode::from(2)
        }
    }
}

async fn demo_command(args: DemoArgs) -> anyhow::Result<()> {
    let outcome = demo::run(DemoOptions {
        robot: ServeConfig {
            scenario: args.scenario,
            method: args.method,
            profile: args.profile,
            ..ServeConfig::default()
        },
        input: args.input,
        status_line: !args.quiet,
        time_limit_s: args.time_limit,
    })
    .await?;
    let json = serde_json::to_string_pretty(&outcome)?;
    if let Some(path) = &args.report {
        std::fs::write(path, &json).with_context(|| format!("cannot write the report to {}", path.display()))?;
    }
    let o = &outcome.operator;
    println!(
        "{}: {} ({:.2} m from the goal), {} contacts, {} commands, {} feedback, RTT p50 {:.2} ms p99 {:.2} ms, peak F_b {:.1} N",
        outcome.scenario,
        if outcome.reached_goal {
            "reached the goal"
        } else {
            "did not reach the goal"
        },
        outcome.distance_to_goal_m,
        o.contacts,
        o.commands_sent,
        o.feedback_received,
        o.rtt_ms.p50,
        o.rtt_ms.p99,
        o.peak_force_n,
    );
    Ok(())
}

async fn drive_command(args: DriveArgs) -> anyhow::Result<()> {
    let file = match &args.config {
        Some(path) => DriveConfig::load(path)?,
        None => DriveConfig::default(),
    };
    let settings = file.overridden_by(args.flags).settle()?;
    let identity = Identity::load(&settings.certs, &settings.name)?;
    let role = if settings.observe {
        Role::Observer
    } else {
        Role::Controller
    };
    let source = input::open(&settings.input, None)?;
    let impairment = &settings.impairment;
    if !impairment.is_none() {
        let spec = |s: &NetemSpec| if s.is_none() { "none".to_owned() } else { s.to_string() };
        tracing::warn!(
            up = %spec(&impairment.egress),
            down = %spec(&impairment.ingress),
            seed = impairment.seed,
            "the link is impaired in this process (--netem-up/--netem-down)"
        );
    }
    let (report, handle) = drive_impaired(
        DriveOptions {
            dial: settings.dial,
            identity,
            client_name: settings.name.clone(),
            role,
            input: source,
            haptic: Box::new(TerminalIndicator::default()),
            haptics: settings.haptics,
            status_line: !args.quiet,
            time_limit_s: settings.time_limit_s,
            delay_shaping: settings.delay_shaping,
        },
        impairment,
    )
    .await;
    let stats = handle.map(|h| h.stats());
    if let Some(s) = &stats {
        // Egress is up, ingress down, on the operator station.
        tracing::warn!(stats = %s, "link impairment (egress = up, ingress = down)");
    }
    let mut json = serde_json::to_value(report?)?;
    if let (Some(s), Some(fields)) = (stats, json.as_object_mut()) {
        fields.insert("impairment".into(), serde_json::to_value(s)?);
    }
    let json = serde_json::to_string_pretty(&json)?;
    match &args.report {
        Some(path) => {
            std::fs::write(path, &json).with_context(|| format!("cannot write the report to {}", path.display()))?
        }
        None => println!("{json}"),
    }
    Ok(())
}

/// Logs to stderr, levels from RUST_LOG (else `default`), as text or JSON;
/// around a status line on a terminal, through [`StatusSafe`].
fn init_logging(format: &str, default: &str, status_line: bool) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let terminal = std::io::stderr().is_terminal();
    let status_safe = status_line && terminal;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(terminal)
        .with_writer(move || StatusSafe {
            stderr: std::io::stderr(),
            active: status_safe,
        });
    if format == "json" {
        builder.json().init();
    } else {
        builder.init();
    }
}

/// Stderr for log lines that share the terminal with the status line:
/// clears the status line first, and ends lines with CR LF, which a
/// terminal in raw mode (keyboard input) needs to return to column 0.
struct StatusSafe {
    stderr: std::io::Stderr,
    active: bool,
}

impl std::io::Write for StatusSafe {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if !self.active {
            return self.stderr.write(buf);
        }
        let mut out = Vec::with_capacity(buf.len() + 8);
        out.extend_from_slice(b"\r\x1b[K");
        for &b in buf {
            if b == b'\n' {
                out.push(b'\r');
            }
            out.push(b);
        }
        self.stderr.write_all(&out)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.stderr.flush()
    }
}

/// The error and its causes on one line, skipping a cause whose text the
/// message before it already includes (our errors name their source).
fn causes(e: &anyhow::Error) -> String {
    let mut line = e.to_string();
    let mut last = line.clone();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !last.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
        last = text;
    }
    line
}
