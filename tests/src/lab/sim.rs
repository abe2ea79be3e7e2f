//! The sim link mode: one run of the whole loop on a virtual clock.
//!
//! Every servo period T1, in this order: the robot takes the command
//! datagrams the uplink model releases, senses, ticks the supervisor and
//! drives the plant, and every feedback period puts a feedback datagram on
//! the downlink model; the operator side takes what the downlink releases
//! into its [`Link`], and every T3 renders τ_b, reads the operator model and
//! puts a command on the uplink. The datagrams are the real encoded bytes,
//! so corruption is a decode failure and the rate limit sees real sizes. The
//! code on both sides is the daemons' own; only the clock and the sockets
//! are replaced.

use std::time::Instant;

use nalgebra::Point2;
use robot_daemon::backend::{Backend, SimBackend};
use robot_daemon::core::supervisor::{StopReason, Supervisor, SupervisorConfig};
use robot_daemon::serve::config::ServeConfig;
use serde::Serialize;
use teleop_protocol::netem::{LinkImpairment, Netem, NetemSpec};
use teleop_protocol::operator_to_robot as up;
use teleop_protocol::robot_to_operator as down;
use teleop_protocol::{MAX_DATAGRAM_BYTES, Role, WIRE_VERSION, codec};

use operator_station::input::{InputSource, ModelInput};
use operator_station::link::Link;

use super::metrics::{Observed, PathMetrics, RunMetrics, percentiles_ms};
use super::{LabError, RunSpec};

/// One GPP period's state, for Fig. 19 and trace files.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TraceRow {
    /// Time (s).
    pub t: f64,
    /// X_m forward, as the operator holds it.
    pub x_m_x: f64,
    /// X_m left.
    pub x_m_y: f64,
    /// The robot's forward speed (m/s).
    pub u: f64,
    /// The robot's control point's sideways speed, offset · ω (m/s).
    pub v_lateral: f64,
    /// F_b as the operator station last heard it, forward (N).
    pub f_b_x: f64,
    /// F_b left (N).
    pub f_b_y: f64,
    /// τ_b rendered, forward.
    pub tau_x: f64,
    /// τ_b rendered, left.
    pub tau_y: f64,
    /// True position x (m).
    pub x: f64,
    /// True position y (m).
    pub y: f64,
    /// Clearance to the nearest obstacle (m).
    pub clearance: f64,
}

/// What one run leaves behind.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The metrics.
    pub metrics: RunMetrics,
    /// One row per GPP period, when asked for.
    pub trace: Vec<TraceRow>,
    /// The true path, every 10th servo period.
    pub path: Vec<Point2<f64>>,
    /// Where contacts began.
    pub contacts: Vec<Point2<f64>>,
}

/// The session id the sim robot gives its one operator.
const SESSION: u64 = 1;

/// The seeds of the two impairment models, as the robot daemon derives them
/// from `--netem-seed` (uplink = its ingress, downlink = its egress), so a
/// seed means the same draws in both link modes.
fn link_seeds(seed: u64) -> (u64, u64) {
    let robot = LinkImpairment::robot(NetemSpec::none(), NetemSpec::none(), seed);
    (robot.ingress_seed(), robot.egress_seed())
}

