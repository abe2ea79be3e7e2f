//! Cost of one sim-mode run of `teleop-lab`: the whole loop (operator
//! model, link, impairment, supervisor, plant) through the cluttered room.
//! `teleop-lab fig18` is 630 of these.

use std::sync::Arc;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use sim_robot::human::HumanProfile;
use sim_robot::scenario::Scenario;
use teleop_tests::lab::{Condition, Impairment, RunSpec, sim};

fn bench_run(c: &mut Criterion) {
    let scenario = Arc::new(
        Scenario::parse(robot_daemon::serve::config::BUILTIN_SCENARIO, "cluttered-room").expect("built-in scenario"),
    );
    let mut group = c.benchmark_group("lab_sim_run");
    group.sample_size(20);
    for rtt_ms in [0.0, 300.0] {
        let spec = RunSpec {
            scenario: scenario.clone(),
            condition: Condition::VisionForceAvoidance,
            operator: HumanProfile::steady(),
            impairment: Impairment::round_trip(rtt_ms, 0.1, 0.0).expect("valid impairment"),
            seed: 1,
            remedy: true,
            time_limit_s: 150.0,
            trace: false,
        };
        group.bench_with_input(
            BenchmarkId::from_parameter(format!("{rtt_ms:.0}ms")),
            &spec,
            |b, spec| {
                b.iter(|| sim::run(spec).expect("runs").metrics.duration_s);
            },
        );
    }
    group.finish();
}

criterion_group!(benches, bench_run);
criterion_main!(benches);
