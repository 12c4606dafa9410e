//! `etcnet run --live [ADDR]` (its flags and what `run` does with them) and `etcnet view`: a
//! run's frames, time and metrics over the Foxglove WebSocket protocol and on a page of its own
//! (docs/LIVE.md).

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::anyhow;
use clap::Args;
use launch::watch::Watch;
use live::{Live, Page, StartError, Watcher};
use proto::{Clock, Scenario};
use sim::joined::RunSummary;

use crate::cli::common::{Failure, ScenarioArgs};

/// `etcnet run`'s flags of a live view.
#[derive(Args, Clone)]
pub struct LiveFlags {
    /// Serve the run live on ADDR [default: 127.0.0.1:8765]: the Foxglove WebSocket protocol
    /// (Foxglove, Lichtblick: open a connection to ws://ADDR) and a page of its own at
    /// http://ADDR/ (iceoryx2; docs/LIVE.md). A viewer never holds the run up.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = live::DEFAULT_ADDR, value_parser = parse_addr)]
    pub(crate) live: Option<SocketAddr>,
    /// With --live: wait up to S seconds for a first viewer before step 0, then start anyway.
    #[arg(long, value_name = "S", requires = "live")]
    pub(crate) live_wait_s: Option<f64>,
    /// With --live: after the run, keep serving until every viewer has left, at most S seconds
    /// (the last metrics, with the run's summary, go out at the end).
    #[arg(long, value_name = "S", requires = "live", default_value_t = 2.0)]
    pub(crate) live_hold_s: f64,
}

/// An address as `host:port` (a name is looked up: `localhost:8765`).
fn parse_addr(s: &str) -> Result<SocketAddr, String> {
    s.to_socket_addrs()
        .map_err(|e| format!("`{s}` is not an address (host:port, e.g. 127.0.0.1:8765): {e}"))?
        .next()
        .ok_or_else(|| format!("`{s}` names no address"))
}

fn seconds(flag: &str, s: f64) -> Result<Duration, Failure> {
    if (0.0..=86_400.0).contains(&s) {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err(Failure::input(anyhow!("--{flag} must be in [0, 86400], got {s}")))
    }
}

/// The view's server on `addr`; a taken port or an address that cannot be listened on is bad
/// input naming `flag`.
fn start(
    flag: &str,
    addr: SocketAddr,
    scenario: &Scenario,
    clock: Clock,
    page: Page,
) -> Result<Live, Failure> {
    match Live::start(addr, &live::feed::topics(clock), clock, page) {
        Ok(l) => Ok(l),
        Err(e @ StartError::Listen { .. }) => Err(Failure::input(anyhow!("{flag} {addr}: {e}"))),
        Err(StartError::Other(e)) => {
            Err(Failure::failed(e.context(format!("starting the live view of {}", scenario.name))))
        }
    }
}

fn say_where(live: &Live, what: &str) {
    let a = live.addr();
    eprintln!("{what}: http://{a}/ (Foxglove, Lichtblick: ws://{a}, layout assets/foxglove-layout.json)");
}

/// A run's live view (`etcnet run --live`): its server and the watcher the launcher attaches.
pub(crate) struct RunView {
    live: Arc<Live>,
    watcher: Arc<Watcher>,
    hold: Duration,
}

impl RunView {
    /// The view of a run of `scenario` under `clock`, if the flags ask for one, serving by now
    /// and, with --live-wait-s, with a first viewer (or the wait over).
    pub(crate) fn start(
        flags: &LiveFlags,
        scenario: &Scenario,
        clock: Clock,
        iceoryx2: bool,
    ) -> Result<Option<Self>, Failure> {
        let Some(addr) = flags.live else { return Ok(None) };
        if !iceoryx2 {
            return Err(Failure::input(anyhow!(
                "--live watches the nodes over iceoryx2: leave out --transport zenoh (a Zenoh run can be watched with `etcnet topic`)"
            )));
        }
        let hold = seconds("live-hold-s", flags.live_hold_s)?;
        let wait = flags.live_wait_s.map(|s| seconds("live-wait-s", s)).transpose()?;
        let title = format!("scenario {}, {} (live)", scenario.name, record::file::clock_name(clock));
        let page = Page { view: live::view_json("live", &title, scenario, clock), recording: None };
        let live = Arc::new(start("--live", addr, scenario, clock, page)?);
        say_where(&live, "live view");
        if let Some(wait) = wait.filter(|&w| !live.wait_for_viewer(w)) {
            eprintln!("no viewer after {wait:?}: starting anyway");
        }
        let watcher = Arc::new(Watcher::new(live.clone(), scenario, clock, true));
        Ok(Some(Self { live, watcher, hold }))
    }

