//! Obstacle avoidance methods: each turns a sonar scan into the virtual
//! repulsive forces F_oi of eq 12, one type per method behind [`Avoidance`].
//!
//! Adding a method means a new file with a type that implements the trait
//! and one line in [`by_name`]; the other methods and the DAP do not change.

mod collision_vector;
mod conventional;
mod distance_rate;
mod potential_field;

pub use collision_vector::CollisionVectorMethod;
pub use conventional::Conventional;
pub use distance_rate::DistanceRate;
pub use potential_field::PotentialField;

use nalgebra::Vector2;

use super::gains::Gains;
use super::sonar::{Echo, SonarLayout};

/// What a method sees each DAP cycle.
#[derive(Debug, Clone, Copy)]
pub struct AvoidanceInput<'a> {
    /// The filtered scan, one range per transducer (m from the transducer).
    pub ranges: &'a [f64],
    /// Where the transducers are.
    pub layout: &'a SonarLayout,
    /// The robot's heading in the world (rad), to follow obstacles while it turns.
    pub heading: f64,
    /// The robot's speed |ẋ_s| (m/s), for the speed-dependent influence
    /// distance ([`Gains::influence`]).
    pub speed: f64,
    /// Seconds since the previous cycle (T2); rates are Δ/dt.
    pub dt: f64,
    /// The gains every method shares.
    pub gains: &'a Gains,
}

/// One obstacle's (or one return's) force law, robot frame:
/// F(v) = push − damping · v, where v is the robot's velocity.
#[derive(Debug, Clone, PartialEq)]
pub struct Repulsion {
    /// The part of the force that does not depend on the robot's velocity (N).
    pub push: Vector2<f64>,
    /// A damper on the robot's own velocity (N·s/m); only the conventional
    /// method has one.
    pub damping: f64,
    /// The vector from the obstacle to the robot centre that the force acts
    /// along (its length is the distance): the collision vector for the
    /// seed's method, the return's own direction for per-return methods.
    pub along: Vector2<f64>,
    /// The transducers that produced it.
    pub sensors: Vec<usize>,
}

impl Repulsion {
    /// The force at robot velocity `v` (robot frame).
    pub fn force_at(&self, v: Vector2<f64>) -> Vector2<f64> {
        self.push - self.damping * v
    }
}

/// An obstacle avoidance method. Implementations keep whatever they need
/// between cycles (previous distances for a damper) and nothing else.
pub trait Avoidance: Send {
    /// The name users select it by.
    fn name(&self) -> &'static str;

    /// The repulsions for this cycle's scan.
    fn repulsions(&mut self, input: &AvoidanceInput<'_>) -> Vec<Repulsion>;

    /// Forgets the history, e.g. after a stop.
    fn reset(&mut self);
}

/// Every method's name, the default first.
pub const METHODS: [&str; 4] = ["collision-vector", "distance-rate", "conventional", "potential-field"];

/// No method has the name a user gave.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown avoidance method `{0}`: choose one of {names}", names = METHODS.join(", "))]
pub struct UnknownMethod(pub String);

/// The method called `name`, fresh.
pub fn by_name(name: &str) -> Result<Box<dyn Avoidance>, UnknownMethod> {
    Ok(match name {
        "collision-vector" => Box::new(CollisionVectorMethod::default()),
        "distance-rate" => Box::new(DistanceRate::default()),
        "conventional" => Box::new(Conventional),
        "potential-field" => Box::new(PotentialField),
        other => return Err(UnknownMethod(other.to_owned())),
    })
}

/// One repulsion per echo inside the influence distance at the robot's
/// speed (the per-return methods), with `push(echo, ρ)` and `damping` each.
fn per_return(input: &AvoidanceInput<'_>, damping: f64, push: impl Fn(&Echo, f64) -> Vector2<f64>) -> Vec<Repulsion> {
    let rho = input.gains.influence(input.speed);
    input
        .layout
        .echoes(input.ranges)
        .into_iter()
        .flatten()
        .filter(|e| e.distance() < rho)
        .map(|e| Repulsion {
            push: push(&e, rho),
            damping,
            along: -e.point,
            sensors: vec![e.sensor],
        })
        .collect()
}

/// The spring every method shares: K_o (ρ − d) along the unit vector from
/// the obstacle to the robot, for an influence distance ρ.
fn spring(k_o: f64, rho: f64, along: Vector2<f64>) -> Vector2<f64> {
    let d = along.norm().max(1e-9);
    k_o * (rho - d).max(0.0) * (along / d)
}

/// The influence distance for an obstacle closing at `-rate` (m/s): a
/// person walking at the robot counts as much as the robot driving at them.
fn closing_influence(input: &AvoidanceInput<'_>, rate: f64) -> f64 {
    input.gains.influence(input.speed.max(-rate))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_listed_method_resolves_to_itself() {
        for name in METHODS {
            assert_eq!(by_name(name).expect("listed").name(), name);
        }
        let err = by_name("vfh").err().expect("unknown");
        assert!(err.to_string().contains("collision-vector"));
    }

    #[test]
    fn shared_spring_hand_numbers() {
        let g = Gains {
            k_o: 15.0,
            rho_o: 1.0,
            ..Gains::SEED_SIMULATION
        };
        // 0.6 m away straight ahead: 15·0.4 = 6 N backwards.
        let f = spring(g.k_o, g.rho_o, Vector2::new(-0.6, 0.0));
        assert!((f - Vector2::new(-6.0, 0.0)).norm() < 1e-12);
        assert_eq!(spring(g.k_o, g.rho_o, Vector2::new(0.0, 1.5)), Vector2::zeros());
    }
}
