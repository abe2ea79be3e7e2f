//! `backend = "sim-can"`: the whole CAN path without hardware. A
//! [`SimCanBase`] (the scenario's plant, world and ring speaking the frame
//! map) on one port of an [`InProcessBus`], and a [`CanBackend`] driving it
//! over another. The daemon above sees an ordinary [`Backend`], with the
//! simulator's true pose for telemetry.
//!
//! The base is stepped by the control loop itself, just before the backend
//! reads the bus, as [`crate::backend::SimBackend`] steps its plant. Real
//! modules are separate microcontrollers that never stall because the
//! robot's computer is busy; a base on a thread of its own would, and on a
//! loaded two-core machine its stalls past 50 ms read as a silent drive
//! module (a base fault). Stepped with the loop, the frames, the codec, the
//! odometry and the bus watchdog are all exercised and a stall of the loop
//! stalls the modules' clock with it. The bus watchdog's own behaviour
//! under real silences is tested on a virtual clock
//! (`robot-daemon/tests/can_backend.rs`).

use nalgebra::Isometry2;
use sim_robot::can_base::{CanBaseConfig, SimCanBase};
use sim_robot::scenario::Scenario;
use sim_robot::sonar::InvalidSonarConfig;
use teleop_protocol::can::InProcessBus;

use super::backend::{CanBackend, CanBackendConfig, CanConfigError};
use super::odometry::OdometryConfig;
use super::watchdog::ModuleLimits;
use crate::backend::{Backend, BaseHealth};
use crate::core::servo::DriveCommand;
use crate::core::sonar::SonarLayout;
use crate::core::supervisor::Sensors;
use crate::simulate::sonar_layout;

/// The simulated CAN base cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SimCanError {
    /// The scenario or the base configuration.
    #[error("simulated CAN base: {0}")]
    Base(#[from] InvalidSonarConfig),
    /// The backend configuration.
    #[error(transparent)]
    Backend(#[from] CanConfigError),
}

/// The CAN backend over a simulated base stepped with it.
pub struct SimCanBackend {
    inner: CanBackend,
    base: SimCanBase,
}

/// The backend configuration that matches a simulated base: the scenario's
/// wheel base, ring and start pose, the base's tick count and scan period,
/// and `odometry`'s heading choices.
pub fn backend_config(scenario: &Scenario, base: &CanBaseConfig, odometry: OdometryConfig) -> CanBackendConfig {
    CanBackendConfig {
        odometry: OdometryConfig {
            ticks_per_m: base.ticks_per_m,
            wheel_base_m: scenario.plant_config().wheel_base_m,
            encoder_period_s: base.encoder_period_s,
            gyro_period_s: base.gyro_period_s,
            ..odometry
        },
        layout: sonar_layout(&scenario.sonar),
        limits: ModuleLimits::for_scan_period(base.scan_period_s),
        start_pose: scenario.start_pose(),
    }
}

impl SimCanBackend {
    /// The simulated base of `scenario` (noise seeded by `seed`) and a
    /// backend for it, on a bus of their own.
    pub fn new(
        scenario: &Scenario,
        seed: u64,
        base: CanBaseConfig,
        odometry: OdometryConfig,
    ) -> Result<SimCanBackend, SimCanError> {
        let bus = InProcessBus::new();
        let config = backend_config(scenario, &base, odometry);
        let inner = CanBackend::new(config, Box::new(bus.attach("master")))?;
        let base = SimCanBase::new(scenario, seed, base, Box::new(bus.attach("sim-can base")))?;
        Ok(SimCanBackend { inner, base })
    }

    /// The backend (its faults, counters, odometry).
    pub fn backend(&self) -> &CanBackend {
        &self.inner
    }
}

impl Backend for SimCanBackend {
    fn describe(&self) -> String {
        format!("{} with a simulated base", self.inner.describe())
    }

    fn layout(&self) -> SonarLayout {
        self.inner.layout()
    }

    fn wheel_base_m(&self) -> f64 {
        self.inner.wheel_base_m()
    }

    fn sense(&mut self, now_s: f64) -> Sensors<'_> {
        // The modules run up to now (and read the last period's command),
        // then the master reads what they sent.
        self.base.step(now_s);
        self.inner.sense(now_s)
    }

    fn actuate(&mut self, drive: &DriveCommand, now_s: f64) {
        self.inner.actuate(drive, now_s);
    }

    fn halt(&mut self, now_s: f64) {
        self.inner.halt(now_s);
    }

    fn truth(&self) -> Option<Isometry2<f64>> {
        Some(self.base.truth())
    }

    fn health(&self) -> Option<BaseHealth> {
        self.inner.health()
    }
}
