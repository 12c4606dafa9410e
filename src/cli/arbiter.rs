//! `etcnet arbiter`: the medium's arbiter of a fleet whose nodes are started by hand on several
//! machines (`etcnet node ... --medium --medium-connect`, docs/FLEET.md), over Zenoh, in
//! lock-step: what `etcnet run --loops` runs as a thread of its own.

use std::time::Duration;

use anyhow::anyhow;
use clap::Args;
use launch::fleet::{Medium, loop_run_id, serve_by_hand};
use launch::node::check_endpoint;
use proto::Clock;

use crate::cli::common::{Failure, ScenarioArgs};

#[derive(Args)]
pub struct ArbiterArgs {
    /// The fleet's id: loop i's nodes are started with --run-id ID-l<i>.
    #[arg(long, value_name = "ID")]
    fleet_id: String,
    /// How many loops share the medium (1 to 64).
    #[arg(long, value_name = "M")]
    loops: usize,
    /// The loops' scenario and overrides, as their nodes are given them: the arbiter reads the
    /// `[medium]` and each loop's `steps` (the same for all loops).
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Listen for the loops' nodes here (their --medium-connect), e.g. tcp/10.0.0.3:7447.
    #[arg(long, value_name = "ENDPOINT", value_parser = check_endpoint)]
    listen: String,
    /// How long to wait for every loop's nodes to come up, in milliseconds.
    #[arg(long, default_value_t = 30000)]
    connect_timeout_ms: u64,
    /// A loop whose observer asks nothing for this long is lost, in milliseconds (the nodes'
    /// --peer-timeout-ms).
    #[arg(long, default_value_t = 1000)]
    peer_timeout_ms: u64,
}

pub fn main(args: ArbiterArgs) -> Result<(), Failure> {
    launch::log::init("warn");
    if !(1..=launch::fleet::MAX_LOOPS).contains(&args.loops) {
        return Err(Failure::input(anyhow!(
            "--loops must be in [1, {}], got {}",
            launch::fleet::MAX_LOOPS,
            args.loops
        )));
    }
    let scenario = args.scenario.load("paper")?;
    let run_ids: Vec<String> = (0..args.loops).map(|i| loop_run_id(&args.fleet_id, i)).collect();
    for id in &run_ids {
        transport::RunScope::new(id).map_err(|e| Failure::input(anyhow!("--fleet-id: {e}")))?;
    }
    let medium = Medium {
        config: scenario.medium.clone(),
        clock: Clock::Lockstep,
        steps: vec![scenario.steps; args.loops],
    };
    launch::stop::flag();
    let served = serve_by_hand(
        &run_ids,
        &medium,
        args.listen.clone(),
        Duration::from_millis(args.connect_timeout_ms),
        Duration::from_millis(args.peer_timeout_ms),
        &launch::stop::requested,
    );
    match served {
        Ok(()) if launch::stop::requested() => Err(Failure::failed(anyhow!("interrupted by a signal"))),
        Ok(()) => {
            println!(
                "fleet {}: the arbiter at {} granted {} steps to each of its {} loops",
                args.fleet_id, args.listen, scenario.steps, args.loops
            );
            Ok(())
        }
        Err(e) => Err(Failure::failed(anyhow!("the fleet's arbiter: {e}"))),
    }
}
