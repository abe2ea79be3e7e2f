//! Impedance gains and actuator limits.

use serde::{Deserialize, Serialize};

/// Gains of the virtual impedance (eq 12–19), shared by every avoidance
/// method so that methods are compared on equal terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// K_r, spring between the robot and the reference point (N/m).
    pub k_r: f64,
    /// D_r, damper between the robot and the reference point (N·s/m).
    pub d_r: f64,
    /// K_o, spring between the robot and an obstacle (N/m).
    pub k_o: f64,
    /// D_o, damper between the robot and an obstacle (N·s/m).
    pub d_o: f64,
    /// M_s, virtual mass: the rigidity of the trajectory, not the robot's mass (kg).
    pub m_s: f64,
    /// ρ_o, distance from the robot centre inside which an obstacle repels (m).
    pub rho_o: f64,
    /// How much ρ_o grows with speed (s): ρ = ρ_o + this·v, where v is the
    /// robot's speed, or an obstacle's closing speed where the method
    /// measures it and it is larger. The operator's pull D_r·V_d compresses
    /// an obstacle's spring by D_r·V_d/K_o, so with D_r/K_o here the robot
    /// stands off the same distance at any speed, and a person walking at
    /// it is felt as early as one it drives at. 0 in the seed.
    #[serde(default)]
    pub rho_speed_s: f64,
    /// Time constant of the low-pass filter on distance rates (s). The
    /// sonar's centimetre noise over a short DAP period is a large rate:
    /// 2 cm in 50 ms is 0.4 m/s, 6 N through D_o. 0 uses the raw Δd/T2, as
    /// the seed does at its 250 ms.
    #[serde(default)]
    pub rate_filter_s: f64,
}

impl Gains {
    /// The seed's simulation gains (Figs. 11, 12, 14): K_r=2, D_r=10, K_o=15,
    /// D_o=15, M_s=10. The seed gives ρ_o only as "the measurable range of
    /// an ultrasonic sensor", which would make every wall in the building
    /// repel; 0.5 m (0.3 m of clearance for a 0.2 m robot) stops a robot at
    /// the seed's 0.15 m/s with room to spare (the operator's pull D_r·V_d =
    /// 1.5 N balances the spring 0.1 m inside ρ_o) and still lets it through
    /// the Fig. 11 channel.
    pub const SEED_SIMULATION: Gains = Gains {
        k_r: 2.0,
        d_r: 10.0,
        k_o: 15.0,
        d_o: 15.0,
        m_s: 10.0,
        rho_o: 0.5,
        rho_speed_s: 0.0,
        rate_filter_s: 0.0,
    };

    /// The seed's experiment gains (Fig. 18): K_r=2, D_r=10, K_o=4, D_o=10, M_s=10.
    pub const SEED_EXPERIMENT: Gains = Gains {
        k_o: 4.0,
        d_o: 10.0,
        ..Gains::SEED_SIMULATION
    };

    /// The influence distance at robot speed `speed` (m/s).
    pub fn influence(&self, speed: f64) -> f64 {
        self.rho_o + self.rho_speed_s * speed.abs()
    }

    /// Low-pass filters a distance rate: `previous` is last cycle's
    /// filtered rate, `raw` this cycle's Δd/dt.
    pub fn filter_rate(&self, previous: f64, raw: f64, dt: f64) -> f64 {
        if !(dt.is_finite() && dt > 0.0 && raw.is_finite()) {
            return previous;
        }
        if self.rate_filter_s <= 0.0 {
            return raw;
        }
        previous + (raw - previous) * dt / (self.rate_filter_s + dt)
    }

