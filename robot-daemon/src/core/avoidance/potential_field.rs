//! The virtual force field of Borenstein and Koren (1989) as the seed
//! compares against it (Fig. 14a): a repulsion from every sonar return,
//! summed, growing as the inverse of the distance, with no damper.
//!
//! VFF sums over the cells of a certainty grid, one per return here (every
//! return has certainty 1: the ring's current scan). Its magnitude,
//! K_o (ρ_o − d) ρ_o / d, grows like 1/d near the obstacle as VFF's does and
//! vanishes at ρ_o like the other methods, so the comparison isolates what
//! the seed criticises: the sum over every return, which lets a wide wall
//! outweigh a person.

use super::{Avoidance, AvoidanceInput, Repulsion, per_return, spring};

/// The virtual force field.
#[derive(Debug, Clone, Copy, Default)]
pub struct PotentialField;

impl Avoidance for PotentialField {
    fn name(&self) -> &'static str {
        "potential-field"
    }

    fn repulsions(&mut self, input: &AvoidanceInput<'_>) -> Vec<Repulsion> {
        per_return(input, 0.0, |e, rho| {
            spring(input.gains.k_o, rho, -e.point) * (rho / e.distance().max(1e-3))
        })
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
    fn inverse_distance_growth_summed_over_returns() {
        let layout = SonarLayout::default();
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        let mut r = vec![10.7; 16];
        r[0] = 0.3; // 0.5 m: 15·0.5·2 = 15 N
        r[4] = 0.3;
        let input = AvoidanceInput {
            ranges: &r,
            layout: &layout,
            heading: 0.0,
            speed: 0.0,
            dt: 0.05,
            gains: &gains,
        };
        let out = PotentialField.repulsions(&input);
        assert_eq!(out.len(), 2);
        let total: Vector2<f64> = out.iter().map(|o| o.push).sum();
        assert!((total - Vector2::new(-15.0, -15.0)).norm() < 1e-9);
    }
}
