//! Criterion benchmarks of whole steps (`Model::step` on a whole f32 frame) for the paper's
//! configurations (E=768, P=256, H=1024), next to the time to read the same blob once, which
//! is the physical floor of a step. `policy-tools bench` prints the same comparison as a table.
//!
//!     cargo bench --bench step [-- cap_k4]

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use policy_core::{AlignedBuf, Episode, Features, Model};
use step_bench::{paper_configs, BENCH_GOAL, BENCH_ODOMETRY};
use test_support::{random_blob, random_frame, Init};

fn steps(c: &mut Criterion) {
    for (name, config) in paper_configs() {
        let blob = AlignedBuf::from_bytes(&random_blob(&config, 7, &Init::FAN_IN));
        let bytes = blob.as_bytes();
        let model = Model::from_bytes(bytes).expect("a random blob of a paper config is valid");
        let req = model.requirements();
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut episode = Episode::new(&config, &mut hidden).expect("paper config");
        episode.start(BENCH_GOAL).expect("finite goal");
        let frame = random_frame(&config, 11);
        let odom = BENCH_ODOMETRY;

        let mut group = c.benchmark_group(name);
        group.throughput(Throughput::Bytes(bytes.len() as u64));
        group.sample_size(30);
        group.bench_function("step", |b| {
            b.iter(|| {
                let out = model
                    .step(
                        &mut scratch,
                        &mut episode,
                        Features::F32(black_box(&frame)),
                        &odom,
                    )
                    .expect("a finite frame steps");
                black_box(out)
            })
        });
        group.bench_function("read_weights_once", |b| {
            b.iter(|| black_box(policy_core::bench_support::read_floor(black_box(bytes))))
        });
        group.finish();
    }
}

criterion_group!(benches, steps);
criterion_main!(benches);
