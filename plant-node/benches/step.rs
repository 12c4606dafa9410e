//! One `Plant::step` per scenario: `cargo bench -p plant-node`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use plant_node::Plant;
use proto::Scenario;

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant_step");
    for name in ["paper", "third_order", "chain6", "chain10"] {
        let s = Scenario::load(name, &[]).unwrap();
        let mut plant = Plant::new(&s);
        for k in 0..100 {
            plant.step(0.2 * (0.05 * k as f64).sin());
        }
        g.bench_function(name, |b| {
            b.iter_batched_ref(|| plant.clone(), |p| p.step(black_box(0.1)), BatchSize::SmallInput)
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().without_plots().warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    targets = step
}
criterion_main!(benches);
