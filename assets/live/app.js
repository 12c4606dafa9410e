// etcnet's live page: a run as it goes (over the Foxglove WebSocket protocol, from the server
// that serves this page) or a recording (/recording.json, played here: play, pause, seek).
// No build step: plain JavaScript and the vendored uPlot (uPlot.iife.min.js).
"use strict";

const MAX_POINTS = 200000;
const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf"];
const $ = (id) => document.getElementById(id);

let view = { mode: "live", ts: 0.05, n: 1, steps: 0, title: "" };

// What the page shows, rebuilt from the messages (a seek replays them from the start).
function emptyStore(n) {
  return {
    y: [[], [], []],
    xhat: [[], ...Array.from({ length: n }, () => [])],
    u: [[], []],
    events: [[], []],
    k: null,
    metrics: null,
    statuses: new Map(),
  };
}
let store = emptyStore(1);
let dirty = true;

function trim(cols) {
  if (cols[0].length > MAX_POINTS) {
    const cut = cols[0].length - MAX_POINTS;
    for (const c of cols) c.splice(0, cut);
  }
}

// One message of a topic (the same in both modes).
function apply(topic, msg) {
  const t = (k) => k * view.ts;
  if (topic === "/tracking") {
    store.y[0].push(msg.t);
    store.y[1].push(msg.y);
    store.y[2].push(msg.yd);
    store.k = msg.k;
    trim(store.y);
  } else if (topic === "/event/controller" && Array.isArray(msg.xhat)) {
    store.xhat[0].push(t(msg.k));
    for (let i = 0; i < view.n; i++) store.xhat[i + 1].push(msg.xhat[i] ?? null);
    store.events[0].push(t(msg.k));
    store.events[1].push(1);
    trim(store.xhat);
    trim(store.events);
  } else if (topic === "/control/plant" && typeof msg.u !== "undefined") {
    store.u[0].push(t(msg.k));
    store.u[1].push(msg.u);
    trim(store.u);
  } else if (topic === "/metrics") {
    store.metrics = msg;
  }
  dirty = true;
}

function status(level, message, id) {
  store.statuses.set(id || message, { level, message });
  dirty = true;
}

// ---- plots ----
function plot(el, series, opts = {}) {
  const width = Math.max(320, el.parentElement.clientWidth - 10);
  const o = {
    width,
    height: 220,
    scales: { x: { time: false } },
    axes: [{ label: "t (s)" }, {}],
    legend: { live: false },
    series: [{}, ...series],
    ...opts,
  };
  return new uPlot(o, series.length === 1 ? [[], []] : [[], ...series.map(() => [])], el);
}
let plots = {};
function makePlots() {
  for (const id of ["plot-y", "plot-xhat", "plot-u", "plot-events"]) $(id).innerHTML = "";
  plots = {
    y: plot($("plot-y"), [
      { label: "y", stroke: COLORS[0], width: 1.5 },
      { label: "yd", stroke: COLORS[1], width: 1, dash: [5, 4] },
    ]),
    xhat: plot(
      $("plot-xhat"),
      Array.from({ length: view.n }, (_, i) => ({ label: `xhat${i + 1}`, stroke: COLORS[(i + 2) % COLORS.length], width: 1 })),
    ),
    u: plot($("plot-u"), [{ label: "u", stroke: COLORS[2], width: 1 }]),
    events: plot(
      $("plot-events"),
      [{ label: "event", stroke: COLORS[3], paths: () => null, points: { show: true, size: 5, fill: COLORS[3] } }],
      { height: 110, scales: { x: { time: false }, y: { range: [0, 2] } }, axes: [{ label: "t (s)" }, { show: false }] },
    ),
  };
  window.etcnetPlots = plots;
}

// ---- tables and figures ----
const fmt = (x, d = 4) => (x === null || x === undefined ? "-" : typeof x === "number" && !Number.isInteger(x) ? x.toFixed(d) : String(x));
function rows(tbody, list) {
  tbody.innerHTML = "";
  for (const r of list) {
    const tr = document.createElement("tr");
    tr.dataset.link = r[0];
    for (const [i, v] of r.entries()) {
      const td = document.createElement("td");
      td.textContent = v;
      if (i > 0) td.dataset.value = v;
      tr.appendChild(td);
    }
    tbody.appendChild(tr);
  }
}

