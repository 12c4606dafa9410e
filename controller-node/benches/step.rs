//! One `Controller::act` (networked pattern) per scenario, at an event (critic and action
//! updates) and between events (zero-order hold), in the state a time-triggered closed loop has
//! reached after 1000 steps: `cargo bench -p controller-node`.

use std::hint::black_box;
use std::time::Duration;

use controller_node::Controller;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use observer_node::Sensor;
use plant_node::Plant;
use proto::{Event, Pattern, Scenario};

/// The controller after `steps` steps of the time-triggered networked loop, and the event of
/// the next step.
fn warm(s: &Scenario, steps: u64) -> (Controller, Event) {
    let (mut plant, mut sensor) = (Plant::new(s), Sensor::new(s));
    let mut controller = Controller::new(s, Pattern::Networked);
    let mut w = s.initial_w();
    for k in 0..=steps {
        let y = plant.output();
        sensor.measure(k, y);
        let event = sensor.decide(k, w).expect("time-triggered: an event at every step");
        if k == steps {
            return (controller, event);
        }
        let c = controller.act(k, Some(&event)).control;
        w = c.w_next;
        sensor.learn(y, c.u);
        plant.step(c.u);
    }
    unreachable!()
}

fn act(c: &mut Criterion) {
    let mut g = c.benchmark_group("controller_act");
    for name in ["paper", "third_order", "chain6"] {
        let s = Scenario::load(name, &[]).unwrap().time_triggered();
        let k = 1000;
        let (controller, event) = warm(&s, k);
        g.bench_function(format!("{name}/event"), |b| {
            b.iter_batched_ref(
                || controller.clone(),
                |c| c.act(black_box(k), Some(black_box(&event))),
                BatchSize::SmallInput,
            )
        });
        g.bench_function(format!("{name}/hold"), |b| {
            b.iter_batched_ref(|| controller.clone(), |c| c.act(black_box(k), None), BatchSize::SmallInput)
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().without_plots().warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2));
    targets = act
}
criterion_main!(benches);
