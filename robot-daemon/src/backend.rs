//! The base the daemon drives, behind one trait: the simulator here, the
//! CAN base in [`crate::can`]. The code above it does not know which it has.

use nalgebra::{Isometry2, Point2};
use sim_robot::plant::DiffDrive;
use sim_robot::scenario::Scenario;
use sim_robot::sonar::{InvalidSonarConfig, SonarRing};
use sim_robot::world::{Contacts, World};

use crate::can::CanCounters;
use crate::core::fault::BaseFault;
use crate::core::servo::DriveCommand;
use crate::core::sonar::SonarLayout;
use crate::core::supervisor::{Scan, Sensors};
use crate::simulate::sonar_layout;

/// A robot base with odometry and a sonar ring. Called from the servo loop
/// every T1 with the loop's clock; implementations must not block.
pub trait Backend: Send {
    /// What it is, for logs.
    fn describe(&self) -> String;
    /// The sonar ring's geometry.
    fn layout(&self) -> SonarLayout;
    /// The wheel base (m).
    fn wheel_base_m(&self) -> f64;
    /// The sensors as of `now_s`: odometry, the newest scan, contacts.
    fn sense(&mut self, now_s: f64) -> Sensors<'_>;
    /// Sends the wheel command, held until the next call.
    fn actuate(&mut self, drive: &DriveCommand, now_s: f64);
    /// Stops the drives for good: called when the control loop ends, for
    /// whatever reason, so the base never keeps a last wheel command.
    fn halt(&mut self, now_s: f64) {
        self.actuate(&DriveCommand::default(), now_s);
    }

    /// The true pose, where the backend knows it (the simulator).
    fn truth(&self) -> Option<Isometry2<f64>> {
        None
    }

    /// The base's faults and counters, where the backend watches for them
    /// (the CAN base).
    fn health(&self) -> Option<BaseHealth> {
        None
    }
}

/// What a backend that watches its base reports besides [`Sensors`]: for
/// telemetry and the loop's final report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct BaseHealth {
    /// Every fault active now, most important first; the first is the one
    /// [`Sensors::fault`] carries.
    pub faults: Vec<BaseFault>,
    /// Counts since the backend started.
    pub counters: CanCounters,
}

/// A scenario of `sim-robot` run live: the plant integrates the held wheel
/// command over the real time between calls, the ring scans every T2, and
/// moving obstacles follow the wall clock from the daemon's start.
pub struct SimBackend {
    name: String,
    world: World,
    plant: DiffDrive,
    sonar: SonarRing,
    layout: SonarLayout,
    radius_m: f64,
    scan_period_s: f64,
    next_scan_s: f64,
    scan: Option<Scan>,
    drive: DriveCommand,
    last_s: Option<f64>,
    contacts: Contacts,
}

/// Longest step the plant integrates at once (s): the time since the last
/// call, however long after a stall, is integrated in steps no longer than
/// this, so the arcs stay as accurate as in a steady run.
const MAX_STEP_S: f64 = 0.05;

impl SimBackend {
    /// The scenario's world, robot and ring, scanning every `scan_period_s`.
    pub fn new(scenario: &Scenario, seed: u64, scan_period_s: f64) -> Result<SimBackend, InvalidSonarConfig> {
        Ok(SimBackend {
            name: scenario.name.clone(),
            world: scenario.world(),
            plant: DiffDrive::new(scenario.plant_config(), scenario.start_pose(), seed),
            sonar: SonarRing::new(scenario.sonar.clone(), seed.wrapping_add(0x5eed))?,
            layout: sonar_layout(&scenario.sonar),
            radius_m: scenario.robot.radius_m,
            scan_period_s,
            next_scan_s: 0.0,
            scan: None,
            drive: DriveCommand::default(),
            last_s: None,
            contacts: Contacts::default(),
        })
    }
}

impl Backend for SimBackend {
    fn describe(&self) -> String {
        format!("simulator, scenario `{}`", self.name)
    }

    fn layout(&self) -> SonarLayout {
        self.layout
    }

    fn wheel_base_m(&self) -> f64 {
        self.plant.config().wheel_base_m
    }

    fn sense(&mut self, now_s: f64) -> Sensors<'_> {
        let mut elapsed = self.last_s.map_or(0.0, |last| (now_s - last).max(0.0));
        self.last_s = Some(now_s);
        while elapsed > 0.0 {
            let dt = elapsed.min(MAX_STEP_S);
            self.plant.step(self.drive.v_right, self.drive.v_left, dt);
            elapsed -= dt;
        }
        let pose = self.plant.pose();
        let centre = Point2::from(pose.translation.vector);
        self.contacts.sense(&self.world, centre, self.radius_m, now_s);
        if now_s >= self.next_scan_s {
            self.scan = Some(Scan {
                ranges: self.sonar.scan(&self.world, &pose, now_s),
                taken_at_s: now_s,
            });
            self.next_scan_s = now_s + self.scan_period_s;
        }
        Sensors {
            odometry: self.plant.odometry(),
            scan: self.scan.as_ref(),
            contacts: self.contacts.count,
            fault: None,
        }
    }

    fn actuate(&mut self, drive: &DriveCommand, _now_s: f64) {
        self.drive = *drive;
    }

    fn truth(&self) -> Option<Isometry2<f64>> {
        Some(self.plant.pose())
    }
}
