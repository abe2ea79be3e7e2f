//! `robot-daemon simulate`: the control core in a closed loop with the
//! simulated robot on a virtual clock.
//!
//! Every servo period T1 the plant moves; every T2 the sonar ring scans and
//! the DAP plans; every T3 the scripted operator (standing in for a person
//! and the GPP) gives a new V_d, and X_d = K_v · V_d · T3 (eq 2). The operator
//! sees the true pose, as on a camera; the control core sees only odometry
//! and sonar, as on the real robot. Nothing here reads a clock: the same
//! scenario and seed give the same numbers every time.

use nalgebra::{Isometry2, Point2, Vector2};
use serde::Serialize;
use sim_robot::operator::{ScriptedOperator, distance_to_polyline};
use sim_robot::plant::DiffDrive;
use sim_robot::plot::{PlotError, TrajectoryPlot};
use sim_robot::scenario::Scenario;
use sim_robot::sonar::{SonarConfig, SonarRing};
use sim_robot::world::World;

use crate::core::avoidance::{self, UnknownMethod};
use crate::core::dap::{Dap, DapInput, OperatorCommand};
use crate::core::gains::{Gains, InvalidGain};
use crate::core::impedance::VirtualDynamics;
use crate::core::profile::Profile;
use crate::core::servo::Servo;
use crate::core::sonar::SonarLayout;

/// What to run a scenario with.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Avoidance method name.
    pub method: String,
    /// Loop periods, gains and limits; the scenario's `[gains]` override its gains.
    pub profile: Profile,
    /// Noise seed; `None` takes the scenario's.
    pub seed: Option<u64>,
    /// Scripted operator speed (m/s); `None` takes the scenario's.
    pub speed_mps: Option<f64>,
}

/// A run could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The method name is not known.
    #[error(transparent)]
    UnknownMethod(#[from] UnknownMethod),
    /// The scenario's gains override gives an invalid gain.
    #[error("scenario `{scenario}`: {source}")]
    InvalidGain {
        /// Scenario name.
        scenario: String,
        /// What was wrong.
        source: InvalidGain,
    },
    /// The scenario's sonar ring is not one a ring can have.
    #[error("scenario sonar: {0}")]
    InvalidSonar(#[from] sim_robot::sonar::InvalidSonarConfig),
    /// The operator speed is not a positive finite number.
    #[error("operator speed {0} m/s (--speed) must be a positive, finite number")]
    InvalidSpeed(f64),
}

/// The numbers one run produces; printed as JSON by `simulate`.
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    /// Scenario name.
    pub scenario: String,
    /// Avoidance method.
    pub method: String,
    /// Profile name.
    pub profile: String,
    /// Noise seed used.
    pub seed: u64,
    /// Scripted operator speed (m/s).
    pub speed_mps: f64,
    /// Whether the robot came within the goal tolerance.
    pub reached_goal: bool,
    /// Simulated time to the goal (s); `None` when not reached.
    pub time_to_goal_s: Option<f64>,
    /// Contact onsets: times the robot disc started touching an obstacle.
    pub collisions: u32,
    /// Smallest clearance between the robot disc and any obstacle (m);
    /// negative when penetrating.
    pub min_clearance_m: f64,
    /// Distance the robot centre travelled (m).
    pub path_length_m: f64,
    /// RMS distance from the robot centre to the operator's route (m).
    pub tracking_rmse_m: f64,
    /// Away from the goal, got less than 5 cm further in some 5 s: slower
    /// than 1 cm/s on average, or rocking on the spot.
    pub stalled: bool,
    /// Reversals of ω with |ω| > 0.05 rad/s per metre travelled.
    pub oscillation_index: f64,
    /// Largest |F_b| fed back to the operator (N).
    pub max_feedback_force: f64,
    /// DAP cycles that refused their input and braked (0 in a healthy run).
    pub dap_faults: u64,
    /// Servo steps simulated.
    pub sim_steps: u64,
    /// Simulated seconds.
    pub sim_time_s: f64,
    /// Wall-clock milliseconds the run took; filled in by the caller, which
    /// owns the clock.
    pub wall_time_ms: f64,
}

