//! The approach guard: a speed envelope from the sonar ring that lets the
//! robot always stop before an obstacle gets inside the ring's blind zone.
//!
//! The seed's impedance balances the operator's pull D_r·V_d against each
//! obstacle's spring, so a hard enough push settles the robot closer than
//! the transducers can hear (a reading under `min_range_m` is no echo at
//! all), and from there into the wall. Whatever the planner asks, the
//! translation speed v towards any echo at distance d from the centre stays
//! where v·τ + v²/(2a) ≤ d − d_stop: after the scan's age τ and braking at
//! `a`, the robot halts at `d_stop`, which is outside the blind zone, so the
//! obstacle stays in sight.
//!
//! Only translation is limited, and only towards obstacles: a round robot
//! can always turn on the spot, and back away from what is in front of it.

use super::sonar::SonarLayout;

/// Distances and the braking rate of the guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApproachGuard {
    /// Distance from the robot centre at which the approach speed reaches
    /// zero (m).
    pub stop_distance_m: f64,
    /// Braking rate the envelope assumes (m/s²).
    pub decel_mps2: f64,
    /// How old the scan the envelope comes from may be when it is used (s):
    /// the robot travels blind for this long before it brakes.
    pub latency_s: f64,
}

/// Margin beyond the blind zone the guard stops at (m): sonar noise is
/// about a centimetre.
const BLIND_ZONE_MARGIN_M: f64 = 0.03;

impl ApproachGuard {
    /// Stops `BLIND_ZONE_MARGIN_M` outside the ring's blind zone (the mount
    /// radius plus the shortest range), braking at `decel_mps2`, on scans
    /// up to `latency_s` old.
    pub fn for_ring(layout: &SonarLayout, decel_mps2: f64, latency_s: f64) -> ApproachGuard {
        ApproachGuard {
            stop_distance_m: layout.mount_radius_m + layout.min_range_m + BLIND_ZONE_MARGIN_M,
            decel_mps2,
            latency_s: latency_s.max(0.0),
        }
    }

    /// The fastest approach that still halts at the stop distance from an
    /// echo `distance_m` away: the positive root of v·τ + v²/(2a) = gap.
    pub fn allowed_speed(&self, distance_m: f64) -> f64 {
        let gap = (distance_m - self.stop_distance_m).max(0.0);
        let a_tau = self.decel_mps2 * self.latency_s;
        (a_tau * a_tau + 2.0 * self.decel_mps2 * gap).sqrt() - a_tau
    }

    /// The envelope for one scan.
    pub fn envelope(&self, layout: &SonarLayout, ranges: &[f64]) -> SpeedEnvelope {
        let mut env = SpeedEnvelope::UNLIMITED;
        for echo in layout.echoes(ranges).into_iter().flatten() {
            let d = echo.distance();
            let cos = echo.point.x / d.max(1e-9);
            if cos.abs() < 1e-3 {
                continue;
            }
            let allowed = self.allowed_speed(d);
            // u·cos is the centre's speed towards the echo.
            let bound = allowed / cos.abs();
            if cos > 0.0 {
                env.forward_max = env.forward_max.min(bound);
            } else {
                env.backward_max = env.backward_max.min(bound);
            }
        }
        env
    }
}

/// Bounds on the translation speed u: −backward_max ≤ u ≤ forward_max.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedEnvelope {
    /// Largest forward speed (m/s).
    pub forward_max: f64,
    /// Largest backward speed (m/s).
    pub backward_max: f64,
}

impl SpeedEnvelope {
    /// No bound.
    pub const UNLIMITED: SpeedEnvelope = SpeedEnvelope {
        forward_max: f64::INFINITY,
        backward_max: f64::INFINITY,
    };

    /// `u` within the envelope.
    pub fn clamp(&self, u: f64) -> f64 {
        u.clamp(-self.backward_max, self.forward_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring() -> SonarLayout {
        SonarLayout::default()
    }

    #[test]
    fn an_echo_ahead_bounds_forward_speed_by_the_braking_distance() {
        let g = ApproachGuard::for_ring(&ring(), 1.5, 0.0);
        assert!((g.stop_distance_m - 0.38).abs() < 1e-12);
        let mut ranges = vec![10.7; 16];
        // Transducer 0 looks ahead: an echo 0.5 m from it is 0.7 m from the centre.
        ranges[0] = 0.5;
        let env = g.envelope(&ring(), &ranges);
        let expected = (2.0 * 1.5 * (0.7 - 0.38f64)).sqrt();
        assert!((env.forward_max - expected).abs() < 1e-9, "{env:?}");
        assert_eq!(env.backward_max, f64::INFINITY);
        // At the stop distance, nothing forward; backing away is free.
        ranges[0] = 0.18;
        let env = g.envelope(&ring(), &ranges);
        assert_eq!(env.clamp(0.5), 0.0);
        assert_eq!(env.clamp(-0.5), -0.5);
    }

    #[test]
    fn side_echoes_bound_less_and_no_echo_bounds_nothing() {
        let g = ApproachGuard::for_ring(&ring(), 1.5, 0.0);
        let mut ranges = vec![10.7; 16];
        assert_eq!(g.envelope(&ring(), &ranges), SpeedEnvelope::UNLIMITED);
        // Transducer 4 looks left (90°): moving forward does not approach it.
        ranges[4] = 0.2;
        assert_eq!(g.envelope(&ring(), &ranges).forward_max, f64::INFINITY);
        // Transducer 2 at 45°, 0.3 m out: 0.5 m from the centre.
        ranges[2] = 0.3;
        let env = g.envelope(&ring(), &ranges);
        let expected = (2.0 * 1.5 * (0.5 - 0.38f64)).sqrt() / 45f64.to_radians().cos();
        assert!((env.forward_max - expected).abs() < 1e-9, "{env:?}");
    }

    #[test]
    fn an_old_scan_lowers_the_bound_so_the_robot_still_halts_in_time() {
        let g = ApproachGuard::for_ring(&ring(), 1.5, 0.1);
        for d in [0.5, 0.7, 1.0, 2.0] {
            let v = g.allowed_speed(d);
            // Blind for τ at v, then braking at a: exactly the gap.
            let travel = v * g.latency_s + v * v / (2.0 * g.decel_mps2);
            assert!((travel - (d - g.stop_distance_m)).abs() < 1e-9, "d {d}: v {v}");
            assert!(v < ApproachGuard { latency_s: 0.0, ..g }.allowed_speed(d));
        }
        assert_eq!(g.allowed_speed(0.2), 0.0);
    }
}
