//! Simulated robot backend: a 2D world of static and moving obstacles, a
//! sonar ring that is as unreliable as the real Polaroid 6500 ring, a
//! differential-drive plant with slip and encoder noise, scenario files, a
//! scripted operator and SVG plots (trajectory, Fig. 19).
//!
//! Everything here is a pure core: time is an argument and all randomness
//! comes from `ChaCha8Rng` seeded by the caller, so a scenario gives the same
//! numbers on every run.
//!
//! [`can_base`] puts the plant, the world and the ring behind the robot's
//! CAN frame map, so that the daemon's CAN backend can be tested without
//! hardware.

pub mod camera;
pub mod can_base;
pub mod geometry;
pub mod human;
pub mod operator;
pub mod plant;
pub mod plot;
pub mod scenario;
pub mod sonar;
pub mod world;

pub use can_base::{CanBaseConfig, SimCanBase};
pub use geometry::Shape;
pub use operator::{ScriptedOperator, distance_to_polyline};
pub use plant::{DiffDrive, PlantConfig};
pub use plot::{Fig19Plot, PlotError, TimedPair, TrajectoryPlot};
pub use scenario::{GainOverrides, OperatorSpec, RobotSpec, Scenario, ScenarioError};
pub use sonar::{SonarConfig, SonarRing};
pub use world::{Motion, Obstacle, World};
