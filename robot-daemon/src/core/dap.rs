//! The dynamic avoidance planner (T2): one cycle from the operator's
//! command, the robot's state and a sonar scan to the virtual dynamics the
//! servo integrates, and the force F_b fed back to the operator (eq 3).

use nalgebra::{Isometry2, Vector2};

use super::avoidance::{Avoidance, AvoidanceInput, Repulsion};
use super::gains::Gains;
use super::impedance::{VirtualDynamics, acceleration, attraction, attraction_dynamics};
use super::reference::{Reference, reference};
use super::sonar::{ScanFilter, SonarLayout};

/// What the operator asks for, robot frame (the payload of a command).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OperatorCommand {
    /// X_d, the look-ahead displacement (m).
    pub x_d: Vector2<f64>,
    /// V_d, the desired velocity (m/s).
    pub v_d: Vector2<f64>,
}

/// One DAP cycle's inputs.
#[derive(Debug, Clone, Copy)]
pub struct DapInput<'a> {
    /// The robot's pose (from odometry).
    pub pose: Isometry2<f64>,
    /// ẋ_s, the control point's velocity (world frame).
    pub velocity: Vector2<f64>,
    /// The newest valid operator command.
    pub command: OperatorCommand,
    /// The raw scan, one range per transducer.
    pub ranges: &'a [f64],
    /// Seconds since the previous cycle.
    pub dt: f64,
}

/// One DAP cycle's outputs: everything a user may want to see or record.
#[derive(Debug, Clone)]
pub struct DapOutput {
    /// X_r and Ẋ_r (eq 10–11).
    pub reference: Reference,
    /// F_m at the current velocity (eq 13), world frame.
    pub attraction: Vector2<f64>,
    /// Every F_oi, robot frame.
    pub repulsions: Vec<Repulsion>,
    /// F_b = Σ F_oi at the current velocity (eq 3), robot frame: what the
    /// operator feels.
    pub feedback_force: Vector2<f64>,
    /// ẍ_s at the current velocity (eq 12), world frame.
    pub acceleration: Vector2<f64>,
    /// The force law the servo integrates until the next cycle, world frame.
    pub dynamics: VirtualDynamics,
    /// Why this cycle refused its input and brakes instead, if it did.
    pub fault: Option<DapFault>,
    /// The filtered scan the method saw (empty on a fault).
    pub ranges: Vec<f64>,
}

/// Input a DAP cycle cannot plan with. The cycle then brakes (the robot
/// never moves on input it cannot trust), keeps its histories as they were,
/// and counts the fault.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DapFault {
    /// The scan does not have one reading per transducer.
    #[error("sonar scan has {got} readings but the ring has {expected} transducers")]
    ScanLength {
        /// Readings received.
        got: usize,
        /// Transducers in the layout.
        expected: usize,
    },
    /// A reading that is not a range the sensor can report.
    #[error("sonar transducer {sensor} reported {value} m, which is not a range it can measure")]
    BadReading {
        /// The transducer.
        sensor: usize,
        /// What it reported.
        value: f64,
    },
    /// The time since the last cycle is not a positive finite number.
    #[error("DAP period of {0} s is not a positive, finite time")]
    BadPeriod(f64),
    /// The pose or velocity estimate is not finite.
    #[error("robot pose or velocity estimate is not finite")]
    BadState,
    /// The operator command is not finite.
    #[error("operator command is not finite")]
    BadCommand,
}

/// Time constant of the braking law a faulted cycle hands the servo (s);
/// the servo's deceleration limit bounds it further.
const FAULT_BRAKE_S: f64 = 0.1;

/// The planner: an avoidance method, the gains and the sonar filter.
pub struct Dap {
    method: Box<dyn Avoidance>,
    gains: Gains,
    layout: SonarLayout,
    filter: ScanFilter,
    faults: u64,
    autonomous: bool,
}

impl Dap {
    /// A planner with the given method, gains and ring.
    pub fn new(method: Box<dyn Avoidance>, gains: Gains, layout: SonarLayout) -> Self {
        Dap {
            method,
            gains,
            layout,
            filter: ScanFilter::default(),
            faults: 0,
            autonomous: true,
        }
    }

    /// With `false`, the obstacle forces are still computed and fed back to
    /// the operator (F_b) but no longer push the robot: the seed's Fig. 18
    /// "vision + force" condition, where only the operator avoids. A research
    /// setting, never the default.
    pub fn set_autonomous(&mut self, autonomous: bool) {
        self.autonomous = autonomous;
    }

    /// Whether the obstacle forces push the robot.
    pub fn is_autonomous(&self) -> bool {
        self.autonomous
    }

    /// Cycles refused since the planner was made.
    pub fn faults(&self) -> u64 {
        self.faults
    }

