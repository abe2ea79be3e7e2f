//! The `robot-daemon` command line.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};
use robot_daemon::core::avoidance::METHODS;
use robot_daemon::core::profile::Profile;
use robot_daemon::serve::{self, config::ServeConfig};
use robot_daemon::simulate::{self, SimConfig, SimOutcome};
use sim_robot::scenario::Scenario;

#[derive(Parser)]
#[command(version, about = "The robot side of force-reflective teleoperation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in closed loop on a virtual clock and print its metrics as JSON.
    Simulate(SimulateArgs),
    /// Run every scenario in a folder with every method and print Markdown tables.
    Compare(CompareArgs),
    /// Run the robot live: the control loop on the configured base, operators over QUIC.
    Serve(Box<ServeArgs>),
    /// Manage certificates.
    #[command(subcommand)]
    Certs(CertsCommand),
    /// Watch a CAN bus through the frame map (deploy/can-frame-map.md): every
    /// frame named and decoded, then each frame's rate against the map's.
    CanMonitor(CanMonitorArgs),
}

#[derive(clap::Args)]
struct CanMonitorArgs {
    /// The SocketCAN interface (it must be up: `ip link set can0 up type can bitrate 500000`).
    #[arg(long, default_value = "can0", conflicts_with = "sim")]
    interface: String,
    /// Watch the simulated CAN base (the built-in scenario, no master
    /// driving it) instead of an interface.
    #[arg(long)]
    sim: bool,
    /// How long to watch (s).
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Print only the summary, not every frame.
    #[arg(long)]
    summary_only: bool,
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Configuration file (TOML); flags override its fields. See deploy/robot.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    flags: ServeConfig,
    /// Log lines as `text` or `json`; levels come from RUST_LOG (default info).
    #[arg(long, default_value = "text", value_parser = ["text", "json"])]
    log_format: String,
}

#[derive(Subcommand)]
enum CertsCommand {
    /// Create a CA, the robot's certificate and one per operator, as PEM files.
    Init {
        /// Directory to create them in (must not hold a CA already).
        #[arg(long)]
        out: PathBuf,
        /// The robot's name: operators dial it by this name.
        #[arg(long, default_value = "robot")]
        robot_name: String,
        /// An operator to issue a certificate for (repeatable).
        #[arg(long = "operator", default_value = "operator")]
        operators: Vec<String>,
    },
}

#[derive(clap::Args)]
struct SimulateArgs {
    /// Scenario file (TOML), e.g. sim-robot/scenarios/fig11.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Avoidance method.
    #[arg(long, default_value = METHODS[0], value_parser = clap::builder::PossibleValuesParser::new(METHODS))]
    method: String,
    /// Loop periods, gains and limits.
    #[arg(long, default_value = Profile::NAMES[0], value_parser = clap::builder::PossibleValuesParser::new(Profile::NAMES))]
    profile: String,
    /// Noise seed (overrides the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Scripted operator speed in m/s (overrides the scenario's).
    #[arg(long, allow_negative_numbers = true)]
    speed: Option<f64>,
    /// Write one CSV row per servo period here.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// Write an SVG of the run here.
    #[arg(long)]
    plot: Option<PathBuf>,
}

#[derive(clap::Args)]
struct CompareArgs {
    /// Folder of scenario files.
    #[arg(long, default_value = "sim-robot/scenarios")]
    scenarios: PathBuf,
    /// Seeds per cell: 1..=N.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=1000))]
    seeds: u64,
    /// Operator speeds (m/s) for the arrivals table.
    #[arg(long, value_delimiter = ',', default_value = "0.15,0.3,0.6,1.0")]
    speeds: Vec<f64>,
    /// Loop periods, gains and limits.
    #[arg(long, default_value = Profile::NAMES[0], value_parser = clap::builder::PossibleValuesParser::new(Profile::NAMES))]
    profile: String,
    /// Write SVGs of fig11, fig12 and fig14 for every method (seed 1) here.
    #[arg(long)]
    plots: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => simulate_command(&args),
        Command::Compare(args) => compare_command(&args),
        Command::Serve(args) => serve_command(*args),
        Command::Certs(CertsCommand::Init {
            out,
            robot_name,
            operators,
        }) => certs_init(&out, &robot_name, &operators),
        Command::CanMonitor(args) => can_monitor_command(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(e)) => {
            eprintln!("error: {}", causes(&e));
            ExitCode::from(2)
        }
        Err(Failure::Other(e)) => {
            eprintln!("error: {}", causes(&e));
            ExitCode::FAILURE
        }
    }
}

/// Bad input (exit code 2) or anything else (exit code 1).
enum Failure {
    Input(anyhow::Error),
    Other(anyhow::Error),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Other(e)
    }
}

