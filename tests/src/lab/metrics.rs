//! Per-run metrics, computed from samples both link modes produce.

use std::sync::{Arc, Mutex};

use nalgebra::{Point2, Vector2};
use operator_station::input::{InputSource, Sample, View};
use serde::Serialize;
use sim_robot::operator::distance_to_polyline;

/// Everything one run is judged by; one row of `runs.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct RunMetrics {
    /// `sim` or `quic`.
    pub mode: &'static str,
    /// Scenario name.
    pub scenario: String,
    /// Fig. 18 condition.
    pub condition: String,
    /// Operator profile.
    pub operator: String,
    /// Impairment label.
    pub impairment: String,
    /// Nominal added round trip (ms), where the impairment has one.
    pub nominal_rtt_ms: Option<f64>,
    /// Uplink impairment, netem syntax.
    pub up: String,
    /// Downlink impairment, netem syntax.
    pub down: String,
    /// Seed.
    pub seed: u64,
    /// Delay-aware remedy on.
    pub remedy: bool,
    /// The robot's true position ended within the goal tolerance (plus
    /// 0.25 m for odometry drift) and the operator let go there.
    pub reached_goal: bool,
    /// When the operator let go at the goal (s).
    pub time_to_goal_s: Option<f64>,
    /// True distance to the goal at the end (m).
    pub distance_to_goal_m: f64,
    /// Contact onsets.
    pub collisions: u32,
    /// Smallest clearance between the robot's disc and any obstacle (m).
    pub min_clearance_m: f64,
    /// Distance the robot travelled (m).
    pub path_length_m: f64,
    /// RMS distance from the robot to the route (m).
    pub tracking_rmse_m: f64,
    /// Round trip the operator station measured: median (ms).
    pub rtt_p50_ms: f64,
    /// ... 99th percentile (ms).
    pub rtt_p99_ms: f64,
    /// Age of each command when it arrived at the robot: median (ms); only
    /// where both sides share a clock (sim mode).
    pub command_age_p50_ms: Option<f64>,
    /// ... 99th percentile (ms).
    pub command_age_p99_ms: Option<f64>,
    /// Commands lost or refused on the way up (fraction).
    pub loss_up: f64,
    /// Feedback lost on the way down (fraction).
    pub loss_down: f64,
    /// Time the robot's watchdog held it stopped (s).
    pub watchdog_s: f64,
    /// Commands the robot refused (late, out of order, bad).
    pub commands_rejected: u64,
    /// Σ|Δτ_b| per second: how busy the stick's motors are.
    pub torque_variation_per_s: f64,
    /// Reversals of the smoothed τ_b (either axis, swings over 0.05) per
    /// minute. Scales with K_b, which the remedy lowers.
    pub torque_reversals_per_min: f64,
    /// Reversals of the smoothed F_b the operator station receives (either
    /// axis, swings over 1 N) per minute: the force loop ringing, whatever
    /// K_b is.
    pub force_reversals_per_min: f64,
    /// Largest |τ_b|.
    pub peak_torque: f64,
    /// Largest |F_b| (N).
    pub peak_force_n: f64,
    /// Time simulated or driven (s).
    pub duration_s: f64,
    /// Wall-clock time the run took (ms).
    pub wall_ms: f64,
}

impl RunMetrics {
    /// A row naming `spec`'s run in `mode`, every measurement zero or none:
    /// each mode fills in what it measured with `..RunMetrics::of(mode, spec)`.
    pub fn of(mode: &'static str, spec: &super::RunSpec) -> RunMetrics {
        RunMetrics {
            mode,
            scenario: spec.scenario.name.clone(),
            condition: spec.condition.name().into(),
            operator: spec.operator.name.into(),
            impairment: spec.impairment.label.clone(),
            nominal_rtt_ms: spec.impairment.rtt_ms,
            up: spec.impairment.up.to_string(),
            down: spec.impairment.down.to_string(),
            seed: spec.seed,
            remedy: spec.remedy,
            reached_goal: false,
            time_to_goal_s: None,
            distance_to_goal_m: f64::INFINITY,
            collisions: 0,
            min_clearance_m: f64::INFINITY,
            path_length_m: 0.0,
            tracking_rmse_m: 0.0,
            rtt_p50_ms: 0.0,
            rtt_p99_ms: 0.0,
            command_age_p50_ms: None,
            command_age_p99_ms: None,
            loss_up: 0.0,
            loss_down: 0.0,
            watchdog_s: 0.0,
            commands_rejected: 0,
            torque_variation_per_s: 0.0,
            torque_reversals_per_min: 0.0,
            force_reversals_per_min: 0.0,
            peak_torque: 0.0,
            peak_force_n: 0.0,
            duration_s: 0.0,
            wall_ms: 0.0,
        }
    }
}

