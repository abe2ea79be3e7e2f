//! Differential-drive plant (seed eq 6–9): u = (v_R + v_L)/2, ω = (v_R − v_L)/l.
//!
//! Two poses are kept: the true one, moved by the wheel speeds after slip,
//! and the odometry, integrated from what the encoders report. Encoders count
//! wheel rotation, so they see the commanded speed (plus their own error) but
//! not the slip: odometry drifts from the truth exactly as on the real base.

use nalgebra::{Isometry2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Plant parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Distance between the wheels, l in eq 7 (0.35 m: the seed's base).
    pub wheel_base_m: f64,
    /// Relative standard deviation of each wheel's ground speed per step
    /// (slip); 0 means the wheels roll perfectly.
    pub slip_sd: f64,
    /// Relative standard deviation of each encoder's speed per step; 0 means
    /// exact encoders.
    pub encoder_noise_sd: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            wheel_base_m: 0.35,
            slip_sd: 0.0,
            encoder_noise_sd: 0.0,
        }
    }
}

/// Planar pose as plain numbers, integrated exactly per step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    x: f64,
    y: f64,
    theta: f64,
}

impl Pose {
    fn from_isometry(p: &Isometry2<f64>) -> Self {
        Pose {
            x: p.translation.x,
            y: p.translation.y,
            theta: p.rotation.angle(),
        }
    }

    fn to_isometry(self) -> Isometry2<f64> {
        Isometry2::new(Vector2::new(self.x, self.y), self.theta)
    }

    /// Constant (u, ω) for `dt`: the exact arc, written with sinc so that
    /// ω → 0 tends smoothly to the straight line instead of dividing by ω.
    fn advance(self, u: f64, omega: f64, dt: f64) -> Self {
        let half = omega * dt / 2.0;
        let chord = u * dt * sinc(half);
        let mid = self.theta + half;
        Pose {
            x: self.x + chord * mid.cos(),
            y: self.y + chord * mid.sin(),
            theta: wrap_angle(self.theta + omega * dt),
        }
    }
}

/// `pose` moved by a constant translation speed `u` and turn rate `omega`
/// for `dt`: eq 8–9 integrated in closed form (the exact arc, straight as
/// ω → 0), heading wrapped to (−π, π]. The plant steps with it, and the
/// CAN backend's odometry integrates encoder increments with it (u = Δs,
/// ω = Δθ, dt = 1), so the two agree to rounding on the same wheel motion.
pub fn advance_pose(pose: &Isometry2<f64>, u: f64, omega: f64, dt: f64) -> Isometry2<f64> {
    Pose::from_isometry(pose).advance(u, omega, dt).to_isometry()
}

/// sin(x)/x, with its Taylor series near 0.
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        let x2 = x * x;
        1.0 - x2 / 6.0 + x2 * x2 / 120.0
    } else {
        x.sin() / x
    }
}

/// Angle wrapped to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// The simulated base.
#[derive(Debug, Clone)]
pub struct DiffDrive {
    config: PlantConfig,
    truth: Pose,
    odom: Pose,
    twist: (f64, f64),
    /// Wheel travel (right, left) as the encoders measured it, m.
    encoder_travel: (f64, f64),
    rng: ChaCha8Rng,
}

