//! The `operator-station` command line.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use clap::{Parser, Subcommand};
use operator_station::config::DriveConfig;
use operator_station::demo::{self, DemoOptions};
use operator_station::devices::DeviceConfigs;
use operator_station::devices::evdev;
use operator_station::devices::force::{FfEffect, ForceKind};
use operator_station::devices::listing;
use operator_station::devices::serial;
use operator_station::drive::{DriveOptions, drive_impaired};
use operator_station::haptics::TerminalIndicator;
use operator_station::input;
use operator_station::view::SharedView;
use operator_station::web::{self, Dashboard};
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
    /// List the input devices (joysticks, gamepads …) with their axes,
    /// buttons and force feedback, or calibrate one.
    Devices(DevicesArgs),
    /// Play a force on a joystick (or rumble a gamepad) to check force
    /// output, then stop and erase it.
    TestForce(TestForceArgs),
    /// Summarise a recording (`--record FILE.mcap`) and plot it.
    Replay(ReplayArgs),
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// The recording (MCAP).
    file: PathBuf,
    /// Write fig19.svg (X_m, velocities, F_b against time) and
    /// trajectory.svg (path, obstacles, collision vectors) into this folder.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct DevicesArgs {
    /// Record this device's axis ranges and rest points while you move the
    /// stick, then print a [joystick] snippet (NAME or PATH, as in `--input evdev:…`).
    #[arg(long, value_name = "DEVICE")]
    calibrate: Option<String>,
    /// How long to record for --calibrate (s).
    #[arg(long, default_value_t = 10.0, value_parser = positive_seconds)]
    seconds: f64,
    /// A drive configuration whose [joystick] table names the axes to calibrate.
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct TestForceArgs {
    /// The device: NAME (exact, or part of it) or PATH, as in `--input
    /// evdev:…`, or `serial:PATH` for the seed's serial haptic joystick.
    device: String,
    /// Direction of the force on the stick (degrees): 0 forward (away from
    /// you), 90 left, 180 back, 270 right.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = finite)]
    direction: f64,
    /// Strength, 0…1 of the device's full force (times force_gain).
    #[arg(long, default_value_t = 0.5, value_parser = unit_level)]
    level: f64,
    /// How long to play it (s, at most 60).
    #[arg(long, default_value_t = 2.0, value_parser = positive_seconds)]
    seconds: f64,
    /// A drive configuration whose [joystick] table sets force mode, gain and
    /// inversion ([serial_joystick] for a `serial:` device).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Stick source: `keyboard`, `evdev:NAME_OR_PATH` (a joystick or
    /// gamepad, see `devices`), `serial:PORT` (the seed's serial haptic
    /// joystick), `route` (the scenario's route, no human),
    /// `model:careful|steady|hasty` (a simulated person with a narrow,
    /// delayed camera), `script:FILE.csv` (timed stick positions) or
    /// `route:SCENARIO.toml`, or `web` (the dashboard's keys and gamepad
    /// alone; with `--ui web` any other input is merged with the dashboard).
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
    /// The simulated robot's base: `sim` (the plant directly) or `sim-can`
    /// (the same plant behind the CAN frame map, driven by the CAN backend).
    #[arg(long, default_value = "sim", value_parser = ["sim", "sim-can"])]
    backend: String,
    /// End after this many seconds.
    #[arg(long)]
    time_limit: Option<f64>,
    /// Write the demo's outcome (operator and robot reports) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// No live status line.
    #[arg(long)]
    quiet: bool,
    /// A drive configuration whose [joystick] table to use with `--input
    /// evdev:…` ([serial_joystick] with `--input serial:…`).
    #[arg(long)]
    joystick_config: Option<PathBuf>,
    /// The operator's dashboard in a browser: `web` (at --web-listen) or `none`.
    #[arg(long, default_value = "web", value_parser = ["web", "none"])]
    ui: String,
    /// Where the dashboard listens (port 0: any free one). Beyond loopback,
    /// anyone who reaches it can drive the robot.
    #[arg(long, default_value = "127.0.0.1:8080")]
    web_listen: SocketAddr,
    /// Record both the robot's and the operator's topics to this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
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
    /// The operator's dashboard in a browser: `web` (at --web-listen) or
    /// `none`. With `web`, `--input web` drives from the dashboard alone.
    #[arg(long, default_value = "none", value_parser = ["web", "none"])]
    ui: String,
    /// Where the dashboard listens (port 0: any free one). Beyond loopback,
    /// anyone who reaches it can drive the robot.
    #[arg(long, default_value = "127.0.0.1:8080")]
    web_listen: SocketAddr,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let quiet = match &cli.command {
        Command::Demo(a) => a.quiet,
        Command::Drive(a) => a.quiet,
        Command::Devices(_) | Command::TestForce(_) | Command::Replay(_) => false,
    };
    init_logging(&cli.log_format, if quiet { "info" } else { "warn" }, !quiet);
    // The device commands and replay need no runtime.
    let device_result = match &cli.command {
        Command::Devices(args) => Some(devices_command(args)),
        Command::TestForce(args) => Some(test_force_command(args).map(|()| ExitCode::SUCCESS)),
        Command::Replay(args) => Some(replay_command(args).map(|()| ExitCode::SUCCESS)),
        _ => None,
    };
    if let Some(result) = device_result {
        return result.unwrap_or_else(|e| {
            eprintln!("error: {}", causes(&e));
            ExitCode::from(2)
        });
    }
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
            // Handled above.
            Command::Devices(_) | Command::TestForce(_) | Command::Replay(_) => Ok(()),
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
    let devices = device_configs(args.joystick_config.as_deref())?;
    let outcome = demo::run(DemoOptions {
        robot: ServeConfig {
            scenario: args.scenario,
            method: args.method,
            profile: args.profile,
            backend: Some(args.backend),
            ..ServeConfig::default()
        },
        input: args.input,
        status_line: !args.quiet,
        time_limit_s: args.time_limit,
        devices,
        interrupt: Some(interrupt_flag()),
        web_listen: (args.ui == "web").then_some(args.web_listen),
        record: args.record,
    })
    .await?;
    if let Some(stats) = &outcome.record {
        eprintln!("{stats}");
    }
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
    // The input first: a missing joystick is said before any network setup.
    let dashboard = (args.ui == "web").then(Dashboard::new);
    let opened = web::input::open(&settings.input, dashboard.as_ref(), |spec| {
        input::open_with_haptics(spec, None, &settings.devices)
    })?;
    let source = Box::new(input::Interruptible::new(opened.input, interrupt_flag()));
    let haptic = opened.haptic.unwrap_or_else(|| Box::new(TerminalIndicator::default()));
    let identity = Identity::load(&settings.certs, &settings.name)?;
    let role = if settings.observe {
        Role::Observer
    } else {
        Role::Controller
    };
    let _server = match &dashboard {
        Some(d) => Some(web::start(args.web_listen, d.clone()).await?),
        None => None,
    };
    let recorder = match &settings.record {
        Some(path) => Some(teleop_record::Recorder::create(path, Default::default())?),
        None => None,
    };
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
            haptic,
            haptics: settings.haptics,
            status_line: !args.quiet,
            time_limit_s: settings.time_limit_s,
            delay_shaping: settings.delay_shaping,
            view: SharedView::default(),
            dashboard,
            record: recorder.clone(),
        },
        impairment,
    )
    .await;
    let record = recorder.map(|r| r.finish());
    if let Some(stats) = &record {
        eprintln!("{stats}");
    }
    let stats = handle.map(|h| h.stats());
    if let Some(s) = &stats {
        // Egress is up, ingress down, on the operator station.
        tracing::warn!(stats = %s, "link impairment (egress = up, ingress = down)");
    }
    let mut json = serde_json::to_value(report?)?;
    if let (Some(s), Some(fields)) = (stats, json.as_object_mut()) {
        fields.insert("impairment".into(), serde_json::to_value(s)?);
    }
    if let (Some(r), Some(fields)) = (record, json.as_object_mut()) {
        fields.insert("record".into(), serde_json::to_value(r)?);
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

/// A flag that the first Ctrl-C sets (the session then ends cleanly: force
/// released, robot braked) and a second one turns into an exit.
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            tracing::warn!("Ctrl-C: ending the session (press again to exit at once)");
            set.store(true, Ordering::Relaxed);
            if tokio::signal::ctrl_c().await.is_ok() {
                std::process::exit(130);
            }
        }
    });
    flag
}

