//! What `etcnet run --live` with one viewer costs a lock-step step, side by side in one run:
//! `--pairs` times, a lock-step run of the three real node processes without a watcher, then one
//! watched, with a Foxglove protocol client (tokio-tungstenite) subscribed to every channel and
//! reading everything; each timed by its plant node (its loop per step, as `etcnet bench`). Also
//! the CPU time per step of this process (the launcher, and in a watched run the watcher, the
//! server and the viewer) and of the three nodes (`/proc/self/stat`, children once waited for):
//! on a machine the nodes already saturate, what the view's threads take is what the nodes lose.
//!
//! ```sh
//! cargo build --release && cargo run --release -p live --example live_bench -- target/release/etcnet 7 20000 [watcher]
//! ```

use std::sync::Arc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use launch::launcher::{LaunchOptions, launch};
use launch::network::Network;
use launch::{PaceArgs, watch::Watch};
use live::{Live, Page, Watcher};
use proto::{Clock, NodeId, Scenario};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let program = args.get(1).map(std::path::PathBuf::from).expect("the etcnet binary");
    let pairs: usize = args.get(2).map_or(Ok(7), |a| a.parse())?;
    let steps: u64 = args.get(3).map_or(Ok(20_000), |a| a.parse())?;
    // `watcher`: the watched runs have a watcher but no viewer (nothing is encoded), to tell
    // the watcher's part of the cost from the viewer's.
    let with_viewer = args.get(4).is_none_or(|a| a != "watcher");
    // The nodes' wait (`--wait`: blocking, busy-poll, adaptive; the default is lock-step's own).
    let wait =
        std::env::var("LIVE_BENCH_WAIT").ok().map(|w| w.parse()).transpose().map_err(anyhow::Error::msg)?;
    transport::quiet_iceoryx_logs();
    let steps_key = format!("steps={steps}").parse().map_err(anyhow::Error::msg)?;
    let scenario = Scenario::load("paper_kmax", &[steps_key])?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let run = |watch: Option<Arc<dyn Watch>>| -> anyhow::Result<(f64, [f64; 2])> {
        let before = cpu()?;
        let opts = LaunchOptions {
            program: program.clone(),
            scenario_toml: scenario.to_toml(),
            pace: PaceArgs { clock: Clock::Lockstep, wait, ..PaceArgs::DEFAULT },
            network: Network::Iceoryx2,
            tls: false,
            timeout: Duration::from_secs(600),
            record_dir: None,
            live: false,
            medium: false,
            watch,
        };
        let l = runtime.block_on(launch(&opts, &mut |_| {}))?;
        let plant = l.report(NodeId::Plant).ok_or_else(|| anyhow::anyhow!("no plant report"))?;
        anyhow::ensure!(plant.steps == steps && l.failure().is_none(), "run {} failed", l.run_id);
        let after = cpu()?;
        let per_step = |i: usize| (after[i] - before[i]) / steps as f64 * 1e6;
        Ok((plant.loop_ns as f64 / steps as f64 / 1000.0, [per_step(0), per_step(1)]))
    };
    let (mut plain, mut watched, mut received) = (Vec::new(), Vec::new(), Vec::new());
    let (mut plain_cpu, mut watched_cpu) = (Vec::new(), Vec::new());
    for i in 0..pairs {
        let (step, cpu) = run(None)?;
        plain.push(step);
        plain_cpu.push(cpu);
        let topics = live::feed::topics(Clock::Lockstep);
        let page =
            Page { view: live::view_json("live", "bench", &scenario, Clock::Lockstep), recording: None };
        let server = Arc::new(Live::start("127.0.0.1:0".parse()?, &topics, Clock::Lockstep, page)?);
        let viewer = with_viewer.then(|| viewer(server.addr().to_string()));
        anyhow::ensure!(
            !with_viewer || server.wait_for_viewer(Duration::from_secs(30)),
            "the viewer did not subscribe"
        );
        let watcher = Arc::new(Watcher::new(server.clone(), &scenario, Clock::Lockstep, true));
        let (step, cpu) = run(Some(watcher.clone()))?;
        watched.push(step);
        watched_cpu.push(cpu);
        watcher.finish(serde_json::Value::Null, None, None);
        if let Some(v) = viewer {
            received.push(v.join().expect("the viewer"));
        }
        eprintln!("pair {}/{pairs}: {:.2} us plain, {:.2} us watched", i + 1, plain[i], watched[i]);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (p, w) = (median(&mut plain), median(&mut watched));
    println!(
        "lock-step step, paper_kmax, {steps} steps, {pairs} pairs side by side (median of the plant's loop per step):"
    );
    println!("  without --live                 {p:8.2} us");
    let watched_by = if with_viewer { "and one viewer" } else { "and no viewer " };
    println!("  with --live {watched_by}     {w:8.2} us   ({:+.1} %)", (w / p - 1.0) * 100.0);
    println!(
        "  messages the viewer received per run: {:?}",
        received.iter().map(|r| r.0).collect::<Vec<_>>()
    );
    println!(
        "  lost per run, frames before the publisher (monitors, queue) / messages in the outbox: {:?}",
        received.iter().map(|r| (r.1, r.2)).collect::<Vec<_>>()
    );
    let mean = |v: &[[f64; 2]], i: usize| v.iter().map(|c| c[i]).sum::<f64>() / v.len() as f64;
    let (nodes, watcher) = (mean(&watched_cpu, 1), mean(&watched_cpu, 0) - mean(&plain_cpu, 0));
    println!("CPU per step (mean over the pairs; /proc/self/stat, 10 ms ticks):");
    println!("  the three nodes, without --live  {:8.2} us", mean(&plain_cpu, 1));
    println!("  the three nodes, with --live     {nodes:8.2} us");
    println!(
        "  the view (watcher, server, viewer) {watcher:6.2} us   ({:.1} % of the nodes')",
        watcher / nodes * 100.0
    );
    Ok(())
}

