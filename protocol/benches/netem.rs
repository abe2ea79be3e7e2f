//! Cost of the impairment model per packet: what it adds beneath quinn and
//! how many packets a sim-mode sweep can push through it.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use teleop_protocol::netem::{Netem, NetemSpec};

/// Specs from a plain delay to everything at once.
const SPECS: [(&str, &str); 4] = [
    ("none", ""),
    ("delay", "delay 80ms 20ms 25% distribution normal"),
    (
        "internet",
        "delay 80ms 20ms 25% distribution paretonormal loss gemodel 1% 30% reorder 5% 50%",
    ),
    (
        "everything",
        "delay 40ms 10ms distribution pareto loss state 1% 30% 5% 60% duplicate 1% corrupt 0.5% rate 20mbit limit 500 slot 1ms 5ms packets 8",
    ),
];

/// Packets offered per iteration: one second at 1 kHz.
const PACKETS: usize = 1000;

fn bench_model(c: &mut Criterion) {
    let mut group = c.benchmark_group("netem_packet");
    group.throughput(Throughput::Elements(PACKETS as u64));
    for (name, text) in SPECS {
        let spec: NetemSpec = text.parse().expect("valid spec");
        group.bench_with_input(BenchmarkId::from_parameter(name), &spec, |b, spec| {
            let payload = vec![0u8; 120];
            b.iter(|| {
                let mut link: Netem<Vec<u8>> = Netem::new(spec, 7);
                let mut delivered = 0usize;
                for i in 0..PACKETS {
                    let now = i as f64 * 1e-3;
                    link.enqueue(now, payload.clone());
                    while link.dequeue(now).is_some() {
                        delivered += 1;
                    }
                }
                while let Some(due) = link.next_due_s() {
                    if link.dequeue(due).is_some() {
                        delivered += 1;
                    }
                }
                delivered
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench_model);
criterion_main!(benches);