    /// What the launcher attaches to the run.
    pub(crate) fn watch(&self) -> Arc<dyn Watch> {
        self.watcher.clone()
    }

    /// The run is over: its summary and status to the viewers, then serve until they have left
    /// (at most --live-hold-s).
    pub(crate) fn finish(&self, summary: &RunSummary) {
        let json = serde_json::to_value(summary).unwrap_or_default();
        let failed = summary.error.as_deref().map(|e| (summary.figures.steps, e));
        self.watcher.finish(json, summary.warning.as_deref(), failed);
        self.live.linger(self.hold);
    }
}

#[derive(Args)]
pub struct ViewArgs {
    /// A recording (`etcnet run --record FILE.mcap`) to play on the page: play, pause, seek.
    #[arg(value_name = "FILE.mcap", conflicts_with = "run_id", required_unless_present = "run_id")]
    file: Option<PathBuf>,
    /// Attach to run ID, started elsewhere (by `etcnet run`, or nodes by hand), read-only
    /// (iceoryx2, or Zenoh with --connect), and serve it until it ends.
    #[arg(long, value_name = "ID")]
    run_id: Option<String>,
    /// With --run-id, over Zenoh (the cargo feature `zenoh`): connect to the run's endpoint, e.g.
    /// tcp/127.0.0.1:7447 (repeatable: each node's, as `etcnet run --transport zenoh` prints them).
    #[arg(long, value_name = "ENDPOINT", requires = "run_id", value_parser = launch::node::check_endpoint)]
    connect: Vec<String>,
    /// Over Zenoh: Zenoh's own json5 configuration for anything else.
    #[arg(long, value_name = "FILE.json5", requires = "connect")]
    zenoh_config: Option<PathBuf>,
    /// Over Zenoh: the run's clock (which channels it has cannot be seen from outside).
    #[arg(long, requires = "connect")]
    clock: Option<Clock>,
    /// Where to serve.
    #[arg(long, value_name = "ADDR", default_value = live::DEFAULT_ADDR, value_parser = parse_addr)]
    addr: SocketAddr,
    /// With --run-id: the run's scenario, if it was not started by `etcnet run` (which leaves
    /// its scenario where the view finds it).
    #[command(flatten)]
    scenario: ScenarioArgs,
    /// With --run-id: how long to wait for the run's channels to come up, in seconds.
    #[arg(long, default_value_t = 30.0)]
    wait_s: f64,
    /// With a recording: serve for this many seconds at most (default: until stopped).
    #[arg(long, value_name = "S")]
    serve_s: Option<f64>,
}

pub fn main(args: ViewArgs) -> Result<(), Failure> {
    launch::log::init("warn");
    // SIGINT or SIGTERM: the view ends; a second one ends it at once.
    launch::stop::flag();
    let stop = launch::stop::requested;
    match (&args.file, &args.run_id) {
        (Some(file), _) => view_file(&args, file, &stop),
        (None, Some(run_id)) => view_run(&args, run_id, &stop),
        (None, None) => Err(Failure::input(anyhow!("give a recording FILE.mcap or --run-id"))),
    }
}

