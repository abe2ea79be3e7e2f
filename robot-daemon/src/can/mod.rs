//! The CAN base: the robot's drive, sonar, IMU and bumper modules on the
//! frame map of [`teleop_protocol::can`], behind the same
//! [`crate::backend::Backend`] trait as the simulator.
//!
//! - [`odometry`], [`scan`], [`watchdog`]: pure, stepped with each frame
//!   and the time it was read.
//! - [`backend`]: [`CanBackend`], the glue that drains a [`teleop_protocol::can::CanBus`]
//!   into them and sends the drive commands, stopping the drives on any fault.
//! - [`socket`]: [`SocketCanBus`], a Linux SocketCAN interface as a bus.
//! - [`monitor`]: `robot-daemon can-monitor`, a bus watched through the
//!   frame map for bringing a base up.
//! - [`sim`]: [`SimCanBackend`], the backend over the simulated CAN base of
//!   `sim-robot`, stepped with the control loop (`backend = "sim-can"`).

pub mod backend;
pub mod monitor;
pub mod odometry;
pub mod scan;
pub mod sim;
pub mod socket;
pub mod watchdog;

pub use backend::{CanBackend, CanBackendConfig, CanConfigError, CanCounters};
pub use odometry::{HeadingSource, Odometry, OdometryConfig};
pub use sim::SimCanBackend;
pub use socket::SocketCanBus;
pub use watchdog::ModuleLimits;
