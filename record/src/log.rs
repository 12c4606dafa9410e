//! One node's part of a recording while the run goes: the entries of its [`transport::tap`],
//! in memory (the simulator) or in a compact file per node process (`<dir>/<node>.rec`: the
//! magic [`MAGIC`], then the [`Header`], then the [`Item`]s, each in bincode), merged into one
//! MCAP file when the run ends ([`super::mcap`]).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use proto::clock_sync::Sample;
use proto::{Channel, Clock, NodeId, Pace, Time};
use serde::{Deserialize, Serialize};
use transport::tap::{Entry, Log};

/// The first bytes of a node's log file.
pub const MAGIC: &[u8; 8] = b"ETCNLOG1";

/// What the times of a recording are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeBase {
    /// The system's real-time clock, ns since the Unix epoch (what node processes use).
    RealTime,
    /// The in-process run's simulated clock: 0 at the start, `round_ns` per round of its loop
    /// ([`sim::simulate::ROUND_NS`]).
    Simulated { round_ns: u64 },
}

/// The run a recording is of: what it takes to rebuild any of its nodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub run_id: String,
    /// The scenario, resolved, as TOML ([`proto::Scenario::to_toml`]).
    pub scenario: String,
    pub clock: Clock,
    /// The [`Pace`], in ns.
    pub period: u64,
    pub offset: u64,
    pub peer_timeout: u64,
    pub time: TimeBase,
}

impl Run {
    pub fn pace(&self) -> Pace {
        Pace { clock: self.clock, period: self.period, offset: self.offset, peer_timeout: self.peer_timeout }
    }
}

/// The start of a node's log file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub node: NodeId,
    pub run: Run,
}

/// A [`transport::tap::Entry`], owned.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Item {
    Start {
        at: Time,
    },
    Sent {
        at: Time,
        channel: Channel,
        frame: Vec<u8>,
    },
    Received {
        at: Time,
        channel: Channel,
        frame: Vec<u8>,
    },
    Handled {
        at: Time,
    },
    Timeout {
        at: Time,
    },
    /// A round of the node's clock checks (real time only): written by the shell's clock layer
    /// below the tap, never an input of the machine. `start`: a round of the start check.
    Clock {
        at: Time,
        sample: Sample,
        start: bool,
    },
}

impl From<Entry<'_>> for Item {
    fn from(e: Entry<'_>) -> Self {
        match e {
            Entry::Start { at } => Item::Start { at },
            Entry::Sent { at, channel, frame } => Item::Sent { at, channel, frame: frame.to_vec() },
            Entry::Received { at, channel, frame } => Item::Received { at, channel, frame: frame.to_vec() },
            Entry::Handled { at } => Item::Handled { at },
            Entry::Timeout { at } => Item::Timeout { at },
        }
    }
}

/// One node's part of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeLog {
    pub node: NodeId,
    pub items: Vec<Item>,
}

/// A node's entries kept in memory.
#[derive(Debug, Default)]
pub struct MemoryLog(pub Vec<Item>);

impl Log for MemoryLog {
    fn log(&mut self, entry: Entry<'_>) {
        self.0.push(entry.into());
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
}

/// The largest node log read back (2 GiB): a log is read whole, so a larger file (or one that
/// is not a regular file, such as `/dev/zero`) is refused before anything is allocated.
pub const MAX_LOG: u64 = 2 << 30;

/// [`config`] for reading: a header or an entry is at most 16 MiB (a scenario is at most 1 MiB,
/// a frame far less), so a crafted length is an error, not an allocation that aborts.
fn read_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ 16 << 20 }>()
}

/// A node's entries written to its file as they come.
#[derive(Debug)]
pub struct FileLog {
    path: PathBuf,
    out: BufWriter<File>,
    /// The first write error: the log stops there, and [`FileLog::finish`] reports it.
    failed: Option<std::io::Error>,
}

/// The path of `node`'s log in `dir`.
pub fn path(dir: &Path, node: NodeId) -> PathBuf {
    dir.join(format!("{}.rec", node.name()))
}

