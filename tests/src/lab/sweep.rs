//! Many runs: the grid, a worker pool with a progress bar, the summary
//! table, and the files.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::metrics::RunMetrics;
use super::sim::{self, RunOutcome};
use super::{LabError, RunSpec};

/// Runs every spec on `jobs` threads (the sim mode is single-threaded per
/// run), showing a progress bar on a terminal. Results come back in the
/// order of `specs`; a run that cannot start is an error for the sweep.
pub fn run_all(specs: &[RunSpec], jobs: usize) -> Result<Vec<RunOutcome>, LabError> {
    let bar = ProgressBar::new(specs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, ~{eta} left  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<RunOutcome, LabError>>>> =
        Mutex::new((0..specs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(i) else { break };
                    let outcome = sim::run(spec);
                    bar.set_message(format!(
                        "{} {} {}",
                        spec.condition, spec.operator.name, spec.impairment.label
                    ));
                    bar.inc(1);
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(outcome);
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    // A worker that panicked has already taken the scope (and us) down.
    let results = results.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    results
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(LabError::Robot("a run did not finish".into()))))
        .collect()
}

/// One group of runs (same condition, impairment and remedy; all seeds and
/// operators): a row of `summary.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct GroupSummary {
    /// Fig. 18 condition.
    pub condition: String,
    /// Impairment label.
    pub impairment: String,
    /// Nominal added round trip (ms), where the impairment has one.
    pub nominal_rtt_ms: Option<f64>,
    /// Position of the impairment in the order the runs gave them.
    pub impairment_order: usize,
    /// Remedy on.
    pub remedy: bool,
    /// Runs in the group.
    pub runs: usize,
    /// Fraction that reached the goal.
    pub success_rate: f64,
    /// Mean contact onsets per run.
    pub collisions_mean: f64,
    /// Fraction of runs with at least one contact.
    pub runs_with_collision: f64,
    /// Median time to goal of the runs that reached it (s).
    pub time_to_goal_median_s: Option<f64>,
    /// Median path length (m).
    pub path_length_median_m: f64,
    /// Median of the runs' smallest clearance (m).
    pub min_clearance_median_m: f64,
    /// Median tracking error (m).
    pub tracking_rmse_median_m: f64,
    /// Median τ_b reversals per minute.
    pub torque_reversals_median_per_min: f64,
    /// Median F_b reversals per minute.
    pub force_reversals_median_per_min: f64,
    /// Median τ_b variation per second.
    pub torque_variation_median_per_s: f64,
    /// Median measured RTT (ms).
    pub rtt_p50_median_ms: f64,
    /// Median watchdog time (s).
    pub watchdog_median_s: f64,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

/// Groups `runs` by condition, impairment and remedy, in first-seen order.
pub fn summarise(runs: &[RunMetrics]) -> Vec<GroupSummary> {
    let mut groups: BTreeMap<(usize, String, String, bool), Vec<&RunMetrics>> = BTreeMap::new();
    let mut order: Vec<(String, String, bool)> = Vec::new();
    let mut impairments: Vec<&str> = Vec::new();
    for r in runs {
        if !impairments.contains(&r.impairment.as_str()) {
            impairments.push(&r.impairment);
        }
        let key = (r.condition.clone(), r.impairment.clone(), r.remedy);
        let index = order.iter().position(|k| *k == key).unwrap_or_else(|| {
            order.push(key.clone());
            order.len() - 1
        });
        groups.entry((index, key.0, key.1, key.2)).or_default().push(r);
    }
    groups
        .into_iter()
        .map(|((_, condition, impairment, remedy), rs)| {
            let impairment_order = impairments.iter().position(|i| *i == impairment).unwrap_or(0);
            let n = rs.len();
            let of = |f: fn(&RunMetrics) -> f64| median(rs.iter().map(|r| f(r)).collect()).unwrap_or(0.0);
            GroupSummary {
                condition,
                impairment,
                nominal_rtt_ms: rs[0].nominal_rtt_ms,
                impairment_order,
                remedy,
                runs: n,
                success_rate: rs.iter().filter(|r| r.reached_goal).count() as f64 / n as f64,
                collisions_mean: rs.iter().map(|r| r.collisions as f64).sum::<f64>() / n as f64,
                runs_with_collision: rs.iter().filter(|r| r.collisions > 0).count() as f64 / n as f64,
                time_to_goal_median_s: median(rs.iter().filter_map(|r| r.time_to_goal_s).collect()),
                path_length_median_m: of(|r| r.path_length_m),
                min_clearance_median_m: of(|r| r.min_clearance_m),
                tracking_rmse_median_m: of(|r| r.tracking_rmse_m),
                torque_reversals_median_per_min: of(|r| r.torque_reversals_per_min),
                force_reversals_median_per_min: of(|r| r.force_reversals_per_min),
                torque_variation_median_per_s: of(|r| r.torque_variation_per_s),
                rtt_p50_median_ms: of(|r| r.rtt_p50_ms),
                watchdog_median_s: of(|r| r.watchdog_s),
            }
        })
        .collect()
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> LabError + '_ {
    move |source| LabError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `rows` as CSV with a header.
pub fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<(), LabError> {
    let mut w = csv::Writer::from_path(path).map_err(|e| io(path)(std::io::Error::other(e)))?;
    for row in rows {
        w.serialize(row).map_err(|e| io(path)(std::io::Error::other(e)))?;
    }
    w.flush().map_err(io(path))
}

/// Writes `value` as pretty JSON.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), LabError> {
    let text = serde_json::to_string_pretty(value).map_err(|e| io(path)(std::io::Error::other(e)))?;
    std::fs::write(path, text + "\n").map_err(io(path))
}

/// Writes a text file.
pub fn write_text(path: &Path, text: &str) -> Result<(), LabError> {
    std::fs::write(path, text).map_err(io(path))
}

/// Makes the output folder.
pub fn make_dir(path: &Path) -> Result<(), LabError> {
    std::fs::create_dir_all(path).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(vec![]), None);
    }
}
