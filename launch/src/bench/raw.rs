//! The raw measurements: iceoryx2 ping-pong with a peer process, and the raw ring of three
//! processes passing the real frames in the real order (the hidden `--peer` processes).

use std::process::{Command, Stdio};
use std::time::Instant;

use crate::launcher::fresh_run_id;
use anyhow::{Context, Result, anyhow, bail};
use proto::codec::{self, encode};
use proto::{Channel, Control, Event, Output, Tick};
use sim::joined::quantile;
use transport::iox2::Ports;
use transport::{RunScope, Wait};

use super::*;

/// The hidden peer processes of the raw measurements (`etcnet bench --peer <name>`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Peer {
    Pong,
    Observer,
    Controller,
}

impl Peer {
    pub const ALL: [Peer; 3] = [Peer::Pong, Peer::Observer, Peer::Controller];

    /// The name on the command line (`--peer <name>`).
    pub fn as_str(self) -> &'static str {
        match self {
            Peer::Pong => "pong",
            Peer::Observer => "observer",
            Peer::Controller => "controller",
        }
    }
}

/// A real frame of each channel, as the nodes send it (the event for `n`).
pub fn frames(n: usize) -> Vec<(String, Vec<u8>)> {
    vec![
        (Channel::Output.service().to_string(), encode(&Output { k: 1, y: 0.25 })),
        (Channel::SimClock.service().to_string(), encode(&Tick { k: 1, events: 0 })),
        (
            Channel::Control.service().to_string(),
            encode(&Control { k: 1, u: 0.5, w_next: 1e-5, ack: Some(1) }),
        ),
        (
            format!("{} (n = {n})", Channel::Event.service()),
            encode(&Event { k: 1, xhat: vec![0.1; n], chi: vec![0.2; n], model: None }),
        ),
    ]
}

/// The pong side: echo every frame on `pong` as it came on `ping`, until [`STOP`].
pub(crate) fn pong(run_id: &str, wait: Wait) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-pong")?;
    let mut rx = t.subscriber("ping", codec::MAX_FRAME, wait)?;
    let mut tx = t.publisher("pong", codec::MAX_FRAME)?;
    tx.wait_for_subscribers(1, CONNECT)?;
    rx.wait_for_publisher(CONNECT)?;
    loop {
        let frame = rx.recv_timeout(PONG_IDLE)?.ok_or_else(|| anyhow!("no frame for {PONG_IDLE:?}"))?;
        if frame == STOP {
            return Ok(());
        }
        tx.send(&frame)?;
    }
}

/// Starts `etcnet bench --peer <peer>` in `scope`.
pub(crate) fn spawn_peer(
    peer: Peer,
    scope: &RunScope,
    mode: Wait,
    fanout: usize,
) -> Result<std::process::Child> {
    Command::new(std::env::current_exe()?)
        .args(["bench", "--peer", peer.as_str(), "--run-id", scope.run_id()])
        .args(["--wait", mode.as_str()])
        .args(["--ring-fanout", &fanout.to_string()])
        .stdin(Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start the {peer:?} peer process"))
}

/// The ping side: `rounds` round trips per frame with a pong process in `mode`.
pub(crate) fn ping_pong(mode: Wait, rounds: usize) -> Result<Vec<PingPong>> {
    let scope = RunScope::new(&fresh_run_id())?;
    let result = (|| {
        let t = Ports::open(&scope, "bench-ping")?;
        let mut rx = t.subscriber("pong", codec::MAX_FRAME, mode)?;
        let mut tx = t.publisher("ping", codec::MAX_FRAME)?;
        let mut child = spawn_peer(Peer::Pong, &scope, mode, 1)?;
        let measured = (|| {
            tx.wait_for_subscribers(1, CONNECT)?;
            rx.wait_for_publisher(CONNECT)?;
            let mut out = Vec::new();
            for (name, frame) in frames(2) {
                let mut one_way = Vec::with_capacity(rounds);
                for i in 0..rounds + rounds / 10 {
                    interrupted()?;
                    let start = Instant::now();
                    tx.send(&frame)?;
                    let back =
                        rx.recv_timeout(CONNECT)?.ok_or_else(|| anyhow!("the pong process went silent"))?;
                    let rtt = start.elapsed();
                    if back != frame {
                        bail!("the pong process echoed {} bytes for {}", back.len(), frame.len());
                    }
                    if i >= rounds / 10 {
                        one_way.push(rtt.as_nanos() as u64 / 2);
                    }
                }
                out.push(summarise(name, frame.len(), mode, one_way));
            }
            tx.send(STOP)?;
            Ok(out)
        })();
        if measured.is_err() {
            let _ = child.kill();
        }
        let status = child.wait()?;
        let out = measured?;
        if !status.success() {
            bail!("the pong process {status}");
        }
        Ok(out)
    })();
    scope.cleanup()?;
    result
}

pub(crate) fn summarise(frame: String, bytes: usize, wait: Wait, mut ns: Vec<u64>) -> PingPong {
    ns.sort_unstable();
    let us = |v: u64| v as f64 / 1000.0;
    PingPong {
        frame,
        bytes,
        wait,
        rounds: ns.len(),
        one_way_us_p50: us(quantile(&ns, 0.5)),
        one_way_us_p99: us(quantile(&ns, 0.99)),
        one_way_us_mean: ns.iter().sum::<u64>() as f64 / ns.len().max(1) as f64 / 1000.0,
    }
}

pub(crate) fn recv(rx: &mut transport::iox2::Subscriber, what: &str) -> Result<Vec<u8>> {
    rx.recv_timeout(PONG_IDLE)?.ok_or_else(|| anyhow!("no {what} frame for {PONG_IDLE:?}"))
}

/// The raw ring's observer: on each output frame (after the first, also the control frame of
/// the step before, like the node, unless `fanout` is 1), a tick; [`STOP`] is passed on.
pub(crate) fn ring_observer(run_id: &str, wait: Wait, fanout: usize) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-observer")?;
    let mut clock = t.publisher(Channel::SimClock.service(), codec::MAX_FRAME)?;
    let mut output = t.subscriber(Channel::Output.service(), codec::MAX_FRAME, wait)?;
    let mut control =
        (fanout > 1).then(|| t.subscriber(Channel::Control.service(), codec::MAX_FRAME, wait)).transpose()?;
    clock.wait_for_subscribers(Channel::SimClock.subscribers().len(), CONNECT)?;
    output.wait_for_publisher(CONNECT)?;
    if let Some(control) = &mut control {
        control.wait_for_publisher(CONNECT)?;
    }
    let tick = encode(&Tick { k: 1, events: 0 });
    for k in 0.. {
        if recv(&mut output, "output")? == STOP {
            clock.send(STOP)?;
            break;
        }
        if let Some(control) = control.as_mut().filter(|_| k > 0) {
            recv(control, "control")?;
        }
        clock.send(&tick)?;
    }
    drop((output, control));
    clock.linger(PONG_IDLE);
    Ok(())
}

