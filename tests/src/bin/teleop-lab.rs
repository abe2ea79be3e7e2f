//! `teleop-lab`: latency and jitter experiments on the whole system.
//!
//! - `fig18`: the seed's Fig. 18 comparison (vision; vision and force;
//!   vision, force and autonomous avoidance) across added round trips, with
//!   and without the delay-aware remedy, several operators and seeds each.
//! - `sweep`: any conditions under any list of netem-style impairments.
//! - `fig19`: the seed's Fig. 19 time series for one run.
//! - `validate`: a few points in both link modes (sim and real QUIC) side
//!   by side.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use sim_robot::human::HumanProfile;
use sim_robot::scenario::Scenario;
use teleop_tests::lab::experiments::{self, Grid};
use teleop_tests::lab::{Condition, Impairment, RunSpec};

#[derive(Parser)]
#[command(
    name = "teleop-lab",
    about = "Latency and jitter experiments on the teleoperation system"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Which remedy settings to run.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum Remedy {
    Off,
    On,
    Both,
}

impl Remedy {
    fn settings(self) -> Vec<bool> {
        match self {
            Remedy::Off => vec![false],
            Remedy::On => vec![true],
            Remedy::Both => vec![false, true],
        }
    }
}

#[derive(clap::Args, Clone)]
struct Common {
    /// Folder for the CSV, JSON and SVG files.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Scenario [default: the built-in cluttered room].
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Operator profiles, comma-separated: careful, steady, hasty.
    #[arg(long, value_delimiter = ',', default_value = "careful,steady,hasty")]
    operators: Vec<String>,
    /// Seeds per point (1..=N).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Remedy off, on, or both.
    #[arg(long, value_enum, default_value = "both")]
    remedy: Remedy,
    /// Give up on a run after this many simulated seconds [default: the scenario's duration].
    #[arg(long)]
    time_limit: Option<f64>,
    /// Parallel runs [default: the number of cores].
    #[arg(long)]
    jobs: Option<usize>,
}

#[derive(Subcommand)]
enum Command {
    /// The seed's Fig. 18 comparison across added round trips.
    Fig18 {
        #[command(flatten)]
        common: Common,
        /// Added round trips (ms), comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0,100,200,300,500,750,1000")]
        rtt_ms: Vec<f64>,
        /// Normal jitter as a fraction of each one-way delay.
        #[arg(long, default_value_t = 0.1)]
        jitter: f64,
        /// Random loss each way (%).
        #[arg(long, default_value_t = 0.0)]
        loss_pct: f64,
    },
    /// Conditions under a list of impairments.
    Sweep {
        #[command(flatten)]
        common: Common,
        /// An impairment, netem syntax, both ways; `UP // DOWN` for two.
        /// Repeat for more points.
        #[arg(long = "link", required = true)]
        links: Vec<String>,
        /// Conditions, comma-separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "vision,vision+force,vision+force+avoidance"
        )]
        conditions: Vec<String>,
    },
    /// A few points in both link modes, sim and real QUIC, side by side.
    Validate {
        /// Folder for compare.csv and compare.json.
        #[arg(long, default_value = "lab-results/validate")]
        out: PathBuf,
        /// Scenario [default: the built-in cluttered room].
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Conditions, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "vision+force+avoidance")]
        conditions: Vec<String>,
        /// Operator profile.
        #[arg(long, default_value = "steady")]
        operator: String,
        /// Added round trips (ms), comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "0,300")]
        rtt_ms: Vec<f64>,
        /// Seeds per point (1..=N).
        #[arg(long, default_value_t = 2)]
        seeds: u64,
        /// Delay-aware remedy on.
        #[arg(long)]
        remedy: bool,
    },
    /// (Internal) the robot daemon for the quic mode; stops when stdin closes.
    #[command(hide = true)]
    Robot {
        /// Where to write the true path (CSV).
        #[arg(long)]
        truth: PathBuf,
        #[command(flatten)]
        flags: Box<robot_daemon::serve::config::ServeConfig>,
    },
    /// The seed's Fig. 19 (X_m, velocities, F_b) for one run.
    Fig19 {
        /// Folder for fig19.svg and fig19.csv.
        #[arg(long, default_value = "lab-results/fig19")]
        out: PathBuf,
        /// Scenario [default: the built-in cluttered room].
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Condition.
        #[arg(long, default_value = "vision+force+avoidance")]
        condition: String,
        /// Operator profile.
        #[arg(long, default_value = "steady")]
        operator: String,
        /// Added round trip (ms).
        #[arg(long, default_value_t = 0.0)]
        rtt_ms: f64,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Delay-aware remedy on.
        #[arg(long)]
        remedy: bool,
    },
}

