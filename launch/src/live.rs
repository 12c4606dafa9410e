//! Looking at a run while it goes: the run's iceoryx2 config for iceoryx2's own CLI (`iox2`),
//! and `etcnet topic echo|hz|bw`, which attach to one channel as a [`Tap`] — over iceoryx2 a
//! [`Monitor`] (read-only: the run's publishers neither wait for it nor on it, see
//! [`transport::iox2`]), over Zenoh a [`transport::zenoh::watch::Watch`] on the run's endpoints
//! — and decode the frames as they come.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use proto::Channel;
use proto::codec::decode_msg_any;
use transport::RunScope;
use transport::iox2::Monitor;

/// Writes the run's iceoryx2 config (its prefix and root path, iceoryx2's defaults otherwise)
/// as `<dir>/config/iceoryx2.toml`, where `iox2` started in `dir` finds it; returns its path.
pub fn write_iceoryx2_config(scope: &RunScope, dir: &Path) -> Result<PathBuf> {
    let path = dir.join("config").join("iceoryx2.toml");
    let text = toml::to_string(&scope.config()).context("the run's iceoryx2 config does not serialise")?;
    std::fs::create_dir_all(dir.join("config"))
        .with_context(|| format!("cannot create {}", dir.display()))?;
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// How to look at run `run_id` live under `clock`, its iceoryx2 config being in `dir`.
pub fn hint(run_id: &str, clock: proto::Clock, dir: &Path) -> String {
    let channels: Vec<&str> =
        Channel::ALL.into_iter().filter(|c| c.used_in(clock)).map(|c| c.service()).collect();
    format!(
        "run {run_id} is live: `etcnet topic echo output --run-id {run_id}` (or `topic hz`, `topic bw`, any channel of: {}); \
         with iceoryx2's CLI: `cd {} && iox2 service list` (or `iox2 service hz etcnet/output`)",
        channels.join(", "),
        dir.display()
    )
}

/// How to look at run `run_id` live over Zenoh, its nodes listening on `endpoints`.
pub fn zenoh_hint(run_id: &str, endpoints: &[String]) -> String {
    let connect: Vec<String> = endpoints.iter().map(|e| format!("--connect {e}")).collect();
    format!(
        "run {run_id} is live over Zenoh: `etcnet topic echo output --run-id {run_id} {}` (or `topic hz`, `topic bw`)",
        connect.join(" ")
    )
}

/// A frame as `topic echo` prints it: `k=3 y=0.25`, or the JSON object with `--json`.
pub fn show(channel: Channel, frame: &[u8], json: bool) -> String {
    let fields = match decode_msg_any(channel, frame) {
        Ok(msg) => record::file::msg_fields(&msg),
        Err(e) => return format!("(a frame that does not decode: {e})"),
    };
    if json {
        return serde_json::Value::Object(fields).to_string();
    }
    // The step first, then the rest in name order.
    let (step, rest): (Vec<_>, Vec<_>) = fields.iter().partition(|(k, _)| *k == "k");
    let pairs: Vec<String> = step.into_iter().chain(rest).map(|(k, v)| format!("{k}={v}")).collect();
    pairs.join(" ")
}

/// Where `topic` reads one channel of a run from.
#[derive(Debug)]
pub enum Tap {
    Iox2 {
        scope: RunScope,
        monitor: Monitor,
    },
    #[cfg(feature = "zenoh")]
    Zenoh(transport::zenoh::watch::Watch),
}

impl Tap {
    /// What it reads: the iceoryx2 service or the Zenoh key.
    pub fn name(&self) -> &str {
        match self {
            Tap::Iox2 { monitor, .. } => monitor.service(),
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => w.key(),
        }
    }

    /// Whether the channel's publisher has left (the run has ended).
    pub fn gone(&self) -> bool {
        match self {
            Tap::Iox2 { monitor, .. } => monitor.publishers() == 0,
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => w.gone(),
        }
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Vec<u8>>> {
        match self {
            Tap::Iox2 { monitor, .. } => Ok(monitor.recv_timeout(timeout)?),
            #[cfg(feature = "zenoh")]
            Tap::Zenoh(w) => Ok(w.recv_timeout(timeout)),
        }
    }
}

/// Attaches to `channel` of run `run_id` over iceoryx2, waiting at most `wait` for it to come
/// up. If it does not (the run has ended, or never started), what the attempt created is
/// removed.
pub fn attach(run_id: &str, channel: Channel, wait: Duration, stop: &dyn Fn() -> bool) -> Result<Tap> {
    let scope = RunScope::new(run_id)?;
    match Monitor::attach(&scope, channel.service(), wait, stop) {
        Ok(monitor) => Ok(Tap::Iox2 { scope, monitor }),
        Err(e) => {
            clean_if_last(&scope);
            Err(anyhow::Error::new(e).context(format!("cannot attach to {channel} of run {run_id}")))
        }
    }
}

/// Attaches to `channel` of run `run_id` over Zenoh, through the run's endpoints in `options`,
/// waiting at most `wait` for its publisher.
#[cfg(feature = "zenoh")]
pub fn attach_zenoh(
    run_id: &str,
    channel: Channel,
    options: &transport::zenoh::Options,
    wait: Duration,
    stop: &dyn Fn() -> bool,
) -> Result<Tap> {
    transport::zenoh::watch::Watch::open(run_id, channel, options, wait, stop)
        .map(Tap::Zenoh)
        .with_context(|| format!("cannot attach to {channel} of run {run_id} over Zenoh"))
}

/// How often a tap looks whether the run's publisher has left.
const LOOK: Duration = Duration::from_millis(10);

/// Hands every frame of the channel to `each` until the channel's publisher has left (the run has ended: then
/// what is still queued is taken too), `each` says stop, or `stop` is set (looked at after every
/// frame too: a busy channel never pauses); the frames taken.
pub fn follow(
    tap: &mut Tap,
    stop: &dyn Fn() -> bool,
    mut each: impl FnMut(Vec<u8>, Instant) -> bool,
) -> Result<u64> {
    let mut taken = 0;
    loop {
        let gone = tap.gone();
        while let Some(frame) = tap.recv_timeout(if gone { Duration::ZERO } else { LOOK })? {
            // The publisher's last word to its peers (its shell's, over iceoryx2 on every channel
            // it publishes), no frame of the channel.
            if proto::codec::is_bye(&frame) {
                continue;
            }
            taken += 1;
            if !each(frame, Instant::now()) || stop() {
                return Ok(taken);
            }
        }
        if gone || stop() {
            return Ok(taken);
        }
    }
}

/// Drops `tap` and, over iceoryx2, if no node of the run is alive any more, removes the run's
/// files (the last one out cleans up, as a node started by hand does).
pub fn detach(tap: Tap) {
    match tap {
        Tap::Iox2 { scope, monitor } => {
            drop(monitor);
            clean_if_last(&scope);
        }
        #[cfg(feature = "zenoh")]
        Tap::Zenoh(w) => drop(w),
    }
}

fn clean_if_last(scope: &RunScope) {
    if scope.live_nodes() == 0
        && let Err(e) = scope.cleanup()
    {
        tracing::warn!("cleaning up run {}: {e}", scope.run_id());
    }
}

/// Frame rate over a window of arrival instants, as `topic hz` prints it.
#[derive(Debug, Clone, PartialEq)]
pub struct Rate {
    pub frames: usize,
    pub hz: f64,
    pub min: Duration,
    pub max: Duration,
    pub std_dev: Duration,
}

impl Rate {
    /// The rate of frames that arrived at `at` (in order); `None` below two frames.
    pub fn of(at: &[Instant]) -> Option<Rate> {
        let gaps: Vec<f64> = at.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect();
        if gaps.is_empty() {
            return None;
        }
        let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
        let var = gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / gaps.len() as f64;
        let secs = |s: f64| Duration::from_secs_f64(s.max(0.0));
        Some(Rate {
            frames: at.len(),
            hz: if mean > 0.0 { 1.0 / mean } else { f64::INFINITY },
            min: secs(gaps.iter().copied().fold(f64::INFINITY, f64::min)),
            max: secs(gaps.iter().copied().fold(0.0, f64::max)),
            std_dev: secs(var.sqrt()),
        })
    }
}

/// Bytes per second over a window, as `topic bw` prints it.
#[derive(Debug, Clone, PartialEq)]
pub struct Bandwidth {
    pub frames: usize,
    pub bytes: u64,
    pub window: Duration,
}

impl Bandwidth {
    /// Bytes per second.
    pub fn per_second(&self) -> f64 {
        self.bytes as f64 / self.window.as_secs_f64().max(1e-9)
    }
}

impl std::fmt::Display for Bandwidth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mean = self.bytes as f64 / self.frames.max(1) as f64;
        write!(
            f,
            "average: {:.1} B/s   mean {mean:.1} B/frame   window: {} frames, {} bytes over {:.3} s",
            self.per_second(),
            self.frames,
            self.bytes,
            self.window.as_secs_f64()
        )
    }
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        write!(
            f,
            "average rate: {:.1} Hz   min {:.3} ms   max {:.3} ms   std dev {:.3} ms   window: {} frames",
            self.hz,
            ms(self.min),
            ms(self.max),
            ms(self.std_dev),
            self.frames
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_of_evenly_spaced_frames() {
        let t0 = Instant::now();
        let at: Vec<Instant> = (0..5).map(|i| t0 + Duration::from_millis(5 * i)).collect();
        let r = Rate::of(&at).unwrap();
        assert!((r.hz - 200.0).abs() < 1e-6, "{r}");
        assert_eq!((r.min, r.max, r.frames), (Duration::from_millis(5), Duration::from_millis(5), 5));
        assert!(r.std_dev < Duration::from_nanos(1));
        assert_eq!(Rate::of(&at[..1]), None);
    }

    #[test]
    fn bandwidth_is_bytes_over_the_window() {
        let b = Bandwidth { frames: 4, bytes: 100, window: Duration::from_millis(500) };
        assert!((b.per_second() - 200.0).abs() < 1e-9);
        assert_eq!(
            b.to_string(),
            "average: 200.0 B/s   mean 25.0 B/frame   window: 4 frames, 100 bytes over 0.500 s"
        );
    }

    #[test]
    fn frames_show_decoded_or_say_they_do_not_decode() {
        let f = proto::codec::encode(&proto::Output { k: 3, y: 0.25 });
        assert_eq!(show(Channel::Output, &f, false), "k=3 y=0.25");
        assert_eq!(show(Channel::Output, &f, true), r#"{"k":3,"y":0.25}"#);
        assert!(show(Channel::Control, &f, false).starts_with("(a frame that does not decode"));
        let e = proto::codec::encode(&proto::Event { k: 7, xhat: vec![0.5], chi: vec![1.0], model: None });
        assert_eq!(show(Channel::Event, &e, false), "k=7 chi=[1.0] xhat=[0.5]", "the step first");
    }

    #[test]
    fn the_hint_lists_the_channels_of_the_runs_clock_only() {
        let dir = Path::new("/run/x");
        let lockstep = hint("r1", proto::Clock::Lockstep, dir);
        assert!(lockstep.contains("any channel of: output, event, control, sim_clock);"), "{lockstep}");
        let realtime = hint("r1", proto::Clock::Realtime, dir);
        assert!(
            realtime.contains("any channel of: output, event, control, start, clock_observer, clock_controller, clock_reply);"),
            "{realtime}"
        );
    }
}
