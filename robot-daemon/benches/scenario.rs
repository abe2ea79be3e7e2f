//! A whole closed-loop scenario: simulated seconds per wall second (goal:
//! over 1000× real time with 100 obstacles). Criterion reports the time of
//! one run; the README divides the simulated time by it.

use std::fmt::Write;
use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use robot_daemon::core::profile::Profile;
use robot_daemon::simulate::{self, SimConfig};
use sim_robot::scenario::Scenario;

/// A 20 s drive across a field of `n` posts on a grid, the route between
/// the columns so the robot reaches the goal and every sonar scan has work.
fn field(n: usize) -> Scenario {
    let mut toml = String::from(
        "name = \"bench-field\"\nduration_s = 20.0\nseed = 1\n\n[robot]\nstart = [0.0, 0.0]\nheading_deg = 0.0\nradius_m = 0.2\nwheel_base_m = 0.35\n\n[operator]\nwaypoints = [[30.0, 0.0]]\nspeed_mps = 0.6\ngoal_tolerance_m = 0.2\n",
    );
    let columns = n.div_ceil(10);
    for i in 0..n {
        let (col, row) = (i / 10, i % 10);
        let x = 1.0 + 29.0 * col as f64 / columns.max(1) as f64;
        let y = if row < 5 {
            1.2 + row as f64
        } else {
            -1.2 - (row - 5) as f64
        };
        writeln!(
            toml,
            "\n[[obstacle]]\ncircle = {{ center = [{x:.3}, {y:.3}], radius = 0.15 }}"
        )
        .expect("string write");
    }
    Scenario::parse(&toml, "bench-field.toml").expect("generated scenario parses")
}

fn whole_scenario(c: &mut Criterion) {
    let mut group = c.benchmark_group("scenario_20s");
    group.sample_size(10);
    for n in [10, 100] {
        let scenario = field(n);
        let config = SimConfig {
            method: "collision-vector".to_owned(),
            profile: Profile::fast(),
            seed: Some(1),
            speed_mps: None,
        };
        group.bench_function(BenchmarkId::new("obstacles", n), |b| {
            b.iter(|| black_box(simulate::run(&scenario, &config).expect("runs").report.sim_time_s))
        });
    }
    group.finish();
}

criterion_group!(benches, whole_scenario);
criterion_main!(benches);
