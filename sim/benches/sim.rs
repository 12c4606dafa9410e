//! The whole in-process run (`sim::simulate::simulate`, 3000 steps of `paper`) in both patterns,
//! and its time-triggered baseline: `cargo bench -p sim --bench sim`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use proto::{Pattern, Scenario};
use sim::simulate::simulate;

fn sim(c: &mut Criterion) {
    let s = Scenario::load("paper", &[]).unwrap();
    let tt = s.time_triggered();
    let mut g = c.benchmark_group("simulate_paper_3000");
    g.sample_size(20);
    g.bench_function("networked", |b| b.iter(|| simulate(black_box(&s), Pattern::Networked)));
    g.bench_function("centralized", |b| b.iter(|| simulate(black_box(&s), Pattern::Centralized)));
    g.bench_function("networked_time_triggered", |b| b.iter(|| simulate(black_box(&tt), Pattern::Networked)));
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().without_plots().warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    targets = sim
}
criterion_main!(benches);
