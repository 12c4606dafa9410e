//! The pace of a run as a node is started with it: the clock, the period, the controller's
//! offset, the peer timeout, how a node waits for its next frame, and its real-time knobs. One
//! shape for `etcnet run` and `etcnet node`, checked in one place ([`PaceArgs::pace`]) and turned
//! into a node's command line in one place ([`PaceArgs::node_args`]).

use proto::{Clock, NodeId, Pace};
use transport::Wait;

use crate::rt::Knobs;

/// The pace arguments, as given (milliseconds and fractions of a period).
#[derive(Debug, Clone, PartialEq)]
pub struct PaceArgs {
    /// Lock-step (deterministic) or real time (the plant samples on the wall clock).
    pub clock: Clock,
    /// The sampling period in real time, in milliseconds.
    pub period_ms: f64,
    /// Real time: the controller acts on step k this fraction of a period after its sampling
    /// instant.
    pub offset: f64,
    /// A peer silent for this long is taken as lost, in milliseconds.
    pub peer_timeout_ms: u64,
    /// How a node waits for its next frame over iceoryx2 (the backend's default if `None`).
    pub wait: Option<Wait>,
    /// Real-time knobs; `etcnet run` deals a CPU list out over the nodes, one CPU each.
    pub knobs: Knobs,
    /// Real time: a node whose clock is further than this from the plant's is refused at the
    /// start and counted during the run ([`proto::clock_sync`]), in milliseconds.
    pub clock_budget_ms: f64,
    /// Shifts of the nodes' clocks in milliseconds (`--clock-offset-ms [NODE=]MS`, a testing
    /// aid): an entry without a node is every node's it is given to; the last that applies
    /// wins.
    pub clock_offset_ms: Vec<(Option<NodeId>, f64)>,
}

/// Parses `--clock-offset-ms [NODE=]MS`.
pub fn parse_clock_offset(s: &str) -> Result<(Option<NodeId>, f64), String> {
    let (node, ms) = match s.split_once('=') {
        Some((n, ms)) => (Some(n.parse::<NodeId>()?), ms),
        None => (None, s),
    };
    let ms = ms.trim().parse::<f64>().map_err(|_| format!("`{ms}` is not a number of milliseconds"))?;
    Ok((node, ms))
}

impl PaceArgs {
    /// What a node runs with when nothing is given.
    pub const DEFAULT: PaceArgs = PaceArgs {
        clock: Clock::Lockstep,
        period_ms: 10.0,
        offset: 0.5,
        peer_timeout_ms: 1000,
        wait: None,
        knobs: Knobs { rt_priority: None, cpus: None, lock_memory: false },
        clock_budget_ms: proto::clock_sync::DEFAULT_BUDGET_MS,
        clock_offset_ms: Vec::new(),
    };

    /// The shift of `node`'s clock in milliseconds.
    pub fn clock_offset_ms(&self, node: NodeId) -> f64 {
        let applies = |(n, _): &&(Option<NodeId>, f64)| n.is_none_or(|n| n == node);
        self.clock_offset_ms.iter().rev().find(applies).map_or(0.0, |&(_, ms)| ms)
    }

    /// The clock budget in ns and the shift of `node`'s clock in ns, checked: the message names
    /// the flag.
    pub fn clock(&self, node: NodeId) -> Result<(u64, i64), String> {
        const DAY_MS: f64 = 86_400_000.0;
        let budget = self.clock_budget_ms;
        if !(0.0..=DAY_MS).contains(&budget) {
            return Err(format!("--clock-budget-ms must be in [0, 86400000], got {budget}"));
        }
        for &(_, ms) in &self.clock_offset_ms {
            if !(-DAY_MS..=DAY_MS).contains(&ms) {
                return Err(format!("--clock-offset-ms must be within a day (+-86400000), got {ms}"));
            }
        }
        Ok(((budget * 1e6) as u64, (self.clock_offset_ms(node) * 1e6) as i64))
    }

    /// The run's pace in nanoseconds, checked: the message names the flag.
    pub fn pace(&self) -> Result<Pace, String> {
        let PaceArgs { clock, period_ms, offset, peer_timeout_ms, .. } = *self;
        if !(period_ms > 0.0 && period_ms <= 3.6e6) {
            return Err(format!("--period-ms must be in (0, 3600000], got {period_ms}"));
        }
        if !(0.0..1.0).contains(&offset) {
            return Err(format!("--offset must be in [0, 1), got {offset}"));
        }
        if !(1..=86_400_000).contains(&peer_timeout_ms) {
            return Err(format!("--peer-timeout-ms must be in [1, 86400000], got {peer_timeout_ms}"));
        }
        self.clock(NodeId::Plant)?;
        if clock == Clock::Realtime && period_ms >= peer_timeout_ms as f64 {
            return Err(format!(
                "--period-ms {period_ms} must be shorter than --peer-timeout-ms {peer_timeout_ms}"
            ));
        }
        let period = (period_ms * 1e6) as u64;
        Ok(Pace {
            clock,
            period,
            offset: (period as f64 * offset) as u64,
            peer_timeout: peer_timeout_ms * 1_000_000,
        })
    }

