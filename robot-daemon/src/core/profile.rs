//! Named sets of loop periods, gains and limits.

use super::gains::{Gains, Limits};

/// Loop periods, gains and limits that belong together.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// The name users select it by.
    pub name: &'static str,
    /// T1, the servo period (s).
    pub servo_period_s: f64,
    /// T2, the DAP period, also the sonar scan period (s).
    pub dap_period_s: f64,
    /// T3, the GPP period (s); the seed requires T3 ≥ T2.
    pub gpp_period_s: f64,
    /// K_v of eq 2: X_d = K_v · V_d · T3.
    pub k_v: f64,
    /// Impedance gains.
    pub gains: Gains,
    /// Actuator limits.
    pub limits: Limits,
    /// Distance ahead of the axle of the point whose velocity the servo
    /// controls (m); see [`crate::core::servo`].
    pub control_offset_m: f64,
}

/// No profile has the name a user gave.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown profile `{0}`: choose one of {names}", names = Profile::NAMES.join(", "))]
pub struct UnknownProfile(pub String);

impl Profile {
    /// Every profile's name, default first.
    pub const NAMES: [&'static str; 2] = ["default", "paper"];

    /// The seed's own system: T1 = 50 ms, T2 = T3 = 250 ms, 0.15 m/s, the
    /// simulation gains.
    pub fn paper() -> Profile {
        Profile {
            name: "paper",
            servo_period_s: 0.05,
            dap_period_s: 0.25,
            gpp_period_s: 0.25,
            k_v: 1.0,
            gains: Gains::SEED_SIMULATION,
            limits: Limits {
                max_speed_mps: 0.15,
                max_accel_mps2: 0.5,
                max_turn_rate_rps: 1.0,
                max_turn_accel_rps2: 3.0,
                max_wheel_speed_mps: 0.3,
            },
            control_offset_m: 0.2,
        }
    }

    /// The default: T1 = 10 ms, T2 = T3 = 50 ms, up to 1.2 m/s.
    ///
    /// Why these: a 16-transducer ring fired in four groups of four opposite
    /// transducers completes a scan in about 50 ms at a 3 m working range, so
    /// T2 = 50 ms is what a sonar ring allows; the servo runs five times
    /// faster, as in the seed (T2/T1 = 5). At 1 m/s a 250 ms DAP period would
    /// let the robot travel 25 cm blind. The seed's gains stay, but the
    /// influence distance grows with speed (ρ = 0.5 m + D_r/K_o·|ẋ_s|, so
    /// 1.17 m at 1 m/s) so that the robot keeps the same stand-off at any
    /// speed and creeps through gaps it slowed down for, and distance rates
    /// are low-pass filtered (0.2 s) because sonar noise over 50 ms is a
    /// large rate.
    pub fn fast() -> Profile {
        Profile {
            name: "default",
            servo_period_s: 0.01,
            dap_period_s: 0.05,
            gpp_period_s: 0.05,
            k_v: 1.0,
            gains: Gains {
                rho_speed_s: Gains::SEED_SIMULATION.d_r / Gains::SEED_SIMULATION.k_o,
                rate_filter_s: 0.2,
                ..Gains::SEED_SIMULATION
            },
            limits: Limits {
                max_speed_mps: 1.2,
                max_accel_mps2: 1.5,
                max_turn_rate_rps: 2.5,
                max_turn_accel_rps2: 8.0,
                max_wheel_speed_mps: 1.6,
            },
            control_offset_m: 0.2,
        }
    }

    /// Looks a profile up by name.
    pub fn by_name(name: &str) -> Result<Profile, UnknownProfile> {
        match name {
            "default" => Ok(Profile::fast()),
            "paper" => Ok(Profile::paper()),
            other => Err(UnknownProfile(other.to_owned())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_resolves_and_keeps_the_seeds_rate_ratio() {
        for name in Profile::NAMES {
            let p = Profile::by_name(name).expect("listed names resolve");
            assert_eq!(p.name, name);
            assert!(p.gpp_period_s >= p.dap_period_s, "T3 >= T2 in {name}");
            assert!(p.dap_period_s > p.servo_period_s, "T2 > T1 in {name}");
            p.gains.validate().expect("shipped gains are valid");
            p.limits.validate().expect("shipped limits are valid");
        }
        assert!(Profile::by_name("fastest").is_err());
    }

    #[test]
    fn paper_profile_is_the_seeds() {
        let p = Profile::paper();
        assert_eq!((p.servo_period_s, p.dap_period_s), (0.05, 0.25));
        assert_eq!(p.limits.max_speed_mps, 0.15);
        let g = p.gains;
        assert_eq!((g.k_r, g.d_r, g.k_o, g.d_o, g.m_s), (2.0, 10.0, 15.0, 15.0, 10.0));
    }
}
