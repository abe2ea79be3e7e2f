//! One DAP step per avoidance method with 16 sonars (goal: under 5 µs).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry2, Vector2};
use robot_daemon::core::avoidance::{METHODS, by_name};
use robot_daemon::core::dap::{Dap, DapInput, OperatorCommand};
use robot_daemon::core::gains::Gains;
use robot_daemon::core::sonar::SonarLayout;
use std::hint::black_box;

/// A busy scan: a wall on the left seen by three transducers, a person
/// ahead-right, a second wall behind, the rest open.
fn scan() -> [f64; 16] {
    let mut r = [10.7; 16];
    r[3] = 0.62;
    r[4] = 0.5;
    r[5] = 0.62;
    r[14] = 0.7;
    r[7] = 1.1;
    r[8] = 1.0;
    r[9] = 1.1;
    r
}

fn dap_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("dap_step");
    let gains = Gains {
        rho_o: 1.2,
        ..Gains::SEED_SIMULATION
    };
    for method in METHODS {
        let mut dap = Dap::new(by_name(method).expect("listed"), gains, SonarLayout::default());
        let ranges = scan();
        let mut heading = 0.0;
        group.bench_function(BenchmarkId::from_parameter(method), |b| {
            b.iter(|| {
                // Turn a little every step so the tracker has work to do.
                heading += 1e-3;
                let out = dap.step(&DapInput {
                    pose: Isometry2::new(Vector2::new(1.0, 2.0), heading),
                    velocity: Vector2::new(0.3, 0.1),
                    command: OperatorCommand {
                        x_d: Vector2::new(0.03, 0.0),
                        v_d: Vector2::new(0.6, 0.0),
                    },
                    ranges: black_box(&ranges),
                    dt: 0.05,
                });
                black_box(out.dynamics)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, dap_step);
criterion_main!(benches);