/// The robot's true path: clearance, length, tracking.
#[derive(Debug, Clone)]
pub struct PathMetrics {
    route: Vec<Point2<f64>>,
    last: Option<Point2<f64>>,
    pub(crate) length_m: f64,
    pub(crate) min_clearance_m: f64,
    sq_error: f64,
    samples: u64,
}

impl PathMetrics {
    /// Against the operator's `route`.
    pub fn new(route: &[Point2<f64>]) -> PathMetrics {
        PathMetrics {
            route: route.to_vec(),
            last: None,
            length_m: 0.0,
            min_clearance_m: f64::INFINITY,
            sq_error: 0.0,
            samples: 0,
        }
    }

    /// The robot at `p` with `clearance` to the nearest obstacle.
    pub fn observe(&mut self, p: Point2<f64>, clearance: f64) {
        if let Some(last) = self.last {
            self.length_m += (p - last).norm();
        }
        self.last = Some(p);
        self.min_clearance_m = self.min_clearance_m.min(clearance);
        let e = distance_to_polyline(p, &self.route);
        self.sq_error += e * e;
        self.samples += 1;
    }

    /// RMS distance to the route (m).
    pub fn tracking_rmse_m(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            (self.sq_error / self.samples as f64).sqrt()
        }
    }
}

/// Ringing of a force signal (τ_b or F_b): total variation, and reversals
/// of the smoothed signal with hysteresis. Fed once per GPP period (50 ms
/// in the default profile).
#[derive(Debug, Clone)]
pub struct Ringing {
    hysteresis: f64,
    last: Option<Vector2<f64>>,
    smoothed: Option<Vector2<f64>>,
    variation: f64,
    axes: [Swing; 2],
    reversals: u64,
    peak: f64,
}

/// τ_b swings smaller than this do not count as reversals (stick units).
pub const TORQUE_HYSTERESIS: f64 = 0.05;
/// F_b swings smaller than this do not count (N): K_b = 0.05 makes it the
/// same swing as [`TORQUE_HYSTERESIS`] at the default gain.
pub const FORCE_HYSTERESIS_N: f64 = 1.0;
/// The reversals are counted on the signal smoothed with this gain per
/// sample (a 0.2 s time constant at 50 ms): the swings of the operator's
/// force loop (around 1 Hz), not the sonar's scan-to-scan noise (10 Hz).
const SMOOTHING: f64 = 0.2;

#[derive(Debug, Clone, Copy, Default)]
struct Swing {
    /// The extreme since the last reversal (the first value to begin
    /// with) and whether the signal was rising towards it.
    extreme: Option<f64>,
    rising: Option<bool>,
}

impl Swing {
    /// Feeds one value; true when it has come back more than `hysteresis`
    /// from its extreme.
    fn feed(&mut self, v: f64, hysteresis: f64) -> bool {
        let Some(extreme) = self.extreme else {
            self.extreme = Some(v);
            return false;
        };
        match self.rising {
            None => {
                if (v - extreme).abs() > hysteresis {
                    self.rising = Some(v > extreme);
                    self.extreme = Some(v);
                }
                false
            }
            Some(rising) => {
                if (rising && v > extreme) || (!rising && v < extreme) {
                    self.extreme = Some(v);
                    false
                } else if (v - extreme).abs() > hysteresis {
                    self.rising = Some(!rising);
                    self.extreme = Some(v);
                    true
                } else {
                    false
                }
            }
        }
    }
}

impl Ringing {
    /// Counting swings larger than `hysteresis`.
    pub fn new(hysteresis: f64) -> Ringing {
        Ringing {
            hysteresis,
            last: None,
            smoothed: None,
            variation: 0.0,
            axes: [Swing::default(); 2],
            reversals: 0,
            peak: 0.0,
        }
    }

    /// One sample.
    pub fn observe(&mut self, tau: Vector2<f64>) {
        if !(tau.x.is_finite() && tau.y.is_finite()) {
            return;
        }
        if let Some(last) = self.last {
            self.variation += (tau - last).abs().sum();
        }
        self.last = Some(tau);
        self.peak = self.peak.max(tau.norm());
        let smoothed = self.smoothed.map_or(tau, |s| s + (tau - s) * SMOOTHING);
        self.smoothed = Some(smoothed);
        for (axis, swing) in self.axes.iter_mut().enumerate() {
            if swing.feed(smoothed[axis], self.hysteresis) {
                self.reversals += 1;
            }
        }
    }

    /// (variation per second, reversals per minute, peak) over `duration_s`.
    pub fn summary(&self, duration_s: f64) -> (f64, f64, f64) {
        if duration_s <= 0.0 {
            return (0.0, 0.0, self.peak);
        }
        (
            self.variation / duration_s,
            self.reversals as f64 * 60.0 / duration_s,
            self.peak,
        )
    }
}

