//! `etcnet topic echo|hz|bw CHANNEL --run-id ID`: one channel of a live run, attached read-only,
//! over iceoryx2, or over Zenoh with `--connect` (the run's endpoints).

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::anyhow;
use clap::{Args, Subcommand};
use launch::live::{Bandwidth, Rate, Tap, attach, detach, follow, show};
use proto::Channel;

use crate::cli::common::Failure;

#[derive(Args)]
pub struct TopicCmd {
    #[command(subcommand)]
    what: Topic,
}

#[derive(Subcommand)]
enum Topic {
    /// Print every frame of CHANNEL, decoded, as it comes.
    Echo(EchoArgs),
    /// Print the rate of CHANNEL's frames, once per window.
    Hz(HzArgs),
    /// Print the bytes per second of CHANNEL's frames, once per window.
    Bw(HzArgs),
}

#[derive(Args)]
struct Target {
    /// output, event, control, sim_clock (lock-step) or start (real time).
    #[arg(value_parser = parse_channel)]
    channel: Channel,
    /// The run to attach to (`etcnet run` prints it; nodes started by hand were given it).
    #[arg(long)]
    run_id: String,
    /// How long to wait for the run's channel to come up, in seconds.
    #[arg(long, default_value_t = 30.0)]
    wait_s: f64,
    /// Over Zenoh (the cargo feature `zenoh`): connect to the run's endpoint, e.g.
    /// tcp/127.0.0.1:7447 (repeatable: each node's, as `etcnet run --transport zenoh` prints them).
    #[arg(long, value_name = "ENDPOINT", value_parser = launch::node::check_endpoint)]
    connect: Vec<String>,
    /// Over Zenoh: Zenoh's own json5 configuration for anything else.
    #[arg(long, value_name = "FILE.json5", requires = "connect")]
    zenoh_config: Option<std::path::PathBuf>,
}

/// Attaches to the target's channel: over Zenoh with --connect, else over iceoryx2.
fn tap(target: &Target, wait: Duration, stop: &dyn Fn() -> bool) -> Result<Tap, Failure> {
    if target.connect.is_empty() {
        return attach(&target.run_id, target.channel, wait, stop).map_err(Failure::input);
    }
    #[cfg(feature = "zenoh")]
    {
        let flags = launch::node::ZenohArgs {
            listen: Vec::new(),
            connect: target.connect.clone(),
            zenoh_config: target.zenoh_config.clone(),
            tls: None,
        };
        let options = flags.options().map_err(|e| Failure::input(e.into()))?;
        launch::live::attach_zenoh(&target.run_id, target.channel, &options, wait, stop)
            .map_err(Failure::input)
    }
    #[cfg(not(feature = "zenoh"))]
    Err(Failure::input(anyhow!("--connect: {}", launch::NO_ZENOH)))
}

#[derive(Args)]
struct EchoArgs {
    #[command(flatten)]
    target: Target,
    /// One JSON object per frame.
    #[arg(long)]
    json: bool,
    /// Stop after this many frames.
    #[arg(long)]
    count: Option<u64>,
}

#[derive(Args)]
struct HzArgs {
    #[command(flatten)]
    target: Target,
    /// Seconds per printed rate.
    #[arg(long, default_value_t = 1.0)]
    window_s: f64,
}

fn parse_channel(s: &str) -> Result<Channel, String> {
    let names: Vec<&str> = Channel::ALL.iter().map(|c| c.service()).collect();
    Channel::ALL
        .into_iter()
        .find(|c| c.service() == s)
        .ok_or_else(|| format!("unknown channel `{s}` (expected {})", names.join(", ")))
}

fn seconds(flag: &str, s: f64) -> Result<Duration, Failure> {
    if s > 0.0 && s <= 86_400.0 {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(Failure::input(anyhow!("--{flag} must be in (0, 86400], got {s}")))
    }
}

pub fn main(cmd: TopicCmd) -> Result<(), Failure> {
    transport::quiet_iceoryx_logs();
    // SIGINT or SIGTERM: the monitor detaches and the command ends; a second ends it at once.
    launch::stop::flag();
    let stop = launch::stop::requested;
    let target = match &cmd.what {
        Topic::Echo(a) => &a.target,
        Topic::Hz(a) | Topic::Bw(a) => &a.target,
    };
    let wait = seconds("wait-s", target.wait_s)?;
    let window = match &cmd.what {
        Topic::Hz(a) | Topic::Bw(a) => seconds("window-s", a.window_s)?,
        Topic::Echo(_) => Duration::ZERO,
    };
    let channel = target.channel;
    let mut monitor = match tap(target, wait, &stop) {
        Err(_) if stop() => {
            eprintln!("0 frames of {channel} of run {} (stopped before it came up)", target.run_id);
            return Ok(());
        }
        tapped => tapped?,
    };
    eprintln!("attached to {} of run {}", monitor.name(), target.run_id);
    // Printing stops at the first failed write (`| head`): the output is closed.
    let mut out = std::io::stdout().lock();
    let taken = match cmd.what {
        Topic::Echo(a) => {
            let mut left = a.count;
            follow(&mut monitor, &stop, |frame, _| {
                left = left.map(|l| l - 1);
                writeln!(out, "{channel} {}", show(channel, &frame, a.json)).is_ok() && left != Some(0)
            })
        }
        Topic::Hz(_) => {
            // Each window starts at the frame that ended the one before (its gaps are the rate's).
            let mut at: Vec<Instant> = Vec::new();
            let mut since = Instant::now();
            let taken = follow(&mut monitor, &stop, |_, t| {
                at.push(t);
                let mut printed = Ok(());
                if t - since >= window {
                    if let Some(r) = Rate::of(&at) {
                        printed = writeln!(out, "{channel}: {r}");
                    }
                    at = vec![t];
                    since = t;
                }
                printed.is_ok()
            });
            // The last window, cut short by the end.
            if let (Ok(_), Some(r)) = (&taken, Rate::of(&at)) {
                let _ = writeln!(out, "{channel}: {r}");
            }
            taken
        }
        Topic::Bw(_) => {
            let (mut frames, mut bytes, mut since) = (0, 0, Instant::now());
            follow(&mut monitor, &stop, |frame, t| {
                frames += 1;
                bytes += frame.len() as u64;
                let mut printed = Ok(());
                if t - since >= window {
                    printed = writeln!(out, "{channel}: {}", Bandwidth { frames, bytes, window: t - since });
                    (frames, bytes, since) = (0, 0, t);
                }
                printed.is_ok()
            })
        }
    };
    let taken = taken.map_err(Failure::failed)?;
    let why = if stop() {
        "stopped"
    } else if monitor.gone() {
        "the run's publisher has left"
    } else {
        "done"
    };
    eprintln!("{taken} frames of {} ({why})", monitor.name());
    detach(monitor);
    Ok(())
}
