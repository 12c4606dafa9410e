#!/usr/bin/env python3
"""Event-triggered against time-triggered on a wire too narrow: the table of docs/NETWORK.md.

For each scenario and each rate, two real-time runs across namespaced hosts over Zenoh (root),
the observer's host's interface held to the rate by a token bucket (`--link-rate
observer=RATE`), the others' ample: the event-triggered run and its time-triggered twin
(`trigger.mode=time`), each recorded, so that the event link's send-to-receive latency is
measured from its frames. Prints one row per run: deadline misses (plant, observer), late
events, skipped steps, the event link's latency p50/p99, what the observer's host sent (kB, all
of TCP/IP and Zenoh, set-up included), what its bucket did (packets that waited for tokens,
packets refused), and MSTE.

    sudo python3 scripts/wire_rates.py [--etcnet target/release/etcnet] [--period-ms 2]
        [--rates 10mbit,1mbit,700kbit,500kbit,400kbit,300kbit] [--scenarios paper_kmax,paper_watch]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile


def run(etcnet, scenario, rate, mode, period, steps, tmp):
    """One run; its summary and the event link's latency from its recording."""
    tag = f"{scenario}-{rate}-{mode}"
    summary, mcap = os.path.join(tmp, tag + ".json"), os.path.join(tmp, tag + ".mcap")
    cmd = [etcnet, "run", "--scenario", scenario, "--transport", "zenoh", "--hosts", "netns",
           "--clock", "realtime", "--period-ms", str(period), "--no-baseline",
           "--link-rate", f"observer={rate}", "--summary", summary, "--record", mcap]
    if steps:
        cmd += ["--set", f"steps={steps}"]
    if mode == "time":
        cmd += ["--set", "trigger.mode=time"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if not os.path.exists(summary):
        sys.exit(f"{' '.join(cmd)}: no summary (exit {out.returncode}):\n{out.stderr[-2000:]}")
    s = json.load(open(summary))
    latency = None
    if os.path.exists(mcap):
        ins = subprocess.run([etcnet, "inspect", mcap, "--json"], capture_output=True, text=True)
        if ins.returncode == 0:
            topics = json.loads(ins.stdout)["topics"]
            event = [t for t in topics if "event" in t["topic"] and t.get("latency")]
            latency = event[0]["latency"] if event else None
        os.remove(mcap)
    return s, latency, out.returncode


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--etcnet", default="target/release/etcnet")
    p.add_argument("--period-ms", type=float, default=2.0)
    p.add_argument("--steps", type=int, default=0, help="steps per run (default: the scenario's)")
    p.add_argument("--rates", default="10mbit,1mbit,700kbit,500kbit,400kbit,300kbit")
    p.add_argument("--scenarios", default="paper_kmax,paper_watch")
    a = p.parse_args()
    print(f"# {' '.join(sys.argv)}")
    head = (f"{'scenario':<12} {'observer host':>13} {'trigger':<6} {'exit':>4} {'misses p/o':>11} "
            f"{'late':>5} {'skipped':>7} {'event p50 ms':>12} {'p99 ms':>7} {'sent kB':>8} "
            f"{'waited':>7} {'refused':>7} {'MSTE':>9}")
    print(head)
    with tempfile.TemporaryDirectory(prefix="etcnet-wire-") as tmp:
        for scenario in a.scenarios.split(","):
            for rate in a.rates.split(","):
                for mode in ["event", "time"]:
                    s, lat, code = run(a.etcnet, scenario, rate, mode, a.period_ms, a.steps, tmp)
                    rt = s.get("realtime") or {}
                    misses = rt.get("deadline_misses", {})
                    host = next((h for h in s.get("hosts") or [] if h["node"] == "observer"), {})
                    bucket = host.get("bucket") or {}
                    sent_kb = host.get("tx_bytes", 0) / 1000
                    ms = lambda ns: f"{ns / 1e6:.2f}" if ns is not None else "-"
                    mste = s.get("mste")
                    print(f"{scenario:<12} {rate:>13} {mode:<6} {code:>4} "
                          f"{misses.get('plant', 0):>5}/{misses.get('observer', 0):<5} "
                          f"{rt.get('late_events', 0):>5} {rt.get('skipped_steps', 0):>7} "
                          f"{ms(lat and lat['p50_ns']):>12} {ms(lat and lat['p99_ns']):>7} {sent_kb:>8.0f} "
                          f"{bucket.get('overlimits', 0):>7} {bucket.get('dropped', 0):>7} "
                          f"{mste if mste is None else f'{mste:.6f}':>9}", flush=True)


if __name__ == "__main__":
    main()