/// One servo period's state, for traces.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TraceRow {
    /// Simulated time (s).
    pub t: f64,
    /// True pose x (m).
    pub x: f64,
    /// True pose y (m).
    pub y: f64,
    /// True heading (rad).
    pub theta: f64,
    /// Commanded translation speed (m/s).
    pub u: f64,
    /// Commanded turn rate (rad/s).
    pub omega: f64,
    /// V_d, robot frame x (m/s).
    pub v_d_x: f64,
    /// V_d, robot frame y (m/s).
    pub v_d_y: f64,
    /// F_b, robot frame x (N).
    pub f_b_x: f64,
    /// F_b, robot frame y (N).
    pub f_b_y: f64,
    /// Clearance to the nearest obstacle (m).
    pub clearance: f64,
    /// Obstacles repelling in the last DAP cycle.
    pub obstacles: usize,
}

/// Everything one run leaves behind.
#[derive(Debug, Clone)]
pub struct SimOutcome {
    /// The metrics.
    pub report: SimReport,
    /// One row per servo period.
    pub trace: Vec<TraceRow>,
    /// Collision vectors drawn in the plot: (obstacle point, vector to the
    /// robot centre), world frame, a few DAP cycles apart.
    pub vectors: Vec<(Point2<f64>, Vector2<f64>)>,
    /// Where contacts began.
    pub contacts: Vec<Point2<f64>>,
}

/// Speeds below this count as standing still for the stall metric (m/s).
const STALL_SPEED_MPS: f64 = 0.01;
/// How long standing still away from the goal counts as a stall (s).
const STALL_TIME_S: f64 = 5.0;
/// Turn rates below this are not counted as reversals (rad/s).
const OSCILLATION_OMEGA_RPS: f64 = 0.05;

/// Runs `scenario` to the goal or its time limit.
pub fn run(scenario: &Scenario, config: &SimConfig) -> Result<SimOutcome, SimError> {
    let profile = &config.profile;
    let gains = scenario_gains(scenario, profile.gains)?;
    let seed = config.seed.unwrap_or(scenario.seed);
    let speed = config.speed_mps.unwrap_or(scenario.operator.speed_mps);
    if !(speed.is_finite() && speed > 0.0) {
        return Err(SimError::InvalidSpeed(speed));
    }
    let mut operator_spec = scenario.operator.clone();
    operator_spec.speed_mps = speed;

    let world = scenario.world();
    let robot = &scenario.robot;
    let start = scenario.start_pose();
    let mut plant = DiffDrive::new(scenario.plant_config(), start, seed);
    // Different streams for the sonar and the plant from one seed.
    let mut sonar = SonarRing::new(scenario.sonar.clone(), seed.wrapping_add(0x5eed))?;
    let mut dap = Dap::new(
        avoidance::by_name(&config.method)?,
        gains,
        sonar_layout(&scenario.sonar),
    );
    let mut servo = Servo::new(profile.limits, profile.control_offset_m, robot.wheel_base_m);
    let mut operator = ScriptedOperator::new(&operator_spec, start.translation.vector.into());

    let t1 = profile.servo_period_s;
    let dap_every = ticks(profile.dap_period_s, t1);
    let gpp_every = ticks(profile.gpp_period_s, t1);
    let steps = (scenario.duration_s / t1).ceil() as u64;

    let mut metrics = Metrics::new(scenario, &world, operator.route(), start);
    let mut command = OperatorCommand::default();
    let mut dynamics = VirtualDynamics::coast(gains.m_s);
    let mut feedback = Vector2::zeros();
    let mut repelling = 0;
    let mut trace = Vec::with_capacity(steps as usize);
    let mut vectors = Vec::new();
    let mut step = 0;
    while step < steps && !operator.reached_goal() {
        let t = step as f64 * t1;
        let pose = plant.pose();
        if step.is_multiple_of(gpp_every) {
            let v_d = operator.step(&pose);
            command = OperatorCommand {
                x_d: profile.k_v * v_d * profile.gpp_period_s,
                v_d,
            };
        }
        if step.is_multiple_of(dap_every) {
            let ranges = sonar.scan(&world, &pose, t);
            let estimate = plant.odometry();
            let out = dap.step(&DapInput {
                pose: estimate,
                velocity: servo.velocity(),
                command,
                ranges: &ranges,
                dt: profile.dap_period_s,
            });
            dynamics = out.dynamics;
            feedback = out.feedback_force;
            repelling = out.repulsions.len();
            if (step / dap_every).is_multiple_of(VECTOR_EVERY_DAP) {
                let centre = Point2::from(pose.translation.vector);
                vectors.extend(
                    out.repulsions
                        .iter()
                        .map(|r| (centre - pose.rotation * r.along, pose.rotation * r.along)),
                );
            }
        }
        let heading = plant.odometry().rotation.angle();
        let drive = servo.step(&dynamics, heading, t1);
        plant.step(drive.v_right, drive.v_left, t1);
        step += 1;

        let now = step as f64 * t1;
        let pose = plant.pose();
        metrics.observe(
            &world,
            &pose,
            &Observed {
                omega: drive.omega,
                feedback,
            },
            now,
        );
        trace.push(TraceRow {
            t: now,
            x: pose.translation.x,
            y: pose.translation.y,
            theta: pose.rotation.angle(),
            u: drive.u,
            omega: drive.omega,
            v_d_x: command.v_d.x,
            v_d_y: command.v_d.y,
            f_b_x: feedback.x,
            f_b_y: feedback.y,
            clearance: metrics.last_clearance,
            obstacles: repelling,
        });
        if operator.reached_goal() {
            metrics.time_to_goal = Some(now);
        }
    }

    let sim_time = step as f64 * t1;
    let mut report = metrics.report(scenario, config, dap.method(), seed, speed, step, sim_time);
    report.dap_faults = dap.faults();
    Ok(SimOutcome {
        report,
        contacts: metrics.contacts.clone(),
        trace,
        vectors,
    })
}

