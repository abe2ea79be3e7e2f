//! `backend = "sim-can"`: the whole CAN path without hardware. A
//! [`SimCanBase`] (the scenario's plant, world and ring speaking the frame
//! map) runs on its own thread on the real clock, stepping every
//! millisecond or two on one port of an [`InProcessBus`]; a [`CanBackend`]
//! drives it over another. The daemon above sees an ordinary
//! [`Backend`], with the simulator's true pose for telemetry.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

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

/// How often the simulated base steps on its thread.
pub const SIM_STEP: Duration = Duration::from_millis(1);

/// The simulated CAN base cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SimCanError {
    /// The scenario or the base configuration.
    #[error("simulated CAN base: {0}")]
    Base(#[from] InvalidSonarConfig),
    /// The backend configuration.
    #[error(transparent)]
    Backend(#[from] CanConfigError),
    /// The thread could not be spawned.
    #[error("cannot start the simulated CAN base's thread: {0}")]
    Thread(std::io::Error),
}

/// The CAN backend over a simulated base on its own thread.
pub struct SimCanBackend {
    inner: CanBackend,
    truth: Arc<Mutex<Isometry2<f64>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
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
    /// Starts the simulated base of `scenario` (noise seeded by `seed`) on
    /// its thread, stepping every [`SIM_STEP`], and a backend for it.
    pub fn start(
        scenario: &Scenario,
        seed: u64,
        base: CanBaseConfig,
        odometry: OdometryConfig,
    ) -> Result<SimCanBackend, SimCanError> {
        let bus = InProcessBus::new();
        let config = backend_config(scenario, &base, odometry);
        let inner = CanBackend::new(config, Box::new(bus.attach("master")))?;
        let mut sim = SimCanBase::new(scenario, seed, base, Box::new(bus.attach("sim-can base")))?;
        let truth = Arc::new(Mutex::new(sim.truth()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (truth, stop) = (truth.clone(), stop.clone());
            std::thread::Builder::new()
                .name("sim-can".into())
                .spawn(move || {
                    let start = Instant::now();
                    let mut due = start;
                    while !stop.load(Ordering::Relaxed) {
                        sim.step(start.elapsed().as_secs_f64());
                        *truth.lock().unwrap_or_else(PoisonError::into_inner) = sim.truth();
                        due += SIM_STEP;
                        let now = Instant::now();
                        if due > now {
                            std::thread::sleep(due - now);
                        } else {
                            // Late (a stall): step at once, and skip the lost steps.
                            due = now;
                        }
                    }
                })
                .map_err(SimCanError::Thread)?
        };
        Ok(SimCanBackend {
            inner,
            truth,
            stop,
            thread: Some(thread),
        })
    }

    /// The backend (its faults, counters, odometry).
    pub fn backend(&self) -> &CanBackend {
        &self.inner
    }
}

impl Backend for SimCanBackend {
    fn describe(&self) -> String {
        format!("{} with a simulated base on its own thread", self.inner.describe())
    }

    fn layout(&self) -> SonarLayout {
        self.inner.layout()
    }

    fn wheel_base_m(&self) -> f64 {
        self.inner.wheel_base_m()
    }

    fn sense(&mut self, now_s: f64) -> Sensors<'_> {
        self.inner.sense(now_s)
    }

    fn actuate(&mut self, drive: &DriveCommand, now_s: f64) {
        self.inner.actuate(drive, now_s);
    }

    fn halt(&mut self, now_s: f64) {
        self.inner.halt(now_s);
    }

    fn truth(&self) -> Option<Isometry2<f64>> {
        Some(*self.truth.lock().unwrap_or_else(PoisonError::into_inner))
    }

    fn health(&self) -> Option<BaseHealth> {
        self.inner.health()
    }
}

impl Drop for SimCanBackend {
    /// Stops the base's thread (after the loop has halted the drives).
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            // A panic in the simulator has nothing left to clean up.
            let _ = t.join();
        }
    }
}
