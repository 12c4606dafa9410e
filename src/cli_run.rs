//! `etcnet run` and the hidden `etcnet node`: the three-process system from the command line.

use std::process::ExitCode;
use std::time::Duration;

use anyhow::anyhow;
use clap::{Args, Parser, ValueEnum};
use etcnet::launch::{LaunchOptions, launch};
use etcnet::run::{RunSummary, as_run, channels, join, table, timing};
use etcnet::sim::simulate;
use etcnet::summary::Figures;
use etcnet::trace;
use proto::{Channel, Clock, Pattern};
use transport::node::NodeArgs;

use crate::cli::{Failure, OutputArgs, ScenarioArgs, write_json};

/// The scenario `etcnet run` uses by default: one that tracks under the networked pattern.
pub const DEFAULT_SCENARIO: &str = "paper_kmax";

#[derive(Parser)]
pub struct RunArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// lockstep: each node waits for what it needs (deterministic); realtime: the plant samples
    /// on the wall clock every --period-ms and the others use whatever has arrived.
    #[arg(long, default_value = "lockstep")]
    clock: Clock,
    /// The sampling period in real-time mode, in milliseconds.
    #[arg(long, default_value_t = 10.0)]
    period_ms: f64,
    /// A node whose peer is silent this long says so and exits, in milliseconds.
    #[arg(long, default_value_t = 1000)]
    peer_timeout_ms: u64,
    /// Stop the whole run after this many seconds (default: generous for the scenario and clock).
    #[arg(long)]
    timeout_s: Option<f64>,
    /// Nodes busy-poll for messages instead of sleeping on wake-up events.
    #[arg(long)]
    busy_poll: bool,
    #[command(flatten)]
    out: OutputArgs,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum NodeName {
    Plant,
    Observer,
    Controller,
}

#[derive(Args)]
pub struct NodeCmd {
    #[arg(value_enum)]
    node: NodeName,
    #[command(flatten)]
    args: NodeArgs,
}

pub fn node(cmd: NodeCmd) -> ExitCode {
    match cmd.node {
        NodeName::Plant => plant_node::shell::main(cmd.args),
        NodeName::Observer => observer_node::shell::main(cmd.args),
        NodeName::Controller => controller_node::shell::main(cmd.args),
    }
}

pub fn run(args: RunArgs) -> Result<(), Failure> {
    init_logging();
    let scenario = args.scenario.load(DEFAULT_SCENARIO)?;
    if !(args.period_ms > 0.0 && args.period_ms.is_finite()) {
        return Err(Failure::input(anyhow!("--period-ms must be > 0, got {}", args.period_ms)));
    }
    if args.clock == Clock::Realtime && args.period_ms >= args.peer_timeout_ms as f64 {
        return Err(Failure::input(anyhow!(
            "--period-ms {} must be shorter than --peer-timeout-ms {}",
            args.period_ms,
            args.peer_timeout_ms
        )));
    }
    let timeout = match args.timeout_s {
        Some(t) if t > 0.0 && t.is_finite() => Duration::from_secs_f64(t),
        Some(t) => return Err(Failure::input(anyhow!("--timeout-s must be > 0, got {t}"))),
        None => {
            let paced = match args.clock {
                Clock::Lockstep => 0.0,
                Clock::Realtime => scenario.steps as f64 * args.period_ms / 1000.0,
            };
            Duration::from_secs_f64(60.0 + 2.0 * paced + scenario.steps as f64 * 1e-3)
        }
    };
    let opts = LaunchOptions {
        program: std::env::current_exe().map_err(|e| Failure::run(e.into()))?,
        scenario_toml: scenario.to_toml(),
        clock: args.clock,
        period_ms: args.period_ms,
        peer_timeout_ms: args.peer_timeout_ms,
        busy_poll: args.busy_poll,
        timeout,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| Failure::run(e.into()))?;
    let launched = runtime.block_on(launch(&opts))?;
    if !launched.leftovers.is_empty() {
        tracing::warn!("run {} left {:?}", launched.run_id, launched.leftovers);
    }

    let reports: Option<Vec<_>> =
        ["plant", "observer", "controller"].iter().map(|n| launched.report(n)).collect();
    let records = reports.as_ref().map_or_else(Vec::new, |r| join(r[0], r[1], r[2]));
    if let Some(path) = &args.out.trace {
        trace::write_file(path, scenario.n, &records)?;
    }
    let run = as_run(records);
    if let Some(dir) = &args.out.plots {
        let title = format!("scenario {}, three processes ({})", scenario.name, Pattern::Networked);
        etcnet::plot::figures(etcnet::plot::Trace::records(&run.records).titled(title), dir)?;
    }
    let figures = Figures::of(&run);
    let channels = channels(&launched);
    let event_msgs = channels.get(&Channel::Event).map_or(0, |c| c.sent.messages);
    // Steps the sensor side decided: each would have been one message if time-triggered.
    let decided = launched.report("observer").map_or(0, |r| r.steps);
    let summary = RunSummary {
        scenario: scenario.name.clone(),
        pattern: Pattern::Networked.to_string(),
        clock: args.clock,
        run_id: launched.run_id.clone(),
        decided_steps: decided,
        event_channel_savings: 1.0 - event_msgs as f64 / decided.max(1) as f64,
        time_triggered: Figures::of(&simulate(&scenario.time_triggered(), Pattern::Networked)),
        figures,
        channels,
        realtime: (args.clock == Clock::Realtime).then(|| timing(&launched, args.period_ms)),
    };
    if let Some(path) = &args.out.summary {
        write_json(path, &summary)?;
    }
    print!("{}", table(&summary));

    if let Some(why) = &launched.stopped {
        return Err(Failure::run(anyhow!("run {} {why}", launched.run_id)));
    }
    if let Some(failed) = launched.failure() {
        let others: Vec<String> = launched
            .nodes
            .iter()
            .filter(|n| n.node != failed.node)
            .map(|n| format!("{}-node {}", n.node, n.how()))
            .collect();
        return Err(Failure::run(anyhow!(
            "{}-node failed: it {}\n(then {})",
            failed.node,
            failed.how(),
            others.join("; ")
        )));
    }
    if run.records.len() as u64 != scenario.steps {
        return Err(Failure::run(anyhow!(
            "the nodes logged {} of {} steps",
            run.records.len(),
            scenario.steps
        )));
    }
    Ok(())
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
