//! The built-in experiments: what `teleop-lab fig18`, `sweep` and `fig19`
//! run and write.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use sim_robot::human::HumanProfile;
use sim_robot::plot::TrajectoryPlot;
use sim_robot::scenario::Scenario;

use super::plots::{self, Series};
use super::sim::{self, RunOutcome};
use super::sweep::{self, GroupSummary};
use super::{Condition, Impairment, LabError, RunMetrics, RunSpec};

/// A grid of runs: every condition × impairment × operator × seed × remedy.
#[derive(Debug, Clone)]
pub struct Grid {
    /// The world.
    pub scenario: Arc<Scenario>,
    /// Conditions.
    pub conditions: Vec<Condition>,
    /// Network paths.
    pub impairments: Vec<Impairment>,
    /// Operators.
    pub operators: Vec<HumanProfile>,
    /// Seeds 1..=seeds.
    pub seeds: u64,
    /// Remedy settings to run (off, on or both).
    pub remedies: Vec<bool>,
    /// Per-run time limit (s).
    pub time_limit_s: f64,
}

impl Grid {
    /// Every run of the grid.
    pub fn specs(&self) -> Vec<RunSpec> {
        let mut specs = Vec::new();
        for &remedy in &self.remedies {
            for &condition in &self.conditions {
                for impairment in &self.impairments {
                    for &operator in &self.operators {
                        for seed in 1..=self.seeds {
                            specs.push(RunSpec {
                                scenario: self.scenario.clone(),
                                condition,
                                operator,
                                impairment: impairment.clone(),
                                seed,
                                remedy,
                                time_limit_s: self.time_limit_s,
                                trace: false,
                            });
                        }
                    }
                }
            }
        }
        specs
    }
}

