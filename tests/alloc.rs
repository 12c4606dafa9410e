//! The hot loop allocates nothing after start-up. The three node machines, each in
//! the shell loop's endpoint (`transport::endpoint::Endpoint`: codec, counters) over the link
//! model and the in-memory transport, as `etcnet sim` runs them, with their reports given room
//! for the run (`NodeReport::reserve`; a node process gives room for a chunk of rows and drains
//! it into its row stream, `launch::stream`): once warm, a step of the three allocates nothing
//! at all. Counted by a counting global allocator, per thread (the
//! harness runs tests side by side).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use controller_node::ControllerNode;
use observer_node::ObserverNode;
use plant_node::PlantNode;
use proto::Clock;
use proto::report::Rows;
use proto::{Machine, NodeId, Pace, Scenario, Time};
use transport::endpoint::Endpoint;
use transport::link::Lossy;
use transport::memory::{Hub, Memory};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// `alloc_zeroed` and `realloc` go through `alloc` by default: every allocation is counted.
// SAFETY: every call goes to the system allocator with the same arguments; counting touches
// no memory it hands out.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: the caller's `layout` is passed on as it came.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` with this `layout`, that is from the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

/// Steps before counting (every buffer has grown to its size by then), and steps counted.
const WARM: u64 = 300;
const COUNTED: u64 = 1000;

type Shell<M> = (M, Endpoint<Lossy<Memory>>);

/// One node's shell turn at `now`: send what it has, hand it what has arrived, and its timeout
/// if due. True if anything moved.
fn turn<M: Machine>((machine, endpoint): &mut Shell<M>, now: Time) -> bool {
    endpoint.flush(machine).expect("a node sends on its own channels");
    let moved = endpoint.pump(machine, || now).expect("a node sends on its own channels");
    if machine.poll_timeout().is_some_and(|t| t <= now) {
        machine.handle_timeout(now);
    }
    moved
}

/// The three nodes of `s` under `pace`, wired as `etcnet sim` wires them.
struct Run {
    plant: Shell<PlantNode>,
    observer: Shell<ObserverNode>,
    controller: Shell<ControllerNode>,
    now: Time,
}

impl Run {
    fn new(s: &Scenario, pace: Pace) -> Self {
        let hub = Hub::new();
        let endpoint =
            |node| Endpoint::new(Lossy::new(hub.attach(node, pace.clock), &s.link, node, &pace), s.n);
        let mut run = Self {
            plant: (PlantNode::new(s, pace), endpoint(NodeId::Plant)),
            observer: (ObserverNode::new(s, pace), endpoint(NodeId::Observer)),
            controller: (ControllerNode::new(s, pace), endpoint(NodeId::Controller)),
            now: 0,
        };
        run.plant.0.report().reserve(s.step_capacity(), pace.clock);
        run.observer.0.report().reserve(s.step_capacity(), pace.clock);
        run.controller.0.report().reserve(s.step_capacity(), pace.clock);
        run.plant.0.start(0);
        run.observer.0.start(0);
        run.controller.0.start(0);
        run
    }

    /// Rounds until the controller has acted on step `k - 1`: lock-step, a round a microsecond;
    /// real time, each round at the next instant a node asked for if nothing moved.
    fn run_to_step(&mut self, k: u64) {
        while self.controller.0.report().steps < k {
            let moved = [
                turn(&mut self.plant, self.now),
                turn(&mut self.observer, self.now),
                turn(&mut self.controller, self.now),
            ];
            let next = [
                self.plant.0.poll_timeout(),
                self.observer.0.poll_timeout(),
                self.controller.0.poll_timeout(),
            ];
            let next = next.into_iter().flatten().min().expect("a node is running");
            match moved.contains(&true) {
                true => self.now += 1_000,
                false => self.now = self.now.max(next),
            }
        }
    }

    /// Events the observer sent at steps `from..`.
    fn events_from(&mut self, from: u64) -> usize {
        let Rows::Observer(rows) = &self.observer.0.report().rows else { unreachable!() };
        rows.rows().filter(|(r, _)| r.k >= from && r.event).count()
    }
}

/// Allocations over `COUNTED` steps of `scenario` after `WARM`, and the events among them.
fn counted(scenario: &str, pace: Pace) -> (u64, usize) {
    let set = [format!("steps={}", WARM + COUNTED + 100).parse().unwrap()];
    let s = Scenario::load(scenario, &set).unwrap();
    let mut run = Run::new(&s, pace);
    run.run_to_step(WARM);
    let before = allocations();
    run.run_to_step(WARM + COUNTED);
    let allocated = allocations() - before;
    for (machine, failed) in [
        ("plant", run.plant.0.status()),
        ("observer", run.observer.0.status()),
        ("controller", run.controller.0.status()),
    ] {
        assert_eq!(failed, &proto::Status::Running, "{scenario}: the {machine} stopped");
    }
    (allocated, run.events_from(WARM))
}

const LOCKSTEP: Pace = sim::simulate::PACE;

const REALTIME: Pace =
    Pace { clock: Clock::Realtime, period: 1_000_000, offset: 500_000, peer_timeout: u64::MAX / 4 };

/// `scenarios`, each over `COUNTED` steps under `pace`: no allocation in any, and among them
/// steps with an event and steps without.
fn none_allocate(scenarios: &[&str], pace: Pace) {
    let mut events = 0;
    for scenario in scenarios {
        let (allocated, e) = counted(scenario, pace);
        assert_eq!(
            allocated, 0,
            "{scenario}: allocations over {COUNTED} {:?} steps ({e} with an event)",
            pace.clock
        );
        events += e;
    }
    let steps = COUNTED as usize * scenarios.len();
    assert!(events > 0 && events < steps, "{events} events in {steps} steps: both kinds of step are counted");
}

#[test]
fn an_event_triggered_lockstep_step_allocates_nothing_with_or_without_an_event() {
    none_allocate(&["paper", "paper_kmax", "third_order"], LOCKSTEP);
}

#[test]
fn a_time_triggered_lockstep_step_allocates_nothing() {
    let (allocated, events) = counted("chain6", LOCKSTEP);
    assert_eq!(events, COUNTED as usize, "chain6 is time-triggered: an event every step");
    assert_eq!(allocated, 0, "chain6: allocations over {COUNTED} lock-step steps");
}

#[test]
fn a_real_time_step_allocates_nothing_with_or_without_an_event() {
    none_allocate(&["paper", "paper_kmax"], REALTIME);
}
