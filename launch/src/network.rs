//! Where the launcher puts a run's nodes and how they reach each other (`etcnet run --transport
//! --hosts`): iceoryx2 on this host; Zenoh on this host's loopback; or Zenoh with each node in
//! its own network namespace ([`crate::netns`]).
//!
//! Over Zenoh every node listens at its own address on port [`netns::PORT`] (on loopback, loop
//! `i` of a fleet: `netns::PORT + i`; on a fleet's namespaced hosts, loop `i`'s node of role `r`
//! (plant 0, observer 1, controller 2): `netns::PORT + 3i + r`, on the host
//! [`Hosts::of_loop`] gives it, so that the nodes that share a host never share a port), and each connects
//! to the ones before it in [`NodeId::ALL`] (observer to plant, controller to plant and
//! observer): one TCP connection per pair, whatever order the processes come up in. On loopback
//! the addresses are `127.a.b.1`, `.2`, `.3` (all of 127/8 is this host's), with `a.b` from the
//! run id; an `a.b` whose port is taken on any of the three is skipped for the next one.

use std::net::{Ipv4Addr, TcpListener};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, anyhow};
use proto::NodeId;

use crate::certs;
use crate::netns::{self, Hosts};

/// `--transport` and `--hosts` of a run.
#[derive(Debug, Clone, Default)]
pub enum Network {
    /// iceoryx2 shared memory, the three nodes on this host.
    #[default]
    Iceoryx2,
    /// Zenoh over TCP on this host's loopback.
    ZenohLoopback,
    /// Zenoh over TCP, each node in its own namespace of these hosts.
    ZenohNetns(Arc<Hosts>),
    /// Zenoh over TCP, loop `index` of a fleet on the fleet's hosts, each node where
    /// [`Hosts::of_loop`] puts it.
    ZenohFleetLoop { hosts: Arc<Hosts>, index: usize },
}

/// Where a Zenoh node listens and whom it connects to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoints {
    /// The node's own address, which its certificate names under TLS.
    pub address: Ipv4Addr,
    pub listen: String,
    pub connect: Vec<String>,
}

/// One run's nodes placed: each node's command line up to `node`, and its Zenoh endpoints.
#[derive(Debug, Clone)]
pub struct Placement {
    /// Per node of [`NodeId::ALL`]: the program and arguments before `node <name>`.
    pub program: [Vec<String>; 3],
    /// Per node, over Zenoh.
    pub zenoh: Option<[Endpoints; 3]>,
    /// The run's credentials directory (see [`crate::certs`]) when its Zenoh links are TLS.
    pub tls: Option<PathBuf>,
}

fn index(node: NodeId) -> usize {
    NodeId::ALL.iter().position(|&n| n == node).expect("one of ALL")
}

impl Placement {
    pub fn program(&self, node: NodeId) -> &[String] {
        &self.program[index(node)]
    }

    pub fn endpoints(&self, node: NodeId) -> Option<&Endpoints> {
        self.zenoh.as_ref().map(|z| &z[index(node)])
    }

    /// `node`'s transport flags for `etcnet node`.
    pub fn flags(&self, node: NodeId) -> Vec<String> {
        let Some(e) = self.endpoints(node) else { return Vec::new() };
        let mut flags = vec!["--transport".to_string(), "zenoh".into(), "--listen".into(), e.listen.clone()];
        for c in &e.connect {
            flags.extend(["--connect".to_string(), c.clone()]);
        }
        if let Some(dir) = &self.tls {
            let (cert, key) = certs::files(dir, node.name());
            for (flag, file) in [("--tls-ca", dir.join(certs::CA)), ("--tls-cert", cert), ("--tls-key", key)]
            {
                flags.extend([flag.to_string(), file.to_string_lossy().into_owned()]);
            }
        }
        flags
    }

    /// Makes the run's TLS credentials in `dir` (an authority, and each node's certificate for
    /// its address) and switches every endpoint to `tls/`. Nothing for iceoryx2.
    pub fn use_tls(&mut self, dir: &Path) -> Result<()> {
        let Some(zenoh) = &mut self.zenoh else { return Ok(()) };
        let hosts: Vec<certs::Host> = NodeId::ALL
            .iter()
            .zip(zenoh.iter())
            .map(|(n, e)| certs::Host { name: n.name().into(), address: e.address.to_string() })
            .collect();
        certs::make(dir, &hosts)?;
        let tls = |e: &str| e.replacen("tcp/", "tls/", 1);
        for e in zenoh.iter_mut() {
            e.listen = tls(&e.listen);
            e.connect = e.connect.iter().map(|c| tls(c)).collect();
        }
        self.tls = Some(dir.to_path_buf());
        Ok(())
    }
}

/// Zenoh endpoints for nodes at `addresses` and `ports`: each listens at its own, and connects
/// to the earlier ones.
fn zenoh_endpoints(addresses: [Ipv4Addr; 3], ports: [u16; 3]) -> [Endpoints; 3] {
    let endpoint = |i: usize| format!("tcp/{}:{}", addresses[i], ports[i]);
    std::array::from_fn(|i| Endpoints {
        address: addresses[i],
        listen: endpoint(i),
        connect: (0..i).map(endpoint).collect(),
    })
}