function render() {
  if (!dirty) return;
  dirty = false;
  plots.y.setData(store.y);
  plots.xhat.setData(store.xhat);
  plots.u.setData(store.u);
  plots.events.setData(store.events);
  const m = store.metrics;
  const total = view.steps ? ` of ${view.steps}` : "";
  $("state").textContent =
    `${view.mode === "file" ? "recording" : "live"}, ${view.clock}, step ${store.k ?? "-"}${total}` + (m && m.final ? ", ended" : "");
  $("banners").innerHTML = "";
  for (const s of store.statuses.values()) {
    const d = document.createElement("div");
    d.className = "banner " + (s.level >= 2 ? "error" : "warning");
    d.textContent = s.message;
    $("banners").appendChild(d);
  }
  if (!m) return;
  const fig = m.final && m.summary ? m.summary : m;
  $("figures").innerHTML = "";
  for (const [name, v] of [["steps", fig.steps], ["events", fig.events], ["trigger rate", fig.trigger_rate], ["savings", fig.savings], ["MSTE", fig.mste]]) {
    const s = document.createElement("span");
    s.dataset.figure = name;
    s.textContent = `${name}: ${fmt(v, 6)}`;
    $("figures").appendChild(s);
  }
  for (const c of m.clocks || []) {
    const s = document.createElement("span");
    s.dataset.figure = `${c.node} clock`;
    s.textContent = `${c.node}'s clock: ${fmt(c.offset_ns / 1e6, 3)} ms off the plant's, round trip ${fmt(c.rtt_ns / 1e6, 3)} ms`;
    $("figures").appendChild(s);
  }
  rows($("live-links").tBodies[0], m.links.map((l) => [l.topics.join(" "), l.frames, l.bytes, l.gaps, l.unseen]));
  if (m.final && m.summary) {
    const s = m.summary;
    rows(
      $("links").tBodies[0],
      s.links.map((l) => [`${l.channel} ${l.from} -> ${l.to}`, l.sent.messages, l.sent.bytes, l.dropped, l.delayed, l.received.messages, l.stale]),
    );
    const e = s.event_link_savings;
    $("savings").textContent = e
      ? `event link against the time-triggered baseline: ${e.event_triggered.messages} frames against ${e.time_triggered.messages}, savings ${fmt(e.frames, 4)} (frames), ${fmt(e.bytes, 4)} (bytes)`
      : "no baseline, no savings measured";
  }
}

function loop() {
  if (player) player.tick();
  render();
  requestAnimationFrame(loop);
}

// ---- live: the Foxglove WebSocket protocol (JSON text frames, binary message and time frames) ----
function connect() {
  const ws = new WebSocket(`ws://${location.host}/`, ["foxglove.sdk.v1"]);
  ws.binaryType = "arraybuffer";
  const subs = new Map();
  let next = 1;
  const dec = new TextDecoder();
  ws.onopen = () => ($("state").textContent = "connected, waiting for the run");
  ws.onclose = () => status(1, "the live view has closed (the run has ended, or the server is gone)", "closed");
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const m = JSON.parse(ev.data);
      if (m.op === "advertise") {
        const subscriptions = m.channels.map((c) => {
          const id = next++;
          subs.set(id, c.topic);
          return { id, channelId: c.id };
        });
        ws.send(JSON.stringify({ op: "subscribe", subscriptions }));
      } else if (m.op === "status") {
        status(m.level, m.message, m.id);
      }
      return;
    }
    const d = new DataView(ev.data);
    if (d.getUint8(0) === 1) {
      const topic = subs.get(d.getUint32(1, true));
      if (topic) apply(topic, JSON.parse(dec.decode(new Uint8Array(ev.data, 13))));
    }
  };
}

// ---- a recording: play, pause, seek over its messages ----
let player = null;
function Player(messages) {
  // The index of each step's /tracking message: a seek to step p shows everything before the
  // next step's.
  const steps = [];
  messages.forEach((m, i) => m.topic === "/tracking" && steps.push(i));
  let shown = 0; // messages applied
  let at = -1; // the step shown
  let playing = false;
  const seek = $("seek");
  seek.max = Math.max(0, steps.length - 1);
  const upto = (p) => (p + 1 < steps.length ? steps[p + 1] : messages.length);
  function show(p) {
    p = Math.max(0, Math.min(p, steps.length - 1));
    if (p < at) {
      store = emptyStore(view.n);
      shown = 0;
    }
    const end = upto(p);
    for (; shown < end; shown++) apply(messages[shown].topic, messages[shown].msg);
    at = p;
    seek.value = p;
    $("at").textContent = `step ${store.k ?? "-"}`;
    dirty = true;
  }
  let carry = 0;
  this.tick = () => {
    if (!playing) return;
    carry += Number($("speed").value);
    const n = Math.floor(carry);
    carry -= n;
    if (n > 0) show(at + n);
    if (at >= steps.length - 1) this.pause();
  };
  this.play = () => {
    if (at >= steps.length - 1) {
      store = emptyStore(view.n);
      shown = 0;
      at = -1;
      show(0);
    }
    playing = true;
    $("play").textContent = "Pause";
  };
  this.pause = () => {
    playing = false;
    $("play").textContent = "Play";
  };
  this.playing = () => playing;
  this.show = show;
  $("play").onclick = () => (playing ? this.pause() : this.play());
  seek.oninput = () => show(Number(seek.value));
  $("player").classList.add("on");
  show(0);
}

async function main() {
  view = await (await fetch("/view.json")).json();
  $("title").textContent = view.title;
  document.title = `etcnet: ${view.title}`;
  store = emptyStore(view.n);
  makePlots();
  if (view.mode === "file") {
    $("links").style.display = "none";
    $("live-links").caption.textContent = "Links, in the recording up to the step shown";
    const messages = await (await fetch("/recording.json")).json();
    player = new Player(messages);
    window.etcnetPlayer = player;
  } else {
    connect();
  }
  window.etcnetStore = () => store;
  requestAnimationFrame(loop);
}
main();