/// Draw the collision vectors of every this-many-th DAP cycle.
const VECTOR_EVERY_DAP: u64 = 4;

/// The SVG of a run: obstacles, the route, the path with the robot's disc
/// every `disc_every_s` seconds, collision vectors and contacts.
pub fn plot_svg(scenario: &Scenario, outcome: &SimOutcome, disc_every_s: f64) -> Result<String, PlotError> {
    let path: Vec<Point2<f64>> = outcome.trace.iter().map(|r| Point2::new(r.x, r.y)).collect();
    let mut last_disc = f64::NEG_INFINITY;
    let mut discs = Vec::new();
    for r in &outcome.trace {
        if r.t - last_disc >= disc_every_s {
            last_disc = r.t;
            discs.push((Point2::new(r.x, r.y), scenario.robot.radius_m));
        }
    }
    let world = scenario.world();
    // Where the moving obstacles were when the robot came closest to anything.
    let closest = outcome.trace.iter().min_by(|a, b| a.clearance.total_cmp(&b.clearance));
    let mut ghosts = Vec::new();
    if let Some(r) = closest.filter(|_| world.obstacles().iter().any(|o| !o.is_static())) {
        ghosts = world
            .obstacles()
            .iter()
            .filter(|o| !o.is_static())
            .map(|o| o.shape_at(r.t))
            .collect();
        discs.push((Point2::new(r.x, r.y), scenario.robot.radius_m));
    }
    let end = outcome.report.sim_time_s;
    let moving_paths = world
        .obstacles()
        .iter()
        .filter(|o| !o.is_static())
        .map(|o| {
            (0..=200)
                .map(|i| o.shape_at(end * i as f64 / 200.0).reference_point())
                .collect()
        })
        .collect();
    let route = ScriptedOperator::new(&scenario.operator, scenario.start_pose().translation.vector.into())
        .route()
        .to_vec();
    TrajectoryPlot {
        title: format!(
            "{} · {} · {} · {} m/s · seed {}",
            outcome.report.scenario,
            outcome.report.method,
            outcome.report.profile,
            outcome.report.speed_mps,
            outcome.report.seed
        ),
        shapes: world.shapes_at(0.0),
        moving_paths,
        ghosts,
        route: &route,
        path: &path,
        discs: &discs,
        vectors: &outcome.vectors,
        collisions: &outcome.contacts,
    }
    .to_svg()
}

/// What the control core needs to know of a simulated ring.
pub fn sonar_layout(config: &SonarConfig) -> SonarLayout {
    SonarLayout {
        count: config.count,
        mount_radius_m: config.mount_radius_m,
        min_range_m: config.min_range_m,
        max_range_m: config.max_range_m,
        beam_half_angle_rad: config.beam_half_angle_deg.to_radians(),
    }
}

/// The profile's gains with the scenario's overrides applied.
/// `base` with the scenario's `[gains]` overrides applied, validated.
pub fn scenario_gains(scenario: &Scenario, base: Gains) -> Result<Gains, SimError> {
    let o = &scenario.gains;
    let gains = Gains {
        k_r: o.k_r.unwrap_or(base.k_r),
        d_r: o.d_r.unwrap_or(base.d_r),
        k_o: o.k_o.unwrap_or(base.k_o),
        d_o: o.d_o.unwrap_or(base.d_o),
        m_s: o.m_s.unwrap_or(base.m_s),
        rho_o: o.rho_o.unwrap_or(base.rho_o),
        ..base
    };
    gains.validate().map_err(|source| SimError::InvalidGain {
        scenario: scenario.name.clone(),
        source,
    })?;
    Ok(gains)
}