/// Three loopback addresses for run `run_id` and a port free on all three now: `port` if some
/// 127.a.b.1-3 have it free, else one the kernel gives (another user's socket on `0.0.0.0:port`
/// takes that port on every loopback address).
fn loopback(run_id: &str, port: u16) -> Result<([Ipv4Addr; 3], u16)> {
    // FNV-1a: a stable spread of run ids over the 254 x 256 choices of `a.b`.
    let mut h =
        run_id.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    let mut kernel_port = None;
    for _ in 0..64 {
        let (a, b) = (1 + (h >> 8) % 254, h % 256);
        let addresses: [Ipv4Addr; 3] =
            std::array::from_fn(|i| Ipv4Addr::new(127, a as u8, b as u8, 1 + i as u8));
        let free = |port| addresses.iter().all(|&ip| TcpListener::bind((ip, port)).is_ok());
        if free(port) {
            return Ok((addresses, port));
        }
        let given = TcpListener::bind((addresses[0], 0)).and_then(|l| l.local_addr()).map(|a| a.port());
        if let Some(given) = given.ok().filter(|&p| free(p)) {
            kernel_port.get_or_insert((addresses, given));
        }
        h = h.wrapping_mul(0x100_0000_01b3).wrapping_add(1);
    }
    kernel_port.ok_or_else(|| anyhow!("no three loopback addresses 127.a.b.1-3 with a free port in 64 tries"))
}

impl Network {
    /// Where run `run_id`'s nodes go, started by `program`, listening (Zenoh) on `port`.
    pub fn place(&self, program: &Path, run_id: &str, port: u16) -> Result<Placement> {
        let program = program.to_string_lossy().into_owned();
        let (program, zenoh) = match self {
            Network::Iceoryx2 => (std::array::from_fn(|_| vec![program.clone()]), None),
            Network::ZenohLoopback => {
                let (addresses, port) = loopback(run_id, port)?;
                (std::array::from_fn(|_| vec![program.clone()]), Some(zenoh_endpoints(addresses, [port; 3])))
            }
            Network::ZenohNetns(hosts) => (
                NodeId::ALL.map(|n| in_namespace(hosts.namespace(n), &program)),
                Some(zenoh_endpoints(NodeId::ALL.map(netns::address), [port; 3])),
            ),
            Network::ZenohFleetLoop { hosts, index } => {
                let on = hosts.of_loop(*index);
                let ports = std::array::from_fn(|r| netns::PORT + (3 * index + r) as u16);
                (
                    on.map(|j| in_namespace(hosts.host_namespace(j), &program)),
                    Some(zenoh_endpoints(on.map(netns::host_address), ports)),
                )
            }
        };
        Ok(Placement { program, zenoh, tls: None })
    }

    /// The hosts, when the nodes run in namespaces.
    pub fn hosts(&self) -> Option<&Hosts> {
        match self {
            Network::ZenohNetns(h) | Network::ZenohFleetLoop { hosts: h, .. } => Some(h),
            _ => None,
        }
    }

    /// Where loop `index` of a fleet runs on this network: on a fleet's namespaced hosts, where
    /// [`Hosts::of_loop`] puts its nodes; elsewhere as a run does.
    pub fn for_loop(&self, index: usize) -> Network {
        match self {
            Network::ZenohNetns(hosts) => Network::ZenohFleetLoop { hosts: Arc::clone(hosts), index },
            other => other.clone(),
        }
    }
}

/// `program` started in namespace `ns` (`ip netns exec` execs it in its place).
fn in_namespace(ns: String, program: &str) -> Vec<String> {
    vec!["ip".into(), "netns".into(), "exec".into(), ns, program.into()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_node_listens_at_its_own_address_and_connects_to_the_earlier_ones() {
        let place = Placement {
            program: Default::default(),
            zenoh: Some(zenoh_endpoints(NodeId::ALL.map(netns::address), [netns::PORT; 3])),
            tls: None,
        };
        let flags = NodeId::ALL.map(|n| place.flags(n));
        assert_eq!(flags[0].join(" "), "--transport zenoh --listen tcp/10.77.0.1:7447");
        assert_eq!(
            flags[1].join(" "),
            "--transport zenoh --listen tcp/10.77.0.2:7447 --connect tcp/10.77.0.1:7447"
        );
        assert_eq!(
            flags[2].join(" "),
            "--transport zenoh --listen tcp/10.77.0.3:7447 --connect tcp/10.77.0.1:7447 --connect tcp/10.77.0.2:7447"
        );
    }

    #[test]
    fn loopback_addresses_differ_by_run_and_skip_a_taken_port() {
        let (a, port) = loopback("r1-aa", netns::PORT).unwrap();
        assert_eq!(port, netns::PORT);
        assert_eq!(a[0].octets()[0], 127);
        assert_eq!(a.map(|ip| ip.octets()[3]), [1, 2, 3]);
        assert_ne!(loopback("r1-ab", netns::PORT).unwrap().0, a);
        let taken = TcpListener::bind((a[1], netns::PORT)).unwrap();
        let (b, _) = loopback("r1-aa", netns::PORT).unwrap();
        assert_ne!(b, a, "the taken address is skipped");
        drop(taken);
    }

    #[test]
    fn a_port_squatted_on_every_address_is_replaced_by_one_the_kernel_gives() {
        // Another user's socket on 0.0.0.0:P takes P on every loopback address.
        let squatter = TcpListener::bind((Ipv4Addr::UNSPECIFIED, 0)).unwrap();
        let squatted = squatter.local_addr().unwrap().port();
        let (addresses, port) = loopback("r1-aa", squatted).unwrap();
        assert_ne!(port, squatted);
        for ip in addresses {
            drop(TcpListener::bind((ip, port)).expect("the port given is free on each address"));
        }
    }
}
