//! The seed's method, eq 16–19: one force per obstacle along its collision
//! vector C, a spring on ‖C‖ and a damper on its rate of change:
//! F_o = K_o (ρ_o − ‖C‖) Ĉ − D_o (d‖C‖/dt) Ĉ, for ‖C‖ < ρ_o.
//!
//! The rate comes from the same obstacle's ‖C‖ last cycle, found by bearing
//! in the world frame ([`ObstacleTracker`]), divided by T2 (see
//! `distance_rate` for how this maps to the seed's per-sample Δ), low-pass
//! filtered when the gains ask for it.

use super::{Avoidance, AvoidanceInput, Repulsion, closing_influence, spring};
use crate::core::detect::{Continuity, ObstacleTracker, collision_vectors};

/// Eq 19 with collision vectors from eq 16–18.
#[derive(Debug, Clone, Default)]
pub struct CollisionVectorMethod {
    tracker: ObstacleTracker,
}

impl Avoidance for CollisionVectorMethod {
    fn name(&self) -> &'static str {
        "collision-vector"
    }

    fn repulsions(&mut self, input: &AvoidanceInput<'_>) -> Vec<Repulsion> {
        let vectors = collision_vectors(
            &input.layout.echoes(input.ranges),
            Continuity::default(),
            input.layout.beam_half_angle_rad,
        );
        let bearings: Vec<(f64, f64)> = vectors
            .iter()
            .map(|c| {
                let towards = -c.vector;
                (input.heading + towards.y.atan2(towards.x), c.distance())
            })
            .collect();
        let rates = self.tracker.rates(&bearings, input.dt, input.gains);
        vectors
            .into_iter()
            .zip(rates)
            .map(|(c, rate)| (closing_influence(input, rate), c, rate))
            .filter(|(rho, c, _)| c.distance() < *rho)
            .map(|(rho, c, rate)| Repulsion {
                push: spring(input.gains.k_o, rho, c.vector) - input.gains.d_o * rate * c.unit(),
                damping: 0.0,
                along: c.vector,
                sensors: c.sensors,
            })
            .collect()
    }

    fn reset(&mut self) {
        self.tracker.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::gains::Gains;
    use crate::core::sonar::SonarLayout;
    use nalgebra::Vector2;

    fn run(m: &mut CollisionVectorMethod, r: &[f64], heading: f64) -> Vec<Repulsion> {
        let layout = SonarLayout::default();
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        let input = AvoidanceInput {
            ranges: r,
            layout: &layout,
            heading,
            speed: 0.0,
            dt: 0.25,
            gains: &gains,
        };
        m.repulsions(&input)
    }

    #[test]
    fn a_wall_seen_by_three_sensors_gives_one_force_along_its_normal() {
        // Wall 0.8 m ahead. Transducer 0 hears it straight ahead; 15 and 1,
        // whose axes are 22.5° off its normal, hear it at the edge of their
        // 15° cones, 7.5° off the normal.
        let d = 0.8;
        let side = (d - 0.2 * 22.5f64.to_radians().cos()) / 7.5f64.to_radians().cos();
        let mut r = vec![10.7; 16];
        r[0] = d - 0.2;
        r[1] = side;
        r[15] = side;
        let out = run(&mut CollisionVectorMethod::default(), &r, 0.0);
        assert_eq!(out.len(), 1, "one obstacle, one force");
        // K_o (ρ_o − 0.8) = 15·0.2 = 3 N straight back.
        assert!((out[0].push - Vector2::new(-3.0, 0.0)).norm() < 1e-6, "{}", out[0].push);
        assert_eq!(out[0].sensors.len(), 3, "Case III");
    }

    #[test]
    fn damper_follows_the_same_obstacle_while_the_robot_turns() {
        let mut m = CollisionVectorMethod::default();
        let mut r = vec![10.7; 16];
        r[4] = 0.6; // 0.8 m to the left, heading 0
        run(&mut m, &r, 0.0);
        // The robot turned left by one sensor spacing and came 0.1 m
        // closer: the obstacle is now on transducer 3, same world bearing.
        let mut r = vec![10.7; 16];
        r[3] = 0.5;
        let out = run(&mut m, &r, 22.5f64.to_radians());
        // ḋ = −0.4 m/s → damper 6 N, spring 15·0.3 = 4.5 N, both away.
        assert!((out[0].push.norm() - 10.5).abs() < 1e-9, "{}", out[0].push.norm());
    }
}
