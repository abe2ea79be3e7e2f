//! The dynamic avoidance planner (T2): one cycle from the operator's
//! command, the robot's state and a sonar scan to the virtual dynamics the
//! servo integrates, and the force F_b fed back to the operator (eq 3).

use nalgebra::{Isometry2, Vector2};

use super::avoidance::{Avoidance, AvoidanceInput, Repulsion};
use super::gains::Gains;
use super::impedance::{VirtualDynamics, attraction_dynamics};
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
}

/// The planner: an avoidance method, the gains and the sonar filter.
pub struct Dap {
    method: Box<dyn Avoidance>,
    gains: Gains,
    layout: SonarLayout,
    filter: ScanFilter,
}

impl Dap {
    /// A planner with the given method, gains and ring.
    pub fn new(method: Box<dyn Avoidance>, gains: Gains, layout: SonarLayout) -> Self {
        Dap {
            method,
            gains,
            layout,
            filter: ScanFilter::default(),
        }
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
        let attraction = dynamics.force_at(input.velocity);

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
            dynamics = dynamics.plus(input.pose.rotation * rep.push, rep.damping);
        }
        DapOutput {
            reference: r,
            attraction,
            acceleration: dynamics.acceleration_at(input.velocity),
            repulsions,
            feedback_force,
            dynamics,
        }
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
    fn feedback_is_in_the_robot_frame_and_the_dynamics_in_the_world() {
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        let mut dap = Dap::new(
            by_name("collision-vector").expect("known"),
            gains,
            SonarLayout::default(),
        );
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
}
