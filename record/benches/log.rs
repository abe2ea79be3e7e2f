//! What a control loop pays per recorded message: one JSON serialization
//! and a `try_send`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use teleop_protocol::robot_to_operator::{Counters, Feedback as WireFeedback, Status};
use teleop_record::{RecordOptions, Recorder, teleop};

fn log(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let recorder = Recorder::create(&dir.path().join("bench.mcap"), RecordOptions::default()).expect("recorder");
    let channel = recorder.channel("/robot/feedback", &teleop::feedback());
    let wire = WireFeedback {
        seq: 1,
        robot_time_us: 1_234_567,
        echo: None,
        force: [1.5, -0.25],
        pose: [1.0, 2.0, 0.3],
        twist: [0.4, 0.1],
        ranges: vec![2.5; 16],
        collision_vectors: vec![[0.5, -0.4], [1.0, 0.2]],
        status: Status(Status::CONTROLLED),
        counters: Counters::default(),
    };
    let clock = recorder.session_clock(0.0);
    let mut t = 0.0;
    c.bench_function("log a feedback (serialize + enqueue)", |b| {
        b.iter(|| {
            t += 0.02;
            channel.log(clock.at(t), &teleop::Feedback::new(t, black_box(&wire)));
        })
    });
    let stats = recorder.finish();
    eprintln!("{stats}");
}

criterion_group!(benches, log);
criterion_main!(benches);