/// What the operator side saw during a run, taken from the input's view
/// every GPP period, the same way in both link modes.
#[derive(Debug, Clone)]
pub struct Observations {
    /// τ_b on the stick.
    pub torque: Ringing,
    /// F_b as received.
    pub force: Ringing,
    /// When the operator let go at the goal (s, session clock).
    pub finished_at_s: Option<f64>,
    /// The robot time of the newest feedback then (s, robot clock).
    pub finished_robot_s: Option<f64>,
}

impl Default for Observations {
    fn default() -> Self {
        Observations {
            torque: Ringing::new(TORQUE_HYSTERESIS),
            force: Ringing::new(FORCE_HYSTERESIS_N),
            finished_at_s: None,
            finished_robot_s: None,
        }
    }
}

/// An input source that records [`Observations`] as it passes samples on.
pub struct Observed<I> {
    inner: I,
    seen: Arc<Mutex<Observations>>,
}

impl<I: InputSource> Observed<I> {
    /// Wraps `inner`; read the observations through the returned handle.
    pub fn new(inner: I) -> (Observed<I>, Arc<Mutex<Observations>>) {
        let seen = Arc::new(Mutex::new(Observations::default()));
        (
            Observed {
                inner,
                seen: seen.clone(),
            },
            seen,
        )
    }
}

impl<I: InputSource> InputSource for Observed<I> {
    fn describe(&self) -> String {
        self.inner.describe()
    }

    fn sample(&mut self, now_s: f64, view: &View) -> Sample {
        let sample = self.inner.sample(now_s, view);
        if let Ok(mut seen) = self.seen.lock() {
            seen.torque.observe(view.torque);
            seen.force.observe(view.force);
            if sample.finished && seen.finished_at_s.is_none() {
                seen.finished_at_s = Some(now_s);
                seen.finished_robot_s = view.pose_time_s;
            }
        }
        sample
    }
}

/// Median and 99th percentile of `values` (ms), `None` when empty.
pub fn percentiles_ms(values: &mut [f64]) -> (Option<f64>, Option<f64>) {
    if values.is_empty() {
        return (None, None);
    }
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize] * 1e3;
    (Some(at(0.5)), Some(at(0.99)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_length_clearance_and_tracking() {
        let route = [Point2::new(0.0, 0.0), Point2::new(10.0, 0.0)];
        let mut m = PathMetrics::new(&route);
        m.observe(Point2::new(0.0, 1.0), 2.0);
        m.observe(Point2::new(3.0, 1.0), 0.5);
        m.observe(Point2::new(3.0, -1.0), 1.0);
        assert!((m.length_m - 5.0).abs() < 1e-12);
        assert_eq!(m.min_clearance_m, 0.5);
        assert!((m.tracking_rmse_m() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_steady_push_does_not_ring_and_an_oscillation_does() {
        let mut steady = Ringing::new(TORQUE_HYSTERESIS);
        for i in 0..100 {
            steady.observe(Vector2::new(-(i as f64 / 100.0).min(0.5), 0.0));
        }
        let (_, reversals, peak) = steady.summary(5.0);
        assert_eq!(reversals, 0.0);
        assert!((peak - 0.5).abs() < 1e-12);
        // ±0.3 swinging at 1 Hz (20 samples a period): two reversals a second.
        let mut ringing = Ringing::new(TORQUE_HYSTERESIS);
        for i in 0..200 {
            ringing.observe(Vector2::new(0.0, if (i / 10) % 2 == 0 { 0.3 } else { -0.3 }));
        }
        let (variation, reversals, _) = ringing.summary(10.0);
        assert!((reversals - 120.0).abs() <= 12.0, "{reversals}");
        assert!((variation - 19.0 * 0.6 / 10.0).abs() < 1e-9);
        // Flipping every sample (10 Hz) is chatter: smoothed away.
        let mut chatter = Ringing::new(TORQUE_HYSTERESIS);
        for i in 0..200 {
            chatter.observe(Vector2::new(0.0, if i % 2 == 0 { 0.1 } else { -0.1 }));
        }
        assert_eq!(chatter.summary(10.0).1, 0.0);
        // Noise under the hysteresis is not ringing.
        let mut noise = Ringing::new(TORQUE_HYSTERESIS);
        for i in 0..100 {
            noise.observe(Vector2::new(0.02 * (i % 2) as f64, 0.0));
        }
        assert_eq!(noise.summary(5.0).1, 0.0);
    }

    #[test]
    fn percentiles() {
        let mut v: Vec<f64> = (1..=100).map(|i| i as f64 / 1000.0).collect();
        let (p50, p99) = percentiles_ms(&mut v);
        assert!((p50.unwrap() - 50.0).abs() <= 1.0 && (p99.unwrap() - 99.0).abs() <= 1.0);
        assert_eq!(percentiles_ms(&mut []), (None, None));
    }
}
