//! `etcnet sim --record`: the networked in-process run with every node tapped. Its times are
//! the simulator's clock ([`sim::simulate::ROUND_NS`] per round of its loop, from 0), which the
//! machines see too, so that a replay feeds them what they saw.

use std::cell::{Cell, RefCell};
use std::rc::Rc;

use controller_node::ControllerNode;
use observer_node::ObserverNode;
use plant_node::PlantNode;
use proto::{Clock, NodeId, Scenario};
use transport::endpoint::Endpoint;
use transport::memory::Hub;
use transport::tap::{SharedLog, Tap, Traced};

use super::file::Recording;
use super::log::{MemoryLog, NodeLog, Run, TimeBase};
use ::sim::simulate::{Networked, PACE, ROUND_NS, networked_over};

/// The run id a simulated recording carries.
pub const RUN_ID: &str = "sim";

/// Runs `s` networked in process, recording every node.
pub fn record(s: &Scenario, command_line: String) -> (Networked, Recording) {
    let hub = Hub::new();
    let clock = Rc::new(Cell::new(0));
    let logs: Vec<Rc<RefCell<MemoryLog>>> = NodeId::ALL.iter().map(|_| Rc::default()).collect();
    let shared = |node: NodeId| -> SharedLog { logs[node as usize].clone() };
    let endpoint = |node: NodeId| {
        let clock = Rc::clone(&clock);
        Endpoint::new(Tap::new(hub.attach(node, Clock::Lockstep), shared(node), move || clock.get()), s.n)
    };
    let mut records = Vec::new();
    let reports = networked_over(
        (Traced::new(PlantNode::new(s, PACE), shared(NodeId::Plant)), endpoint(NodeId::Plant)),
        (Traced::new(ObserverNode::new(s, PACE), shared(NodeId::Observer)), endpoint(NodeId::Observer)),
        (Traced::new(ControllerNode::new(s, PACE), shared(NodeId::Controller)), endpoint(NodeId::Controller)),
        &clock,
        true,
        &mut |r| {
            records.push(r.clone());
            std::ops::ControlFlow::Continue(())
        },
    );
    let networked = Networked { run: ::sim::trajectory::as_trajectory(records), reports };
    let nodes = NodeId::ALL
        .iter()
        .zip(&logs)
        .map(|(&node, log)| NodeLog { node, items: std::mem::take(&mut log.borrow_mut().0) })
        .collect();
    let run = Run {
        run_id: RUN_ID.into(),
        scenario: s.to_toml(),
        clock: PACE.clock,
        period: PACE.period,
        offset: PACE.offset,
        peer_timeout: PACE.peer_timeout,
        time: TimeBase::Simulated { round_ns: ROUND_NS },
    };
    (networked, Recording { run, command_line, nodes })
}