impl FileLog {
    /// Creates `<dir>/<node>.rec` and writes its header.
    pub fn create(dir: &Path, header: &Header) -> Result<Self, String> {
        let path = path(dir, header.node);
        let fail = |e: &dyn std::fmt::Display| format!("cannot write the recording {}: {e}", path.display());
        let file =
            sim::files::create_in_place(&path).map_err(|e| format!("cannot write the recording: {e:#}"))?;
        let mut out = BufWriter::new(file);
        out.write_all(MAGIC).map_err(|e| fail(&e))?;
        bincode::serde::encode_into_std_write(header, &mut out, config()).map_err(|e| fail(&e))?;
        Ok(Self { path, out, failed: None })
    }

    /// Flushes the file; the first error of the whole log, if there was one.
    pub fn finish(&mut self) -> Result<(), String> {
        let flushed = self.out.flush();
        match self.failed.take().map_or(flushed, Err) {
            Ok(()) => Ok(()),
            Err(e) => Err(format!("cannot write the recording {}: {e}", self.path.display())),
        }
    }
}

impl FileLog {
    /// Appends `item`; the first error stops the log (said by [`FileLog::finish`]).
    pub fn item(&mut self, item: &Item) {
        if self.failed.is_some() {
            return;
        }
        if let Err(e) = bincode::serde::encode_into_std_write(item, &mut self.out, config()) {
            self.failed = Some(std::io::Error::other(e.to_string()));
        }
    }
}

impl Log for FileLog {
    fn log(&mut self, entry: Entry<'_>) {
        self.item(&Item::from(entry));
    }
}

/// A node's log file read back: its header and entries. A last entry cut short (the node was
/// killed while writing it) is left out and said in `truncated`.
#[derive(Debug)]
pub struct Read {
    pub header: Header,
    pub log: NodeLog,
    pub truncated: bool,
}

/// Reads a node's log file.
pub fn read(path: &Path) -> Result<Read, String> {
    let bytes = sim::files::read_limited(path, MAX_LOG)?;
    let bad = |what: String| format!("{}: {what}", path.display());
    let body = bytes.strip_prefix(MAGIC.as_slice()).ok_or_else(|| bad("not an etcnet node log".into()))?;
    let (header, mut at): (Header, usize) = bincode::serde::decode_from_slice(body, read_config())
        .map_err(|e| bad(format!("bad header: {e}")))?;
    let mut items = Vec::new();
    let mut truncated = false;
    while at < body.len() {
        match bincode::serde::decode_from_slice::<Item, _>(&body[at..], read_config()) {
            Ok((item, used)) => {
                items.push(item);
                at += used;
            }
            Err(bincode::error::DecodeError::UnexpectedEnd { .. }) => {
                truncated = true;
                break;
            }
            Err(e) => return Err(bad(format!("entry {} does not decode: {e}", items.len()))),
        }
    }
    let node = header.node;
    Ok(Read { header, log: NodeLog { node, items }, truncated })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_file_reads_back_and_a_cut_last_entry_is_said() {
        let dir = std::env::temp_dir().join(format!("etcnet-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let run = Run {
            run_id: "r1".into(),
            scenario: "name = \"x\"".into(),
            clock: Clock::Realtime,
            period: 5,
            offset: 2,
            peer_timeout: 9,
            time: TimeBase::RealTime,
        };
        let header = Header { node: NodeId::Observer, run };
        let mut log = FileLog::create(&dir, &header).unwrap();
        log.log(Entry::Start { at: 1 });
        log.log(Entry::Received { at: 2, channel: Channel::Output, frame: b"abc" });
        log.log(Entry::Handled { at: 3 });
        log.finish().unwrap();
        let back = read(&path(&dir, NodeId::Observer)).unwrap();
        assert_eq!(back.header, header);
        assert!(!back.truncated);
        let want = vec![
            Item::Start { at: 1 },
            Item::Received { at: 2, channel: Channel::Output, frame: b"abc".to_vec() },
            Item::Handled { at: 3 },
        ];
        assert_eq!(back.log.items, want);

        let file = path(&dir, NodeId::Observer);
        let bytes = std::fs::read(&file).unwrap();
        std::fs::write(&file, &bytes[..bytes.len() - 1]).unwrap();
        let cut = read(&file).unwrap();
        assert!(cut.truncated);
        assert_eq!(cut.log.items, want[..2]);
        std::fs::write(&file, b"ETCNLOG0").unwrap();
        assert!(read(&file).unwrap_err().contains("not an etcnet node log"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
