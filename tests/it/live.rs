//! `etcnet run --live`: a Foxglove WebSocket protocol client (tokio-tungstenite) against the
//! real server of a real run; a client that never reads; a taken port and a bad address.

use std::collections::BTreeMap;
use std::process::{Child, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use crate::common::{etcnet, etcnet_output, scenario, stderr_lines, tmp_dir};

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap()
}

/// `etcnet run ARGS --live 127.0.0.1:0 ...` started, and the address its view says it serves.
fn start_live(args: &[&str]) -> (Child, mpsc::Receiver<String>, String, Vec<String>) {
    let mut child = etcnet()
        .arg("run")
        .args(args)
        .args(["--live", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut child);
    let mut seen = Vec::new();
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        let line = lines
            .recv_timeout(until.saturating_duration_since(Instant::now()))
            .unwrap_or_else(|_| panic!("the run never said where its view is: {seen:#?}"));
        if let Some(rest) = line.split("live view: http://").nth(1) {
            let addr = rest.split('/').next().unwrap().to_string();
            seen.push(line);
            return (child, lines, addr, seen);
        }
        seen.push(line);
    }
}

/// Waits (bounded) for `child` to exit; its stdout.
fn wait_exit(mut child: Child) -> (std::process::ExitStatus, String) {
    let until = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < until, "the run did not end");
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut out).unwrap();
    (status, out)
}

/// Connects offering `subprotocol` (the protocol's older name, which Lichtblick and the npm
/// client offer, or the `foxglove` crate's); the server's info and its channels (by id, the
/// whole advertisement).
async fn connect(addr: &str, subprotocol: &str) -> (Ws, Value, BTreeMap<u64, Value>) {
    let mut req = format!("ws://{addr}/").into_client_request().unwrap();
    req.headers_mut().insert("Sec-WebSocket-Protocol", subprotocol.parse().unwrap());
    let (mut ws, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
    assert_eq!(resp.headers()["sec-websocket-protocol"], subprotocol);
    let (mut info, mut channels) = (Value::Null, BTreeMap::new());
    while info.is_null() || channels.is_empty() {
        let Some(Ok(Message::Text(t))) = ws.next().await else { panic!("no serverInfo and advertise") };
        let m: Value = serde_json::from_str(&t).unwrap();
        match m["op"].as_str() {
            Some("serverInfo") => info = m,
            Some("advertise") => {
                for c in m["channels"].as_array().unwrap() {
                    channels.insert(c["id"].as_u64().unwrap(), c.clone());
                }
            }
            _ => {}
        }
    }
    (ws, info, channels)
}

/// Subscribes to every channel, subscription id = channel id.
async fn subscribe_all(ws: &mut Ws, channels: &BTreeMap<u64, Value>) {
    let subs: Vec<Value> = channels.keys().map(|&id| json!({"id": id, "channelId": id})).collect();
    ws.send(Message::Text(json!({"op": "subscribe", "subscriptions": subs}).to_string().into()))
        .await
        .unwrap();
}

/// What a client got until the final metrics: per topic, each message's log time and body; the
/// time broadcasts; the status messages.
#[derive(Default)]
struct Got {
    messages: BTreeMap<String, Vec<(u64, Value)>>,
    times: Vec<u64>,
    statuses: Vec<Value>,
}

async fn take_until_final(ws: &mut Ws, channels: &BTreeMap<u64, Value>) -> Got {
    let mut got = Got::default();
    loop {
        let m = tokio::time::timeout(Duration::from_secs(120), ws.next()).await;
        let Ok(Some(Ok(m))) = m else { panic!("the view closed before its final metrics") };
        match m {
            Message::Binary(b) if b[0] == 1 => {
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as u64;
                let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let body: Value = serde_json::from_slice(&b[13..]).unwrap();
                let topic = channels[&sub]["topic"].as_str().unwrap().to_string();
                let last = topic == "/metrics" && body["final"] == json!(true);
                got.messages.entry(topic).or_default().push((t, body));
                if last {
                    return got;
                }
            }
            Message::Binary(b) if b[0] == 2 => {
                got.times.push(u64::from_le_bytes(b[1..9].try_into().unwrap()))
            }
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["op"] == "status" {
                    got.statuses.push(v);
                }
            }
            _ => {}
        }
    }
}

