//! The virtual mass-spring-damper, eq 12–13.
//!
//! The robot is a virtual mass M_s pulled towards the reference by F_m and
//! pushed from obstacles by the F_o of the avoidance method. Every force is
//! split into a part independent of the robot's velocity (`drive`) and a
//! damping coefficient on it, so that the servo can integrate the dynamics
//! exactly over its period: an explicit Euler step of D/M·T2 would go
//! unstable with the seed's gains when many sensors each add a damper.

use nalgebra::{Point2, Vector2};

use super::gains::Gains;
use super::reference::Reference;

/// Eq 13: F_m = −K_r (x_s − X_r) − D_r (ẋ_s − Ẋ_r), world frame.
pub fn attraction(gains: &Gains, position: Point2<f64>, velocity: Vector2<f64>, r: &Reference) -> Vector2<f64> {
    attraction_dynamics(gains, position, r).force_at(velocity)
}

/// Eq 12: ẍ_s = (F_m + Σ F_oi) / M_s.
pub fn acceleration(gains: &Gains, f_m: Vector2<f64>, f_o_sum: Vector2<f64>) -> Vector2<f64> {
    (f_m + f_o_sum) / gains.m_s
}

/// Eq 13 split into its velocity-independent part and the damper D_r.
pub fn attraction_dynamics(gains: &Gains, position: Point2<f64>, r: &Reference) -> VirtualDynamics {
    VirtualDynamics {
        drive: gains.k_r * (r.position - position) + gains.d_r * r.velocity,
        damping: gains.d_r,
        mass: gains.m_s,
    }
}

/// A force law F(v) = drive − damping·v acting on a mass, held constant
/// between two DAP cycles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualDynamics {
    /// Everything that does not depend on the robot's velocity (N, world frame).
    pub drive: Vector2<f64>,
    /// Sum of the dampers acting on the robot's own velocity (N·s/m).
    pub damping: f64,
    /// M_s (kg).
    pub mass: f64,
}

impl VirtualDynamics {
    /// Dynamics that leave a moving robot moving and a still one still.
    pub fn coast(mass: f64) -> Self {
        VirtualDynamics {
            drive: Vector2::zeros(),
            damping: 0.0,
            mass,
        }
    }

    /// The force at velocity `v`.
    pub fn force_at(&self, v: Vector2<f64>) -> Vector2<f64> {
        self.drive - self.damping * v
    }

    /// Eq 12 at velocity `v`.
    pub fn acceleration_at(&self, v: Vector2<f64>) -> Vector2<f64> {
        self.force_at(v) / self.mass
    }

    /// Adds another force law (an obstacle's) to this one.
    pub fn plus(self, drive: Vector2<f64>, damping: f64) -> Self {
        VirtualDynamics {
            drive: self.drive + drive,
            damping: self.damping + damping,
            ..self
        }
    }

    /// The velocity after `dt` seconds from `v0`, solved exactly:
    /// v(t) = v∞ + (v0 − v∞)·e^(−c t / M), v∞ = drive / c.
    pub fn integrate(&self, v0: Vector2<f64>, dt: f64) -> Vector2<f64> {
        let rate = self.damping / self.mass;
        if rate * dt < 1e-9 {
            return v0 + self.drive / self.mass * dt;
        }
        let v_inf = self.drive / self.damping;
        v_inf + (v0 - v_inf) * (-rate * dt).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed() -> Gains {
        Gains::SEED_SIMULATION
    }

    #[test]
    fn eq13_hand_numbers() {
        // x_s = (0,0), ẋ_s = (0.1, 0), X_r = (0.5, 0.2), Ẋ_r = (0.15, 0):
        // F_m = 2·(0.5, 0.2) + 10·(0.05, 0) = (1.5, 0.4).
        let r = Reference {
            position: Point2::new(0.5, 0.2),
            velocity: Vector2::new(0.15, 0.0),
        };
        let f = attraction(&seed(), Point2::origin(), Vector2::new(0.1, 0.0), &r);
        assert!((f - Vector2::new(1.5, 0.4)).norm() < 1e-12);
    }

    #[test]
    fn eq12_hand_numbers() {
        let a = acceleration(&seed(), Vector2::new(1.5, 0.4), Vector2::new(-0.5, 0.6));
        assert!((a - Vector2::new(0.1, 0.1)).norm() < 1e-12);
    }

    #[test]
    fn exact_integration_matches_fine_euler_and_settles_at_drive_over_damping() {
        let dyn_ = VirtualDynamics {
            drive: Vector2::new(3.0, -1.0),
            damping: 20.0,
            mass: 10.0,
        };
        let v0 = Vector2::new(0.5, 0.5);
        let mut v = v0;
        let n = 100_000;
        for _ in 0..n {
            v += dyn_.acceleration_at(v) * (0.25 / n as f64);
        }
        assert!((dyn_.integrate(v0, 0.25) - v).norm() < 1e-5);
        let settled = dyn_.integrate(v0, 1e3);
        assert!((settled - Vector2::new(0.15, -0.05)).norm() < 1e-12);
    }

    #[test]
    fn stiff_damping_never_overshoots() {
        // 16 sensors × D_o = 15 on M_s = 10 over T2 = 0.25 s: explicit Euler
        // would flip the sign of v (factor 1 − 24·0.25 = −5); exact does not.
        let dyn_ = VirtualDynamics {
            drive: Vector2::zeros(),
            damping: 240.0,
            mass: 10.0,
        };
        let v = dyn_.integrate(Vector2::new(1.0, 0.0), 0.25);
        assert!(v.x > 0.0 && v.x < 1e-2);
    }
}
