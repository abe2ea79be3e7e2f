//! The experiment harness (`teleop-lab`): protects against a sim mode that
//! is not reproducible, that measures a network other than the one it was
//! given, a remedy that changes the zero-delay case, a remedy that does not
//! do what the README says it does, and a quic mode that does not run.

use std::sync::Arc;

use sim_robot::human::HumanProfile;
use sim_robot::scenario::Scenario;
use teleop_tests::lab::sim::run;
use teleop_tests::lab::{Condition, Impairment, RunMetrics, RunSpec};

fn scenario() -> Arc<Scenario> {
    Arc::new(
        Scenario::parse(robot_daemon::serve::config::BUILTIN_SCENARIO, "cluttered-room").expect("built-in scenario"),
    )
}

fn spec(condition: Condition, rtt_ms: f64, seed: u64, remedy: bool) -> RunSpec {
    RunSpec {
        scenario: scenario(),
        condition,
        operator: HumanProfile::steady(),
        impairment: Impairment::round_trip(rtt_ms, 0.1, 0.0).expect("valid impairment"),
        seed,
        remedy,
        time_limit_s: 150.0,
        trace: false,
    }
}

/// The metrics as JSON without the wall-clock time, for comparisons.
fn comparable(m: &RunMetrics) -> serde_json::Value {
    let mut v = serde_json::to_value(m).expect("metrics serialise");
    v.as_object_mut().expect("an object").remove("wall_ms");
    v
}

#[test]
fn the_same_spec_gives_the_same_numbers() {
    let s = spec(Condition::VisionForceAvoidance, 300.0, 3, false);
    let a = run(&s).expect("runs").metrics;
    let b = run(&s).expect("runs").metrics;
    assert_eq!(comparable(&a), comparable(&b));
    // And another seed gives other numbers: the seed reaches the models.
    let c = run(&RunSpec { seed: 4, ..s }).expect("runs").metrics;
    assert_ne!(comparable(&a), comparable(&c));
}

#[test]
fn the_link_measures_the_configured_delay_and_loss() {
    let m = run(&spec(Condition::VisionForce, 300.0, 1, false))
        .expect("runs")
        .metrics;
    // 150 ms each way with a 15 ms normal jitter; the servo and GPP periods
    // add up to 10 ms of quantisation.
    assert!((m.rtt_p50_ms - 300.0).abs() < 25.0, "RTT p50 {} ms", m.rtt_p50_ms);
    let age = m.command_age_p50_ms.expect("sim mode shares a clock");
    assert!((age - 150.0).abs() < 15.0, "command age p50 {age} ms");

    let lossy = RunSpec {
        impairment: Impairment::round_trip(40.0, 0.0, 20.0).expect("valid impairment"),
        ..spec(Condition::VisionForce, 0.0, 1, false)
    };
    let m = run(&lossy).expect("runs").metrics;
    assert!((m.loss_up - 0.2).abs() < 0.05, "loss up {}", m.loss_up);
    assert!((m.loss_down - 0.2).abs() < 0.05, "loss down {}", m.loss_down);
}

#[test]
fn the_remedy_changes_nothing_without_delay() {
    for condition in Condition::ALL {
        let off = run(&spec(condition, 0.0, 2, false)).expect("runs").metrics;
        let on = run(&spec(condition, 0.0, 2, true)).expect("runs").metrics;
        let (mut off, mut on) = (comparable(&off), comparable(&on));
        off.as_object_mut().expect("object").remove("remedy");
        on.as_object_mut().expect("object").remove("remedy");
        assert_eq!(off, on, "{condition}");
    }
}

#[test]
fn at_600_ms_the_remedy_cuts_collisions_and_force_swings() {
    // The README's claim, on three seeds of the steady operator. F_b's
    // swings are counted rather than τ_b's: the remedy lowers K_b, which
    // would shrink τ_b's swings by construction.
    let mut sums = [[0.0f64; 2]; 2];
    for seed in 1..=3 {
        for (i, remedy) in [false, true].into_iter().enumerate() {
            let m = run(&spec(Condition::VisionForce, 600.0, seed, remedy))
                .expect("runs")
                .metrics;
            sums[i][0] += m.collisions as f64;
            sums[i][1] += m.force_reversals_per_min;
        }
    }
    let [[hits_off, swings_off], [hits_on, swings_on]] = sums;
    assert!(
        hits_on < hits_off,
        "contacts with the remedy {hits_on}, without {hits_off}"
    );
    assert!(
        swings_on < swings_off,
        "F_b reversals with the remedy {swings_on}, without {swings_off}"
    );
}

#[test]
fn without_autonomy_the_robot_goes_where_it_is_pushed() {
    // The same operator and seeds: with the camera alone the robot hits
    // more than with the seed's whole system, F_b is still computed and
    // sent, and the stick feels none of it.
    let (mut alone, mut helped) = (0, 0);
    for seed in 1..=3 {
        let vision = run(&spec(Condition::Vision, 0.0, seed, false)).expect("runs").metrics;
        assert_eq!(vision.peak_torque, 0.0);
        assert!(vision.peak_force_n > 0.0, "F_b is still computed and sent: {vision:?}");
        alone += vision.collisions;
        helped += run(&spec(Condition::VisionForceAvoidance, 0.0, seed, false))
            .expect("runs")
            .metrics
            .collisions;
    }
    assert!(
        alone > helped,
        "contacts with the camera alone {alone}, with avoidance {helped}"
    );
}

#[test]
fn the_quic_mode_drives_the_real_daemon_over_impaired_loopback() {
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_teleop-lab"));
    let spec = RunSpec {
        time_limit_s: 15.0,
        ..spec(Condition::VisionForceAvoidance, 200.0, 1, false)
    };
    let runtime = tokio::runtime::Runtime::new().expect("runtime");
    let m = runtime
        .block_on(teleop_tests::lab::quic::run(&spec, exe, None))
        .expect("quic run")
        .metrics;
    assert_eq!(m.mode, "quic");
    // The impairment is in the child's socket: the operator measures it.
    assert!(
        m.rtt_p50_ms > 190.0 && m.rtt_p50_ms < 300.0,
        "RTT p50 {} ms",
        m.rtt_p50_ms
    );
    // The robot moved along the route.
    assert!(m.path_length_m > 1.0, "{m:?}");
    assert!(m.duration_s >= 14.0, "{m:?}");
}