    /// Every gain with its configuration name, as `SetParams` names them.
    pub fn named(&self) -> [(&'static str, f64); 8] {
        [
            ("k_r", self.k_r),
            ("d_r", self.d_r),
            ("k_o", self.k_o),
            ("d_o", self.d_o),
            ("m_s", self.m_s),
            ("rho_o", self.rho_o),
            ("rho_speed_s", self.rho_speed_s),
            ("rate_filter_s", self.rate_filter_s),
        ]
    }

    /// These gains with the one called `name` set to `value`, validated.
    pub fn with_named(&self, name: &str, value: f64) -> Result<Gains, GainChangeError> {
        let mut g = *self;
        let slot = match name {
            "k_r" => &mut g.k_r,
            "d_r" => &mut g.d_r,
            "k_o" => &mut g.k_o,
            "d_o" => &mut g.d_o,
            "m_s" => &mut g.m_s,
            "rho_o" => &mut g.rho_o,
            "rho_speed_s" => &mut g.rho_speed_s,
            "rate_filter_s" => &mut g.rate_filter_s,
            other => return Err(GainChangeError::Unknown(other.to_owned())),
        };
        *slot = value;
        g.validate()?;
        Ok(g)
    }

    /// Checks that every gain is finite and has the sign the model needs.
    pub fn validate(&self) -> Result<(), InvalidGain> {
        // Zero switches a term off; the mass divides, so it must be positive.
        match first_not(&self.named(), |name, v| v > 0.0 || (v == 0.0 && name != "m_s")) {
            Some((name, value)) => Err(InvalidGain { name, value }),
            None => Ok(()),
        }
    }
}

impl Default for Gains {
    /// The seed's simulation gains.
    fn default() -> Self {
        Gains::SEED_SIMULATION
    }
}

/// A gain that is not finite, negative, or (for the mass) zero.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("gain `{name}` = {value} must be finite and non-negative (m_s positive)")]
pub struct InvalidGain {
    /// Which gain.
    pub name: &'static str,
    /// Its rejected value.
    pub value: f64,
}

/// A gain change a user asked for cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainChangeError {
    /// No gain has that name.
    #[error("unknown gain `{0}`: choose one of k_r, d_r, k_o, d_o, m_s, rho_o, rho_speed_s, rate_filter_s")]
    Unknown(String),
    /// The value is not one the gain can take.
    #[error(transparent)]
    Invalid(#[from] InvalidGain),
}

/// What the base may do, enforced in the servo whatever the planner asks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest forward or backward speed |u| (m/s).
    pub max_speed_mps: f64,
    /// Largest change of u per second (m/s²), speeding up or braking.
    pub max_accel_mps2: f64,
    /// Largest turn rate |ω| (rad/s).
    pub max_turn_rate_rps: f64,
    /// Largest change of ω per second (rad/s²).
    pub max_turn_accel_rps2: f64,
    /// Largest speed of either wheel (m/s); both are scaled together, so the
    /// path's curvature is kept.
    pub max_wheel_speed_mps: f64,
}

impl Limits {
    /// Checks that every limit is a positive finite number: the servo
    /// clamps to them, and a clamp to a NaN or negative bound is no limit.
    pub fn validate(&self) -> Result<(), InvalidLimit> {
        let named = [
            ("max_speed_mps", self.max_speed_mps),
            ("max_accel_mps2", self.max_accel_mps2),
            ("max_turn_rate_rps", self.max_turn_rate_rps),
            ("max_turn_accel_rps2", self.max_turn_accel_rps2),
            ("max_wheel_speed_mps", self.max_wheel_speed_mps),
        ];
        match first_not(&named, |_, v| v > 0.0) {
            Some((name, value)) => Err(InvalidLimit { name, value }),
            None => Ok(()),
        }
    }
}

/// The first named value that is not finite or fails `ok`.
fn first_not(named: &[(&'static str, f64)], ok: impl Fn(&str, f64) -> bool) -> Option<(&'static str, f64)> {
    named.iter().copied().find(|&(name, v)| !(v.is_finite() && ok(name, v)))
}

/// A limit that is not a positive finite number.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("limit `{name}` = {value} must be a positive, finite number")]
pub struct InvalidLimit {
    /// Which limit.
    pub name: &'static str,
    /// Its rejected value.
    pub value: f64,
}
