//! The seed's first new impedance, eq 15: per return, the spring of eq 14
//! and a damper on the rate of change of that return's distance only, so
//! sliding past an obstacle is not braked.
//!
//! The seed writes the damper on Δd = d[t] − d[t−1] per sample. Here it is
//! on the rate ḋ = Δd / T2, so the behaviour does not change with the DAP
//! period: a seed gain D_o^Δ at period T2 corresponds to D_o = D_o^Δ · T2.
//! A sensor's rate counts only when it heard the same surface last cycle
//! (ranges continuous); a new echo has no rate yet.

use super::{Avoidance, AvoidanceInput, Repulsion, closing_influence, spring};
use crate::core::detect::{Continuity, MAX_RATE_MPS};

/// Eq 15.
#[derive(Debug, Clone, Default)]
pub struct DistanceRate {
    /// Per transducer: last distance and filtered rate.
    previous: Vec<Option<(f64, f64)>>,
}

impl Avoidance for DistanceRate {
    fn name(&self) -> &'static str {
        "distance-rate"
    }

    fn repulsions(&mut self, input: &AvoidanceInput<'_>) -> Vec<Repulsion> {
        let continuity = Continuity::default();
        let previous = std::mem::replace(&mut self.previous, vec![None; input.layout.count]);
        let mut out = Vec::new();
        for e in input.layout.echoes(input.ranges).into_iter().flatten() {
            let d = e.distance();
            let rate = previous
                .get(e.sensor)
                .copied()
                .flatten()
                .filter(|&(p, _)| continuity.joins_distances(d, p))
                .map_or(0.0, |(p, rate)| {
                    let raw = ((d - p) / input.dt.max(1e-6)).clamp(-MAX_RATE_MPS, MAX_RATE_MPS);
                    input.gains.filter_rate(rate, raw, input.dt)
                });
            self.previous[e.sensor] = Some((d, rate));
            let rho = closing_influence(input, rate);
            if d >= rho {
                continue;
            }
            let unit = -e.point / d.max(1e-9);
            out.push(Repulsion {
                push: spring(input.gains.k_o, rho, -e.point) - input.gains.d_o * rate * unit,
                damping: 0.0,
                along: -e.point,
                sensors: vec![e.sensor],
            });
        }
        out
    }

    fn reset(&mut self) {
        self.previous.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::gains::Gains;
    use crate::core::sonar::SonarLayout;
    use nalgebra::Vector2;

    #[test]
    fn approaching_adds_push_receding_pulls_and_sliding_is_free() {
        let layout = SonarLayout::default();
        let gains = Gains {
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        let mut m = DistanceRate::default();
        let scan = |d_ahead: f64| {
            let mut r = vec![10.7; 16];
            r[0] = d_ahead - 0.2;
            r
        };
        let run = |m: &mut DistanceRate, r: &[f64]| {
            let input = AvoidanceInput {
                ranges: r,
                layout: &layout,
                heading: 0.0,
                speed: 0.0,
                dt: 0.25,
                gains: &gains,
            };
            m.repulsions(&input)
        };
        let first = run(&mut m, &scan(0.8));
        assert!((first[0].push - Vector2::new(-3.0, 0.0)).norm() < 1e-9, "spring only");
        // 0.8 → 0.7 m in 0.25 s: ḋ = −0.4 m/s, damper 15·0.4 = 6 N away.
        let closer = run(&mut m, &scan(0.7));
        assert!((closer[0].push - Vector2::new(-4.5 - 6.0, 0.0)).norm() < 1e-9);
        let same = run(&mut m, &scan(0.7));
        assert!((same[0].push - Vector2::new(-4.5, 0.0)).norm() < 1e-9);
        assert_eq!(same[0].damping, 0.0, "no damper on the robot's own velocity");
    }
}
