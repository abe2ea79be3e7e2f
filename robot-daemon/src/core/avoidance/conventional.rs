//! The conventional virtual impedance, eq 14, in its usual reading: for
//! every return inside ρ_o, a spring K_o(ρ_o − d) from the return to the
//! robot, and a damper −D_o(ẋ_s − ẋ_o) on the whole relative velocity, summed
//! over every detecting sensor. Obstacles are taken as still (ẋ_o = 0): a
//! sonar ring cannot measure their velocity.
//!
//! Damping the tangential motion too is what stalls it between two obstacles
//! (Fig. 11a); summing every sensor is what makes a wall outweigh a person
//! (Fig. 14a).

use super::{Avoidance, AvoidanceInput, Repulsion, per_return, spring};

/// Eq 14.
#[derive(Debug, Clone, Copy, Default)]
pub struct Conventional;

impl Avoidance for Conventional {
    fn name(&self) -> &'static str {
        "conventional"
    }

    fn repulsions(&mut self, input: &AvoidanceInput<'_>) -> Vec<Repulsion> {
        per_return(input, input.gains.d_o, |e, rho| spring(input.gains.k_o, rho, -e.point))
    }

    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::gains::Gains;
    use crate::core::sonar::SonarLayout;
    use nalgebra::Vector2;

    #[test]
    fn every_return_adds_a_spring_and_a_full_damper() {
        let layout = SonarLayout::default();
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        let mut r = vec![10.7; 16];
        r[0] = 0.4; // 0.6 m ahead
        r[1] = 0.5;
        let input = AvoidanceInput {
            ranges: &r,
            layout: &layout,
            heading: 0.0,
            speed: 0.0,
            dt: 0.25,
            gains: &gains,
        };
        let out = Conventional.repulsions(&input);
        assert_eq!(out.len(), 2);
        assert!((out[0].push - Vector2::new(-6.0, 0.0)).norm() < 1e-12);
        // Moving sideways at 0.1 m/s is damped as much as moving at it.
        let v = Vector2::new(0.0, 0.1);
        let f = out[0].force_at(v);
        assert!((f.y + 1.5).abs() < 1e-12, "−D_o·v_y = −1.5 N, got {f}");
    }
}
