//! Delay-aware shaping, beyond the seed (which ignores network delay).
//!
//! With a round trip of τ the operator steers by a picture τ old and the
//! robot obeys a stick τ old, so the robot covers v·τ blind; and the force
//! loop through the operator's hand (F_b → τ_b → X_m → robot → F_b) has τ
//! of delay in it, which makes a stiff force ring. Two remedies, both on
//! the operator station and both off (no change at all) on a fast link:
//!
//! - **Speed cap**: the commanded speed is held to `blind_distance_m / τ`,
//!   so the robot never goes more than that far on one round trip of old
//!   information. τ is the larger of the smoothed round trip and the age of
//!   the newest feedback, so a silent link slows the robot too.
//! - **Force gain**: K_b is scaled by `min(1, reference_rtt_s / τ)`, which
//!   keeps the force loop's gain × delay product from growing with τ. Here
//!   τ is the smoothed round trip alone: a silent link already fades the
//!   torque to zero (`HapticConfig::fade_s`).

use serde::Serialize;

/// The remedy's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayShaping {
    /// Farthest the robot may travel per round trip (m).
    pub blind_distance_m: f64,
    /// Round trip up to which K_b is used as configured (s).
    pub reference_rtt_s: f64,
    /// The cap never goes below this speed (m/s): the robot stays drivable
    /// on a very slow link.
    pub floor_mps: f64,
}

impl Default for DelayShaping {
    /// 0.1 m per round trip: no cap below 83 ms RTT at the default 1.2 m/s
    /// top speed, 0.33 m/s at 300 ms, 0.1 m/s at 1 s. Full K_b up to 150 ms.
    fn default() -> Self {
        DelayShaping {
            blind_distance_m: 0.1,
            reference_rtt_s: 0.15,
            floor_mps: 0.05,
        }
    }
}

impl DelayShaping {
    /// The fastest speed to ask for with round trip `rtt_s` (m/s).
    pub fn speed_cap(&self, rtt_s: f64) -> f64 {
        if !(rtt_s.is_finite() && rtt_s > 0.0) {
            return f64::INFINITY;
        }
        (self.blind_distance_m / rtt_s).max(self.floor_mps)
    }

    /// The factor on K_b with round trip `rtt_s`.
    pub fn force_scale(&self, rtt_s: f64) -> f64 {
        if !(rtt_s.is_finite() && rtt_s > self.reference_rtt_s) {
            return 1.0;
        }
        self.reference_rtt_s / rtt_s
    }
}

/// A round-trip estimate that follows rises at once and falls slowly: the
/// larger of the newest sample and an average with a gain of 1/8 (TCP's SRTT).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RttEstimate {
    smoothed_s: Option<f64>,
    newest_s: Option<f64>,
}

impl RttEstimate {
    /// One more round trip (s).
    pub fn sample(&mut self, rtt_s: f64) {
        if !(rtt_s.is_finite() && rtt_s >= 0.0) {
            return;
        }
        self.smoothed_s = Some(self.smoothed_s.map_or(rtt_s, |s| s + (rtt_s - s) / 8.0));
        self.newest_s = Some(rtt_s);
    }

    /// The estimate (s), if any sample came in.
    pub fn get(&self) -> Option<f64> {
        match (self.smoothed_s, self.newest_s) {
            (Some(s), Some(n)) => Some(s.max(n)),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn no_change_on_a_fast_link() {
        let d = DelayShaping::default();
        // At 50 ms the cap is 2 m/s, over any robot's top speed here.
        assert!(d.speed_cap(0.05) >= 2.0);
        assert_eq!(d.force_scale(0.05), 1.0);
        assert_eq!(d.speed_cap(0.0), f64::INFINITY);
        assert_eq!(d.speed_cap(f64::NAN), f64::INFINITY);
    }

    #[test]
    fn slow_links_slow_the_robot_and_soften_the_force() {
        let d = DelayShaping::default();
        assert!((d.speed_cap(0.3) - 0.1 / 0.3).abs() < 1e-12);
        assert!((d.speed_cap(1.0) - 0.1).abs() < 1e-12);
        assert_eq!(d.speed_cap(100.0), d.floor_mps);
        assert!((d.force_scale(0.6) - 0.25).abs() < 1e-12);
    }

    #[test]
    fn estimate_rises_at_once_and_falls_slowly() {
        let mut e = RttEstimate::default();
        assert_eq!(e.get(), None);
        e.sample(0.1);
        e.sample(0.5);
        assert_eq!(e.get(), Some(0.5));
        for _ in 0..40 {
            e.sample(0.5);
        }
        e.sample(0.1);
        // One fast sample after a slow spell: 0.5 − 0.4/8.
        let got = e.get().unwrap();
        assert!((got - 0.45).abs() < 0.01, "{got}");
        e.sample(f64::NAN);
        assert_eq!(e.get(), Some(got));
    }
}
