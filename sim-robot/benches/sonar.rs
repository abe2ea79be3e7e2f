//! Cost of one 16-transducer scan against random worlds of circles.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry2, Point2, Vector2};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_robot::Shape;
use sim_robot::sonar::{SonarConfig, SonarRing};
use sim_robot::world::{Obstacle, World};

/// `n` circles (r 0.1–0.4 m) uniformly in a square of `area_m2`, keeping a
/// 1 m clear zone around the robot at the centre.
fn random_world(n: usize, area_m2: f64, seed: u64) -> World {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let half = area_m2.sqrt() / 2.0;
    let mut obstacles = Vec::with_capacity(n);
    while obstacles.len() < n {
        let c = Point2::new(rng.random_range(-half..half), rng.random_range(-half..half));
        if c.coords.norm() < 1.0 {
            continue;
        }
        obstacles.push(Obstacle::fixed(Shape::Circle {
            center: c,
            radius: rng.random_range(0.1..0.4),
        }));
    }
    World::new(obstacles)
}

fn bench_scan(c: &mut Criterion) {
    let pose = Isometry2::new(Vector2::new(0.0, 0.0), 0.3);
    // About one obstacle per 4 m², like a furnished building: the world
    // grows with the count, and most of 1000 obstacles are out of range.
    let mut group = c.benchmark_group("sonar_scan");
    for n in [10, 100, 1000] {
        let world = random_world(n, n as f64 * 4.0, 42);
        let mut ring = SonarRing::new(SonarConfig::default(), 1).expect("a valid ring");
        group.bench_with_input(BenchmarkId::from_parameter(n), &world, |b, world| {
            b.iter(|| ring.scan(std::hint::black_box(world), &pose, 0.0));
        });
    }
    group.finish();
    // Every obstacle within the 10.7 m range (a 14 m square): the worst
    // case for a scan, which must at least look at each one.
    let mut group = c.benchmark_group("sonar_scan_in_range");
    for n in [10, 100, 1000] {
        let world = random_world(n, 196.0, 42);
        let mut ring = SonarRing::new(SonarConfig::default(), 1).expect("a valid ring");
        group.bench_with_input(BenchmarkId::from_parameter(n), &world, |b, world| {
            b.iter(|| ring.scan(std::hint::black_box(world), &pose, 0.0));
        });
    }
    group.finish();
}

criterion_group!(benches, bench_scan);
criterion_main!(benches);