/// This process's CPU seconds and its waited-for children's (user + system).
fn cpu() -> anyhow::Result<[f64; 2]> {
    let stat = std::fs::read_to_string("/proc/self/stat")?;
    let fields: Vec<f64> = stat
        .rsplit_once(')')
        .ok_or_else(|| anyhow::anyhow!("/proc/self/stat"))?
        .1
        .split_whitespace()
        .map(|f| f.parse().unwrap_or(0.0))
        .collect();
    // After the name: state is field 3, utime 14, stime 15, cutime 16, cstime 17 (proc(5)).
    let tick = 100.0;
    Ok([(fields[11] + fields[12]) / tick, (fields[13] + fields[14]) / tick])
}

/// A Foxglove protocol client on its own thread: subscribes to every channel, reads everything
/// until the final metrics; the messages it got, and the frames the view lost before them and
/// the messages its outbox lost, as the final metrics tell.
fn viewer(addr: String) -> std::thread::JoinHandle<(u64, u64, u64)> {
    std::thread::spawn(move || {
        // A viewer that never takes a CPU from the nodes, as one on another machine would not.
        if std::env::var_os("LIVE_BENCH_VIEWER_IDLE").is_some() {
            launch::rt::background();
        }
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a runtime");
        rt.block_on(async move {
            let mut req = format!("ws://{addr}/").into_client_request().expect("a request");
            req.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().expect("a header"));
            let (mut ws, _) = tokio_tungstenite::connect_async(req).await.expect("connects");
            let mut got = 0;
            let mut topics = std::collections::HashMap::new();
            while let Some(Ok(m)) = ws.next().await {
                match m {
                    Message::Text(t) => {
                        let v: serde_json::Value = serde_json::from_str(&t).expect("JSON");
                        if v["op"] == "advertise" {
                            let subs: Vec<serde_json::Value> = v["channels"]
                                .as_array()
                                .expect("channels")
                                .iter()
                                .map(|c| {
                                    topics.insert(c["id"].as_u64().unwrap_or(0), c["topic"].clone());
                                    serde_json::json!({"id": c["id"], "channelId": c["id"]})
                                })
                                .collect();
                            let msg = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                            ws.send(Message::Text(msg.to_string().into())).await.expect("subscribes");
                        }
                    }
                    Message::Binary(b) if b.first() == Some(&1) && b.len() > 13 => {
                        got += 1;
                        let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]) as u64;
                        let metrics = topics.get(&sub).is_some_and(|t| t == "/metrics");
                        let last = serde_json::from_slice::<serde_json::Value>(&b[13..])
                            .ok()
                            .filter(|v| metrics && v["final"] == true);
                        if let Some(v) = last {
                            let outbox = v["clients"]
                                .as_array()
                                .map_or(0, |c| c.iter().filter_map(|c| c["dropped"].as_u64()).sum());
                            return (got, v["viewer_dropped"].as_u64().unwrap_or(0), outbox);
                        }
                    }
                    _ => {}
                }
            }
            (got, 0, 0)
        })
    })
}
