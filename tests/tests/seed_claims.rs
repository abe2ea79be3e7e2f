//! The seed paper's simulation claims (§4.1, Figs. 11, 12 and 14), checked
//! on the shipped scenarios with the `paper` profile: the seed's periods,
//! speed and gains, the same for every method, several noise seeds each.
//!
//! These protect the reason the project exists: if a change makes the
//! collision-vector method lose what the seed says it has over the others,
//! one of these fails. They assert on metrics, never on golden numbers.

use std::path::PathBuf;

use robot_daemon::core::profile::Profile;
use robot_daemon::simulate::{self, SimConfig, SimReport};
use sim_robot::scenario::Scenario;

const SEEDS: [u64; 3] = [1, 2, 3];

fn scenario(name: &str) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../sim-robot/scenarios")
        .join(format!("{name}.toml"));
    Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

fn run(s: &Scenario, method: &str, seed: u64) -> SimReport {
    let config = SimConfig {
        method: method.to_owned(),
        profile: Profile::paper(),
        seed: Some(seed),
        speed_mps: None,
    };
    simulate::run(s, &config).expect("valid configuration").report
}

fn arrived_cleanly(r: &SimReport) -> bool {
    r.reached_goal && r.collisions == 0
}

/// The scenario with every obstacle force switched off: the control that
/// shows the figure's obstacles are really in the way.
fn blind(s: &Scenario) -> Scenario {
    let mut s = s.clone();
    s.gains.k_o = Some(0.0);
    s.gains.d_o = Some(0.0);
    s
}

/// The controls: in Figs. 12 and 14 the obstacles are squarely in the way
/// of a robot that ignores them; Fig. 11's channel is on the route and a
/// blind robot passes it untouched, so a method that stalls there stalls by
/// its own doing.
#[test]
fn the_figures_obstacles_are_really_in_the_way() {
    for name in ["fig12", "fig14"] {
        let r = run(&blind(&scenario(name)), "collision-vector", 1);
        assert!(r.collisions > 0 && r.min_clearance_m < -0.1, "{name}: {r:?}");
    }
    let r = run(&blind(&scenario("fig11")), "collision-vector", 1);
    assert!(arrived_cleanly(&r) && !r.stalled, "fig11: {r:?}");
}

/// Fig. 11: between two obstacles the conventional impedance (damping the
/// whole velocity) stalls or never arrives; eq 15 and eq 19 get through.
#[test]
fn fig11_conventional_is_blocked_while_the_new_methods_pass_the_channel() {
    let s = scenario("fig11");
    for seed in SEEDS {
        let conventional = run(&s, "conventional", seed);
        assert!(
            conventional.stalled || !conventional.reached_goal,
            "seed {seed}: conventional should stall or fail: {conventional:?}"
        );
        for method in ["distance-rate", "collision-vector"] {
            let r = run(&s, method, seed);
            assert!(
                arrived_cleanly(&r),
                "seed {seed}: {method} should arrive without collision: {r:?}"
            );
        }
    }
}

/// Fig. 12: the collision-vector method avoids a moving obstacle.
#[test]
fn fig12_collision_vector_avoids_the_moving_obstacle() {
    let s = scenario("fig12");
    for seed in SEEDS {
        let r = run(&s, "collision-vector", seed);
        assert!(arrived_cleanly(&r), "seed {seed}: {r:?}");
        assert!(
            r.max_feedback_force > 0.0,
            "seed {seed}: the obstacle was never felt: {r:?}"
        );
    }
}

/// Fig. 14: with a wide wall beside the path, summing every return
/// (potential field) collides with the person or oscillates clearly more;
/// one force per obstacle arrives without collision.
#[test]
fn fig14_potential_field_collides_or_oscillates_where_collision_vector_does_not() {
    let s = scenario("fig14");
    for seed in SEEDS {
        let cv = run(&s, "collision-vector", seed);
        assert!(arrived_cleanly(&cv), "seed {seed}: collision-vector: {cv:?}");
        let pf = run(&s, "potential-field", seed);
        let worse = pf.collisions > 0 || pf.oscillation_index > 1.5 * cv.oscillation_index + 0.1;
        assert!(
            worse,
            "seed {seed}: potential-field {pf:?} is not worse than collision-vector {cv:?}"
        );
    }
}

/// The same scenario and seed give the same numbers; another seed differs.
#[test]
fn runs_are_deterministic_for_a_seed() {
    let s = scenario("fig11");
    let strip = |mut r: SimReport| {
        r.wall_time_ms = 0.0;
        serde_json::to_string(&r).expect("serialisable")
    };
    let a = strip(run(&s, "collision-vector", 7));
    let b = strip(run(&s, "collision-vector", 7));
    let c = strip(run(&s, "collision-vector", 8));
    assert_eq!(a, b);
    assert_ne!(a, c);
}
