//! `etcnet sim`: the scheme in one process, against its time-triggered baseline.

use std::path::PathBuf;

use clap::Args;
use proto::Pattern;
use sim::simulate::simulate_with;
use sim::summary::{Summary, Tally, table};
use sim::trace;

use crate::cli::common::{Failure, OutputArgs, ScenarioArgs, lockstep_link, write_json};

#[derive(Args)]
pub struct SimArgs {
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// Information pattern: centralized (the paper's idealisation) or networked.
    #[arg(long, default_value = "centralized")]
    pattern: Pattern,
    #[command(flatten)]
    out: OutputArgs,
    /// Record every frame of the (event-triggered, networked) run into this MCAP file; its times
    /// are the simulator's clock (1 us per round of its loop, from 0).
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
}

pub fn main(args: SimArgs) -> Result<(), Failure> {
    use std::ops::ControlFlow::{Break, Continue};
    let s = args.scenario.load("paper")?;
    lockstep_link(&s)?;
    launch::stop::flag();
    // The trace streams to its file and the figures are running sums: memory does not grow with
    // the steps, unless --plots asks for the whole trace.
    let file = args.out.trace.as_deref().map(sim::files::AtomicFile::create).transpose()?;
    let mut writer = file.map(|f| trace::Writer::new(f, s.n)).transpose()?;
    args.out.make_dirs()?;
    let mut kept = args.out.plots.as_ref().map(|_| Vec::new());
    let (mut tally, mut failed) = (Tally::default(), None);
    let mut sink = |r: &trace::Record| {
        tally.add(r);
        if let Some(e) = writer.as_mut().and_then(|w| w.record(r).err()) {
            failed = Some(e);
            return Break(());
        }
        if let Some(k) = &mut kept {
            k.push(r.clone());
        }
        if launch::stop::requested() { Break(()) } else { Continue(()) }
    };
    let end = match &args.record {
        None => simulate_with(&s, args.pattern, &mut sink),
        // A recorded run keeps its frames (and so its trace) until it is written out.
        Some(path) => {
            let run = crate::cli::record::record_sim(&s, args.pattern, path)?;
            let mut end = sim::simulate::Ended {
                steps: 0,
                divergence: run.divergence.clone(),
                stopped: false,
                links: Vec::new(),
            };
            for r in &run.records {
                end.steps += 1;
                if sink(r).is_break() {
                    end.stopped = launch::stop::requested();
                    break;
                }
            }
            end
        }
    };
    if let Some(e) = failed {
        return Err(Failure::failed(e.context(format!(
            "writing trace {}",
            args.out.trace.as_ref().map_or(String::new(), |p| p.display().to_string())
        ))));
    }
    if let Some(w) = writer {
        w.finish()?.commit()?;
    }
    if end.stopped {
        return Err(Failure::failed(anyhow::anyhow!(
            "interrupted by a signal at step {}; the trace up to there is written",
            end.steps
        )));
    }
    if let (Some(dir), Some(records)) = (&args.out.plots, &kept) {
        let title = format!("scenario {}, {}", s.name, args.pattern);
        plot::figures(plot::Trace::records(records).titled(title), dir)?;
    }
    let mut baseline = Tally::default();
    let tt = simulate_with(&s.time_triggered(), args.pattern, |r| {
        baseline.add(r);
        if launch::stop::requested() { Break(()) } else { Continue(()) }
    });
    if tt.stopped {
        return Err(Failure::failed(anyhow::anyhow!(
            "interrupted by a signal in the time-triggered baseline at step {}",
            tt.steps
        )));
    }
    let figures = tally.figures(end.divergence.as_ref().map(|d| d.to_string()));
    let time_triggered = baseline.figures(tt.divergence.as_ref().map(|d| d.to_string()));
    let summary = Summary {
        scenario: s.name.clone(),
        pattern: args.pattern.to_string(),
        warning: sim::summary::tracking_warning(&figures, &time_triggered),
        figures,
        time_triggered,
        links: end.links,
    };
    if let Some(path) = &args.out.summary {
        write_json(path, &summary)?;
    }
    print!("{}", table(&summary));
    match end.divergence {
        Some(d) => Err(Failure::failed(anyhow::anyhow!("the event-triggered run {d}"))),
        None => Ok(()),
    }
}
