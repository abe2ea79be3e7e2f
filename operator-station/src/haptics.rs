//! Force reflection at the operator, eq 4–5: τ_b = sat(K_b F_b).

use nalgebra::Vector2;

/// How the torque is limited to what the joystick's motors can give.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Saturation {
    /// Eq 5 as printed: each axis clipped to ±x_max on its own. A large
    /// force along one axis keeps its full other axis, so the felt
    /// direction can turn.
    PerAxis,
    /// The vector scaled down to length x_max: the felt direction is the
    /// robot's.
    PreserveDirection,
}

/// Eq 4 with eq 5: τ_b = sat(K_b F_b), limit `x_max` per axis or on the length.
pub fn torque(f_b: Vector2<f64>, k_b: f64, x_max: f64, mode: Saturation) -> Vector2<f64> {
    let t = k_b * f_b;
    if !t.iter().all(|c| c.is_finite()) {
        // A force that is not a number is no force to apply.
        return Vector2::zeros();
    }
    match mode {
        Saturation::PerAxis => t.map(|c| sat(c, x_max)),
        Saturation::PreserveDirection => {
            let n = t.norm();
            if n > x_max { t * (x_max / n) } else { t }
        }
    }
}

/// Eq 5: x if |x| ≤ x_max, otherwise sign(x)·x_max.
pub fn sat(x: f64, x_max: f64) -> f64 {
    x.clamp(-x_max, x_max)
}

/// Where τ_b goes: the joystick's motors, or for now the terminal. Called
/// from the GPP thread every T3; must not block.
pub trait HapticSink: Send {
    /// Renders this period's torque.
    fn render(&mut self, torque: &crate::link::Torque);
    /// Removes any force: on exit, disconnect and stale feedback.
    fn release(&mut self);
}

/// No motors: the torque is shown on the status line only.
#[derive(Debug, Default)]
pub struct TerminalIndicator {
    /// The torque being shown.
    pub shown: crate::link::Torque,
}

impl HapticSink for TerminalIndicator {
    fn render(&mut self, torque: &crate::link::Torque) {
        self.shown = *torque;
    }

    fn release(&mut self) {
        self.shown = crate::link::Torque::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq5_hand_numbers() {
        assert_eq!(sat(0.3, 1.0), 0.3);
        assert_eq!(sat(-2.5, 1.0), -1.0);
        assert_eq!(sat(7.0, 1.0), 1.0);
    }

    #[test]
    fn per_axis_turns_the_direction_and_preserving_does_not() {
        let f = Vector2::new(4.0, 1.0);
        let a = torque(f, 0.5, 1.0, Saturation::PerAxis);
        assert_eq!(a, Vector2::new(1.0, 0.5));
        let p = torque(f, 0.5, 1.0, Saturation::PreserveDirection);
        assert!((p.norm() - 1.0).abs() < 1e-12);
        assert!((p.y / p.x - 0.25).abs() < 1e-12);
        assert_eq!(
            torque(Vector2::new(f64::NAN, 0.0), 1.0, 1.0, Saturation::PerAxis),
            Vector2::zeros()
        );
    }
}
