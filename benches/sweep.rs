//! The Monte Carlo sweep of the main job: 100 closed loops of 20 s of scenario 6.2 with every
//! plant parameter scaled by U(0.8, 1.2), on rayon's pool of all cores (goal: <= 10 s on the
//! 2-core machine). `cargo bench --bench sweep`; the figures are in BENCHMARKS.md.

use std::path::Path;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use furuta::scenario::Scenario;
use furuta::sweep::{run_sweep, SweepSettings};

fn sweep_100_runs(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let base = Scenario::load(root.join("scenarios/6.2-input-bounds.toml")).unwrap();
    let settings = SweepSettings {
        runs: 100,
        seed: 1,
        mismatch: 0.2,
        ..SweepSettings::default()
    };
    c.bench_function("sweep 6.2, 100 runs of 20 s, +-20 %", |b| {
        b.iter(|| run_sweep(&base, &settings, &|| {}).unwrap())
    });
}

criterion_group! {
    name = benches;
    // No HTML plots: criterion's plotting backend needs system fonts a fresh machine lacks.
    // Each iteration is a whole sweep (seconds): ten of them are enough.
    config = Criterion::default()
        .without_plots()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(20));
    targets = sweep_100_runs
}
criterion_main!(benches);
