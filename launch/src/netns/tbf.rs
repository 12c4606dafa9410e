//! A rate-limited wire (`etcnet run --hosts netns --link-rate [HOST=]RATE [--link-burst BYTES]`):
//! a token bucket (`tc qdisc ... tbf`) at the root of a host's `eth0`, which holds what the host
//! sends to the rate, lets a burst of `BYTES` through at once, and drops what has queued for
//! longer than [`LATENCY_MS`]. It lives in the host's namespace and goes with it.

use std::process::Command;

use proto::NodeId;
use sim::links::Bucket;

use super::{IFACE, NetnsError};

/// How long a packet may wait in the bucket's queue before it is dropped, in ms: a few periods
/// of a real-time run, so that a wire too narrow shows as late frames first, then as losses.
pub const LATENCY_MS: u32 = 50;
/// The smallest burst: two full Ethernet frames (a smaller bucket never passes a full one).
pub const MIN_BURST: u64 = 3028;
/// The fastest rate taken, in bit/s (100 Gbit/s).
pub const MAX_RATE: u64 = 100_000_000_000;

/// `--link-rate [HOST=]RATE`: a rate in bit/s, for one host or (no host) every one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkRate {
    pub host: Option<NodeId>,
    pub bits_per_s: u64,
}

/// Parses `[HOST=]RATE`, RATE a number with `bit`, `kbit`, `mbit` or `gbit` (per second, decimal
/// prefixes, any case): `observer=500kbit`, `2mbit`.
pub fn parse_link_rate(s: &str) -> Result<LinkRate, String> {
    let (host, rate) = match s.split_once('=') {
        Some((h, r)) => (Some(h.parse::<NodeId>()?), r),
        None => (None, s),
    };
    let lower = rate.trim().to_ascii_lowercase();
    let split = lower.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(lower.len());
    let (number, unit) = lower.split_at(split);
    let scale = match unit {
        "bit" => 1.0,
        "kbit" => 1e3,
        "mbit" => 1e6,
        "gbit" => 1e9,
        _ => {
            return Err(format!(
                "`{rate}`: expected a rate such as 500kbit, 2mbit or 1gbit (bits per second)"
            ));
        }
    };
    let value = number.parse::<f64>().map_err(|_| format!("`{rate}`: `{number}` is not a number"))? * scale;
    if !(value >= 1.0 && value <= MAX_RATE as f64) {
        return Err(format!("`{rate}`: the rate must be from 1bit to 100gbit"));
    }
    Ok(LinkRate { host, bits_per_s: value as u64 })
}

/// The rate of `node`'s host: the last `--link-rate` that names it, else the last without a host.
pub fn rate_of(rates: &[LinkRate], node: NodeId) -> Option<u64> {
    let named = rates.iter().rev().find(|r| r.host == Some(node));
    named.or_else(|| rates.iter().rev().find(|r| r.host.is_none())).map(|r| r.bits_per_s)
}

/// The burst for `rate` (bit/s) when `--link-burst` is not given: 10 ms at the rate, at least
/// [`MIN_BURST`].
pub fn default_burst(bits_per_s: u64) -> u64 {
    (bits_per_s / 800).max(MIN_BURST)
}

fn tc(args: &[&str]) -> Result<String, NetnsError> {
    let command = format!("tc {}", args.join(" "));
    let out = Command::new("tc")
        .args(args)
        .output()
        .map_err(|e| NetnsError::Command { command: command.clone(), reason: e.to_string() })?;
    if !out.status.success() {
        let reason = String::from_utf8_lossy(&out.stderr).trim().to_string();
        return Err(NetnsError::Command { command, reason });
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// Puts a token bucket of `bits_per_s` and `burst` bytes at the root of `eth0` in namespace `ns`.
pub fn limit(ns: &str, bits_per_s: u64, burst: u64) -> Result<(), NetnsError> {
    let (rate, burst, latency) = (format!("{bits_per_s}bit"), burst.to_string(), format!("{LATENCY_MS}ms"));
    tc(&[
        "-n", ns, "qdisc", "replace", "dev", IFACE, "root", "tbf", "rate", &rate, "burst", &burst, "latency",
        &latency,
    ])
    .map(drop)
}

/// The token bucket at the root of `eth0` in namespace `ns`, if there is one.
pub fn bucket(ns: &str) -> Result<Option<Bucket>, NetnsError> {
    let json = tc(&["-n", ns, "-s", "-j", "qdisc", "show", "dev", IFACE, "root"])?;
    Ok(parse_bucket(&json))
}

/// The tbf qdisc in `tc -s -j qdisc show` output.
fn parse_bucket(json: &str) -> Option<Bucket> {
    let v: serde_json::Value = serde_json::from_str(json).ok()?;
    let q = v.as_array()?.iter().find(|q| q["kind"] == "tbf")?;
    let n = |v: &serde_json::Value| v.as_u64();
    Some(Bucket {
        rate_bits_per_s: n(&q["options"]["rate"])? * 8,
        burst_bytes: n(&q["options"]["burst"])?,
        dropped: n(&q["drops"]).unwrap_or(0),
        overlimits: n(&q["overlimits"]).unwrap_or(0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_parse_in_bits_per_second_and_bad_ones_say_why() {
        let r = |s| parse_link_rate(s).map(|r| (r.host, r.bits_per_s));
        assert_eq!(r("500kbit"), Ok((None, 500_000)));
        assert_eq!(r("observer=2.5Mbit"), Ok((Some(NodeId::Observer), 2_500_000)));
        assert_eq!(r("1gbit"), Ok((None, 1_000_000_000)));
        for bad in ["0kbit", "0", "fast", "10", "-1mbit", "1e3kbit", "200gbit", "nan"] {
            assert!(parse_link_rate(bad).is_err(), "{bad}");
        }
        assert!(parse_link_rate("sensor=1mbit").unwrap_err().contains("sensor"));
    }

    #[test]
    fn a_host_named_takes_its_own_rate_the_others_the_common_one() {
        let rates = [parse_link_rate("1mbit").unwrap(), parse_link_rate("observer=300kbit").unwrap()];
        assert_eq!(rate_of(&rates, NodeId::Observer), Some(300_000));
        assert_eq!(rate_of(&rates, NodeId::Plant), Some(1_000_000));
        assert_eq!(rate_of(&rates[1..], NodeId::Plant), None);
        assert_eq!(default_burst(1_000_000), 3028);
        assert_eq!(default_burst(100_000_000), 125_000);
    }

    #[test]
    fn the_bucket_is_read_from_tc_json() {
        let json = r#"[{"kind":"tbf","handle":"8001:","root":true,"refcnt":2,"options":{"rate":62500,"burst":3028,"lat":50000},"bytes":9000,"packets":60,"drops":3,"overlimits":17,"requeues":0,"backlog":0,"qlen":0}]"#;
        let b = parse_bucket(json).unwrap();
        assert_eq!(b, Bucket { rate_bits_per_s: 500_000, burst_bytes: 3028, dropped: 3, overlimits: 17 });
        assert_eq!(parse_bucket(r#"[{"kind":"noqueue"}]"#), None);
    }
}
