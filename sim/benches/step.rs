//! One step of the sensor side (`measure`, `decide`, `learn`), one `Controller::act`
//! (networked: at an event, and holding between events) and one whole in-process step
//! (`Loop::step`, as `simulate` takes it) per scenario, in the state a time-triggered closed loop
//! (`sim::simulate::Loop`) has reached after 1000 steps: `cargo bench -p sim --bench step`.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use proto::{Pattern, Scenario};
use sim::simulate::Loop;

const SCENARIOS: [&str; 4] = ["paper", "third_order", "chain6", "chain10"];
const WARM: u64 = 1000;

/// `s` time-triggered, and its loop after [`WARM`] steps, with the last `u`.
fn warm(name: &str) -> (Scenario, Loop, f64) {
    let s = Scenario::load(name, &[]).unwrap().time_triggered();
    let mut closed = Loop::new(&s, Pattern::Networked);
    let u = (0..WARM).map(|k| closed.step(&s, k).u).last().unwrap_or(0.0);
    (s, closed, u)
}

fn sensor(c: &mut Criterion) {
    let mut g = c.benchmark_group("sensor_step");
    for name in SCENARIOS {
        let (_, closed, u) = warm(name);
        let (y, w, k) = (closed.plant.output(), closed.w(), WARM);
        g.bench_function(name, |b| {
            b.iter_batched_ref(
                || closed.sensor.clone(),
                |sensor| {
                    sensor.measure(k, black_box(y));
                    let event = sensor.decide(k, black_box(w)).is_some();
                    sensor.learn(y, black_box(u));
                    event
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn controller(c: &mut Criterion) {
    let mut g = c.benchmark_group("controller_act");
    for name in SCENARIOS {
        let (_, closed, _) = warm(name);
        let k = WARM;
        let mut sensor = closed.sensor.clone();
        sensor.measure(k, closed.plant.output());
        let event = sensor.decide(k, closed.w()).cloned().expect("time-triggered: an event at every step");
        g.bench_function(format!("{name}/event"), |b| {
            b.iter_batched_ref(
                || closed.controller.clone(),
                |c| c.act(black_box(k), Some(black_box(&event))),
                BatchSize::SmallInput,
            )
        });
        g.bench_function(format!("{name}/hold"), |b| {
            b.iter_batched_ref(
                || closed.controller.clone(),
                |c| c.act(black_box(k), None),
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

fn closed_loop(c: &mut Criterion) {
    let mut g = c.benchmark_group("loop_step");
    for name in SCENARIOS {
        let (s, closed, _) = warm(name);
        g.bench_function(name, |b| {
            b.iter_batched_ref(|| closed.clone(), |l| l.step(&s, black_box(WARM)), BatchSize::SmallInput)
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().without_plots().warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    targets = sensor, controller, closed_loop
}
criterion_main!(benches);
