//! Rough one-way latency: ping-pong with a child process (`cargo run --release --example latency`).
use std::time::{Duration, Instant};
use transport::*;

const ROUNDS: usize = 20_000;
const T: Duration = Duration::from_secs(5);

fn main() {
    quiet_iceoryx_logs();
    let args: Vec<String> = std::env::args().collect();
    if args.len() == 4 {
        // child: run_id, wait mode
        let scope = RunScope::new(&args[2]).unwrap();
        let wait = if args[3] == "busy" {
            Wait::BusyPoll
        } else {
            Wait::Blocking
        };
        let t = Transport::open(&scope, "pong").unwrap();
        let mut sub = t.subscriber("ping", 64, wait).unwrap();
        let mut publ = t.publisher("pong", 64).unwrap();
        publ.wait_for_subscribers(1, T).unwrap();
        sub.wait_for_publisher(T).unwrap();
        for _ in 0..ROUNDS {
            let f = sub.recv_timeout(T).unwrap().unwrap();
            publ.send(&f).unwrap();
        }
        return;
    }
    for mode in ["block", "busy"] {
        let scope = RunScope::new(&format!("lat-{}", std::process::id())).unwrap();
        let wait = if mode == "busy" {
            Wait::BusyPoll
        } else {
            Wait::Blocking
        };
        let t = Transport::open(&scope, "ping").unwrap();
        let mut sub = t.subscriber("pong", 64, wait).unwrap();
        let mut publ = t.publisher("ping", 64).unwrap();
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["child", scope.run_id(), mode])
            .spawn()
            .unwrap();
        publ.wait_for_subscribers(1, T).unwrap();
        sub.wait_for_publisher(T).unwrap();
        let mut rtts = Vec::with_capacity(ROUNDS);
        for i in 0..ROUNDS {
            let start = Instant::now();
            publ.send(&(i as u64).to_le_bytes()).unwrap();
            sub.recv_timeout(T).unwrap().unwrap();
            rtts.push(start.elapsed());
        }
        child.wait().unwrap();
        rtts.sort();
        let p = |q: f64| rtts[((rtts.len() - 1) as f64 * q) as usize] / 2;
        println!(
            "{mode}: one-way p50 {:?} p90 {:?} p99 {:?}",
            p(0.5),
            p(0.9),
            p(0.99)
        );
        drop((sub, publ, t));
        scope.cleanup().unwrap();
    }
}
