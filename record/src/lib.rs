//! Recordings of runs: every frame of every channel with its send and receive times, and the
//! shells' calls into the machines, so that any node can be replayed bit for bit.
//!
//! While a run goes, each node's [`transport::tap`] writes its own log ([`log`]: a file per
//! node process, memory in the simulator); when it ends they are merged into one MCAP file
//! ([`file`]), which [`replay`] and [`inspect`] read back.

pub mod file;
pub mod inspect;
pub mod log;
pub mod replay;
pub mod sim;

use std::cell::RefCell;
use std::io::Write;
use std::path::Path;
use std::rc::Rc;

use proto::NodeId;
use transport::tap::SharedLog;

pub use file::{Contents, Recording};
use log::{FileLog, Header};

/// A node process's recorder: its log file, shared by its tap and its traced machine.
#[derive(Debug, Clone)]
pub struct NodeRecorder(Rc<RefCell<FileLog>>);

impl NodeRecorder {
    /// Starts `<dir>/<node>.rec`.
    pub fn create(dir: &Path, header: &Header) -> Result<Self, String> {
        Ok(Self(Rc::new(RefCell::new(FileLog::create(dir, header)?))))
    }

    pub fn log(&self) -> SharedLog {
        self.0.clone()
    }

    /// Logs a round of the node's clock checks at `at` (`start`: of the start check).
    pub fn clock(&self, at: proto::Time, sample: proto::clock_sync::Sample, start: bool) {
        self.0.borrow_mut().item(&log::Item::Clock { at, sample, start });
    }

    /// Flushes the file; the first error of the whole recording, if there was one.
    pub fn finish(&self) -> Result<(), String> {
        self.0.borrow_mut().finish()
    }
}

/// The logs the nodes of one run wrote into `dir`, merged. A node without a log is left out
/// and a log whose last entry was cut short loses it: both are said in the warnings.
pub fn merge_dir(dir: &Path, command_line: String) -> Result<(Recording, Vec<String>), String> {
    let mut warnings = Vec::new();
    let mut run = None;
    let mut nodes = Vec::new();
    for node in NodeId::ALL {
        let path = log::path(dir, node);
        if !path.exists() {
            warnings.push(format!(
                "the {} left no log ({}): the recording lacks its part",
                node.name(),
                path.display()
            ));
            continue;
        }
        let read = log::read(&path)?;
        if read.truncated {
            warnings.push(format!("{}: the last entry was cut short and is left out", path.display()));
        }
        if read.header.node != node {
            return Err(format!("{}: the log of the {}", path.display(), read.header.node.name()));
        }
        match &run {
            None => run = Some(read.header.run),
            Some(r) if *r != read.header.run => {
                return Err(format!("{}: a log of another run than the others", path.display()));
            }
            Some(_) => {}
        }
        nodes.push(read.log);
    }
    let run = run.ok_or_else(|| format!("no node left a log in {}", dir.display()))?;
    Ok((Recording { run, command_line, nodes }, warnings))
}

/// A fresh temporary directory for the nodes' logs of one run, removed when dropped.
#[derive(Debug)]
pub struct Parts(std::path::PathBuf);

impl Parts {
    pub fn create() -> anyhow::Result<Self> {
        use std::sync::atomic::{AtomicU64, Ordering};
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("etcnet-record-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| anyhow::anyhow!("cannot create {}: {e}", dir.display()))?;
        Ok(Self(dir))
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Parts {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Writes `rec` to `path` as MCAP, whole or not at all.
pub fn write_file(path: &Path, rec: &Recording) -> anyhow::Result<()> {
    let bytes = file::to_bytes(rec).map_err(anyhow::Error::msg)?;
    ::sim::files::write_atomic(path, |w| Ok(w.write_all(&bytes)?))
}

/// Reads the recording `path`: what is wrong with it, if anything, names it.
pub fn read_file(path: &Path) -> Result<Contents, String> {
    let bytes = ::sim::files::read_limited(path, file::MAX_FILE)?;
    file::read(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

/// The command line of this process, as one string (arguments with spaces quoted).
pub fn command_line() -> String {
    let quote =
        |a: String| if a.is_empty() || a.contains(char::is_whitespace) { format!("'{a}'") } else { a };
    let mut args = std::env::args();
    let program = args
        .next()
        .map(|p| Path::new(&p).file_name().map_or(p.clone(), |f| f.to_string_lossy().into_owned()));
    program.into_iter().chain(args.map(quote)).collect::<Vec<_>>().join(" ")
}
