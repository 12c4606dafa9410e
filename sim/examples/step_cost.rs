//! One step of one node, repeated, for an instruction count under callgrind
//! (`scripts/callgrind.sh` runs it; see BENCHMARKS.md):
//!
//! ```text
//! valgrind --tool=callgrind --toggle-collect='step_cost::measured_*' \
//!     target/profiling/examples/step_cost SCENARIO NODE REPS
//! ```
//!
//! The scenario is made time-triggered and its closed loop (`sim::simulate::Loop`, networked) run
//! for [`WARM`] steps, the state the criterion benches (`sim/benches/step.rs`) measure in. Then, `REPS`
//! times, the node's state at that point is cloned and one step of `NODE` taken on the clone:
//!
//! - `plant`: `Plant::step(u)`;
//! - `sensor`: `Sensor::measure`, `decide` and `learn`;
//! - `act-event`, `act-hold`: `Controller::act` at an event / holding the last one;
//! - `loop`: one whole `Loop::step`, the in-process step of `simulate` (all three and the record).
//!
//! Only the `measured_*` functions are counted (`--toggle-collect`), not the warm-up or the clones,
//! so the count divided by `REPS` is the cost of one step from that state.

use std::hint::black_box;

use controller_node::{Controller, Step};
use observer_node::Sensor;
use plant_node::Plant;
use proto::{Event, Pattern, Scenario};
use sim::simulate::Loop;
use sim::trace::Record;

const WARM: u64 = 1000;

#[inline(never)]
fn measured_plant(plant: &mut Plant, u: f64) {
    plant.step(u);
}

#[inline(never)]
fn measured_sensor(sensor: &mut Sensor, k: u64, y: f64, w: f64, u: f64) -> bool {
    sensor.measure(k, y);
    let event = sensor.decide(k, w).is_some();
    sensor.learn(y, u);
    event
}

#[inline(never)]
fn measured_act(controller: &mut Controller, k: u64, event: Option<&Event>) -> Step {
    controller.act(k, event)
}

#[inline(never)]
fn measured_loop(closed: &mut Loop, s: &Scenario, k: u64) -> Record {
    closed.step(s, k)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, name, node, reps] = &args[..] else {
        eprintln!("usage: step_cost SCENARIO plant|sensor|act-event|act-hold|loop REPS");
        std::process::exit(2);
    };
    let reps: u32 = reps.parse().expect("REPS is a count");
    let s = Scenario::load(name, &[]).expect("a scenario").time_triggered();
    let mut closed = Loop::new(&s, Pattern::Networked);
    let u = (0..WARM).map(|k| closed.step(&s, k).u).last().unwrap_or(0.0);
    let (k, y, w) = (WARM, closed.plant.output(), closed.w());
    let mut sensor = closed.sensor.clone();
    sensor.measure(k, y);
    let event = sensor.decide(k, w).cloned().expect("time-triggered: an event at every step");
    for _ in 0..reps {
        match node.as_str() {
            "plant" => measured_plant(&mut closed.plant.clone(), black_box(u)),
            "sensor" => drop(black_box(measured_sensor(&mut closed.sensor.clone(), k, y, w, u))),
            "act-event" => drop(black_box(measured_act(&mut closed.controller.clone(), k, Some(&event)))),
            "act-hold" => drop(black_box(measured_act(&mut closed.controller.clone(), k, None))),
            "loop" => drop(black_box(measured_loop(&mut closed.clone(), &s, k))),
            other => panic!("unknown node `{other}`"),
        }
    }
}
