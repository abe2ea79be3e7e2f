//! Reference generation, eq 10–11: the operator's look-ahead X_d and velocity
//! V_d, given in the robot frame, placed in the world at the robot's pose.

use nalgebra::{Isometry2, Point2, Vector2};

/// The point the virtual spring pulls the robot towards, and its velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// X_r, world frame (m).
    pub position: Point2<f64>,
    /// Ẋ_r, world frame (m/s).
    pub velocity: Vector2<f64>,
}

/// Eq 10: Ẋ_r = R(θ) V_d; eq 11: X_r = x_s + R(θ) X_d.
///
/// Anchoring X_r at the robot (rather than letting it run ahead along a
/// path) bounds the operator's pull: a blocked robot is not dragged through
/// an obstacle by a spring that keeps stretching.
pub fn reference(pose: &Isometry2<f64>, x_d: Vector2<f64>, v_d: Vector2<f64>) -> Reference {
    Reference {
        position: pose * Point2::from(x_d),
        velocity: pose.rotation * v_d,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn look_ahead_is_rotated_by_the_heading_and_anchored_at_the_robot() {
        // Robot at (1, 2) facing +y: a look-ahead of 0.5 m forward and 0.1 m
        // left lands at (1 - 0.1, 2 + 0.5).
        let pose = Isometry2::new(Vector2::new(1.0, 2.0), FRAC_PI_2);
        let r = reference(&pose, Vector2::new(0.5, 0.1), Vector2::new(0.2, 0.0));
        assert!((r.position - Point2::new(0.9, 2.5)).norm() < 1e-12);
        assert!((r.velocity - Vector2::new(0.0, 0.2)).norm() < 1e-12);
    }

    #[test]
    fn heading_45_degrees_matches_hand_numbers() {
        let pose = Isometry2::new(Vector2::zeros(), std::f64::consts::FRAC_PI_4);
        let r = reference(&pose, Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0));
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!((r.position - Point2::new(h, h)).norm() < 1e-12);
        assert!((r.velocity - Vector2::new(-h, h)).norm() < 1e-12);
    }
}
