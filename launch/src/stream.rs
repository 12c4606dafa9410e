//! The nodes' row streams (`proto::rows`) as files: a node process writes its own,
//! `<node>.rows` in its `--out` directory, as the run goes ([`RowSink`]); the launcher and
//! `etcnet report` join the three step by step ([`Streams`]), so that neither side holds a
//! run's rows.

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use proto::NodeId;
use proto::report::{NodeReport, Rows, Table};
use proto::rows::{Entry, Reader, write_head};

use sim::joined::Joiner;
use sim::joined::Timings;
use sim::trace::Record;

/// Rows a node process keeps before it drains them into its stream: the room its report is
/// given, whatever the run's length.
pub const CHUNK: usize = 1024;

/// A node's row stream in `dir`.
pub fn path(dir: &Path, node: NodeId) -> PathBuf {
    dir.join(format!("{}.rows", node.name()))
}

/// Where a node process's rows go: its stream file, buffered, or (no `--out`) nowhere.
#[derive(Debug)]
pub struct RowSink {
    out: Option<(PathBuf, BufWriter<File>)>,
    /// The first write that failed; the rows after it are dropped.
    error: Option<String>,
}

impl RowSink {
    /// Nothing kept: the rows are dropped as they are drained.
    pub fn none() -> Self {
        Self { out: None, error: None }
    }

    /// A new stream of `report`'s node in `dir` (replacing one there).
    pub fn create(dir: &Path, report: &NodeReport) -> Result<Self, String> {
        let path = path(dir, report.node);
        let fail = |e: std::io::Error| format!("cannot write the rows {}: {e}", path.display());
        let file = sim::files::create_in_place(&path).map_err(|e| format!("cannot write the rows: {e:#}"))?;
        let mut out = BufWriter::with_capacity(1 << 16, file);
        write_head(&mut out, report).map_err(fail)?;
        Ok(Self { out: Some((path, out)), error: None })
    }

    /// Moves `report`'s rows and timings into the stream (or drops them), keeping their room.
    pub fn drain(&mut self, report: &mut NodeReport) {
        let out = self.out.as_mut().filter(|_| self.error.is_none());
        let path = out.as_ref().map(|(p, _)| p.display().to_string());
        if let Err(e) = report.drain(out.map(|(_, w)| w)) {
            self.error = Some(format!("cannot write the rows {}: {e}", path.unwrap_or_default()));
        }
    }

    /// Drains the last rows and flushes the stream; the first write that failed, if one did.
    pub fn finish(&mut self, report: &mut NodeReport) -> Result<(), String> {
        self.drain(report);
        if let (Some((path, out)), None) = (&mut self.out, &self.error) {
            out.flush().map_err(|e| format!("cannot write the rows {}: {e}", path.display()))?;
        }
        self.error.take().map_or(Ok(()), Err)
    }
}

/// One node's stream, read entry by entry.
struct Source {
    node: NodeId,
    path: PathBuf,
    reader: Reader<BufReader<File>>,
    /// Read to its end (or to a broken entry).
    ended: bool,
}

/// The three nodes' streams in a directory, joined step by step into the run's records (as
/// [`Joiner`] joins), holding a few rows at a time. The plant's timings are gathered on the way
/// ([`Streams::timings`]).
pub struct Streams {
    sources: [Source; 3],
    joiner: Joiner,
    timings: Timings,
    /// The first broken stream, if any: the join ends at it.
    broken: Option<String>,
}

impl Streams {
    /// The streams of the three nodes in `dir`.
    pub fn open(dir: &Path) -> Result<Self, String> {
        let open = |node: NodeId| -> Result<Source, String> {
            let path = path(dir, node);
            let file = sim::files::open_regular(&path)?;
            let reader = Reader::new(BufReader::new(file)).map_err(|e| format!("{}: {e}", path.display()))?;
            if reader.head.node != node {
                return Err(format!("{}: the rows of the {}", path.display(), reader.head.node.name()));
            }
            Ok(Source { node, path, reader, ended: false })
        };
        let sources = [open(NodeId::Plant)?, open(NodeId::Observer)?, open(NodeId::Controller)?];
        Ok(Self { sources, joiner: Joiner::default(), timings: Timings::default(), broken: None })
    }

    /// Reads `source`'s next row, into the joiner if `keep` (its timings on the way); false at
    /// its end.
    fn refill(&mut self, i: usize, keep: bool) -> bool {
        let source = &mut self.sources[i];
        while !source.ended {
            match source.reader.next_entry() {
                Ok(Some(Entry::Round(ns) | Entry::Lateness(ns))) => self.timings.add(ns),
                Ok(Some(entry)) => {
                    if keep {
                        self.joiner.push(entry);
                    }
                    return true;
                }
                Ok(None) => source.ended = true,
                Err(e) => {
                    source.ended = true;
                    self.broken.get_or_insert(format!(
                        "{}: the {}'s rows are cut short or corrupt: {e}",
                        source.path.display(),
                        source.node.name()
                    ));
                }
            }
        }
        false
    }

    /// Reads what is left of the plant's stream and hands back its timings (`round_ns` in
    /// lock-step, `lateness_ns` in real time), in the order logged; and the first broken
    /// stream, if one was.
    pub fn timings(mut self) -> (Timings, Option<String>) {
        while self.refill(0, false) {}
        (self.timings, self.broken)
    }
}

impl Iterator for Streams {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        loop {
            if let Some(r) = self.joiner.next() {
                return Some(r);
            }
            let wanted = self.joiner.empty();
            for (i, _) in wanted.iter().enumerate().filter(|(_, w)| **w) {
                if !self.refill(i, true) {
                    return None;
                }
            }
        }
    }
}

/// The whole of one node's stream in `dir`, as its machine logged it: its rows and its timings.
/// Memory grows with the steps: for comparing short runs (the tests), not for summing long ones.
pub fn read_rows(dir: &Path, node: NodeId) -> Result<(Rows, Vec<u64>), String> {
    let path = path(dir, node);
    let file = sim::files::open_regular(&path)?;
    let mut reader = Reader::new(BufReader::new(file)).map_err(|e| format!("{}: {e}", path.display()))?;
    let width = reader.head.width as usize;
    let mut rows = match node {
        NodeId::Plant => Rows::Plant(Table::new(width)),
        NodeId::Observer => Rows::Observer(Table::new(width)),
        NodeId::Controller => Rows::Controller(Table::new(width)),
    };
    let mut timings = Vec::new();
    while let Some(entry) = reader.next_entry().map_err(|e| format!("{}: {e}", path.display()))? {
        match (&mut rows, entry) {
            (Rows::Plant(t), Entry::Plant(r, x)) => t.push(r, x),
            (Rows::Observer(t), Entry::Observer(r, v)) => t.push(r, v),
            (Rows::Controller(t), Entry::Controller(r)) => t.push(r, []),
            (_, Entry::Round(ns) | Entry::Lateness(ns)) => timings.push(ns),
            _ => return Err(format!("{}: a row of another node", path.display())),
        }
    }
    Ok((rows, timings))
}