/// How many periods of `base` make one of `period` (at least one).
fn ticks(period: f64, base: f64) -> u64 {
    ((period / base).round() as u64).max(1)
}

/// What the loop hands the metrics each servo period besides the pose.
struct Observed {
    omega: f64,
    feedback: Vector2<f64>,
}

/// Running metrics of a run.
struct Metrics {
    route: Vec<Point2<f64>>,
    goal: Point2<f64>,
    goal_tolerance: f64,
    radius: f64,
    last_position: Point2<f64>,
    last_clearance: f64,
    min_clearance: f64,
    in_contact: bool,
    collisions: u32,
    contacts: Vec<Point2<f64>>,
    path_length: f64,
    squared_error: f64,
    samples: u64,
    window: std::collections::VecDeque<(f64, Point2<f64>)>,
    stalled: bool,
    last_turn_sign: f64,
    reversals: u32,
    max_feedback: f64,
    time_to_goal: Option<f64>,
}

impl Metrics {
    fn new(scenario: &Scenario, world: &World, route: &[Point2<f64>], start: Isometry2<f64>) -> Self {
        let position = Point2::from(start.translation.vector);
        let route = route.to_vec();
        let clearance = world.clearance(position, scenario.robot.radius_m, 0.0);
        Metrics {
            goal: *route.last().unwrap_or(&position),
            route,
            goal_tolerance: scenario.operator.goal_tolerance_m,
            radius: scenario.robot.radius_m,
            last_position: position,
            last_clearance: clearance,
            min_clearance: clearance,
            in_contact: clearance < 0.0,
            collisions: 0,
            contacts: Vec::new(),
            path_length: 0.0,
            squared_error: 0.0,
            samples: 0,
            window: std::collections::VecDeque::from([(0.0, position)]),
            stalled: false,
            last_turn_sign: 0.0,
            reversals: 0,
            max_feedback: 0.0,
            time_to_goal: None,
        }
    }

    fn observe(&mut self, world: &World, pose: &Isometry2<f64>, step: &Observed, now: f64) {
        let (omega, feedback) = (step.omega, step.feedback);
        let position = Point2::from(pose.translation.vector);
        let clearance = world.clearance(position, self.radius, now);
        if clearance < 0.0 && !self.in_contact {
            self.collisions += 1;
            self.contacts.push(position);
        }
        self.in_contact = clearance < 0.0;
        self.last_clearance = clearance;
        self.min_clearance = self.min_clearance.min(clearance);

        let moved = (position - self.last_position).norm();
        self.path_length += moved;
        self.last_position = position;
        let e = distance_to_polyline(position, &self.route);
        self.squared_error += e * e;
        self.samples += 1;

        // Stalled: over some window of STALL_TIME_S the robot got less far
        // than STALL_SPEED_MPS would take it. Net displacement, not path
        // length, so that rocking on the spot counts as standing still, and
        // a window, not per-step speeds, so that a crawl is judged on its
        // average.
        self.window.push_back((now, position));
        while self.window.len() > 1 && self.window[1].0 <= now - STALL_TIME_S {
            self.window.pop_front();
        }
        if let Some(&(since, then)) = self.window.front() {
            let away = (position - self.goal).norm() > self.goal_tolerance;
            let long_enough = now - since >= STALL_TIME_S;
            self.stalled |= away && long_enough && (position - then).norm() < STALL_SPEED_MPS * (now - since);
        }

        if omega.abs() > OSCILLATION_OMEGA_RPS {
            let sign = omega.signum();
            if self.last_turn_sign != 0.0 && sign != self.last_turn_sign {
                self.reversals += 1;
            }
            self.last_turn_sign = sign;
        }
        self.max_feedback = self.max_feedback.max(feedback.norm());
    }