/// The [joystick] and [serial_joystick] tables of a drive configuration
/// file, checked, or the defaults.
fn device_configs(path: Option<&std::path::Path>) -> anyhow::Result<DeviceConfigs> {
    let Some(path) = path else {
        return Ok(DeviceConfigs::default());
    };
    let file = DriveConfig::load(path)?;
    let joystick = file.joystick.unwrap_or_default();
    evdev::check_config(&joystick).with_context(|| format!("{}", path.display()))?;
    let serial = file.serial_joystick.unwrap_or_default();
    serial.validate().with_context(|| format!("{}", path.display()))?;
    Ok(DeviceConfigs { joystick, serial })
}

/// `devices`: the listing (exit 1 when there is nothing to list), or a calibration.
fn devices_command(args: &DevicesArgs) -> anyhow::Result<ExitCode> {
    if let Some(device) = &args.calibrate {
        let config = device_configs(args.config.as_deref())?.joystick;
        let snippet = evdev::calibrate(device, &config, args.seconds, &mut |text| eprintln!("{text}"))?;
        println!("{snippet}");
        eprintln!("Paste this into the drive configuration (see deploy/operator.toml).");
        return Ok(ExitCode::SUCCESS);
    }
    let list = evdev::list_devices();
    let ports = serial::list_ports();
    if list.devices.is_empty() {
        eprintln!("{}", listing::no_devices_message(list.dir_exists));
    }
    for device in &list.devices {
        println!("{device}");
    }
    if !list.devices.is_empty() {
        println!(
            "Drive with one: --input evdev:PATH or --input \"evdev:NAME\"; check its force with `operator-station test-force NAME`."
        );
    }
    if ports.is_empty() {
        eprintln!(
            "No USB serial ports either: the seed's serial haptic joystick shows up as /dev/ttyACM* or /dev/ttyUSB* \
             (on a UART, give its path: --input serial:/dev/ttyAMA0)."
        );
    } else {
        println!("USB serial ports (the seed's haptic joystick: --input serial:PATH, test-force serial:PATH):");
        for (path, what) in &ports {
            println!("  {path}  {what}");
        }
    }
    Ok(if list.devices.is_empty() && ports.is_empty() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `test-force`: plays, stops, erases, and says what it did.
fn test_force_command(args: &TestForceArgs) -> anyhow::Result<()> {
    let configs = device_configs(args.config.as_deref())?;
    if let Some(path) = args.device.strip_prefix("serial:") {
        eprintln!(
            "Pushing the stick of {path} for {:.1} s: hold it lightly.",
            args.seconds
        );
        let r = serial::test_force(
            std::path::Path::new(path),
            &configs.serial,
            args.direction,
            args.level,
            args.seconds,
        )?;
        println!(
            "{path} (firmware {}): sent duty x {} y {} ‰ for {:.1} s, then {} ‰; {} corrupt frames from the device.",
            r.firmware, r.duty[0], r.duty[1], args.seconds, r.final_duty[0], r.corrupt_frames
        );
        if r.final_duty != [0, 0] {
            anyhow::bail!("{path}: the release (zero duty) was not sent; unplug the joystick");
        }
        return Ok(());
    }
    let config = configs.joystick;
    let spec = evdev::ForceTestSpec {
        direction_deg: args.direction,
        level: args.level,
        seconds: args.seconds,
    };
    let r = evdev::test_force(&args.device, &config, spec, &mut |name| {
        eprintln!(
            "Playing a force on `{name}` for {:.1} s: hold the stick lightly.",
            args.seconds
        )
    })?;
    let what = match (r.kind, r.effect) {
        (ForceKind::Constant, FfEffect::Constant { direction, level }) => format!(
            "a constant force (FF_CONSTANT) towards {:.0}° (0 forward, 90 left) = kernel direction {direction:#06x}, \
             level {level} of 32767",
            args.direction.rem_euclid(360.0)
        ),
        (_, FfEffect::Rumble { strong, weak }) => {
            format!("rumble (FF_RUMBLE, the device has no constant force): strong {strong}, weak {weak} of 65535")
        }
        (kind, effect) => format!("{kind:?} {effect:?}"),
    };
    println!(
        "`{}` ({}): played {what} for {:.1} s in {} updates; {} and erased it.",
        r.device,
        r.path.display(),
        r.seconds,
        r.stats.sets,
        if r.stats.stops > 0 {
            "stopped"
        } else {
            "never started, so nothing to stop,"
        },
    );
    if !r.stats.errors.is_empty() {
        anyhow::bail!(
            "force output failed on {}: {}",
            r.path.display(),
            r.stats.errors.join("; ")
        );
    }
    if args.direction.rem_euclid(360.0) == 0.0 && r.kind == ForceKind::Constant {
        println!(
            "The stick should have been pushed forward (away from you). If it was pulled back, set \
             invert_force_forward = true in [joystick]; likewise left (--direction 90) with invert_force_left."
        );
    }
    Ok(())
}

/// `replay`: the summary (text or JSON on stdout) and, with `--plots`, the
/// two plots, whose paths are printed (on stderr with `--json`, so that
/// stdout stays JSON).
fn replay_command(args: &ReplayArgs) -> anyhow::Result<()> {
    let replay = operator_station::replay::open(&args.file)?;
    let mut notes = Vec::new();
    if let Some(dir) = &args.plots {
        for path in replay.write_plots(dir)? {
            notes.push(format!("wrote {}", path.display()));
        }
        notes.extend(replay.plot_notes().into_iter().map(|n| format!("note: {n}")));
    }
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    let printed = if args.json {
        replay.warnings.iter().for_each(|w| eprintln!("warning: {w}"));
        notes.iter().for_each(|n| eprintln!("{n}"));
        writeln!(stdout, "{}", serde_json::to_string_pretty(&replay)?)
    } else {
        write!(stdout, "{replay}").and_then(|()| notes.iter().try_for_each(|n| writeln!(stdout, "{n}")))
    };
    match printed {
        // `replay FILE | head` closes the pipe early: not an error.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("cannot write the summary to stdout"),
        _ => Ok(()),
    }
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

/// A finite number, for angles.
fn finite(text: &str) -> Result<f64, String> {
    text.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("`{text}` is not a finite number"))
}

/// A duration in seconds: finite and positive.
fn positive_seconds(text: &str) -> Result<f64, String> {
    let v = finite(text)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("`{text}` is not a positive number of seconds"))
    }
}

/// A force level, 0…1 of full scale.
fn unit_level(text: &str) -> Result<f64, String> {
    let v = finite(text)?;
    if (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "level {v} is outside 0…1 (a fraction of the device's full force)"
        ))
    }
}
