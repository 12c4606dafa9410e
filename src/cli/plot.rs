//! `etcnet plot`: the paper's figures of a trace file.

use std::path::PathBuf;

use clap::Args;

use crate::cli::common::Failure;

#[derive(Args)]
pub struct PlotArgs {
    /// A trace written by `etcnet sim --trace`.
    #[arg(value_name = "TRACE.csv")]
    trace: PathBuf,
    /// A second trace: also draw Figures 8 (tracking errors) and 9 (cumulative events) of both.
    #[arg(long, value_name = "B.csv")]
    compare: Option<PathBuf>,
    /// What to call the runs, comma-separated (commas inside parentheses stay), e.g.
    /// "this scheme,stand-in for [44] (critic off, J = 0)". Default: the file names.
    #[arg(long)]
    labels: Option<String>,
    /// Directory for fig2.png, fig2.svg, ... (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

pub fn main(args: PlotArgs) -> Result<(), Failure> {
    use plot::{Trace, compare, figures, read_trace};
    let name = |p: &std::path::Path| {
        p.file_name().map_or(p.display().to_string(), |s| s.to_string_lossy().into_owned())
    };
    let mut labels: Vec<String> =
        std::iter::once(&args.trace).chain(&args.compare).map(|p| name(p)).collect();
    if let Some(given) = &args.labels {
        let given: Vec<String> =
            sim::sweep::split_top_level(given).iter().map(|l| l.trim().to_string()).collect();
        if given.len() != labels.len() || given.iter().any(String::is_empty) {
            return Err(Failure::input(anyhow::anyhow!(
                "--labels `{}`: expected {}, one per trace",
                args.labels.as_deref().unwrap_or_default(),
                sim::summary::count(labels.len() as u64, "non-empty label")
            )));
        }
        labels = given;
    }
    let a = read_trace(&args.trace).map_err(Failure::input)?;
    let b = args.compare.as_deref().map(read_trace).transpose().map_err(Failure::input)?;
    crate::cli::common::output_dir(&args.out)?;
    let mut files = figures(Trace::records(&a).titled(labels[0].clone()), &args.out)?;
    if let Some(b) = &b {
        files.extend(compare(&a, b, [&labels[0], &labels[1]], &args.out)?);
    }
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
