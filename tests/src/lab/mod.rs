//! The experiment harness behind `teleop-lab`: closed-loop runs of the
//! whole system (operator model, GPP, link, impairment, supervisor, plant)
//! under swept network impairments, with metrics, CSV/JSON and plots.
//!
//! Two link modes share the operator side ([`ModelInput`] and [`Link`]) and
//! the metrics:
//!
//! - [`sim`]: everything in one thread on a virtual clock, the impairment
//!   model applied to the encoded datagrams; hundreds of runs in minutes.
//! - [`quic`]: the robot daemon in a child process, the operator station in
//!   this one, real QUIC over loopback with the impairment beneath quinn,
//!   in real time; to check that the sim mode tells the truth.
//!
//! [`ModelInput`]: operator_station::input::ModelInput
//! [`Link`]: operator_station::link::Link

pub mod experiments;
pub mod metrics;
pub mod plots;
pub mod quic;
pub mod sim;
pub mod sweep;

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::Serialize;
use sim_robot::human::HumanProfile;
use sim_robot::scenario::Scenario;
use teleop_protocol::netem::NetemSpec;

pub use metrics::RunMetrics;

/// What the operator has to go on, as in the seed's Fig. 18.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
pub enum Condition {
    /// The camera only: no force on the stick, no autonomous avoidance.
    Vision,
    /// The camera and F_b on the stick; the robot does not avoid by itself.
    VisionForce,
    /// The camera, F_b, and the DAP's autonomous avoidance: the seed's system.
    VisionForceAvoidance,
}

impl Condition {
    /// All three, in the seed's order.
    pub const ALL: [Condition; 3] = [
        Condition::Vision,
        Condition::VisionForce,
        Condition::VisionForceAvoidance,
    ];

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Condition::Vision => "vision",
            Condition::VisionForce => "vision+force",
            Condition::VisionForceAvoidance => "vision+force+avoidance",
        }
    }

    /// Whether the operator feels F_b.
    pub fn force(self) -> bool {
        self != Condition::Vision
    }

    /// Whether the robot avoids obstacles by itself.
    pub fn autonomy(self) -> bool {
        self == Condition::VisionForceAvoidance
    }
}

impl fmt::Display for Condition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A condition name that does not exist.
#[derive(Debug, Clone, thiserror::Error)]
#[error("unknown condition `{0}`: use vision, vision+force or vision+force+avoidance")]
pub struct UnknownCondition(String);

impl FromStr for Condition {
    type Err = UnknownCondition;

    fn from_str(s: &str) -> Result<Condition, UnknownCondition> {
        Condition::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| UnknownCondition(s.to_owned()))
    }
}

/// The network between the two sides, one spec per direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Impairment {
    /// A short label for tables and plots.
    pub label: String,
    /// Nominal round trip added (ms), for the x axis of plots; `None` for
    /// an impairment given as a spec, which has no one number.
    pub rtt_ms: Option<f64>,
    /// Operator to robot.
    pub up: NetemSpec,
    /// Robot to operator.
    pub down: NetemSpec,
}

impl Impairment {
    /// A symmetric path of `rtt_ms` round trip: each way half of it, with a
    /// normal jitter of `jitter_frac` of that half and `loss_pct` random loss.
    pub fn round_trip(rtt_ms: f64, jitter_frac: f64, loss_pct: f64) -> Result<Impairment, LabError> {
        // Whole microseconds: the spec's resolution, whatever the fraction.
        let one_way_us = (rtt_ms * 500.0).round() as i64;
        let jitter_us = (one_way_us as f64 * jitter_frac).round() as i64;
        let mut text = String::new();
        if one_way_us > 0 {
            text.push_str(&format!("delay {one_way_us}us"));
            if jitter_us > 0 {
                text.push_str(&format!(" {jitter_us}us distribution normal"));
            }
        }
        if loss_pct > 0.0 {
            text.push_str(&format!(" loss {loss_pct}%"));
        }
        let spec: NetemSpec = text.trim().parse().map_err(|e| LabError::Netem(format!("{e}")))?;
        Ok(Impairment {
            label: format!("{rtt_ms} ms"),
            rtt_ms: Some(rtt_ms),
            up: spec.clone(),
            down: spec,
        })
    }
}

/// Slack on the goal tolerance for odometry drift (m): the operator model
/// steers by the robot's odometry, the goal is judged on the truth.
pub const GOAL_SLACK_M: f64 = 0.25;

/// The operator's route for `scenario`: the start, then the waypoints.
pub fn route(scenario: &Scenario) -> Vec<nalgebra::Point2<f64>> {
    let mut route = vec![scenario.start_pose().translation.vector.into()];
    route.extend(scenario.operator.waypoints.iter().copied());
    route
}

/// Whether a run that ended `distance_m` from the goal reached it.
pub fn reached(scenario: &Scenario, operator_finished: bool, distance_m: f64) -> bool {
    operator_finished && distance_m <= scenario.operator.goal_tolerance_m + GOAL_SLACK_M
}

/// One closed-loop run to make.
#[derive(Debug, Clone)]
pub struct RunSpec {
    /// The world and the route.
    pub scenario: Arc<Scenario>,
    /// What the operator has to go on.
    pub condition: Condition,
    /// Who drives.
    pub operator: HumanProfile,
    /// The network.
    pub impairment: Impairment,
    /// Plant, sonar and network noise seed.
    pub seed: u64,
    /// The delay-aware remedy on the operator station.
    pub remedy: bool,
    /// Give up after this long (s).
    pub time_limit_s: f64,
    /// Keep a row per GPP period (for Fig. 19 plots and trace files).
    pub trace: bool,
}

impl RunSpec {
    /// The stick's force rendering: K_b as configured when the condition
    /// feels the force, zero when it does not.
    pub fn haptics(&self) -> operator_station::link::HapticConfig {
        let defaults = operator_station::link::HapticConfig::default();
        operator_station::link::HapticConfig {
            k_b: if self.condition.force() { defaults.k_b } else { 0.0 },
            ..defaults
        }
    }

    /// The remedy's settings, if on.
    pub fn delay_shaping(&self) -> Option<operator_station::delay::DelayShaping> {
        self.remedy.then(operator_station::delay::DelayShaping::default)
    }
}

/// A run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// The robot side could not be set up.
    #[error("robot: {0}")]
    Robot(String),
    /// An impairment string is wrong.
    #[error("impairment: {0}")]
    Netem(String),
    /// Files could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] sim_robot::plot::PlotError),
    /// The real-time mode failed.
    #[error("quic mode: {0}")]
    Quic(String),
}
