//! The run's own test hosts: one Linux network namespace per node, each with one interface
//! (`eth0`, a veth pair) to a bridge that lives in a fourth namespace, the "switch". Their
//! addresses (`10.77.0.1` plant, `.2` observer, `.3` controller, /24) exist only inside them:
//! nothing of a run appears in the machine's own namespace, and two runs never meet.
//!
//! A fleet's hosts ([`Hosts::fleet`], `etcnet run --loops M --hosts netns [--host-count H]`)
//! are `H` hosts `etcnet-<id>-h<j>` at `10.77.0.(j + 1)`, which the loops' nodes share
//! ([`Hosts::of_loop`] says which node goes where), and a second network for the fleet's medium:
//! each host has a second interface (`med0`, `10.78.0.(j + 1)`) to a second bridge in the
//! switch, where the fleet's arbiter listens (`10.78.0.254`, [`ARBITER`]; its thread enters the
//! switch, [`Hosts::enter_switch`]). So `eth0` carries only the loops' links, and what it counts
//! is theirs; the medium's request, grant and go ride on `med0`.
//!
//! With `--link-rate`, a token bucket on a host's `eth0` limits what it sends ([`tbf`]); it is the
//! interface's, and goes with its namespace.
//!
//! Made and removed with iproute2's `ip` command (root or CAP_NET_ADMIN + CAP_SYS_ADMIN).
//! [`Hosts`] removes every namespace it made when it is dropped (deleting a namespace removes
//! its interfaces, and a veth pair goes with either end); [`Hosts::create`] first removes the
//! namespaces of launchers that died without cleaning up (killed with SIGKILL).

use std::net::Ipv4Addr;
use std::path::Path;
use std::process::Command;
use std::time::SystemTime;

use proto::NodeId;
use sim::links::{Bucket, Counters, Wire};

pub mod tbf;

/// What a host's interface has carried, and its token bucket's counts if it has one.
#[derive(Debug, Clone, Copy)]
pub struct Reading {
    pub counters: Counters,
    pub bucket: Option<Bucket>,
}

/// The host interface in every node's namespace.
pub const IFACE: &str = "eth0";
/// The port every node listens on, at its own address.
pub const PORT: u16 = 7447;
/// A fleet host's interface to the medium's network.
pub const MEDIUM_IFACE: &str = "med0";
/// Where a fleet's arbiter listens, in the switch, on the medium's network.
pub const ARBITER: &str = "tcp/10.78.0.254:7447";
const PREFIX: &str = "etcnet-";
const BRIDGE: &str = "br0";
const MEDIUM_BRIDGE: &str = "br1";

/// Why the namespaces could not be made or read.
#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    /// `ip` is missing or refused (typically: not root).
    #[error(
        "cannot make network namespaces: `{command}` failed: {reason} (--hosts netns needs root, or CAP_NET_ADMIN and CAP_SYS_ADMIN, and iproute2)"
    )]
    Unavailable { command: String, reason: String },
    /// A command on a namespace that exists failed.
    #[error("`{command}` failed: {reason}")]
    Command { command: String, reason: String },
}