fn view_file(args: &ViewArgs, file: &std::path::Path, stop: &dyn Fn() -> bool) -> Result<(), Failure> {
    let serve = args.serve_s.map(|s| seconds("serve-s", s)).transpose()?;
    let contents = record::read_file(file).map_err(|e| Failure::input(anyhow!(e)))?;
    let (scenario, clock, messages) =
        live::file::recording(&contents).map_err(|e| Failure::input(anyhow!("{}: {e}", file.display())))?;
    let title = format!(
        "{} (recording of scenario {}, {})",
        file.display(),
        scenario.name,
        record::file::clock_name(clock)
    );
    let page = Page { view: live::view_json("file", &title, &scenario, clock), recording: Some(messages) };
    let live = start("--addr", args.addr, &scenario, clock, page)?;
    say_where(&live, "recording view");
    let until = serve.map(|s| std::time::Instant::now() + s);
    while !stop() && until.is_none_or(|u| std::time::Instant::now() < u) {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

fn view_run(args: &ViewArgs, run_id: &str, stop: &dyn Fn() -> bool) -> Result<(), Failure> {
    let wait = seconds("wait-s", args.wait_s)?;
    let zenoh = !args.connect.is_empty();
    let scenario = run_scenario(args, run_id)?;
    let clock = match args.clock {
        Some(c) => c,
        None if zenoh => {
            return Err(Failure::input(anyhow!("--connect: give the run's --clock (lockstep or realtime)")));
        }
        None => live::watcher::clock_of(run_id, wait, stop).map_err(Failure::input)?,
    };
    let title =
        format!("run {run_id}, scenario {}, {} (attached)", scenario.name, record::file::clock_name(clock));
    let page = Page { view: live::view_json("live", &title, &scenario, clock), recording: None };
    let live = Arc::new(start("--addr", args.addr, &scenario, clock, page)?);
    say_where(&live, &format!("view of run {run_id}"));
    let watcher = watcher(args, live.clone(), &scenario, clock)?;
    watcher.attach(run_id, wait).map_err(Failure::input)?;
    eprintln!("attached to run {run_id}");
    while !watcher.ended() && !stop() {
        std::thread::sleep(Duration::from_millis(50));
    }
    watcher.detach();
    watcher.finish(serde_json::Value::Null, None, None);
    if !zenoh {
        let scope = transport::RunScope::new(run_id).map_err(|e| Failure::failed(e.into()))?;
        if scope.live_nodes() == 0 {
            let _ = scope.cleanup();
        }
    }
    eprintln!("run {run_id} {}", if stop() { "left (stopped)" } else { "has ended" });
    live.linger(Duration::from_secs(2));
    Ok(())
}

/// The view's watcher: over Zenoh with --connect, else over iceoryx2.
fn watcher(args: &ViewArgs, live: Arc<Live>, scenario: &Scenario, clock: Clock) -> Result<Watcher, Failure> {
    if args.connect.is_empty() {
        return Ok(Watcher::new(live, scenario, clock, false));
    }
    #[cfg(feature = "zenoh")]
    {
        let flags = launch::node::ZenohArgs {
            listen: Vec::new(),
            connect: args.connect.clone(),
            zenoh_config: args.zenoh_config.clone(),
            tls: None,
        };
        let options = flags.options().map_err(|e| Failure::input(e.into()))?;
        Ok(Watcher::zenoh(live, scenario, clock, options))
    }
    #[cfg(not(feature = "zenoh"))]
    {
        let _ = (live, scenario, clock);
        Err(Failure::input(anyhow!("--connect: {}", launch::NO_ZENOH)))
    }
}

/// The scenario of run `run_id`: --scenario if given, else the one `etcnet run` left in the
/// run's files.
fn run_scenario(args: &ViewArgs, run_id: &str) -> Result<Scenario, Failure> {
    if args.scenario.scenario.is_some() {
        return args.scenario.load(crate::cli::run::DEFAULT_SCENARIO);
    }
    transport::RunScope::new(run_id).map_err(|e| Failure::input(e.into()))?;
    let dir = transport::iox2::runtime_dir().map_err(|e| Failure::failed(e.into()))?;
    let path = dir.join(format!("{run_id}.run")).join("scenario.toml");
    let text = sim::files::read_limited(&path, 1 << 20).map_err(|_| {
        Failure::input(anyhow!("run {run_id} was not started by `etcnet run` here: give its --scenario"))
    })?;
    let text = String::from_utf8(text).map_err(|e| Failure::input(e.into()))?;
    Scenario::from_toml(&path.display().to_string(), &text, &args.scenario.set)
        .map_err(|e| Failure::input(e.into()))
}
