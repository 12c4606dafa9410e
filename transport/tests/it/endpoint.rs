//! The shell loop over the in-memory backend: what it hands a machine and what it rejects.

use proto::codec::encode;
use proto::machine::Outbox;
use proto::report::NodeReport;
use proto::{Channel, Clock, Machine, Msg, NodeId, Output, Status, Time};
use transport::Transport;
use transport::endpoint::Endpoint;
use transport::memory::Hub;

/// An observer that keeps the steps of the outputs it is handed.
struct Taker {
    steps: Vec<u64>,
    outbox: Outbox,
    status: Status,
    report: NodeReport,
}

impl Machine for Taker {
    fn node(&self) -> NodeId {
        NodeId::Observer
    }
    fn start(&mut self, _now: Time) {}
    fn handle_message(&mut self, _now: Time, msg: &Msg) {
        if let Msg::Output(o) = msg {
            self.steps.push(o.k);
        }
    }
    fn handle_timeout(&mut self, _now: Time) {}
    fn poll_transmit(&mut self) -> Option<&Msg> {
        self.outbox.pop()
    }
    fn poll_timeout(&self) -> Option<Time> {
        None
    }
    fn status(&self) -> &Status {
        &self.status
    }
    fn report(&mut self) -> &mut NodeReport {
        &mut self.report
    }
}

#[test]
fn a_frame_of_a_step_beyond_the_run_is_rejected_and_counted_not_handed_over() {
    let hub = Hub::new();
    let mut plant = hub.attach(NodeId::Plant, Clock::Lockstep);
    // An outsider's frame from the future (k = 2^63), the last step's, and one just past it.
    for k in [1 << 63, 2, 3, 0] {
        plant.send(Channel::Output, &encode(&Output { k, y: 0.5 })).unwrap();
    }
    let mut endpoint = Endpoint::new(hub.attach(NodeId::Observer, Clock::Lockstep), 2).with_horizon(3);
    let mut taker = Taker {
        steps: Vec::new(),
        outbox: Outbox::default(),
        status: Status::Running,
        report: NodeReport::new(NodeId::Observer),
    };
    assert!(endpoint.pump(&mut taker, || 0).unwrap());
    assert_eq!(taker.steps, [2, 0], "only the steps of a run of 3 are handed over");
    let mut report = NodeReport::new(NodeId::Observer);
    endpoint.count_into(&mut report);
    assert_eq!(report.rejected.get(&Channel::Output), Some(&2));
    assert_eq!(report.received.get(&Channel::Output).map(|c| c.messages), Some(2));
}