/// Runs `ip args...`; its stdout, or what it said on failure.
fn ip(args: &[&str]) -> Result<String, NetnsError> {
    let command = format!("ip {}", args.join(" "));
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| NetnsError::Unavailable { command: command.clone(), reason: e.to_string() })?;
    if !out.status.success() {
        let reason = String::from_utf8_lossy(&out.stderr).trim().to_string();
        return Err(NetnsError::Command { command, reason });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The counters in `ip -s -j link show` output (`stats64`).
fn parse_counters(json: &str) -> Option<Counters> {
    let v: serde_json::Value = serde_json::from_str(json).ok()?;
    let s = &v.get(0)?["stats64"];
    let n = |dir: &str, what: &str| s[dir][what].as_u64();
    Some(Counters {
        tx_bytes: n("tx", "bytes")?,
        tx_packets: n("tx", "packets")?,
        rx_bytes: n("rx", "bytes")?,
        rx_packets: n("rx", "packets")?,
    })
}

/// The namespaces of one `etcnet run`, removed when dropped.
#[derive(Debug)]
pub struct Hosts {
    id: String,
    /// Each host's name: its node's for a run (`plant`, ...), `h<j>` for a fleet.
    names: Vec<String>,
    /// Namespaces made so far, removed in reverse order.
    made: Vec<String>,
    /// A fleet's hosts: with the medium's network.
    medium: bool,
    /// Whether a host has a token bucket ([`Hosts::limit`]).
    limited: bool,
}

/// The most hosts a fleet has (their addresses `10.77.0.1`-`.253`; `.254` is the arbiter's on
/// the medium's network).
pub const MAX_HOSTS: usize = 253;

fn role(node: NodeId) -> usize {
    NodeId::ALL.iter().position(|&n| n == node).expect("one of ALL")
}

/// The hosts (of `hosts`) of loop `i`'s plant, observer and controller: [`Hosts::of_loop`].
pub fn of_loop(i: usize, hosts: usize) -> [usize; 3] {
    std::array::from_fn(|r| (3 * i + r) % hosts)
}

/// Host `j`'s address on the run's network.
pub fn host_address(j: usize) -> Ipv4Addr {
    Ipv4Addr::new(10, 77, 0, 1 + j as u8)
}

/// `node`'s address on the run's network.
pub fn address(node: NodeId) -> Ipv4Addr {
    host_address(role(node))
}

/// `node`'s Zenoh endpoint on the run's network.
pub fn endpoint(node: NodeId) -> String {
    format!("tcp/{}:{PORT}", address(node))
}

impl Hosts {
    /// Makes the switch and the three hosts of run `id` (`[A-Za-z0-9_-]`, e.g. a run id).
    pub fn create(id: &str) -> Result<Hosts, NetnsError> {
        Self::make(id, NodeId::ALL.iter().map(|n| n.name().to_string()).collect(), false)
    }

    /// The hosts of fleet `id`: the switch, `count` hosts (at most [`MAX_HOSTS`]) and the
    /// medium's network.
    pub fn fleet(id: &str, count: usize) -> Result<Hosts, NetnsError> {
        assert!((1..=MAX_HOSTS).contains(&count), "a fleet has 1 to {MAX_HOSTS} hosts");
        Self::make(id, (0..count).map(|j| format!("h{j}")).collect(), true)
    }

    fn make(id: &str, names: Vec<String>, medium: bool) -> Result<Hosts, NetnsError> {
        remove_stale();
        let mut hosts = Hosts { id: id.to_owned(), names, made: Vec::new(), medium, limited: false };
        hosts.build().map_err(|e| match e {
            // The first command that fails to make a namespace says why none can be made.
            NetnsError::Command { command, reason } if hosts.made.is_empty() => {
                NetnsError::Unavailable { command, reason }
            }
            e => e,
        })?;
        Ok(hosts)
    }

    fn add(&mut self, ns: String) -> Result<(), NetnsError> {
        ip(&["netns", "add", &ns])?;
        self.made.push(ns);
        Ok(())
    }

    fn build(&mut self) -> Result<(), NetnsError> {
        let sw = self.switch();
        self.add(sw.clone())?;
        ip(&["-n", &sw, "link", "add", BRIDGE, "type", "bridge"])?;
        // No IPv6 link-local addresses anywhere, so no neighbour discovery chatter on the wire.
        ip(&["-n", &sw, "link", "set", BRIDGE, "addrgenmode", "none"])?;
        ip(&["-n", &sw, "link", "set", BRIDGE, "up"])?;
        for j in 0..self.count() {
            let ns = self.host_namespace(j);
            self.add(ns.clone())?;
            let port = self.names[j].clone();
            ip(&["link", "add", IFACE, "netns", &ns, "type", "veth", "peer", "name", &port, "netns", &sw])?;
            ip(&["-n", &sw, "link", "set", &port, "addrgenmode", "none"])?;
            ip(&["-n", &sw, "link", "set", &port, "master", BRIDGE, "up"])?;
            ip(&["-n", &ns, "link", "set", IFACE, "addrgenmode", "none"])?;
            ip(&["-n", &ns, "addr", "add", &format!("{}/24", host_address(j)), "dev", IFACE])?;
            ip(&["-n", &ns, "link", "set", IFACE, "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        if self.medium {
            self.build_medium()?;
        }
        Ok(())
    }

    /// The medium's network: a bridge in the switch with the arbiter's address, and `med0` of
    /// each host on it.
    fn build_medium(&self) -> Result<(), NetnsError> {
        let sw = self.switch();
        ip(&["-n", &sw, "link", "add", MEDIUM_BRIDGE, "type", "bridge"])?;
        ip(&["-n", &sw, "link", "set", MEDIUM_BRIDGE, "addrgenmode", "none"])?;
        ip(&["-n", &sw, "addr", "add", "10.78.0.254/24", "dev", MEDIUM_BRIDGE])?;
        ip(&["-n", &sw, "link", "set", MEDIUM_BRIDGE, "up"])?;
        for (i, name) in self.names.iter().enumerate() {
            let (ns, port) = (self.host_namespace(i), format!("m-{name}"));
            ip(&[
                "link",
                "add",
                MEDIUM_IFACE,
                "netns",
                &ns,
                "type",
                "veth",
                "peer",
                "name",
                &port,
                "netns",
                &sw,
            ])?;
            ip(&["-n", &sw, "link", "set", &port, "addrgenmode", "none"])?;
            ip(&["-n", &sw, "link", "set", &port, "master", MEDIUM_BRIDGE, "up"])?;
            ip(&["-n", &ns, "link", "set", MEDIUM_IFACE, "addrgenmode", "none"])?;
            ip(&["-n", &ns, "addr", "add", &format!("10.78.0.{}/24", i + 1), "dev", MEDIUM_IFACE])?;
            ip(&["-n", &ns, "link", "set", MEDIUM_IFACE, "up"])?;
        }
        Ok(())
    }

    /// Moves the calling thread (only it) into the switch's network namespace, where the fleet's
    /// arbiter listens at [`ARBITER`]; the sockets it opens from then on are the switch's.
    pub fn enter_switch(&self) -> Result<(), NetnsError> {
        let path = format!("/run/netns/{}", self.switch());
        let fail =
            |reason: String| NetnsError::Command { command: format!("setns({path}, CLONE_NEWNET)"), reason };
        let ns = std::fs::File::open(&path).map_err(|e| fail(e.to_string()))?;
        nix::sched::setns(ns, nix::sched::CloneFlags::CLONE_NEWNET).map_err(|e| fail(e.to_string()))
    }

    fn switch(&self) -> String {
        format!("{PREFIX}{}-sw", self.id)
    }

    /// The namespace `node` runs in (a run's hosts: one a node).
    pub fn namespace(&self, node: NodeId) -> String {
        self.host_namespace(role(node))
    }

    /// How many hosts there are.
    pub fn count(&self) -> usize {
        self.names.len()
    }

    /// Host `j`'s namespace.
    pub fn host_namespace(&self, j: usize) -> String {
        format!("{PREFIX}{}-{}", self.id, self.names[j])
    }

    /// Host `j`'s name: `plant`, `observer`, `controller` (a run), `h<j>` (a fleet).
    pub fn name(&self, j: usize) -> &str {
        &self.names[j]
    }

    /// The hosts of loop `i`'s plant, observer and controller on a fleet's `H` hosts:
    /// `3i`, `3i + 1` and `3i + 2`, mod `H`. Round robin over the hosts, so that with `H >= 3`
    /// a loop's three nodes are on three hosts (every link of the loop crosses the wire) and
    /// the hosts hold the fleet's `3M` nodes evenly (at most one apart); with `H = 2` a loop's
    /// plant and controller share a host and its observer is on the other; with `H = 1` all on
    /// one. On a run's three hosts each node has its own.
    pub fn of_loop(&self, i: usize) -> [usize; 3] {
        of_loop(i, self.count())
    }

    /// What each of a fleet's hosts carried between two snapshots, with the nodes of the
    /// fleet's `loops` loops it holds (and their role, if they all have one).
    pub fn fleet_wire(&self, before: &[Reading], after: &[Reading], loops: usize) -> Vec<Wire> {
        let mut wire = self.wire(before, after);
        for i in 0..loops {
            for (node, j) in NodeId::ALL.into_iter().zip(self.of_loop(i)) {
                wire[j].holds.push(format!("l{i} {}", node.name()));
            }
        }
        for w in &mut wire {
            let role = |h: &String| h.split_once(' ').map(|(_, n)| n.to_string());
            let first = w.holds.first().and_then(role);
            if w.holds.iter().all(|h| role(h) == first) {
                w.node = first.and_then(|n| n.parse().ok());
            }
        }
        wire
    }

    /// What `node`'s interface has carried since its host was made (a run's hosts).
    pub fn counters(&self, node: NodeId) -> Result<Counters, NetnsError> {
        self.host_counters(role(node))
    }

    /// What host `j`'s interface has carried since it was made.
    fn host_counters(&self, j: usize) -> Result<Counters, NetnsError> {
        let ns = self.host_namespace(j);
        let json = ip(&["-n", &ns, "-s", "-j", "link", "show", "dev", IFACE])?;
        parse_counters(&json).ok_or_else(|| NetnsError::Command {
            command: format!("ip -n {ns} -s -j link show dev {IFACE}"),
            reason: format!("no stats64 counters in {json:?}"),
        })
    }

    /// Every host's counters now.
    pub fn snapshot(&self) -> Result<Vec<Reading>, NetnsError> {
        let read = |j: usize| -> Result<Reading, NetnsError> {
            let bucket = if self.limited { tbf::bucket(&self.host_namespace(j))? } else { None };
            Ok(Reading { counters: self.host_counters(j)?, bucket })
        };
        (0..self.count()).map(read).collect()
    }

    /// What each host's interface carried between two snapshots; a run's hosts name their node.
    pub fn wire(&self, before: &[Reading], after: &[Reading]) -> Vec<Wire> {
        before
            .iter()
            .zip(after)
            .enumerate()
            .map(|(j, (b, a))| Wire {
                host: self.names[j].clone(),
                node: (!self.medium).then(|| NodeId::ALL[j]),
                holds: Vec::new(),
                namespace: self.host_namespace(j),
                interface: IFACE,
                address: host_address(j),
                counters: a.counters.since(b.counters),
                bucket: a.bucket.zip(b.bucket).map(|(a, b)| a.since(b)),
            })
            .collect()
    }

    /// Limits what each host sends on its interface (`--link-rate`, `--link-burst`): a token
    /// bucket at the rate that applies to it, if one does ([`tbf::rate_of`]; a fleet's hosts
    /// hold no one node, so only a rate without a host applies to them).
    pub fn limit(&mut self, rates: &[tbf::LinkRate], burst: Option<u64>) -> Result<(), NetnsError> {
        for j in 0..self.count() {
            let rate = match self.medium {
                false => tbf::rate_of(rates, NodeId::ALL[j]),
                true => rates.iter().rev().find(|r| r.host.is_none()).map(|r| r.bits_per_s),
            };
            if let Some(rate) = rate {
                let burst = burst.unwrap_or_else(|| tbf::default_burst(rate));
                tbf::limit(&self.host_namespace(j), rate, burst)?;
                self.limited = true;
            }
        }
        Ok(())
    }

    /// Cuts `node`'s link: its interface down, as if its cable were pulled.
    pub fn cut(&self, node: NodeId) -> Result<(), NetnsError> {
        ip(&["-n", &self.namespace(node), "link", "set", IFACE, "down"]).map(drop)
    }

    /// Removes every namespace made (and with them their interfaces and the bridge); the ones
    /// that could not be removed, with why.
    pub fn remove(&mut self) -> Vec<NetnsError> {
        let mut failed = Vec::new();
        while let Some(ns) = self.made.pop() {
            if let Err(e) = ip(&["netns", "del", &ns]) {
                failed.push(e);
            }
        }
        failed
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for e in self.remove() {
            tracing::warn!("{e}");
        }
    }
}

/// The namespaces on this machine whose name starts with `etcnet-<id>`.
pub fn leftovers(id: &str) -> Vec<String> {
    let head = format!("{PREFIX}{id}-");
    namespaces().into_iter().filter(|n| n.starts_with(&head)).collect()
}

fn namespaces() -> Vec<String> {
    ip(&["netns", "list"])
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

/// Removes the namespaces of runs whose launcher is gone: ids `r<pid>-...` (the launcher's
/// [`crate::launcher::fresh_run_id`]) whose process has ended ([`launcher_gone`]).
fn remove_stale() {
    for ns in namespaces() {
        let Some(pid) =
            ns.strip_prefix(PREFIX).and_then(|r| r.strip_prefix('r')).and_then(|r| r.split('-').next())
        else {
            continue;
        };
        let made = std::fs::metadata(Path::new(NETNS_DIR).join(&ns)).and_then(|m| m.modified());
        if let (Ok(pid), Ok(made)) = (pid.parse::<u32>(), made)
            && launcher_gone(pid, made)
        {
            tracing::info!("removing the namespace {ns} of a run whose launcher is gone");
            let _ = ip(&["netns", "del", &ns]);
        }
    }
}

/// Where `ip netns` keeps a namespace, a file of its name whose time is when it was made.
const NETNS_DIR: &str = "/run/netns";

/// Whether the launcher `pid` of a namespace made at `made` is gone: no process has that id, it
/// has ended (a zombie), or the process that has it now started after the namespace was made
/// (ids are reused: 32768 of them here).
fn launcher_gone(pid: u32, made: SystemTime) -> bool {
    transport::process::stat(pid).is_none_or(|s| !s.runs() || s.started().is_some_and(|t| t > made))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_launcher_is_gone_once_ended_a_zombie_or_its_id_another_later_process_s() {
        let me = std::process::id();
        assert!(!launcher_gone(me, SystemTime::now()), "this process started before now");
        assert!(launcher_gone(me, SystemTime::UNIX_EPOCH), "a namespace made before this process started");
        assert!(launcher_gone(u32::MAX, SystemTime::now()), "no process has that id");
        let mut child = Command::new("true").spawn().unwrap();
        let until = std::time::Instant::now() + std::time::Duration::from_secs(60);
        while transport::process::stat(child.id()).is_some_and(|s| s.runs()) {
            assert!(std::time::Instant::now() < until, "`true` did not end");
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert!(launcher_gone(child.id(), SystemTime::now()), "a zombie, not yet reaped");
        child.wait().unwrap();
    }

    #[test]
    fn counters_come_from_ip_json_and_subtract() {
        let json = r#"[{"ifname":"eth0","stats64":{"rx":{"bytes":200,"packets":2,"errors":0},"tx":{"bytes":960,"packets":9}}}]"#;
        let c = parse_counters(json).unwrap();
        assert_eq!(c, Counters { tx_bytes: 960, tx_packets: 9, rx_bytes: 200, rx_packets: 2 });
        let later = Counters { tx_bytes: 1000, tx_packets: 10, rx_bytes: 300, rx_packets: 4 };
        assert_eq!(later.since(c), Counters { tx_bytes: 40, tx_packets: 1, rx_bytes: 100, rx_packets: 2 });
        assert_eq!(parse_counters("[]"), None);
    }

    #[test]
    fn a_fleets_loops_go_round_robin_over_the_hosts() {
        assert_eq!([0, 1].map(|i| of_loop(i, 1)), [[0, 0, 0], [0, 0, 0]]);
        // Two hosts: plant and controller together, the observer on the other.
        assert_eq!([0, 1].map(|i| of_loop(i, 2)), [[0, 1, 0], [1, 0, 1]]);
        assert_eq!([0, 1].map(|i| of_loop(i, 3)), [[0, 1, 2], [0, 1, 2]]);
        assert_eq!([0, 1, 2].map(|i| of_loop(i, 4)), [[0, 1, 2], [3, 0, 1], [2, 3, 0]]);
        for hosts in 3..=12 {
            for loops in 1..=20 {
                let mut held = vec![0; hosts];
                for i in 0..loops {
                    let on = of_loop(i, hosts);
                    assert!(on[0] != on[1] && on[1] != on[2] && on[0] != on[2], "{hosts} hosts: {on:?}");
                    on.iter().for_each(|&j| held[j] += 1);
                }
                let (min, max) = (held.iter().min().unwrap(), held.iter().max().unwrap());
                assert!(max - min <= 1, "{loops} loops on {hosts} hosts, unevenly: {held:?}");
            }
        }
    }

    #[test]
    fn every_node_has_its_own_address_and_endpoint() {
        let ends: Vec<String> = NodeId::ALL.iter().map(|&n| endpoint(n)).collect();
        assert_eq!(ends, ["tcp/10.77.0.1:7447", "tcp/10.77.0.2:7447", "tcp/10.77.0.3:7447"]);
    }
}
