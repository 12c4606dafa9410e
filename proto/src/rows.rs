//! A node's row stream: its part of the trace and its per-step timings, written as the run goes
//! (`<node>.rows` in a node process's `--out` directory) so that no process holds a run's rows.
//! The machines log rows into their [`NodeReport`]; the shell moves them out every so often
//! ([`NodeReport::drain`]) and the readers join the three streams step by step.
//!
//! The format: bincode (standard configuration) of a [`Head`], then [`Entry`]s to the end of the
//! file. Encoding writes into any [`Write`] (no file is opened here), without an allocation.

use std::io::{BufRead, Write};

use serde::{Deserialize, Serialize};

use crate::report::{ControllerRow, NodeReport, ObserverRow, PlantRow, Rows};
use crate::topology::NodeId;

/// What a row stream starts with, so that a foreign file is refused.
pub const MAGIC: [u8; 8] = *b"etcrows1";

/// The start of a row stream: whose it is and how many values its rows have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Head {
    pub magic: [u8; 8],
    pub node: NodeId,
    pub width: u64,
}

/// One entry of a row stream, as read back.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub enum Entry {
    /// A plant row and `x(k)`.
    Plant(PlantRow, Vec<f64>),
    /// An observer row and `xhat(k)`, then `|Theta_1| .. |Theta_n|`.
    Observer(ObserverRow, Vec<f64>),
    Controller(ControllerRow),
    /// Lock-step (plant): one step's round, `y(k)` sent to `u(k)` received, in ns.
    Round(u64),
    /// Real time (plant): one step's lateness against the schedule, in ns.
    Lateness(u64),
}

/// [`Entry`] by reference, for writing: the same encoding, without copying a row.
#[derive(Serialize)]
enum EntryRef<'a> {
    Plant(&'a PlantRow, &'a [f64]),
    Observer(&'a ObserverRow, &'a [f64]),
    Controller(&'a ControllerRow),
    Round(u64),
    Lateness(u64),
}

fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// The longest entry read back (64 MiB, a row of 8 million values): a length a crafted stream
/// claims beyond it is an error, not an allocation.
const MAX_ENTRY: usize = 64 << 20;

fn read_config() -> impl bincode::config::Config {
    config().with_limit::<MAX_ENTRY>()
}

fn encode(value: &impl Serialize, out: &mut impl Write) -> std::io::Result<()> {
    bincode::serde::encode_into_std_write(value, out, config()).map(drop).map_err(|e| match e {
        bincode::error::EncodeError::Io { inner, .. } => inner,
        other => std::io::Error::other(other.to_string()),
    })
}

/// Starts the row stream of `report`'s node in `out`.
pub fn write_head(out: &mut impl Write, report: &NodeReport) -> std::io::Result<()> {
    encode(&Head { magic: MAGIC, node: report.node, width: report.rows.width() as u64 }, out)
}

impl NodeReport {
    /// Rows and timings logged and not yet drained (the larger count).
    pub fn pending(&self) -> usize {
        self.rows.len().max(self.round_ns.len()).max(self.lateness_ns.len())
    }

    /// Writes the rows and timings logged so far into `out` as stream entries (when there is an
    /// `out`) and forgets them, keeping their room: a report drained every so often stays as
    /// small as the room it was given.
    pub fn drain(&mut self, out: Option<&mut impl Write>) -> std::io::Result<()> {
        if let Some(out) = out {
            match &self.rows {
                Rows::Plant(t) => t.rows().try_for_each(|(r, v)| encode(&EntryRef::Plant(r, v), out))?,
                Rows::Observer(t) => {
                    t.rows().try_for_each(|(r, v)| encode(&EntryRef::Observer(r, v), out))?
                }
                Rows::Controller(t) => {
                    t.rows().try_for_each(|(r, _)| encode(&EntryRef::Controller(r), out))?
                }
            }
            self.round_ns.iter().try_for_each(|&ns| encode(&EntryRef::Round(ns), out))?;
            self.lateness_ns.iter().try_for_each(|&ns| encode(&EntryRef::Lateness(ns), out))?;
        }
        self.rows.clear();
        self.round_ns.clear();
        self.lateness_ns.clear();
        Ok(())
    }
}

/// A row stream read back, entry by entry.
#[derive(Debug)]
pub struct Reader<R> {
    input: R,
    pub head: Head,
}

impl<R: BufRead> Reader<R> {
    /// Reads the stream's [`Head`]; a stream of another kind is an error.
    pub fn new(mut input: R) -> Result<Self, String> {
        let head: Head = bincode::serde::decode_from_std_read(&mut input, read_config())
            .map_err(|e| format!("not a row stream: {e}"))?;
        if head.magic != MAGIC {
            return Err("not a row stream (or of another version)".into());
        }
        Ok(Self { input, head })
    }

    /// The next entry; `None` at the end of the stream. A stream cut short (its node was killed
    /// mid-write) ends with an error, after every whole entry.
    pub fn next_entry(&mut self) -> Result<Option<Entry>, String> {
        if self.input.fill_buf().map_err(|e| e.to_string())?.is_empty() {
            return Ok(None);
        }
        bincode::serde::decode_from_std_read(&mut self.input, read_config())
            .map(Some)
            .map_err(|e| format!("a broken entry: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::Clock;
    use crate::report::ObserverRow;

    #[test]
    fn drained_rows_read_back_bit_for_bit_and_a_cut_stream_ends_with_an_error() {
        let mut report = NodeReport::with_order(NodeId::Observer, 2);
        report.reserve(4, Clock::Lockstep);
        let mut out = Vec::new();
        write_head(&mut out, &report).unwrap();
        let Rows::Observer(t) = &mut report.rows else { unreachable!() };
        t.push(ObserverRow { k: 0, yd: 0.1 + 0.2, z1: -0.0, event: true }, [1.0, -2.5e-310, 3.0, 4.0]);
        t.push(ObserverRow { k: 1, yd: 1.0 / 3.0, z1: 5.0, event: false }, [5.0, 6.0, 7.0, 8.0]);
        report.drain(Some(&mut out)).unwrap();
        assert_eq!(report.pending(), 0);
        let mut r = Reader::new(out.as_slice()).unwrap();
        assert_eq!(r.head, Head { magic: MAGIC, node: NodeId::Observer, width: 4 });
        let Some(Entry::Observer(row, v)) = r.next_entry().unwrap() else { panic!() };
        assert_eq!(
            (row.yd.to_bits(), row.z1.to_bits(), v[1].to_bits()),
            ((0.1f64 + 0.2).to_bits(), (-0.0f64).to_bits(), (-2.5e-310f64).to_bits())
        );
        assert!(matches!(r.next_entry().unwrap(), Some(Entry::Observer(ObserverRow { k: 1, .. }, _))));
        assert_eq!(r.next_entry().unwrap(), None);
        let cut = &out[..out.len() - 3];
        let mut r = Reader::new(cut).unwrap();
        assert!(r.next_entry().unwrap().is_some());
        assert!(r.next_entry().is_err());
        assert!(Reader::new(&b"etcnet,not,rows"[..]).is_err());
    }
}