/// What a sweep wrote and found.
#[derive(Debug, Clone)]
pub struct SweepOutcome {
    /// Every run.
    pub runs: Vec<RunMetrics>,
    /// Per group.
    pub summary: Vec<GroupSummary>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// Runs `grid` and writes `runs.csv`, `runs.json`, `summary.csv`,
/// `summary.json` and one chart per metric to `out`: against the nominal
/// RTT where every impairment has one, else against the impairments' order.
pub fn sweep(grid: &Grid, jobs: usize, out: &Path, prefix: &str) -> Result<SweepOutcome, LabError> {
    sweep::make_dir(out)?;
    let outcomes = sweep::run_all(&grid.specs(), jobs)?;
    let runs: Vec<RunMetrics> = outcomes.into_iter().map(|o| o.metrics).collect();
    let summary = sweep::summarise(&runs);
    let mut files = Vec::new();
    let mut put = |name: &str| {
        let p = out.join(name);
        files.push(p.clone());
        p
    };
    sweep::write_csv(&put("runs.csv"), &runs)?;
    sweep::write_json(&put("runs.json"), &runs)?;
    sweep::write_csv(&put("summary.csv"), &summary)?;
    sweep::write_json(&put("summary.json"), &summary)?;
    let by_rtt = summary.iter().all(|g| g.nominal_rtt_ms.is_some());
    let x_label = if by_rtt {
        "added round trip (ms)"
    } else {
        "impairment (in the order given)"
    };
    type Metric = fn(&GroupSummary) -> Option<f64>;
    let charts: [(&str, &str, Metric); 7] = [
        ("collisions", "contacts per run (mean)", |g| Some(g.collisions_mean)),
        ("success", "runs reaching the goal (fraction)", |g| Some(g.success_rate)),
        ("time", "time to goal (s, median)", |g| g.time_to_goal_median_s),
        ("path", "path length (m, median)", |g| Some(g.path_length_median_m)),
        ("clearance", "smallest clearance (m, median)", |g| {
            Some(g.min_clearance_median_m)
        }),
        ("torque-reversals", "τ_b reversals per minute (median)", |g| {
            Some(g.torque_reversals_median_per_min)
        }),
        ("force-reversals", "F_b reversals per minute (median)", |g| {
            Some(g.force_reversals_median_per_min)
        }),
    ];
    for (name, y_label, metric) in charts {
        let series = series_by_condition(&summary, metric, by_rtt);
        let svg = plots::line_chart(
            &format!("{} — {}", grid.scenario.name, y_label),
            x_label,
            y_label,
            &series,
        )?;
        sweep::write_text(&put(&format!("{prefix}-{name}.svg")), &svg)?;
    }
    Ok(SweepOutcome { runs, summary, files })
}

/// One line per condition (and remedy): `metric` against the nominal RTT,
/// or against the impairments' order unless `by_rtt`.
fn series_by_condition(
    summary: &[GroupSummary],
    metric: fn(&GroupSummary) -> Option<f64>,
    by_rtt: bool,
) -> Vec<Series> {
    let mut series: Vec<Series> = Vec::new();
    let mut conditions: Vec<&str> = Vec::new();
    for g in summary {
        let colour = conditions.iter().position(|c| *c == g.condition).unwrap_or_else(|| {
            conditions.push(&g.condition);
            conditions.len() - 1
        });
        let name = if g.remedy {
            format!("{} + remedy", g.condition)
        } else {
            g.condition.clone()
        };
        let x = match g.nominal_rtt_ms {
            Some(rtt) if by_rtt => rtt,
            _ => g.impairment_order as f64,
        };
        let point = (x, metric(g).unwrap_or(f64::NAN));
        match series.iter_mut().find(|s| s.name == name) {
            Some(s) => s.points.push(point),
            None => series.push(Series {
                name,
                points: vec![point],
                dashed: g.remedy,
                colour,
            }),
        }
    }
    for s in &mut series {
        s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    series
}

/// One run with its trace, for Fig. 19 and the trajectory plots.
pub fn traced(spec: &RunSpec) -> Result<RunOutcome, LabError> {
    sim::run(&RunSpec {
        trace: true,
        ..spec.clone()
    })
}

/// Writes the Fig. 19 plot and the trace of `outcome` as `<stem>.svg` and
/// `<stem>.csv`.
pub fn write_fig19(outcome: &RunOutcome, out: &Path, stem: &str) -> Result<Vec<PathBuf>, LabError> {
    let m = &outcome.metrics;
    let title = format!(
        "{}: {}, operator {}, {} added RTT{}",
        m.scenario,
        m.condition,
        m.operator,
        m.impairment,
        if m.remedy { ", remedy on" } else { "" }
    );
    let svg = plots::fig19(&title, &outcome.trace)?;
    let (svg_path, csv_path) = (out.join(format!("{stem}.svg")), out.join(format!("{stem}.csv")));
    sweep::write_text(&svg_path, &svg)?;
    sweep::write_csv(&csv_path, &outcome.trace)?;
    Ok(vec![svg_path, csv_path])
}

/// Writes the seed's Fig. 18-style trajectory of `outcome` as `<stem>.svg`.
pub fn write_trajectory(
    scenario: &Scenario,
    outcome: &RunOutcome,
    out: &Path,
    stem: &str,
) -> Result<PathBuf, LabError> {
    let m = &outcome.metrics;
    let route = super::route(scenario);
    let discs: Vec<_> = outcome
        .path
        .iter()
        .step_by(20)
        .map(|p| (*p, scenario.robot.radius_m))
        .collect();
    let plot = TrajectoryPlot {
        title: format!(
            "{}, operator {}, {} RTT: {} contacts, {}",
            m.condition,
            m.operator,
            m.impairment,
            m.collisions,
            m.time_to_goal_s
                .map_or("goal not reached".to_string(), |t| format!("goal in {t:.0} s"))
        ),
        shapes: scenario.world().shapes_at(0.0),
        moving_paths: Vec::new(),
        ghosts: Vec::new(),
        route: &route,
        path: &outcome.path,
        discs: &discs,
        vectors: &[],
        collisions: &outcome.contacts,
    };
    let path = out.join(format!("{stem}.svg"));
    sweep::write_text(&path, &plot.to_svg()?)?;
    Ok(path)
}