fn scenario(path: Option<&PathBuf>) -> Result<Arc<Scenario>> {
    Ok(Arc::new(match path {
        Some(p) => Scenario::load(p)?,
        None => Scenario::parse(
            robot_daemon::serve::config::BUILTIN_SCENARIO,
            "built-in cluttered-room.toml",
        )?,
    }))
}

fn operators(names: &[String]) -> Result<Vec<HumanProfile>> {
    names.iter().map(|n| Ok(HumanProfile::by_name(n.trim())?)).collect()
}

fn grid(common: &Common, conditions: Vec<Condition>, impairments: Vec<Impairment>) -> Result<Grid> {
    let scenario = scenario(common.scenario.as_ref())?;
    if common.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    Ok(Grid {
        time_limit_s: common.time_limit.unwrap_or(scenario.duration_s),
        scenario,
        conditions,
        impairments,
        operators: operators(&common.operators)?,
        seeds: common.seeds,
        remedies: common.remedy.settings(),
    })
}

fn jobs(common: &Common) -> usize {
    common
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Fig18 {
            common,
            rtt_ms,
            jitter,
            loss_pct,
        } => {
            let impairments = rtt_ms
                .iter()
                .map(|&r| Impairment::round_trip(r, jitter, loss_pct))
                .collect::<Result<Vec<_>, _>>()?;
            let grid = grid(&common, Condition::ALL.to_vec(), impairments)?;
            let out = common.out.clone().unwrap_or_else(|| "lab-results/fig18".into());
            let runs = grid.specs().len();
            eprintln!("fig18: {runs} runs on {} threads into {}", jobs(&common), out.display());
            let outcome = experiments::sweep(&grid, jobs(&common), &out, "fig18")?;
            let mut files = outcome.files;
            // Trajectories of the middle operator, seed 1, at no delay and
            // at the largest delay, and the Fig. 19 run.
            let operator = grid.operators[grid.operators.len() / 2];
            let delays = [grid.impairments.first(), grid.impairments.last()];
            for impairment in delays.into_iter().flatten() {
                for condition in Condition::ALL {
                    let spec = RunSpec {
                        scenario: grid.scenario.clone(),
                        condition,
                        operator,
                        impairment: impairment.clone(),
                        seed: 1,
                        remedy: false,
                        time_limit_s: grid.time_limit_s,
                        trace: true,
                    };
                    let run = experiments::traced(&spec)?;
                    let stem = format!(
                        "fig18-path-{}-{}",
                        condition.name().replace('+', "-"),
                        impairment.label.replace(' ', "")
                    );
                    files.push(experiments::write_trajectory(&grid.scenario, &run, &out, &stem)?);
                    if condition == Condition::VisionForceAvoidance && impairment == &grid.impairments[0] {
                        files.extend(experiments::write_fig19(&run, &out, "fig19")?);
                    }
                }
            }
            print_summary(&outcome.summary);
            eprintln!("wrote {} files to {}", files.len(), out.display());
        }
        Command::Sweep {
            common,
            links,
            conditions,
        } => {
            let conditions = conditions
                .iter()
                .map(|c| c.parse::<Condition>())
                .collect::<Result<Vec<_>, _>>()?;
            let impairments = links
                .iter()
                .enumerate()
                .map(|(i, text)| link(i, text))
                .collect::<Result<Vec<_>>>()?;
            let grid = grid(&common, conditions, impairments)?;
            let out = common.out.clone().unwrap_or_else(|| "lab-results/sweep".into());
            eprintln!("sweep: {} runs into {}", grid.specs().len(), out.display());
            let outcome = experiments::sweep(&grid, jobs(&common), &out, "sweep")?;
            print_summary(&outcome.summary);
        }
        Command::Robot { truth, flags } => {
            tracing_subscriber::fmt()
                .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
                .with_writer(std::io::stderr)
                .init();
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            runtime.block_on(teleop_tests::lab::quic::serve_child(*flags, &truth))?;
        }
        Command::Validate {
            out,
            scenario: path,
            conditions,
            operator,
            rtt_ms,
            seeds,
            remedy,
        } => validate(out, path, conditions, operator, rtt_ms, seeds, remedy)?,
        Command::Fig19 {
            out,
            scenario: path,
            condition,
            operator,
            rtt_ms,
            seed,
            remedy,
        } => {
            let scenario = scenario(path.as_ref())?;
            let spec = RunSpec {
                time_limit_s: scenario.duration_s,
                scenario,
                condition: condition.parse()?,
                operator: HumanProfile::by_name(&operator)?,
                impairment: Impairment::round_trip(rtt_ms, 0.1, 0.0)?,
                seed,
                remedy,
                trace: true,
            };
            teleop_tests::lab::sweep::make_dir(&out)?;
            let run = experiments::traced(&spec)?;
            let files = experiments::write_fig19(&run, &out, "fig19")?;
            println!("{}", serde_json::to_string_pretty(&run.metrics)?);
            eprintln!(
                "wrote {}",
                files
                    .iter()
                    .map(|f| f.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}

fn validate(
    out: PathBuf,
    path: Option<PathBuf>,
    conditions: Vec<String>,
    operator: String,
    rtt_ms: Vec<f64>,
    seeds: u64,
    remedy: bool,
) -> Result<()> {
    let scenario = scenario(path.as_ref())?;
    let operator = HumanProfile::by_name(&operator)?;
    let exe = std::env::current_exe().context("cannot find this program to start the robot child")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    teleop_tests::lab::sweep::make_dir(&out)?;
    let mut rows = Vec::new();
    for condition in &conditions {
        let condition: Condition = condition.parse()?;
        for &rtt in &rtt_ms {
            for seed in 1..=seeds {
                let spec = RunSpec {
                    scenario: scenario.clone(),
                    condition,
                    operator,
                    impairment: Impairment::round_trip(rtt, 0.1, 0.0)?,
                    seed,
                    remedy,
                    time_limit_s: scenario.duration_s,
                    trace: false,
                };
                let sim = teleop_tests::lab::sim::run(&spec)?.metrics;
                eprintln!("{condition} {rtt:.0} ms seed {seed}: sim done, quic running in real time …");
                let quic = runtime
                    .block_on(teleop_tests::lab::quic::run(&spec, &exe, path.as_deref()))?
                    .metrics;
                eprintln!(
                    "  sim:  goal {} in {:?} s, {} contacts, RTT p50 {:.0} ms\n  quic: goal {} in {:?} s, {} contacts, RTT p50 {:.0} ms",
                    sim.reached_goal,
                    sim.time_to_goal_s.map(|t| t.round()),
                    sim.collisions,
                    sim.rtt_p50_ms,
                    quic.reached_goal,
                    quic.time_to_goal_s.map(|t| t.round()),
                    quic.collisions,
                    quic.rtt_p50_ms
                );
                rows.push(sim);
                rows.push(quic);
            }
        }
    }
    teleop_tests::lab::sweep::write_csv(&out.join("compare.csv"), &rows)?;
    teleop_tests::lab::sweep::write_json(&out.join("compare.json"), &rows)?;
    print_compare(&rows);
    Ok(())
}

fn print_compare(rows: &[teleop_tests::lab::RunMetrics]) {
    println!(
        "{:<24} {:>6} {:>4} {:>5} {:>6} {:>8} {:>9} {:>8} {:>8} {:>10}",
        "condition", "RTT", "seed", "mode", "goal", "time s", "contacts", "path m", "RTT p50", "τ rev/min"
    );
    for r in rows {
        println!(
            "{:<24} {:>6.0} {:>4} {:>5} {:>6} {:>8} {:>9} {:>8.1} {:>8.0} {:>10.1}",
            r.condition,
            r.nominal_rtt_ms.unwrap_or(f64::NAN),
            r.seed,
            r.mode,
            r.reached_goal,
            r.time_to_goal_s.map_or("-".into(), |t| format!("{t:.1}")),
            r.collisions,
            r.path_length_m,
            r.rtt_p50_ms,
            r.torque_reversals_per_min
        );
    }
}

/// `--link` text: one spec for both ways, or `UP // DOWN`.
fn link(index: usize, text: &str) -> Result<Impairment> {
    let (up, down) = text.split_once("//").unwrap_or((text, text));
    let parse = |s: &str| teleop_protocol::netem::NetemSpec::load(s.trim()).with_context(|| format!("--link `{text}`"));
    let (up, down) = (parse(up)?, parse(down)?);
    Ok(Impairment {
        label: format!("#{index}: {}", text.trim()),
        rtt_ms: None,
        up,
        down,
    })
}

fn print_summary(summary: &[teleop_tests::lab::sweep::GroupSummary]) {
    println!(
        "{:<24} {:>6} {:>5} {:>8} {:>10} {:>9} {:>9} {:>11}  impairment",
        "condition", "remedy", "runs", "success", "contacts", "time s", "path m", "F_b rev/min"
    );
    for g in summary {
        println!(
            "{:<24} {:>6} {:>5} {:>8.2} {:>10.2} {:>9} {:>9.1} {:>11.1}  {}",
            g.condition,
            if g.remedy { "on" } else { "off" },
            g.runs,
            g.success_rate,
            g.collisions_mean,
            g.time_to_goal_median_s.map_or("-".into(), |t| format!("{t:.1}")),
            g.path_length_median_m,
            g.force_reversals_median_per_min,
            g.impairment
        );
    }
}