/// `can-monitor`: reads the bus without sending anything (the simulated
/// base is stepped on the real clock), printing each frame and a summary.
fn can_monitor_command(args: &CanMonitorArgs) -> Result<(), Failure> {
    use robot_daemon::can::SocketCanBus;
    use robot_daemon::can::monitor::Monitor;
    use robot_daemon::serve::config::BUILTIN_SCENARIO;
    use sim_robot::can_base::{CanBaseConfig, SimCanBase};
    use teleop_protocol::can::{CanBus, InProcessBus};

    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(Failure::Input(anyhow::anyhow!(
            "--seconds {} is not a positive number of seconds",
            args.seconds
        )));
    }
    let (mut bus, mut base): (Box<dyn CanBus>, Option<SimCanBase>) = if args.sim {
        let scenario =
            Scenario::parse(BUILTIN_SCENARIO, "built-in cluttered-room.toml").map_err(|e| Failure::Other(e.into()))?;
        let wire = InProcessBus::new();
        let base = SimCanBase::new(
            &scenario,
            scenario.seed,
            CanBaseConfig::default(),
            Box::new(wire.attach("sim-can base")),
        )
        .map_err(|e| Failure::Other(e.into()))?;
        (Box::new(wire.attach("monitor")), Some(base))
    } else {
        let bus = SocketCanBus::open(&args.interface).map_err(|e| Failure::Input(e.into()))?;
        (Box::new(bus), None)
    };
    eprintln!(
        "Watching {} for {:.1} s (sending nothing).",
        bus.describe(),
        args.seconds
    );
    use std::io::Write as _;
    let mut monitor = Monitor::new();
    let clock = Instant::now();
    let mut stdout = std::io::stdout().lock();
    while clock.elapsed().as_secs_f64() < args.seconds {
        let now_s = clock.elapsed().as_secs_f64();
        if let Some(base) = &mut base {
            base.step(now_s);
        }
        while let Some(event) = bus.try_recv() {
            let line = monitor.event(now_s, &event);
            if !args.summary_only {
                // A closed pipe (`| head`) ends the listing, not the watch.
                let _ = writeln!(stdout, "{line}");
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let _ = write!(stdout, "{}", monitor.summary(clock.elapsed().as_secs_f64()));
    Ok(())
}

fn serve_command(args: ServeArgs) -> Result<(), Failure> {
    init_logging(&args.log_format);
    let file = match &args.config {
        Some(path) => ServeConfig::load(path).map_err(|e| Failure::Input(e.into()))?,
        None => ServeConfig::default(),
    };
    let settings = file
        .overridden_by(args.flags)
        .settle()
        .map_err(|e| Failure::Input(e.into()))?;
    let identity = teleop_protocol::quic::Identity::load(&settings.certs, &settings.robot_name)
        .map_err(|e| Failure::Input(e.into()))?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(async {
        let backend = serve::backend(&settings).map_err(|e| Failure::Input(e.into()))?;
        let robot = serve::start(&settings, &identity, backend).map_err(|e| Failure::Input(e.into()))?;
        match (robot.local_addr, &settings.dial) {
            (Some(addr), _) => tracing::info!(%addr, "listening for operator stations"),
            (None, Some((addr, name))) => tracing::info!(%addr, %name, "dialling the operator station"),
            (None, None) => {}
        }
        serve::until_signal(robot).await.map_err(|e| Failure::Other(e.into()))
    })?;
    println!("{}", serde_json::to_string_pretty(&report).context("report")?);
    Ok(())
}

fn certs_init(out: &Path, robot_name: &str, operators: &[String]) -> Result<(), Failure> {
    let written = teleop_protocol::certs::init_dir(out, robot_name, operators).map_err(|e| Failure::Input(e.into()))?;
    for path in written {
        println!("{}", path.display());
    }
    eprintln!(
        "Copy ca.pem, {robot_name}.pem and {robot_name}.key to the robot, ca.pem and NAME.pem/NAME.key to each \
         operator station. Keep ca.key offline."
    );
    Ok(())
}

/// Logs to stderr, levels from RUST_LOG (default `info`), as text or JSON.
fn init_logging(format: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    if format == "json" {
        builder.json().init();
    } else {
        builder.init();
    }
}

fn load(path: &Path) -> Result<Scenario, Failure> {
    Scenario::load(path).map_err(|e| Failure::Input(e.into()))
}

fn run_timed(scenario: &Scenario, config: &SimConfig) -> Result<SimOutcome, Failure> {
    let started = Instant::now();
    let mut outcome = simulate::run(scenario, config).map_err(|e| Failure::Input(e.into()))?;
    outcome.report.wall_time_ms = started.elapsed().as_secs_f64() * 1e3;
    Ok(outcome)
}

fn simulate_command(args: &SimulateArgs) -> Result<(), Failure> {
    let scenario = load(&args.scenario)?;
    let config = SimConfig {
        method: args.method.clone(),
        profile: Profile::by_name(&args.profile).map_err(|e| Failure::Input(e.into()))?,
        seed: args.seed,
        speed_mps: args.speed,
    };
    let outcome = run_timed(&scenario, &config)?;
    if let Some(path) = &args.trace {
        write_trace(path, &outcome)?;
        eprintln!("trace written to {}", path.display());
    }
    if let Some(path) = &args.plot {
        write_plot(path, &scenario, &outcome)?;
        eprintln!("plot written to {}", path.display());
    }
    let json = serde_json::to_string_pretty(&outcome.report).context("encoding the report")?;
    println!("{json}");
    Ok(())
}

fn write_trace(path: &Path, outcome: &SimOutcome) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path).with_context(|| format!("creating trace file {}", path.display()))?;
    for row in &outcome.trace {
        w.serialize(row)
            .with_context(|| format!("writing trace file {}", path.display()))?;
    }
    w.flush()
        .with_context(|| format!("writing trace file {}", path.display()))?;
    Ok(())
}

