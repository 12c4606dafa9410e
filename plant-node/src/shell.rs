//! The plant process: samples `y(k)`, publishes it, applies `u(k)`. In real-time mode it is the
//! sampling clock: step `k` starts at `t0 + k T`, and `u(k-1)` is whatever has arrived by then.

use std::time::{Duration, Instant};

use proto::report::{NodeReport, PlantRow, Rows};
use proto::{Channel, Clock, Control, Output};
use proto::divergence::components;
use transport::node::{Node, NodeArgs, NodeError, check_finite, check_stop};

use crate::Plant;

/// Runs the plant node to its end; returns its exit code.
pub fn main(args: NodeArgs) -> std::process::ExitCode {
    transport::node::main(args, NodeReport::new("plant", Rows::Plant(Vec::new())), run)
}

fn run(args: &NodeArgs, report: &mut NodeReport) -> Result<(), NodeError> {
    let node = Node::open("plant", args.clone())?;
    let s = &node.scenario;
    let mut output = node.outbox::<Output>(Channel::Output)?;
    let mut control = node.inbox::<Control>(Channel::Control, "controller-node")?;
    output.connect(args.connect_timeout())?;
    control.connect(args.connect_timeout())?;
    tracing::info!(scenario = %s.name, steps = s.steps, "plant node connected");

    let mut plant = Plant::new(s);
    let mut rows = Vec::with_capacity(s.step_capacity());
    let timeout = args.peer_timeout();
    let t0 = Instant::now();
    let mut u = 0.0;
    let mut heard = t0;
    let mut first_send = None;
    let mut sent_at = t0;
    let result = (|| {
        for k in 0..s.steps {
            check_stop(k)?;
            if k > 0 {
                match args.clock {
                    Clock::Lockstep => {
                        let c = control.recv(timeout, k - 1)?;
                        report.round_ns.push(sent_at.elapsed().as_nanos() as u64);
                        control.expect_step(k - 1, c.k)?;
                        u = c.u;
                    }
                    Clock::Realtime => {
                        let start = t0 + args.period().mul_f64(k as f64);
                        let fresh = latest_until(&mut control, start, k - 1, &mut u)?;
                        if fresh {
                            heard = Instant::now();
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
                        sleep_until(start);
                        report.lateness_ns.push(Instant::now().duration_since(start).as_nanos() as u64);
                    }
                }
                plant.step(u);
            }
            let y = plant.output();
            let x = plant.state().as_slice().to_vec();
            check_finite(k, components("x", &x))?;
            rows.push(PlantRow { k, y, x });
            sent_at = Instant::now();
            first_send.get_or_insert(sent_at);
            output.send(&Output { k, y })?;
            report.steps = k + 1;
        }
        // The run ends when u(K-1) has arrived (lock-step) or the last period has passed.
        match args.clock {
            Clock::Lockstep => {
                let last = s.steps - 1;
                let c = control.recv(timeout, last)?;
                report.round_ns.push(sent_at.elapsed().as_nanos() as u64);
                control.expect_step(last, c.k)?;
            }
            Clock::Realtime => {
                let end = t0 + args.period().mul_f64(s.steps as f64);
                latest_until(&mut control, end, s.steps - 1, &mut u)?;
            }
        }
        if let Some(t) = first_send {
            report.loop_ns = t.elapsed().as_nanos() as u64;
        }
        Ok(())
    })();
    output.count(report);
    control.count(report);
    report.rows = Rows::Plant(rows);
    result
}

/// Drains `control` until `deadline`, keeping the newest `u`; true once the message of step
/// `want` has arrived.
fn latest_until(
    control: &mut transport::node::Inbox<Control>,
    deadline: Instant,
    want: u64,
    u: &mut f64,
) -> Result<bool, NodeError> {
    let mut fresh = false;
    loop {
        while let Some(c) = control.try_recv()? {
            *u = c.u;
            fresh |= c.k == want;
        }
        let now = Instant::now();
        if fresh || now >= deadline {
            return Ok(fresh);
        }
        std::thread::sleep((deadline - now).min(Duration::from_micros(100)));
    }
}

/// Sleeps until `t`, spinning through the last 100 µs for a precise wake-up.
fn sleep_until(t: Instant) {
    let spin = Duration::from_micros(100);
    let now = Instant::now();
    if t > now + spin {
        std::thread::sleep(t - now - spin);
    }
    while Instant::now() < t {
        std::hint::spin_loop();
    }
}