    /// The flags that give `node` this pace on its command line (`etcnet node`): a CPU list is
    /// dealt out, `node` taking the CPU at its place in [`NodeId::ALL`], round robin.
    pub fn node_args(&self, node: NodeId) -> Vec<String> {
        let mut args = vec![
            "--clock".to_string(),
            self.clock.to_string(),
            "--period-ms".into(),
            self.period_ms.to_string(),
            "--offset".into(),
            self.offset.to_string(),
            "--peer-timeout-ms".into(),
            self.peer_timeout_ms.to_string(),
        ];
        if let Some(w) = self.wait {
            args.extend(["--wait".into(), w.as_str().into()]);
        }
        let Knobs { rt_priority, cpus, lock_memory } = &self.knobs;
        if let Some(p) = rt_priority {
            args.extend(["--rt-priority".into(), p.to_string()]);
        }
        if let Some(cpus) = cpus.as_ref().filter(|c| !c.0.is_empty()) {
            let i = NodeId::ALL.iter().position(|&n| n == node).unwrap_or(0);
            args.extend(["--cpus".into(), cpus.0[i % cpus.0.len()].to_string()]);
        }
        if *lock_memory {
            args.push("--lock-memory".into());
        }
        if self.clock_budget_ms != Self::DEFAULT.clock_budget_ms {
            args.extend(["--clock-budget-ms".into(), self.clock_budget_ms.to_string()]);
        }
        let shift = self.clock_offset_ms(node);
        if shift != 0.0 {
            args.extend(["--clock-offset-ms".into(), shift.to_string()]);
        }
        args
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rt::Cpus;

    #[test]
    fn a_bad_value_names_its_flag() {
        let bad = |f: fn(&mut PaceArgs)| {
            let mut p = PaceArgs::DEFAULT;
            f(&mut p);
            p.pace().unwrap_err()
        };
        assert!(bad(|p| p.period_ms = 0.0).starts_with("--period-ms"));
        assert!(bad(|p| p.offset = 1.0).starts_with("--offset"));
        assert!(bad(|p| p.peer_timeout_ms = 0).starts_with("--peer-timeout-ms"));
        assert!(
            bad(|p| (p.clock, p.period_ms) = (Clock::Realtime, 1000.0))
                .contains("shorter than --peer-timeout-ms")
        );
        let pace = PaceArgs { clock: Clock::Realtime, period_ms: 2.0, offset: 0.25, ..PaceArgs::DEFAULT }
            .pace()
            .unwrap();
        assert_eq!((pace.period, pace.offset, pace.peer_timeout), (2_000_000, 500_000, 1_000_000_000));
        assert!(bad(|p| p.clock_budget_ms = -1.0).starts_with("--clock-budget-ms"));
        assert!(bad(|p| p.clock_budget_ms = f64::NAN).starts_with("--clock-budget-ms"));
        assert!(bad(|p| p.clock_offset_ms = vec![(None, 86_400_001.0)]).starts_with("--clock-offset-ms"));
    }

    #[test]
    fn a_clock_offset_goes_to_the_node_it_names_or_to_every_node() {
        assert_eq!(parse_clock_offset("controller=-2.5"), Ok((Some(NodeId::Controller), -2.5)));
        assert_eq!(parse_clock_offset("3"), Ok((None, 3.0)));
        assert!(parse_clock_offset("sensor=3").unwrap_err().contains("sensor"));
        assert!(parse_clock_offset("x").unwrap_err().contains("`x`"));
        let p = PaceArgs {
            clock_offset_ms: vec![(None, 1.0), (Some(NodeId::Observer), 4.0)],
            clock_budget_ms: 2.0,
            ..PaceArgs::DEFAULT
        };
        assert_eq!(p.clock(NodeId::Observer), Ok((2_000_000, 4_000_000)));
        assert_eq!(p.clock(NodeId::Plant), Ok((2_000_000, 1_000_000)));
        let line = p.node_args(NodeId::Observer).join(" ");
        assert!(line.ends_with("--clock-budget-ms 2 --clock-offset-ms 4"), "{line}");
    }

    #[test]
    fn the_command_line_deals_the_cpus_out_and_leaves_out_what_was_not_given() {
        let p = PaceArgs {
            wait: Some(Wait::Blocking),
            knobs: Knobs { rt_priority: Some(7), cpus: Some(Cpus(vec![4, 5])), lock_memory: true },
            ..PaceArgs::DEFAULT
        };
        let line = |n| p.node_args(n).join(" ");
        let head = "--clock lockstep --period-ms 10 --offset 0.5 --peer-timeout-ms 1000 --wait blocking --rt-priority 7";
        assert_eq!(line(NodeId::Plant), format!("{head} --cpus 4 --lock-memory"));
        assert_eq!(line(NodeId::Observer), format!("{head} --cpus 5 --lock-memory"));
        assert_eq!(line(NodeId::Controller), format!("{head} --cpus 4 --lock-memory"));
        assert_eq!(
            PaceArgs::DEFAULT.node_args(NodeId::Plant).join(" "),
            "--clock lockstep --period-ms 10 --offset 0.5 --peer-timeout-ms 1000"
        );
    }
}
