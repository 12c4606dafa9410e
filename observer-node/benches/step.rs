//! The sensor side of one step (`measure`, `decide`, `learn`) per scenario, in the state a
//! time-triggered closed loop has reached after 1000 steps: `cargo bench -p observer-node`.

use std::hint::black_box;
use std::time::Duration;

use controller_node::Controller;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use observer_node::Sensor;
use plant_node::Plant;
use proto::{Pattern, Scenario};

/// The sensor after `steps` steps of the time-triggered networked loop, with `y` and `w` of the
/// next step and the last `u` (a stand-in for the next).
fn warm(s: &Scenario, steps: u64) -> (Sensor, f64, f64, f64) {
    let (mut plant, mut sensor) = (Plant::new(s), Sensor::new(s));
    let mut controller = Controller::new(s, Pattern::Networked);
    let (mut w, mut u) = (s.initial_w(), 0.0);
    for k in 0..steps {
        let y = plant.output();
        sensor.measure(k, y);
        let event = sensor.decide(k, w);
        let c = controller.act(k, event.as_ref()).control;
        (w, u) = (c.w_next, c.u);
        sensor.learn(y, u);
        plant.step(u);
    }
    (sensor, plant.output(), u, w)
}

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("sensor_step");
    for name in ["paper", "third_order", "chain6"] {
        let s = Scenario::load(name, &[]).unwrap().time_triggered();
        let k = 1000;
        let (sensor, y, u, w) = warm(&s, k);
        g.bench_function(name, |b| {
            b.iter_batched_ref(
                || sensor.clone(),
                |sensor| {
                    sensor.measure(k, black_box(y));
                    let event = sensor.decide(k, black_box(w));
                    sensor.learn(y, black_box(u));
                    event
                },
                BatchSize::SmallInput,
            )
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