    /// The method's name.
    pub fn method(&self) -> &'static str {
        self.method.name()
    }

    /// The gains in use.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Swaps the method, e.g. when the operator selects another one.
    pub fn set_method(&mut self, method: Box<dyn Avoidance>) {
        self.method = method;
    }

    /// Replaces the gains.
    pub fn set_gains(&mut self, gains: Gains) {
        self.gains = gains;
    }

    /// Forgets every history (filter, damper rates), e.g. after a stop.
    pub fn reset(&mut self) {
        self.method.reset();
        self.filter.reset();
    }

    /// One cycle.
    pub fn step(&mut self, input: &DapInput<'_>) -> DapOutput {
        let g = self.gains;
        let position = input.pose.translation.vector.into();
        let r = reference(&input.pose, input.command.x_d, input.command.v_d);
        let mut dynamics = attraction_dynamics(&g, position, &r);
        let attraction = attraction(&g, position, input.velocity, &r);

        if let Some(fault) = self.check(input) {
            self.faults += 1;
            let brake = VirtualDynamics {
                drive: Vector2::zeros(),
                damping: g.m_s / FAULT_BRAKE_S,
                mass: g.m_s,
            };
            let v = if input.velocity.iter().all(|c| c.is_finite()) {
                input.velocity
            } else {
                Vector2::zeros()
            };
            return DapOutput {
                reference: r,
                attraction,
                repulsions: Vec::new(),
                feedback_force: Vector2::zeros(),
                acceleration: brake.acceleration_at(v),
                dynamics: brake,
                fault: Some(fault),
                ranges: Vec::new(),
            };
        }

        let ranges = self.filter.apply(&self.layout, input.ranges, input.dt);
        let heading = input.pose.rotation.angle();
        let repulsions = self.method.repulsions(&AvoidanceInput {
            ranges: &ranges,
            layout: &self.layout,
            heading,
            speed: input.velocity.norm(),
            dt: input.dt,
            gains: &g,
        });

        let to_robot = input.pose.rotation.inverse();
        let v_robot = to_robot * input.velocity;
        let mut feedback_force = Vector2::zeros();
        for rep in &repulsions {
            feedback_force += rep.force_at(v_robot);
            if self.autonomous {
                dynamics = dynamics.plus(input.pose.rotation * rep.push, rep.damping);
            }
        }
        let pushing = if self.autonomous {
            feedback_force
        } else {
            Vector2::zeros()
        };
        DapOutput {
            reference: r,
            attraction,
            acceleration: acceleration(&g, attraction, input.pose.rotation * pushing),
            repulsions,
            feedback_force,
            dynamics,
            fault: None,
            ranges,
        }
    }

    /// The first reason not to trust this cycle's input, if any.
    fn check(&self, input: &DapInput<'_>) -> Option<DapFault> {
        if !(input.dt.is_finite() && input.dt > 0.0) {
            return Some(DapFault::BadPeriod(input.dt));
        }
        let pose = &input.pose;
        let state = [
            pose.translation.x,
            pose.translation.y,
            pose.rotation.re,
            pose.rotation.im,
        ];
        if !state.iter().chain(input.velocity.iter()).all(|c| c.is_finite()) {
            return Some(DapFault::BadState);
        }
        let c = &input.command;
        if !c.x_d.iter().chain(c.v_d.iter()).all(|v| v.is_finite()) {
            return Some(DapFault::BadCommand);
        }
        if input.ranges.len() != self.layout.count {
            return Some(DapFault::ScanLength {
                got: input.ranges.len(),
                expected: self.layout.count,
            });
        }
        // Readings between 0 and the blanking distance are the sensor's own
        // "too close to tell" and count as no echo; anything else outside
        // [0, max range] did not come from a working transducer.
        let ceiling = self.layout.max_range_m + 0.01;
        input
            .ranges
            .iter()
            .position(|r| !(r.is_finite() && (0.0..=ceiling).contains(r)))
            .map(|sensor| DapFault::BadReading {
                sensor,
                value: input.ranges[sensor],
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::avoidance::by_name;

    #[test]
    fn free_space_gives_pure_attraction_and_no_feedback() {
        let mut dap = Dap::new(
            by_name("collision-vector").expect("known"),
            Gains::SEED_SIMULATION,
            SonarLayout::default(),
        );
        let out = dap.step(&DapInput {
            pose: Isometry2::new(Vector2::new(1.0, 1.0), 0.0),
            velocity: Vector2::zeros(),
            command: OperatorCommand {
                x_d: Vector2::new(0.0375, 0.0),
                v_d: Vector2::new(0.15, 0.0),
            },
            ranges: &[10.7; 16],
            dt: 0.25,
        });
        assert_eq!(out.feedback_force, Vector2::zeros());
        // F_m = 2·0.0375 + 10·0.15 = 1.575 N; ẍ = 0.1575 m/s².
        assert!((out.attraction - Vector2::new(1.575, 0.0)).norm() < 1e-12);
        assert!((out.acceleration - Vector2::new(0.1575, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn input_it_cannot_trust_brakes_counts_and_keeps_the_histories() {
        let mut dap = Dap::new(
            by_name("collision-vector").expect("known"),
            Gains::SEED_SIMULATION,
            SonarLayout::default(),
        );
        let good = DapInput {
            pose: Isometry2::new(Vector2::zeros(), 0.0),
            velocity: Vector2::new(0.15, 0.0),
            command: OperatorCommand {
                x_d: Vector2::new(0.0375, 0.0),
                v_d: Vector2::new(0.15, 0.0),
            },
            ranges: &[10.7; 16],
            dt: 0.25,
        };
        let mut nan_scan = [10.7; 16];
        nan_scan[3] = f64::NAN;
        let mut far_scan = [10.7; 16];
        far_scan[9] = 50.0;
        let bad = [
            (
                DapInput {
                    ranges: &[10.7; 3],
                    ..good
                },
                "scan length",
            ),
            (DapInput { ranges: &[], ..good }, "empty scan"),
            (
                DapInput {
                    ranges: &nan_scan,
                    ..good
                },
                "NaN reading",
            ),
            (
                DapInput {
                    ranges: &far_scan,
                    ..good
                },
                "reading past max range",
            ),
            (DapInput { dt: 0.0, ..good }, "zero period"),
            (DapInput { dt: -0.25, ..good }, "negative period"),
            (DapInput { dt: f64::NAN, ..good }, "NaN period"),
            (
                DapInput {
                    velocity: Vector2::new(f64::INFINITY, 0.0),
                    ..good
                },
                "velocity",
            ),
            (
                DapInput {
                    command: OperatorCommand {
                        x_d: Vector2::new(f64::NAN, 0.0),
                        v_d: Vector2::zeros(),
                    },
                    ..good
                },
                "command",
            ),
        ];
        for (n, (input, what)) in bad.iter().enumerate() {
            let out = dap.step(input);
            assert!(out.fault.is_some(), "{what}");
            assert_eq!(dap.faults(), n as u64 + 1, "{what}");
            // The law brakes a moving robot and pushes nowhere.
            assert_eq!(out.dynamics.drive, Vector2::zeros(), "{what}");
            let v = out.dynamics.integrate(Vector2::new(0.15, 0.0), 0.05);
            assert!(v.x < 0.15 * 0.7 && v.x >= 0.0, "{what}: {v}");
            assert_eq!(out.feedback_force, Vector2::zeros(), "{what}");
        }
        let out = dap.step(&good);
        assert!(out.fault.is_none());
        assert!(out.acceleration.iter().all(|a| a.is_finite()));
    }

    /// The seed's method and simulation gains with ρ_o = 1 m.
    fn collision_vector_at_1m() -> Dap {
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        Dap::new(
            by_name("collision-vector").expect("known"),
            gains,
            SonarLayout::default(),
        )
    }

    #[test]
    fn feedback_is_in_the_robot_frame_and_the_dynamics_in_the_world() {
        let mut dap = collision_vector_at_1m();
        let mut r = [10.7; 16];
        r[0] = 0.4; // 0.6 m straight ahead
        let pose = Isometry2::new(Vector2::zeros(), std::f64::consts::FRAC_PI_2);
        let out = dap.step(&DapInput {
            pose,
            velocity: Vector2::zeros(),
            command: OperatorCommand::default(),
            ranges: &r,
            dt: 0.25,
        });
        // 15·0.4 = 6 N backwards in the robot frame; facing +y, that is −y.
        assert!((out.feedback_force - Vector2::new(-6.0, 0.0)).norm() < 1e-9);
        let world = out.dynamics.force_at(Vector2::zeros());
        assert!((world - Vector2::new(0.0, -6.0)).norm() < 1e-9);
    }

    #[test]
    fn without_autonomy_the_operator_feels_the_obstacle_but_the_robot_is_not_pushed() {
        let mut dap = collision_vector_at_1m();
        dap.set_autonomous(false);
        let mut r = [10.7; 16];
        r[0] = 0.4;
        let out = dap.step(&DapInput {
            pose: Isometry2::identity(),
            velocity: Vector2::zeros(),
            command: OperatorCommand::default(),
            ranges: &r,
            dt: 0.25,
        });
        assert!((out.feedback_force - Vector2::new(-6.0, 0.0)).norm() < 1e-9);
        // At rest with no command: no attraction, and the obstacle adds nothing.
        assert_eq!(out.dynamics.force_at(Vector2::zeros()), Vector2::zeros());
        assert_eq!(out.acceleration, Vector2::zeros());
    }
}
