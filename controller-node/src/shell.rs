//! The controller process: on the clock tick of step `k` it takes the event of `k` if one came
//! (else holds the last), steps the controller, and publishes `(k, u(k), w(k+1))`.

use proto::report::{ControllerRow, NodeReport, Rows};
use proto::{Channel, Control, Event, Pattern, Tick};
use transport::node::{Node, NodeArgs, NodeError, check_finite, check_stop};

use crate::Controller;

/// Runs the controller node to its end; returns its exit code.
pub fn main(args: NodeArgs) -> std::process::ExitCode {
    transport::node::main(args, NodeReport::new("controller", Rows::Controller(Vec::new())), run)
}

fn run(args: &NodeArgs, report: &mut NodeReport) -> Result<(), NodeError> {
    let node = Node::open("controller", args.clone())?;
    let s = &node.scenario;
    let mut control = node.outbox::<Control>(Channel::Control)?;
    let mut event = node.inbox::<Event>(Channel::Event, "observer-node")?;
    let mut clock = node.inbox::<Tick>(Channel::Clock, "observer-node")?;
    control.connect(args.connect_timeout())?;
    event.connect(args.connect_timeout())?;
    clock.connect(args.connect_timeout())?;
    tracing::info!(scenario = %s.name, steps = s.steps, "controller node connected");

    let mut controller = Controller::new(s, Pattern::Networked);
    let mut rows = Vec::with_capacity(s.step_capacity());
    let timeout = args.peer_timeout();
    let mut pending = std::collections::VecDeque::new();
    let result = (|| {
        for k in 0..s.steps {
            check_stop(k)?;
            let tick = clock.recv(timeout, k)?;
            clock.expect_step(k, tick.k)?;
            // The observer publishes an event before the tick of its step, so it is here now;
            // in real time a controller that fell behind may also find later steps' events.
            while let Some(e) = event.try_recv()? {
                pending.push_back(e);
            }
            let mut now = None;
            while let Some(e) = pending.pop_front_if(|e| e.k <= k) {
                event.expect_step(k, e.k)?;
                now = Some(e);
            }
            if let Some(e) = pending.front().filter(|_| args.clock == proto::Clock::Lockstep) {
                event.expect_step(k, e.k)?;
            }
            let step = controller.act(k, now.as_ref());
            check_finite(k, [("u".to_string(), step.control.u), ("J".to_string(), step.j)])?;
            control.send(&step.control)?;
            rows.push(ControllerRow {
                k,
                u: step.control.u,
                j: step.j,
                wc: controller.critic_norm(),
                wa: controller.action_norm(k),
            });
            report.steps = k + 1;
        }
        Ok(())
    })();
    control.count(report);
    event.count(report);
    clock.count(report);
    report.rows = Rows::Controller(rows);
    drop((event, clock));
    control.linger(timeout);
    result
}
