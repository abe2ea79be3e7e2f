//! Cost of one forward-camera frame in the cluttered room: the render
//! alone, and with its PNG encoding (what the robot's view thread does per
//! frame, off the control loop).

use criterion::{Criterion, criterion_group, criterion_main};
use sim_robot::Scenario;
use sim_robot::camera::ForwardCamera;

fn bench_frame(c: &mut Criterion) {
    let room = Scenario::parse(include_str!("../scenarios/cluttered-room.toml"), "cluttered-room.toml")
        .expect("the shipped scenario parses");
    let (world, pose) = (room.world(), room.start_pose());
    let camera = ForwardCamera::default();
    c.bench_function("camera_render", |b| {
        b.iter(|| camera.render(std::hint::black_box(&world), &pose, 0.0));
    });
    c.bench_function("camera_render_png", |b| {
        b.iter(|| camera.render(std::hint::black_box(&world), &pose, 0.0).to_png());
    });
}

criterion_group!(benches, bench_frame);
criterion_main!(benches);