/// Runs `spec` to the goal or its time limit.
pub fn run(spec: &RunSpec) -> Result<RunOutcome, LabError> {
    let wall = Instant::now();
    let scenario = &*spec.scenario;
    let robot_err = |e: &dyn std::fmt::Display| LabError::Robot(e.to_string());
    // `robot-daemon serve`'s defaults: profile, method, timeouts, rates.
    let serve = ServeConfig::default().settle().map_err(|e| robot_err(&e))?;
    let profile = serve.profile.clone();
    let t1 = profile.servo_period_s;
    let mut backend = SimBackend::new(scenario, spec.seed, profile.dap_period_s).map_err(|e| robot_err(&e))?;
    let mut supervisor = Supervisor::new(SupervisorConfig {
        robot_name: "sim".into(),
        profile: profile.clone(),
        method: serve.method.clone(),
        command_timeout_s: serve.command_timeout_s,
        sonar_timeout_s: serve.sonar_timeout_s,
        brake_decel_mps2: serve.brake_decel_mps2,
        feedback_period_s: serve.feedback_period_s,
        wheel_base_m: backend.wheel_base_m(),
        layout: backend.layout(),
        autonomous_avoidance: spec.condition.autonomy(),
    })
    .map_err(|e| robot_err(&e))?;
    let welcome = supervisor
        .join(SESSION, Role::Controller, "lab", WIRE_VERSION)
        .map_err(|e| robot_err(&e))?;
    let mut link = Link::new(welcome, spec.haptics(), 0.0).with_delay_shaping(spec.delay_shaping());
    let (mut input, seen) = Observed::new(ModelInput::new(scenario, spec.operator, spec.seed));
    let (up_seed, down_seed) = link_seeds(spec.seed);
    let mut uplink: Netem<Vec<u8>> = Netem::new(&spec.impairment.up, up_seed);
    let mut downlink: Netem<Vec<u8>> = Netem::new(&spec.impairment.down, down_seed);

    let world = scenario.world();
    let radius = scenario.robot.radius_m;
    let goal = *scenario.operator.waypoints.last().unwrap_or(&Point2::origin());
    let gpp_every = ((profile.gpp_period_s / t1).round() as u64).max(1);
    let feedback_every = ((serve.feedback_period_s / t1).round() as u64).max(1);
    let steps = (spec.time_limit_s / t1).ceil() as u64;
    let mut path_metrics = PathMetrics::new(&super::route(scenario));
    let mut ages = Vec::new();
    let mut watchdog_ticks = 0u64;
    let mut feedback_seq = 0u64;
    let mut finished_at = None;
    let mut trace = Vec::new();
    let mut path = Vec::new();
    let mut contacts = Vec::new();
    let mut last_contacts = 0;
    let mut step = 0u64;
    while step < steps {
        let t = step as f64 * t1;
        // The robot. A datagram arrives when the model releases it, between
        // servo periods as on the real robot; the supervisor applies it at
        // the next period and the echo's hold time covers the wait.
        while let Some(arrived) = uplink.next_due_s().filter(|due| *due <= t) {
            let Some(bytes) = uplink.dequeue(t) else { break };
            match codec::decode::<up::Datagram>(&bytes, MAX_DATAGRAM_BYTES) {
                Ok(up::Datagram::Command(command)) => {
                    ages.push(arrived - command.sent_at_us as f64 * 1e-6);
                    let _ = supervisor.command(SESSION, &command, arrived);
                }
                Err(_) => supervisor.undecodable(),
            }
        }
        let sensors = backend.sense(t);
        let tick = supervisor.tick(t, &sensors);
        backend.actuate(&tick.drive, t);
        if tick.stop == Some(StopReason::Watchdog) {
            watchdog_ticks += 1;
        }
        if step.is_multiple_of(feedback_every) {
            feedback_seq += 1;
            let feedback = down::Feedback {
                seq: feedback_seq,
                ..supervisor.feedback(t)
            };
            if let Ok(bytes) = codec::encode(&down::Datagram::Feedback(feedback), MAX_DATAGRAM_BYTES) {
                downlink.enqueue(t, bytes);
            }
        }
        // The operator.
        while let Some(arrived) = downlink.next_due_s().filter(|due| *due <= t) {
            let Some(bytes) = downlink.dequeue(t) else { break };
            match codec::decode::<down::Datagram>(&bytes, MAX_DATAGRAM_BYTES) {
                Ok(down::Datagram::Feedback(feedback)) => link.on_feedback(arrived, feedback),
                Err(_) => link.on_undecodable(),
            }
        }
        if step.is_multiple_of(gpp_every) {
            let torque = link.torque(t);
            let view = link.view(&torque);
            let sample = input.sample(t, &view);
            if sample.finished {
                finished_at = Some(t);
                break;
            }
            let command = link.command(t, &sample.stick);
            if let Ok(bytes) = codec::encode(&up::Datagram::Command(command), MAX_DATAGRAM_BYTES) {
                uplink.enqueue(t, bytes);
            }
            if spec.trace {
                let truth = backend.truth().unwrap_or_default();
                trace.push(TraceRow {
                    t,
                    x_m_x: sample.stick.x_m.x,
                    x_m_y: sample.stick.x_m.y,
                    u: tick.drive.u,
                    v_lateral: tick.drive.omega * profile.control_offset_m,
                    f_b_x: view.force.x,
                    f_b_y: view.force.y,
                    tau_x: view.torque.x,
                    tau_y: view.torque.y,
                    x: truth.translation.x,
                    y: truth.translation.y,
                    clearance: world.clearance(truth.translation.vector.into(), radius, t),
                });
            }
        }
        step += 1;
        if let Some(truth) = backend.truth() {
            let p = Point2::from(truth.translation.vector);
            path_metrics.observe(p, world.clearance(p, radius, t + t1));
            if step.is_multiple_of(10) {
                path.push(p);
            }
            let now_contacts = supervisor.counters().contacts;
            if now_contacts > last_contacts {
                contacts.push(p);
                last_contacts = now_contacts;
            }
        }
    }
    let end_s = finished_at.unwrap_or(step as f64 * t1);
    let truth = backend.truth().unwrap_or_default();
    let distance_to_goal_m = (Point2::from(truth.translation.vector) - goal).norm();
    let reached_goal = super::reached(scenario, finished_at.is_some(), distance_to_goal_m);
    let report = link.report(end_s);
    let (command_age_p50_ms, command_age_p99_ms) = percentiles_ms(&mut ages);
    let seen = seen
        .lock()
        .map_err(|_| robot_err(&"the input recorder was poisoned"))?
        .clone();
    let (torque_variation_per_s, torque_reversals_per_min, peak_torque) = seen.torque.summary(end_s);
    let (_, force_reversals_per_min, _) = seen.force.summary(end_s);
    let counters = supervisor.counters();
    let metrics = RunMetrics {
        reached_goal,
        time_to_goal_s: reached_goal.then_some(end_s),
        distance_to_goal_m,
        collisions: counters.contacts,
        min_clearance_m: path_metrics.min_clearance_m,
        path_length_m: path_metrics.length_m,
        tracking_rmse_m: path_metrics.tracking_rmse_m(),
        rtt_p50_ms: report.rtt_ms.p50,
        rtt_p99_ms: report.rtt_ms.p99,
        command_age_p50_ms,
        command_age_p99_ms,
        loss_up: report.loss_up,
        loss_down: report.loss_down,
        watchdog_s: watchdog_ticks as f64 * t1,
        commands_rejected: counters.commands_rejected,
        torque_variation_per_s,
        torque_reversals_per_min,
        force_reversals_per_min,
        peak_torque,
        peak_force_n: report.peak_force_n,
        duration_s: end_s,
        wall_ms: wall.elapsed().as_secs_f64() * 1e3,
        ..RunMetrics::of("sim", spec)
    };
    Ok(RunOutcome {
        metrics,
        trace,
        path,
        contacts,
    })
}
