//! The paper's figures as PNG and SVG: Figures 2–7 of one run ([`figures`]), Figures 8 and 9
//! comparing two runs ([`compare`]), a sweep's trigger-rate/MSTE plane ([`pareto`], [`sweep`]),
//! and the figures of a link sweep ([`link_sweep`]) and of a fleet sweep ([`fleet_sweep`]).
//!
//! Text is set in DejaVu Sans, compiled in (`assets/DejaVuSans.ttf`), so that nothing depends on
//! the fonts a machine has.

mod chart;
mod compare;
mod fleet_sweep;
mod link_sweep;
mod paper;
mod pareto;
mod sweep;

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Context, Result, bail};

use sim::trace::{self, Record};

pub use chart::{Figure, Panel, Series, Style, colour, tick};
pub use compare::compare;
pub use fleet_sweep::fleet_sweep;
pub use link_sweep::link_sweep;
pub use paper::paper_figures;
pub use pareto::{ParetoPoint, pareto};
pub use sweep::sweep;

static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Binds the family `sans-serif` to the shipped DejaVu Sans (once per process).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if plotters::style::register_font(chart::FONT, plotters::style::FontStyle::Normal, FONT_BYTES)
            .is_err()
        {
            panic!("the shipped assets/DejaVuSans.ttf is not a valid font");
        }
    });
}

/// A run to plot: a trace file, or records in memory. The title names it.
#[derive(Debug, Clone)]
pub struct Trace<'a> {
    source: Source<'a>,
    title: Option<String>,
}

#[derive(Debug, Clone)]
enum Source<'a> {
    File(&'a Path),
    Records(&'a [Record]),
}

impl<'a> Trace<'a> {
    /// A trace file written by `etcnet sim --trace` (or [`trace::write_file`]).
    pub fn file(path: &'a Path) -> Self {
        Self { source: Source::File(path), title: None }
    }
    /// Records in memory.
    pub fn records(records: &'a [Record]) -> Self {
        Self { source: Source::Records(records), title: None }
    }
    /// What the figures' titles call this run, e.g. `scenario paper, centralized`.
    /// By default a file is called by its name and records by nothing.
    pub fn titled(mut self, title: impl Into<String>) -> Self {
        self.title = Some(title.into());
        self
    }

    /// The records and the title.
    pub fn load(&self) -> Result<(Vec<Record>, String)> {
        match self.source {
            Source::File(path) => {
                let records = read_trace(path)?;
                let title = self.title.clone().unwrap_or_else(|| file_name(path));
                Ok((records, title))
            }
            Source::Records(r) => Ok((r.to_vec(), self.title.clone().unwrap_or_default())),
        }
    }
}

impl<'a> From<&'a Path> for Trace<'a> {
    fn from(p: &'a Path) -> Self {
        Trace::file(p)
    }
}
impl<'a> From<&'a PathBuf> for Trace<'a> {
    fn from(p: &'a PathBuf) -> Self {
        Trace::file(p)
    }
}
impl<'a> From<&'a [Record]> for Trace<'a> {
    fn from(r: &'a [Record]) -> Self {
        Trace::records(r)
    }
}
impl<'a> From<&'a Vec<Record>> for Trace<'a> {
    fn from(r: &'a Vec<Record>) -> Self {
        Trace::records(r)
    }
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string())
}

/// The most of a trace file read (4 GiB): a trace is held whole to be drawn.
pub const MAX_TRACE: u64 = 4 << 30;

/// Reads a trace file (a regular file, at most [`MAX_TRACE`] of it); an empty trace is an error
/// (there is nothing to plot).
pub fn read_trace(path: &Path) -> Result<Vec<Record>> {
    let f = sim::files::open_regular(path).map_err(anyhow::Error::msg)?;
    if f.metadata().is_ok_and(|m| m.len() > MAX_TRACE) {
        bail!("trace {} is larger than the {MAX_TRACE}-byte limit on traces", path.display());
    }
    let (_, records) = trace::read(std::io::BufReader::new(std::io::Read::take(f, MAX_TRACE)))
        .with_context(|| format!("reading trace {}", path.display()))?;
    if records.is_empty() {
        bail!("trace {} has no rows", path.display());
    }
    Ok(records)
}

/// Draws the paper's Figures 2–7 of one run into `dir` (created if missing) as
/// `fig2.png`, `fig2.svg`, ... `fig7.svg`; returns the files written.
///
/// ```no_run
/// # fn main() -> anyhow::Result<()> {
/// let s = proto::Scenario::load("paper", &[])?;
/// let run = sim::simulate::simulate(&s, proto::Pattern::Centralized);
/// plot::figures(&run.records, std::path::Path::new("out"))?;
/// plot::figures(std::path::Path::new("trace.csv"), std::path::Path::new("out"))?;
/// # Ok(()) }
/// ```
pub fn figures<'a>(trace: impl Into<Trace<'a>>, dir: &Path) -> Result<Vec<PathBuf>> {
    let (records, title) = trace.into().load()?;
    if records.is_empty() {
        bail!("no records to plot");
    }
    let mut files = Vec::new();
    for fig in paper_figures(&records, &title) {
        files.extend(fig.save(dir)?);
    }
    Ok(files)
}