#[test]
fn a_foxglove_client_gets_every_frame_of_a_lockstep_run_its_metrics_and_its_time() {
    let dir = tmp_dir("fox");
    let summary = dir.join("s.json");
    let steps = 400u64;
    let (child, _lines, addr, _) = start_live(&[
        "--set",
        &format!("steps={steps}"),
        "--no-baseline",
        "--live-wait-s",
        "60",
        "--live-hold-s",
        "60",
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let got = runtime().block_on(async {
        let (mut ws, info, channels) = connect(&addr, "foxglove.websocket.v1").await;
        assert!(info["capabilities"].as_array().unwrap().contains(&json!("time")), "{info}");
        let topics: Vec<&str> = channels.values().map(|c| c["topic"].as_str().unwrap()).collect();
        let want = [
            "/output/observer",
            "/event/controller",
            "/control/plant",
            "/control/observer",
            "/sim_clock/controller",
            "/tracking",
            "/metrics",
        ];
        for t in want {
            assert!(topics.contains(&t), "{t} not advertised: {topics:?}");
        }
        for c in channels.values() {
            assert_eq!(
                (c["encoding"].as_str(), c["schemaEncoding"].as_str()),
                (Some("json"), Some("jsonschema"))
            );
            let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
            assert_eq!(schema["type"], "object", "{c}");
        }
        subscribe_all(&mut ws, &channels).await;
        let got = take_until_final(&mut ws, &channels).await;
        ws.close(None).await.unwrap();
        got
    });
    let (status, out) = wait_exit(child);
    assert!(status.success(), "{out}");
    let summary: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let s = scenario("paper_kmax", &[]);
    let step_ns = |k: u64| (k as f64 * s.ts * 1e9).round() as u64;
    // Every frame of every link, as many as the run's own count, each step once.
    for link in summary["links"].as_array().unwrap() {
        let topic = format!("/{}/{}", link["channel"].as_str().unwrap(), link["to"].as_str().unwrap());
        let msgs = got.messages.get(&topic).map_or(&[][..], |m| &m[..]);
        assert_eq!(msgs.len() as u64, link["sent"]["messages"].as_u64().unwrap(), "{topic}");
        let mut ks: Vec<u64> = msgs.iter().map(|(_, m)| m["k"].as_u64().unwrap()).collect();
        for (t, m) in msgs {
            assert_eq!(*t, step_ns(m["k"].as_u64().unwrap()), "{topic}: the message's time is k T");
        }
        ks.dedup();
        assert_eq!(ks.len(), msgs.len(), "{topic}: a step twice");
    }
    let outputs: Vec<u64> =
        got.messages["/output/observer"].iter().map(|(_, m)| m["k"].as_u64().unwrap()).collect();
    assert_eq!(outputs, (0..steps).collect::<Vec<_>>());
    assert_eq!(got.messages["/tracking"].len() as u64, steps);
    assert_eq!(got.messages["/sim_clock/controller"].len() as u64, steps, "a tick every step");
    // The metrics: some while it went, the last with the run's summary and its counts.
    let metrics = &got.messages["/metrics"];
    let last = &metrics.last().unwrap().1;
    assert_eq!(last["summary"]["links"], summary["links"]);
    assert_eq!(last["steps"].as_u64(), Some(steps));
    assert_eq!(last["events"], summary["events"], "the events seen are the run's");
    assert!((last["mste"].as_f64().unwrap() - summary["mste"].as_f64().unwrap()).abs() < 1e-9, "{last}");
    assert_eq!(last["viewer_dropped"], 0);
    assert_eq!(last["timing"], Value::Null, "lock-step has no schedule");
    // The simulated time: broadcast as it went, up to the last step's.
    assert!(got.times.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(got.times.last().copied(), Some(step_ns(steps - 1)));
}

#[test]
fn a_client_that_never_reads_leaves_a_lockstep_run_bit_for_bit() {
    let dir = tmp_dir("stuck");
    let (plain, watched) = (dir.join("plain.csv"), dir.join("watched.csv"));
    let common = ["--set", "steps=3000", "--no-baseline"];
    let out = etcnet_output(&[&["run"][..], &common, &["--trace", plain.to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (child, _lines, addr, _) = start_live(
        &[&common[..], &["--trace", watched.to_str().unwrap(), "--live-wait-s", "60", "--live-hold-s", "0"]]
            .concat(),
    );
    let rt = runtime();
    // Subscribed to everything, then never read again while the run goes.
    let ws = rt.block_on(async {
        let (mut ws, _, channels) = connect(&addr, "foxglove.sdk.v1").await;
        subscribe_all(&mut ws, &channels).await;
        ws
    });
    let (status, table) = wait_exit(child);
    drop(ws);
    assert!(status.success(), "{table}");
    assert_eq!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&watched).unwrap(),
        "the watched run's trace differs"
    );
}

#[test]
fn a_taken_port_or_an_address_that_does_not_parse_is_exit_2_naming_it() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let out = etcnet_output(&["run", "--set", "steps=10", "--live", &addr]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("--live {addr}")) && err.contains("in use"), "{err}");
    for bad in ["nonsense", "127.0.0.1:99999", "127.0.0.1"] {
        let out = etcnet_output(&["run", "--set", "steps=10", "--live", bad]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains("--live") && err.contains(bad), "{bad}: {err}");
    }
    let out = etcnet_output(&["view", "--run-id", "x", "--addr", "nonsense"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--addr"));
}

/// `node tests/live/page.mjs URL MODE SHOT`: the page in headless Chromium, what it showed;
/// `None` (skipped) where Chromium or the npm packages are not installed (`.ci/run` installs
/// them).
fn page(test: &str, url: &str, mode: &str, shot: &std::path::Path) -> Option<Value> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/live");
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !dir.join("node_modules/playwright-core").exists() || !std::path::Path::new(&chromium).exists() {
        crate::common::skip(test, "no Chromium or no tests/live/node_modules (npm ci in tests/live)");
        return None;
    }
    let out = std::process::Command::new("node")
        .current_dir(&dir)
        .args(["page.mjs", url, mode])
        .arg(shot)
        .env("CHROMIUM", &chromium)
        .output()
        .expect("node runs");
    assert!(out.status.success(), "the page driver failed: {}", crate::common::both(&out));
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(got["errors"], json!([]), "the page's errors");
    Some(got)
}

fn cells(v: &Value) -> Vec<Vec<String>> {
    serde_json::from_value(v.clone()).unwrap()
}

#[test]
fn the_page_in_chromium_draws_a_realtime_run_and_its_links_table_is_the_summary() {
    let test = "live::the_page_in_chromium_draws_a_realtime_run_and_its_links_table_is_the_summary";
    let dir = tmp_dir("page");
    let summary = dir.join("s.json");
    let (child, _lines, addr, _) = start_live(&[
        "--clock",
        "realtime",
        "--period-ms",
        "10",
        "--set",
        "steps=300",
        "--live-wait-s",
        "60",
        "--live-hold-s",
        "60",
        "--summary",
        summary.to_str().unwrap(),
    ]);
    let got = page(test, &format!("http://{addr}/"), "live", &dir.join("live.png"));
    let (status, table) = wait_exit(child);
    let Some(got) = got else { return };
    assert!(status.success(), "{table}");
    let summary: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    // The plot drew while the run went, and again at its end.
    assert_eq!(got["during"]["ended"], json!(false), "{got}");
    assert!(got["during"]["drawn"].as_u64().unwrap() > 50, "{got}");
    assert!(got["drawn"].as_u64().unwrap() > 50, "{got}");
    assert!(got["end"]["points"].as_u64().unwrap() > got["during"]["points"].as_u64().unwrap(), "{got}");
    // The links table: the summary's, number for number.
    let want: Vec<Vec<String>> = summary["links"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| {
            let n = |v: &Value| v.as_u64().unwrap().to_string();
            vec![
                format!(
                    "{} {} -> {}",
                    l["channel"].as_str().unwrap(),
                    l["from"].as_str().unwrap(),
                    l["to"].as_str().unwrap()
                ),
                n(&l["sent"]["messages"]),
                n(&l["sent"]["bytes"]),
                n(&l["dropped"]),
                n(&l["delayed"]),
                n(&l["received"]["messages"]),
                n(&l["stale"]),
            ]
        })
        .collect();
    assert_eq!(cells(&got["links"]), want);
    let s = &summary["event_link_savings"];
    let savings = got["savings"].as_str().unwrap();
    assert!(
        savings.contains(&format!(
            "{} frames against {}",
            s["event_triggered"]["messages"], s["time_triggered"]["messages"]
        )) && savings.contains(&format!("savings {:.4}", s["frames"].as_f64().unwrap())),
        "{savings} against {s}"
    );
    // As seen live: every output frame the plant sent.
    let live = cells(&got["live"]);
    let output = live.iter().find(|r| r[0] == "/output/observer").expect("the output link");
    assert_eq!(output[1], want[0][1], "{live:?}");
    assert_eq!(got["end"]["points"].to_string(), want[0][1], "a point per output frame");
    if let Some(w) = summary["warning"].as_str() {
        assert!(got["banners"].as_array().unwrap().iter().any(|b| b.as_str().unwrap().contains(w)), "{got}");
    }
}

#[test]
fn the_page_plays_pauses_and_seeks_a_recording() {
    let test = "live::the_page_plays_pauses_and_seeks_a_recording";
    let dir = tmp_dir("file");
    let rec = dir.join("run.mcap");
    let out =
        etcnet_output(&["run", "--set", "steps=400", "--no-baseline", "--record", rec.to_str().unwrap()]);
    assert!(out.status.success(), "{}", crate::common::both(&out));
    let mut child = etcnet()
        .args(["view", rec.to_str().unwrap(), "--addr", "127.0.0.1:0", "--serve-s", "120"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut child);
    let line = lines.recv_timeout(Duration::from_secs(60)).expect("the view says where it is");
    let addr = line.split("http://").nth(1).expect(&line).split('/').next().unwrap().to_string();
    let got = page(test, &format!("http://{addr}/"), "file", &dir.join("file.png"));
    let _ = child.kill();
    let _ = child.wait();
    let Some(got) = got else { return };
    assert_eq!(got["max"], 399, "a step each: {got}");
    assert_eq!(got["start"], json!({"k": 0, "points": 1}));
    // Paused: the step stays where it was.
    let paused = got["paused"]["k"].as_u64().unwrap();
    assert!(paused > 10 && paused < 399, "{got}");
    assert_eq!(got["pausedLater"], got["paused"]);
    assert_eq!(got["button"], "Play");
    // Seeking forward, back (the page replays from the start) and to the end.
    let frames = |v: &Value| -> u64 {
        let rows = cells(&v["live"]);
        rows.iter().find(|r| r[0] == "/output/observer").unwrap()[1].parse().unwrap()
    };
    for (at, k) in [("middle", 199), ("back", 5), ("last", 399)] {
        assert_eq!(got[at]["k"], k, "{at}: {got}");
        assert_eq!(got[at]["points"], k + 1, "{at}");
        assert!(frames(&got[at]) <= k + 1, "{at}: the metrics up to the step shown");
    }
    assert_eq!(frames(&got["last"]), 400);
    assert!(got["drawn"].as_u64().unwrap() > 50);
}

#[test]
fn the_vendored_uplot_is_the_npm_package_s() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let npm = root.join("tests/live/node_modules/uplot");
    if !npm.exists() {
        crate::common::skip(
            "live::the_vendored_uplot_is_the_npm_package_s",
            "no tests/live/node_modules (npm ci)",
        );
        return;
    }
    for (vendored, original) in [
        ("assets/live/uPlot.iife.min.js", "dist/uPlot.iife.min.js"),
        ("assets/live/uPlot.min.css", "dist/uPlot.min.css"),
        ("assets/live/uPlot-LICENSE.txt", "LICENSE"),
    ] {
        assert_eq!(
            std::fs::read(root.join(vendored)).unwrap(),
            std::fs::read(npm.join(original)).unwrap(),
            "{vendored}"
        );
    }
}

#[test]
fn view_attaches_to_a_run_started_elsewhere_and_ends_with_it() {
    // The controller's clock 2 ms behind (within a budget of 20): the view tells the offset its
    // clock checks measure. (Ahead by half the period, it would act at the instant the plant
    // samples, before the event of its step can be there, and the loop can diverge.)
    let mut run = etcnet()
        .args(["run", "--clock", "realtime", "--period-ms", "10", "--set", "steps=600", "--no-baseline"])
        .args(["--clock-offset-ms", "controller=-2", "--clock-budget-ms", "20"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run_lines = stderr_lines(&mut run);
    let id = loop {
        let line = run_lines.recv_timeout(Duration::from_secs(60)).expect("the run names itself");
        if let Some(rest) = line.strip_prefix("run ").filter(|l| l.contains(" is live")) {
            break rest.split(' ').next().unwrap().to_string();
        }
    };
    let mut view = etcnet()
        .args(["view", "--run-id", &id, "--addr", "127.0.0.1:0", "--wait-s", "30"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let view_lines = stderr_lines(&mut view);
    let addr = loop {
        let line = view_lines.recv_timeout(Duration::from_secs(60)).expect("the view says where it is");
        if let Some(rest) = line.split(&format!("view of run {id}: http://")).nth(1) {
            break rest.split('/').next().unwrap().to_string();
        }
    };
    let got = runtime().block_on(async {
        let (mut ws, info, channels) = connect(&addr, "foxglove.websocket.v1").await;
        assert!(
            !info["capabilities"].as_array().unwrap().contains(&json!("time")),
            "real time: no simulated time"
        );
        assert!(channels.values().any(|c| c["topic"] == "/start/controller"));
        subscribe_all(&mut ws, &channels).await;
        let got = take_until_final(&mut ws, &channels).await;
        ws.close(None).await.unwrap();
        got
    });
    let (status, table) = wait_exit(run);
    assert!(status.success(), "{table}");
    let until = Instant::now() + Duration::from_secs(30);
    let view_status = loop {
        if let Some(s) = view.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < until, "the view did not end with the run");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(view_status.success());
    // What it saw of the outputs: in order, and each step it did not see counted.
    let ks: Vec<u64> =
        got.messages["/output/observer"].iter().map(|(_, m)| m["k"].as_u64().unwrap()).collect();
    assert!(ks.len() > 50 && ks.windows(2).all(|w| w[0] < w[1]), "{ks:?}");
    let last = &got.messages["/metrics"].last().unwrap().1;
    let output = last["links"].as_array().unwrap().iter().find(|l| l["channel"] == "output").unwrap();
    assert_eq!(output["frames"].as_u64(), Some(ks.len() as u64));
    assert_eq!(
        output["frames"].as_u64().unwrap() + output["unseen"].as_u64().unwrap(),
        ks[ks.len() - 1] - ks[0] + 1
    );
    assert_eq!(last["final"], true);
    // Real time: the view's own timing, so far: the misses, and the jitter's quantiles in order
    // if the view saw the start (it attached while the run went: it may not have).
    let t = &last["timing"];
    assert!(t["deadline_misses"].is_u64(), "{last}");
    if let [Some(p50), Some(p99), Some(max)] =
        ["jitter_us_p50", "jitter_us_p99", "jitter_us_max"].map(|q| t[q].as_f64())
    {
        assert!(p50 <= p99 && p99 <= max && max > 0.0, "{t}");
    }
    assert!(table.contains("plant -> observer"));
    // Each node's clock as its asks told it: a round at the start and one every 2 s, so the
    // view, attached within the run's first seconds, heard of at least one. The true offset is
    // within half the round trip of the measured one.
    let clocks = last["clocks"].as_array().unwrap();
    for (node, shift_ns) in [("observer", 0), ("controller", -2_000_000)] {
        let c = clocks.iter().find(|c| c["node"] == node).unwrap_or_else(|| panic!("{node}: {last}"));
        let (offset, rtt) = (c["offset_ns"].as_i64().unwrap(), c["rtt_ns"].as_i64().unwrap());
        assert!(c["rounds"].as_u64().unwrap() >= 1, "{c}");
        assert!((offset - shift_ns).abs() <= rtt / 2 + 1, "{node}: {c}");
    }
    crate::common::assert_nothing_left(&id);
}

#[cfg(feature = "zenoh")]
#[test]
fn topic_echo_hz_and_bw_over_zenoh_with_the_run_s_endpoints() {
    let mut run = etcnet()
        .args(["run", "--transport", "zenoh", "--clock", "realtime", "--period-ms", "10"])
        .args(["--set", "steps=600", "--no-baseline"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut run);
    // "run ID is live over Zenoh: `etcnet topic echo output --run-id ID --connect E ...`"
    let command = loop {
        let line =
            lines.recv_timeout(Duration::from_secs(60)).expect("the run says how to watch it over Zenoh");
        if line.contains("is live over Zenoh") {
            break line.split('`').nth(1).unwrap().to_string();
        }
    };
    let words: Vec<&str> = command.split_whitespace().collect();
    assert_eq!(&words[..3], ["etcnet", "topic", "echo"]);
    let target = &words[4..]; // --run-id ID --connect ...
    assert_eq!(target.iter().filter(|w| **w == "--connect").count(), 3, "{command}");
    let echo =
        etcnet_output(&[&["topic", "echo", "output"][..], target, &["--json", "--count", "30"]].concat());
    assert!(echo.status.success(), "{}", crate::common::both(&echo));
    let ks: Vec<u64> = String::from_utf8_lossy(&echo.stdout)
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l.strip_prefix("output ").unwrap()).unwrap()["k"].as_u64().unwrap()
        })
        .collect();
    assert_eq!(ks.len(), 30);
    assert!(ks.windows(2).all(|w| w[0] < w[1]), "{ks:?}");
    // hz and bw at once, each until the run ends.
    let watch = |what: &str, channel: &str| {
        etcnet()
            .args([&["topic", what, channel][..], target, &["--window-s", "0.5"]].concat())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (hz, bw) = (watch("hz", "output"), watch("bw", "control"));
    let (status, table) = wait_exit(run);
    assert!(status.success(), "{table}");
    let (hz, bw) = (hz.wait_with_output().unwrap(), bw.wait_with_output().unwrap());
    assert!(
        hz.status.success() && bw.status.success(),
        "{}{}",
        crate::common::both(&hz),
        crate::common::both(&bw)
    );
    let number = |line: &str, after: &str| -> f64 {
        line.split(after).nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap()
    };
    let rates: Vec<f64> =
        String::from_utf8_lossy(&hz.stdout).lines().map(|l| number(l, "average rate: ")).collect();
    assert!(!rates.is_empty(), "{}", crate::common::both(&hz));
    assert!(rates.iter().all(|&r| r > 20.0 && r < 150.0), "a frame every 10 ms: {rates:?}");
    let bws: Vec<f64> = String::from_utf8_lossy(&bw.stdout).lines().map(|l| number(l, "average: ")).collect();
    assert!(!bws.is_empty(), "{}", crate::common::both(&bw));
    // A control frame is 41 bytes, one every 10 ms.
    assert!(bws.iter().all(|&b| b > 41.0 * 20.0 && b < 41.0 * 150.0), "{bws:?}");
    assert!(String::from_utf8_lossy(&bw.stderr).contains("the run's publisher has left"));
}

/// The steps `k` of the trace at `path` whose row says an event.
#[cfg(feature = "zenoh")]
fn trace_events(path: &std::path::Path) -> Vec<u64> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (k, event) = (column("k"), column("event"));
    lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|row| row[event] == "1")
        .map(|row| row[k].parse().unwrap())
        .collect()
}

#[cfg(feature = "zenoh")]
#[test]
fn view_follows_a_lockstep_run_over_zenoh_with_the_run_s_endpoints_in_order_counting_what_it_missed() {
    let dir = tmp_dir("zview");
    let (summary, trace) = (dir.join("s.json"), dir.join("t.csv"));
    let steps = 3_000u64;
    let mut run = etcnet()
        .args([
            "run",
            "--transport",
            "zenoh",
            "--set",
            &format!("steps={steps}"),
            "--no-baseline",
            "--timeout-s",
            "600",
        ])
        .args(["--summary", summary.to_str().unwrap(), "--trace", trace.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let lines = stderr_lines(&mut run);
    // "run ID is live over Zenoh: `etcnet topic echo output --run-id ID --connect E ...`"
    let command = loop {
        let line =
            lines.recv_timeout(Duration::from_secs(60)).expect("the run says how to watch it over Zenoh");
        if line.contains("is live over Zenoh") {
            break line.split('`').nth(1).unwrap().to_string();
        }
    };
    let words: Vec<&str> = command.split_whitespace().collect();
    let target = &words[4..]; // --run-id ID --connect ...
    let mut view = etcnet()
        .arg("view")
        .args(target)
        .args(["--clock", "lockstep", "--addr", "127.0.0.1:0", "--wait-s", "60"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let view_lines = stderr_lines(&mut view);
    let addr = loop {
        let line = view_lines.recv_timeout(Duration::from_secs(60)).expect("the view says where it is");
        if let Some(rest) = line.split(&format!("view of run {}: http://", target[1])).nth(1) {
            break rest.split('/').next().unwrap().to_string();
        }
    };
    let got = runtime().block_on(async {
        let (mut ws, info, channels) = connect(&addr, "foxglove.websocket.v1").await;
        assert!(info["capabilities"].as_array().unwrap().contains(&json!("time")), "{info}");
        subscribe_all(&mut ws, &channels).await;
        let got = take_until_final(&mut ws, &channels).await;
        ws.close(None).await.unwrap();
        got
    });
    let (status, table) = wait_exit(run);
    assert!(status.success(), "{table}");
    let until = Instant::now() + Duration::from_secs(60);
    while view.try_wait().unwrap().is_none() {
        assert!(Instant::now() < until, "the view did not end with the run");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(view.wait().unwrap().success());
    let summary: Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    let last = &got.messages["/metrics"].last().unwrap().1;
    assert_eq!(last["viewer_dropped"], 0, "{last}");
    // The view attached while the run went (or before it), and from then on saw the frames of
    // every link in order, each step it did not see counted as unseen: over Zenoh the run's
    // publishers drop for a watcher that falls behind rather than wait for it (docs/LIVE.md).
    // The events are the trace's, from the first one seen.
    let ks = |topic: &str| -> Vec<u64> {
        got.messages.get(topic).map_or(vec![], |m| m.iter().map(|(_, m)| m["k"].as_u64().unwrap()).collect())
    };
    let metrics = last["links"].as_array().unwrap();
    for link in summary["links"].as_array().unwrap() {
        let channel = link["channel"].as_str().unwrap();
        let topic = format!("/{channel}/{}", link["to"].as_str().unwrap());
        let seen = ks(&topic);
        assert!(!seen.is_empty(), "{topic}: nothing seen");
        assert!(seen.windows(2).all(|w| w[0] < w[1]), "{topic}: {seen:?}");
        let sent = link["sent"]["messages"].as_u64().unwrap();
        if topic == "/event/controller" {
            let events: std::collections::BTreeSet<u64> = trace_events(&trace).into_iter().collect();
            assert!(seen.iter().all(|k| events.contains(k)), "{topic}: a step without an event");
        } else {
            assert!(*seen.last().unwrap() < sent, "{topic}");
            let m = metrics.iter().find(|l| l["channel"] == channel).unwrap_or_else(|| panic!("{last}"));
            let (frames, unseen) = (m["frames"].as_u64().unwrap(), m["unseen"].as_u64().unwrap());
            // The view may have seen the link's first frames before this client came.
            let span = seen.last().unwrap() - seen[0] + 1;
            assert!(
                frames >= seen.len() as u64 && frames + unseen >= span && frames + unseen <= sent,
                "{topic}: {m}"
            );
        }
    }
    let ticks = ks("/sim_clock/controller");
    assert!(
        ticks.windows(2).all(|w| w[0] < w[1]) && *ticks.last().unwrap() == steps - 1,
        "a tick to the last step"
    );
    assert_eq!(
        got.times.last().copied(),
        Some((((steps - 1) as f64) * scenario("paper_kmax", &[]).ts * 1e9).round() as u64)
    );
}

#[test]
fn a_client_that_never_reads_loses_messages_counted_for_it_and_a_reader_loses_none() {
    let steps = 10_000u64;
    let (child, lines, addr, _) = start_live(&[
        "--set",
        &format!("steps={steps}"),
        "--no-baseline",
        "--timeout-s",
        "600",
        "--live-wait-s",
        "60",
        "--live-hold-s",
        "60",
    ]);
    let rt = runtime();
    // The reader subscribes first (the run begins at a first viewer's subscriptions), then the
    // client that never reads.
    let (stuck, reader) = rt.block_on(async {
        let (mut ws, _, channels) = connect(&addr, "foxglove.sdk.v1").await;
        subscribe_all(&mut ws, &channels).await;
        let (mut stuck, _, stuck_channels) = connect(&addr, "foxglove.sdk.v1").await;
        subscribe_all(&mut stuck, &stuck_channels).await;
        (stuck, (ws, channels))
    });
    let (mut ws, channels) = reader;
    // The reader counts the outputs and keeps the last metrics; it parses nothing else.
    let (outputs, last) = rt.block_on(async {
        let id = |topic: &str| *channels.iter().find(|(_, c)| c["topic"] == topic).unwrap().0;
        let (output, metrics) = (id("/output/observer"), id("/metrics"));
        let mut outputs = 0u64;
        loop {
            let m = tokio::time::timeout(Duration::from_secs(120), ws.next()).await;
            let Ok(Some(Ok(m))) = m else { panic!("the view closed before its final metrics") };
            let Message::Binary(b) = m else { continue };
            if b[0] != 1 {
                continue;
            }
            let sub = u64::from(u32::from_le_bytes(b[1..5].try_into().unwrap()));
            if sub == output {
                outputs += 1;
            } else if sub == metrics {
                let body: Value = serde_json::from_slice(&b[13..]).unwrap();
                if body["final"] == true {
                    ws.close(None).await.unwrap();
                    return (outputs, body);
                }
            }
        }
    });
    drop(stuck);
    let (status, table) = wait_exit(child);
    assert!(status.success(), "{table}");
    let clients = last["clients"].as_array().unwrap();
    assert_eq!(clients.len(), 2, "{last}");
    // The reader connected first and lost nothing; the stuck client's loss is counted for it.
    let dropped: Vec<u64> = clients.iter().map(|c| c["dropped"].as_u64().unwrap()).collect();
    assert!(dropped[0] == 0 && dropped[1] > 0, "{clients:?}");
    // The reader got every output the view published: all the run's but those the watcher's
    // monitor lost under load, which it counts as unseen.
    let seen = last["links"].as_array().unwrap().iter().find(|l| l["channel"] == "output").unwrap();
    let log: Vec<String> = lines.try_iter().collect();
    assert_eq!(outputs, seen["frames"].as_u64().unwrap(), "{seen} {log:#?}");
    assert_eq!(outputs + seen["unseen"].as_u64().unwrap(), steps, "{seen}");
    assert_eq!(last["summary"]["links"][0]["sent"]["messages"], steps, "the run went on to its end");
}