fn write_plot(path: &Path, scenario: &Scenario, outcome: &SimOutcome) -> anyhow::Result<()> {
    let svg = simulate::plot_svg(scenario, outcome, 2.0).context("drawing the plot")?;
    std::fs::write(path, svg).with_context(|| format!("writing plot {}", path.display()))
}

fn compare_command(args: &CompareArgs) -> Result<(), Failure> {
    let profile = Profile::by_name(&args.profile).map_err(|e| Failure::Input(e.into()))?;
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&args.scenarios)
        .with_context(|| format!("reading scenario folder {}", args.scenarios.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    let scenarios = paths.iter().map(|p| load(p)).collect::<Result<Vec<_>, _>>()?;
    let seeds: Vec<u64> = (1..=args.seeds).collect();
    let config = |method: &str, seed: u64, speed: Option<f64>| SimConfig {
        method: method.to_owned(),
        profile: profile.clone(),
        seed: Some(seed),
        speed_mps: speed,
    };

    println!(
        "Profile `{}`, scenario speeds, seeds 1..={}. `arrived`: runs that reached the goal with no collision; `collisions`: contact onsets summed over seeds; `stalled`: runs; time to goal: median over runs that reached the goal; other columns: medians over seeds.\n",
        profile.name,
        seeds.len()
    );
    println!(
        "| scenario | method | arrived | collisions | min clearance (m) | time to goal (s) | path (m) | tracking RMSE (m) | stalled | oscillation (/m) | max F_b (N) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for (path, scenario) in paths.iter().zip(&scenarios) {
        for method in METHODS {
            let runs = seeds
                .iter()
                .map(|&s| run_timed(scenario, &config(method, s, None)).map(|o| o.report))
                .collect::<Result<Vec<_>, _>>()?;
            let arrived = runs.iter().filter(|r| r.reached_goal && r.collisions == 0).count();
            let med = |f: &dyn Fn(&simulate::SimReport) -> f64| median(runs.iter().map(f).collect());
            let time = median(runs.iter().filter_map(|r| r.time_to_goal_s).collect());
            println!(
                "| {} | {} | {}/{} | {} | {:.3} | {} | {:.2} | {:.3} | {}/{} | {:.2} | {:.1} |",
                path.file_stem()
                    .map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
                method,
                arrived,
                runs.len(),
                runs.iter().map(|r| r.collisions).sum::<u32>(),
                med(&|r| r.min_clearance_m),
                if time.is_nan() {
                    "—".to_owned()
                } else {
                    format!("{time:.1}")
                },
                med(&|r| r.path_length_m),
                med(&|r| r.tracking_rmse_m),
                runs.iter().filter(|r| r.stalled).count(),
                runs.len(),
                med(&|r| r.oscillation_index),
                med(&|r| r.max_feedback_force),
            );
        }
    }

    println!(
        "\nCollision-free arrivals over every scenario × {} seeds, by operator speed (profile `{}`):\n",
        seeds.len(),
        profile.name
    );
    let header: Vec<String> = args.speeds.iter().map(|s| format!("{s} m/s")).collect();
    println!("| method | {} |", header.join(" | "));
    println!("|---|{}", "---|".repeat(args.speeds.len()));
    for method in METHODS {
        let mut cells = Vec::new();
        for &speed in &args.speeds {
            let mut ok = 0;
            let mut total = 0;
            for scenario in &scenarios {
                for &s in &seeds {
                    let r = run_timed(scenario, &config(method, s, Some(speed)))?.report;
                    total += 1;
                    ok += usize::from(r.reached_goal && r.collisions == 0);
                }
            }
            cells.push(format!("{ok}/{total}"));
        }
        println!("| {method} | {} |", cells.join(" | "));
    }

    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (path, scenario) in paths.iter().zip(&scenarios) {
            let stem = path
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            if !["fig11", "fig12", "fig14"].contains(&stem.as_str()) {
                continue;
            }
            for method in METHODS {
                let outcome = run_timed(scenario, &config(method, 1, None))?;
                write_plot(&dir.join(format!("{stem}-{method}.svg")), scenario, &outcome)?;
            }
        }
    }
    Ok(())
}

/// The median, NaN for no values.
fn median(mut values: Vec<f64>) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let mid = values.len() / 2;
    if values.len() % 2 == 1 {
        values[mid]
    } else {
        (values[mid - 1] + values[mid]) / 2.0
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