/// The raw ring's controller: on each tick, a control frame to plant and observer (to the
/// plant only if `fanout` is 1).
pub(crate) fn ring_controller(run_id: &str, wait: Wait, fanout: usize) -> Result<()> {
    transport::quiet_iceoryx_logs();
    let scope = RunScope::new(run_id)?;
    let t = Ports::open(&scope, "bench-controller")?;
    let mut control = t.publisher(Channel::Control.service(), codec::MAX_FRAME)?;
    let mut clock = t.subscriber(Channel::SimClock.service(), codec::MAX_FRAME, wait)?;
    control.wait_for_subscribers(fanout, CONNECT)?;
    clock.wait_for_publisher(CONNECT)?;
    let frame = encode(&Control { k: 1, u: 0.5, w_next: 1e-5, ack: Some(1) });
    while recv(&mut clock, "tick")? != STOP {
        control.send(&frame)?;
    }
    Ok(())
}

/// The raw ring: this process as the plant, two peer processes as observer and controller, the
/// real channels' frames, fan-out (`fanout` 2: control to plant and observer) and order, and
/// nothing else. Per step, in microseconds.
pub(crate) fn ring(mode: Wait, steps: u64, fanout: usize) -> Result<f64> {
    let scope = RunScope::new(&fresh_run_id())?;
    let result = (|| {
        let t = Ports::open(&scope, "bench-plant")?;
        let mut output = t.publisher(Channel::Output.service(), codec::MAX_FRAME)?;
        let mut control = t.subscriber(Channel::Control.service(), codec::MAX_FRAME, mode)?;
        let mut children = Vec::new();
        let measured: Result<f64> = (|| {
            for peer in [Peer::Observer, Peer::Controller] {
                children.push(spawn_peer(peer, &scope, mode, fanout)?);
            }
            output.wait_for_subscribers(Channel::Output.subscribers().len(), CONNECT)?;
            control.wait_for_publisher(CONNECT)?;
            let frame = encode(&Output { k: 1, y: 0.25 });
            let start = Instant::now();
            for _ in 0..steps {
                interrupted()?;
                output.send(&frame)?;
                recv(&mut control, "control")?;
            }
            let per_step = start.elapsed().as_secs_f64() * 1e6 / steps as f64;
            output.send(STOP)?;
            Ok(per_step)
        })();
        if measured.is_err() {
            children.iter_mut().for_each(|c| drop(c.kill()));
        }
        let statuses: Vec<_> = children.iter_mut().map(|c| c.wait()).collect::<Result<_, _>>()?;
        let per_step = measured?;
        if let Some(s) = statuses.iter().find(|s| !s.success()) {
            bail!("a ring peer process {s}");
        }
        Ok(per_step)
    })();
    scope.cleanup()?;
    result
}