    #[allow(clippy::too_many_arguments)]
    fn report(
        &self,
        scenario: &Scenario,
        config: &SimConfig,
        method: &str,
        seed: u64,
        speed: f64,
        steps: u64,
        sim_time: f64,
    ) -> SimReport {
        SimReport {
            scenario: scenario.name.clone(),
            method: method.to_owned(),
            profile: config.profile.name.to_owned(),
            seed,
            speed_mps: speed,
            reached_goal: self.time_to_goal.is_some(),
            time_to_goal_s: self.time_to_goal,
            collisions: self.collisions,
            min_clearance_m: self.min_clearance,
            path_length_m: self.path_length,
            tracking_rmse_m: (self.squared_error / self.samples.max(1) as f64).sqrt(),
            stalled: self.stalled,
            oscillation_index: if self.path_length > 0.0 {
                self.reversals as f64 / self.path_length
            } else {
                0.0
            },
            max_feedback_force: self.max_feedback,
            dap_faults: 0,
            sim_steps: steps,
            sim_time_s: sim_time,
            wall_time_ms: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OPEN_FIELD: &str = r#"
name = "open"
duration_s = 60.0
[robot]
start = [0.0, 0.0]
[operator]
waypoints = [[10.0, 0.0]]
[[obstacle]]
circle = { center = [5.0, 1.0], radius = 0.5 }
"#;

    fn metrics() -> (Scenario, World, Metrics) {
        let s = Scenario::parse(OPEN_FIELD, "open.toml").expect("valid");
        let w = s.world();
        let route = [Point2::origin(), Point2::new(10.0, 0.0)];
        let m = Metrics::new(&s, &w, &route, s.start_pose());
        (s, w, m)
    }

    fn at(x: f64, y: f64) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(x, y), 0.0)
    }

    fn still() -> Observed {
        Observed {
            omega: 0.0,
            feedback: Vector2::zeros(),
        }
    }

    #[test]
    fn standing_still_for_over_five_seconds_is_a_stall_and_a_crawl_is_not() {
        let (_, w, mut m) = metrics();
        for k in 1..=490 {
            m.observe(&w, &at(1.0, 0.0), &still(), k as f64 * 0.01);
        }
        assert!(!m.stalled, "4.9 s is not yet a stall");
        for k in 491..=520 {
            m.observe(&w, &at(1.0, 0.0), &still(), k as f64 * 0.01);
        }
        assert!(m.stalled);

        // 2 cm/s is slow but not a stall.
        let (_, w, mut m) = metrics();
        for k in 1..=1000 {
            m.observe(&w, &at(0.0002 * k as f64, 0.0), &still(), k as f64 * 0.01);
        }
        assert!(!m.stalled);

        // Rocking 20 cm back and forth for 6 s goes nowhere: a stall.
        let (_, w, mut m) = metrics();
        for k in 1..=600 {
            let x = 1.0 + 0.1 * (k as f64 * 0.05).sin();
            m.observe(&w, &at(x, 0.0), &still(), k as f64 * 0.01);
        }
        assert!(m.path_length > 1.0);
        assert!(m.stalled);
    }

    #[test]
    fn contact_onsets_clearance_and_path_are_counted_once_each() {
        let (_, w, mut m) = metrics();
        // Drive through the circle at x = 5 (surface at y = 0.5, robot 0.2).
        for k in 1..=1000 {
            let x = 0.01 * k as f64;
            m.observe(&w, &at(x, 0.6), &still(), k as f64 * 0.01);
        }
        assert_eq!(m.collisions, 1, "one onset, however long the contact");
        // Closest at x = 5: 0.4 m from the centre, radii 0.5 and 0.2.
        assert!((m.min_clearance + 0.3).abs() < 1e-9, "{}", m.min_clearance);
        // The first step jumps from the start to (0.01, 0.6).
        let expected = 0.01f64.hypot(0.6) + 9.99;
        assert!((m.path_length - expected).abs() < 1e-9, "{}", m.path_length);
        // The robot drove 0.6 m beside the route all along.
        let rmse = (m.squared_error / m.samples as f64).sqrt();
        assert!((rmse - 0.6).abs() < 0.01, "{rmse}");
    }

    #[test]
    fn oscillation_counts_reversals_of_significant_turn_rates() {
        let (_, w, mut m) = metrics();
        let omegas = [0.2, -0.2, 0.01, -0.01, 0.3, 0.3, -0.1];
        for (k, &omega) in omegas.iter().enumerate() {
            let step = Observed {
                omega,
                feedback: Vector2::new(3.0, 4.0),
            };
            m.observe(&w, &at(0.1 * (k + 1) as f64, 0.0), &step, (k + 1) as f64 * 0.01);
        }
        // +0.2 → −0.2 → (small ones ignored) → +0.3 → −0.1: three reversals.
        assert_eq!(m.reversals, 3);
        assert_eq!(m.max_feedback, 5.0);
    }
}
