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

/// The in-memory backend, with what a real backend says of the plant's last word.
struct Said {
    inner: transport::memory::Memory,
    plant_said_bye: bool,
}

impl Transport for Said {
    fn connect(
        &mut self,
        timeout: std::time::Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<(), transport::Error> {
        self.inner.connect(timeout, stop)
    }
    fn send(&mut self, channel: Channel, frame: &[u8]) -> Result<(), transport::Error> {
        self.inner.send(channel, frame)
    }
    fn try_recv(&mut self, buf: &mut Vec<u8>) -> Result<Option<Channel>, transport::Error> {
        self.inner.try_recv(buf)
    }
    fn wait(&mut self, timeout: std::time::Duration) -> Result<(), transport::Error> {
        self.inner.wait(timeout)
    }
    fn close_inputs(&mut self) {}
    fn linger(&mut self, _timeout: std::time::Duration) {}
    fn bye(&mut self, _frame: &[u8]) {}
    fn said_bye(&self, peer: NodeId) -> bool {
        peer == NodeId::Plant && self.plant_said_bye
    }
}

#[test]
fn a_wait_on_a_peer_that_ended_normally_ends_the_node_not_as_a_fault() {
    for said in [true, false] {
        let hub = Hub::new();
        let _plant = hub.attach(NodeId::Plant, Clock::Realtime);
        let inner = hub.attach(NodeId::Observer, Clock::Realtime);
        let mut endpoint = Endpoint::new(Said { inner, plant_said_bye: said }, 2);
        // A machine that has waited its peer timeout for the plant's output of step 5.
        let lost =
            proto::Fault::PeerLost { peer: NodeId::Plant, channel: Channel::Output, step: 5, waited: 1 };
        let mut taker = Taker {
            steps: Vec::new(),
            outbox: Outbox::default(),
            status: Status::Failed(lost),
            report: NodeReport::new(NodeId::Observer),
        };
        let stop = std::sync::atomic::AtomicBool::new(false);
        let ended = transport::endpoint::run(
            &mut taker,
            &mut endpoint,
            std::time::Duration::from_secs(1),
            &stop,
            || {},
        );
        assert_eq!(ended.is_ok(), said, "the plant said its bye: {said}");
    }
}
