//! `etcnet sweep`: the in-process sim over a grid of scenario values, and its Pareto front.

use std::path::PathBuf;

use clap::Args;
use proto::{Pattern, Scenario};
use sim::simulate::simulate;
use sim::summary::Figures;

use crate::cli::common::{Failure, ScenarioArgs, bar, interrupted, lockstep_link};

#[derive(Args)]
pub struct SweepArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// A scenario key and its values, e.g. trigger.gamma=0,0.5,2.85 or trigger.kmax=2,3,none;
    /// repeat for a cartesian grid.
    #[arg(long = "grid", value_name = "KEY=V1,V2,...", required = true)]
    grid: Vec<sim::sweep::Axis>,
    /// Information pattern of every run.
    #[arg(long, default_value = "centralized")]
    pattern: Pattern,
    /// Directory for sweep.csv and pareto.png/.svg (created if missing).
    #[arg(long, value_name = "DIR", default_value = "sweep")]
    out: PathBuf,
    /// Also run this scenario (name or path, as shipped) and mark it on the plot; repeatable.
    #[arg(long, value_name = "SCENARIO")]
    mark: Vec<String>,
}

pub fn main(args: SweepArgs) -> Result<(), Failure> {
    use sim::sweep;
    let points =
        sweep::points(args.scenario.name("paper"), &args.scenario.set, &args.grid).map_err(Failure::input)?;
    for p in &points {
        lockstep_link(&p.scenario)?;
    }
    let marked: Vec<Scenario> = args
        .mark
        .iter()
        .map(|m| Scenario::load(m, &[]))
        .collect::<Result<_, _>>()
        .map_err(|e| Failure::input(e.into()))?;
    let name = points[0].scenario.name.clone();
    crate::cli::common::output_dir(&args.out)?;
    let bar = bar(points.len() as u64, "sweep");
    let total = points.len();
    let result =
        sweep::evaluate(&name, args.pattern, &args.grid, points, || bar.inc(1), launch::stop::flag());
    bar.finish_and_clear();
    let Some(result) = result else {
        return Err(interrupted(format!("with {} of {total} points done", bar.position())));
    };
    let csv = args.out.join("sweep.csv");
    result.write_csv(&csv)?;
    let marks: Vec<plot::ParetoPoint> = marked
        .iter()
        .map(|s| {
            let f = Figures::of(&simulate(s, args.pattern));
            let label = format!("{}: {:.1} %, {:.4}", s.name, 100.0 * f.trigger_rate, f.mste);
            plot::ParetoPoint {
                rate: f.trigger_rate,
                mste: f.mste,
                front: false,
                deadlocked: f.deadlocked(),
                label,
            }
        })
        .collect();
    let plots = plot::sweep(&result, &args.out, &marks)?;
    print!("{}", result.front_table());
    println!("wrote {}", csv.display());
    for p in plots {
        println!("wrote {}", p.display());
    }
    Ok(())
}
