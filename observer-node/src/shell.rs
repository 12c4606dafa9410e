//! The sensor-side process: on `y(k)` it measures, decides, publishes `(k, xhat(k), chi(k))` on
//! the event channel only at events, and a tick on the clock channel every step; with `u(k)`
//! it steps the observer. In real-time mode `u(k-1)` is whatever has arrived when `y(k)` does.

use proto::report::{NodeReport, ObserverRow, Rows};
use proto::{Channel, Clock, Control, Event, Output, Tick};
use proto::divergence::components;
use transport::node::{Node, NodeArgs, NodeError, check_finite, check_stop};

use crate::Sensor;

/// Runs the observer node to its end; returns its exit code.
pub fn main(args: NodeArgs) -> std::process::ExitCode {
    transport::node::main(args, NodeReport::new("observer", Rows::Observer(Vec::new())), run)
}

fn run(args: &NodeArgs, report: &mut NodeReport) -> Result<(), NodeError> {
    let node = Node::open("observer", args.clone())?;
    let s = &node.scenario;
    let mut event = node.outbox::<Event>(Channel::Event)?;
    let mut clock = node.outbox::<Tick>(Channel::Clock)?;
    let mut output = node.inbox::<Output>(Channel::Output, "plant-node")?;
    let mut control = node.inbox::<Control>(Channel::Control, "controller-node")?;
    event.connect(args.connect_timeout())?;
    clock.connect(args.connect_timeout())?;
    output.connect(args.connect_timeout())?;
    control.connect(args.connect_timeout())?;
    tracing::info!(scenario = %s.name, steps = s.steps, "observer node connected");

    let mut sensor = Sensor::new(s);
    let mut rows = Vec::with_capacity(s.step_capacity());
    let timeout = args.peer_timeout();
    let mut w = s.initial_w();
    let mut u = 0.0;
    let mut y_prev = 0.0;
    let mut heard = std::time::Instant::now();
    let result = (|| {
        for k in 0..s.steps {
            check_stop(k)?;
            let o = output.recv(timeout, k)?;
            output.expect_step(k, o.k)?;
            if k > 0 {
                // u(k-1) and w(k): in lock-step wait for them; in real time take the newest.
                match args.clock {
                    Clock::Lockstep => {
                        let c = control.recv(timeout, k - 1)?;
                        control.expect_step(k - 1, c.k)?;
                        (u, w) = (c.u, c.w_next);
                    }
                    Clock::Realtime => {
                        let mut fresh = false;
                        while let Some(c) = control.try_recv()? {
                            (u, w) = (c.u, c.w_next);
                            fresh |= c.k == k - 1;
                        }
                        if fresh {
                            heard = std::time::Instant::now();
                        } else {
                            report.deadline_misses += 1;
                            if heard.elapsed() > timeout {
                                return Err(NodeError::PeerLost {
                                    peer: "controller-node",
                                    channel: "control",
                                    step: k - 1,
                                    waited: timeout,
                                });
                            }
                        }
                    }
                }
                sensor.learn(y_prev, u);
            }
            let z1 = sensor.measure(k, o.y);
            let sent = sensor.decide(k, w);
            let xhat = sensor.estimate().as_slice().to_vec();
            check_finite(k, components("xhat", &xhat))?;
            if let Some(e) = &sent {
                event.send(e)?;
            }
            clock.send(&Tick { k })?;
            rows.push(ObserverRow {
                k,
                yd: s.yd(k),
                z1,
                xhat,
                event: sent.is_some(),
                theta: sensor.observer_norms(),
            });
            y_prev = o.y;
            report.steps = k + 1;
        }
        // u(K-1) ends the run; taking it keeps the channel's counts whole. In real time older
        // control messages may still be queued before it.
        let last = s.steps - 1;
        loop {
            let c = control.recv(timeout, last)?;
            if args.clock == Clock::Lockstep || c.k >= last {
                return control.expect_step(last, c.k);
            }
        }
    })();
    event.count(report);
    clock.count(report);
    output.count(report);
    control.count(report);
    report.rows = Rows::Observer(rows);
    // Leave the peers' channels first, so that each side's linger ends.
    drop((output, control));
    event.linger(timeout);
    clock.linger(timeout);
    result
}