impl DiffDrive {
    /// A base at `pose` (odometry starts there too), noise seeded by `seed`.
    pub fn new(config: PlantConfig, pose: Isometry2<f64>, seed: u64) -> Self {
        let p = Pose::from_isometry(&pose);
        DiffDrive {
            config,
            truth: p,
            odom: p,
            twist: (0.0, 0.0),
            encoder_travel: (0.0, 0.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The parameters.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Apply wheel speeds (m/s) for `dt` seconds, integrating exactly for the
    /// constant (u, ω) of the step. Slip perturbs the true wheel speeds;
    /// encoder noise perturbs only the odometry. Non-finite speeds or a
    /// non-positive `dt` leave the base where it is (velocity zero).
    pub fn step(&mut self, v_right: f64, v_left: f64, dt: f64) {
        if !(v_right.is_finite() && v_left.is_finite() && dt.is_finite() && dt > 0.0) {
            self.twist = (0.0, 0.0);
            return;
        }
        let (slip_r, slip_l) = (
            self.relative_noise(self.config.slip_sd),
            self.relative_noise(self.config.slip_sd),
        );
        let (enc_r, enc_l) = (
            self.relative_noise(self.config.encoder_noise_sd),
            self.relative_noise(self.config.encoder_noise_sd),
        );
        let (u, omega) = self.wheel_speeds_to_twist(v_right * slip_r, v_left * slip_l);
        self.truth = self.truth.advance(u, omega, dt);
        self.twist = (u, omega);
        let (uo, wo) = self.wheel_speeds_to_twist(v_right * enc_r, v_left * enc_l);
        self.odom = self.odom.advance(uo, wo, dt);
        self.encoder_travel.0 += v_right * enc_r * dt;
        self.encoder_travel.1 += v_left * enc_l * dt;
    }

    /// 1 + sd·N(0, 1); exactly 1 (and no random draw) when sd is 0, so a
    /// noiseless plant is bit-for-bit repeatable whatever the seed.
    fn relative_noise(&mut self, sd: f64) -> f64 {
        if sd > 0.0 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            1.0 + sd * n
        } else {
            1.0
        }
    }

    /// True pose.
    pub fn pose(&self) -> Isometry2<f64> {
        self.truth.to_isometry()
    }

    /// Pose integrated from the (noisy) encoders.
    pub fn odometry(&self) -> Isometry2<f64> {
        self.odom.to_isometry()
    }

    /// Cumulative wheel travel (right, left) since creation as the encoders
    /// measured it (m, forward positive): the same noisy wheel speeds the
    /// odometry integrates, so counts derived from it agree with
    /// [`DiffDrive::odometry`], and neither sees slip.
    pub fn encoder_travel_m(&self) -> (f64, f64) {
        self.encoder_travel
    }

    /// True (u, ω) of the last step, m/s and rad/s.
    pub fn velocity(&self) -> (f64, f64) {
        self.twist
    }

    /// Eq 6–7: (u, ω) = ((v_R + v_L)/2, (v_R − v_L)/l).
    pub fn wheel_speeds_to_twist(&self, v_right: f64, v_left: f64) -> (f64, f64) {
        ((v_right + v_left) / 2.0, (v_right - v_left) / self.config.wheel_base_m)
    }

    /// Inverse of eq 6–7: wheel speeds (v_R, v_L) for a twist (u, ω).
    pub fn twist_to_wheel_speeds(&self, u: f64, omega: f64) -> (f64, f64) {
        let half = omega * self.config.wheel_base_m / 2.0;
        (u + half, u - half)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinc_is_continuous() {
        assert!((sinc(1e-4 - 1e-12) - sinc(1e-4 + 1e-12)).abs() < 1e-15);
        assert!((sinc(0.5) - 0.5f64.sin() / 0.5).abs() < 1e-15);
    }

    #[test]
    fn encoder_travel_follows_the_encoders_not_the_slip() {
        let slippy = PlantConfig {
            slip_sd: 0.2,
            ..PlantConfig::default()
        };
        let mut d = DiffDrive::new(slippy, Isometry2::identity(), 3);
        for _ in 0..100 {
            d.step(0.3, -0.1, 0.01);
        }
        let (r, l) = d.encoder_travel_m();
        assert!((r - 0.3).abs() < 1e-12 && (l + 0.1).abs() < 1e-12, "{r} {l}");
        // Invalid input moves nothing, encoders included.
        d.step(f64::NAN, 0.1, 0.01);
        assert_eq!(d.encoder_travel_m(), (r, l));
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }
}
