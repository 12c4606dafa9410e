#!/usr/bin/env python3
"""kill -9 of a random node at a random moment of `etcnet run`, N times.

For each run: start `etcnet run` (lock-step or real time, alternating), wait a random time
(0-1.5 s, so that some kills land during start-up), SIGKILL one node chosen at random, and
measure the time from the kill to the launcher's exit. Checks that the launcher exits 1 naming
the killed node, and that no process and no /dev/shm file of the run is left. The peers end on
the kill itself, not on a peer timeout: `--peer-timeout-ms 600000` shows it.

    python3 scripts/kill_at_random.py [--runs 30] [--seed 1] [--etcnet target/release/etcnet]
                                      [--peer-timeout-ms 1000]
"""
import argparse
import os
import random
import re
import signal
import statistics
import subprocess
import sys
import time

NODES = ["plant", "observer", "controller"]


def node_pids(launcher):
    """The node processes started by `launcher`: {name: pid}."""
    found = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                args = f.read().split(b"\0")
        except OSError:
            continue
        if ppid == launcher and b"node" in args:
            i = args.index(b"node")
            found[args[i + 1].decode()] = int(pid)
    return found


def one(etcnet, clock, delay, victim, peer_timeout_ms):
    args = [etcnet, "run", "--no-baseline", "--clock", clock, "--peer-timeout-ms", str(peer_timeout_ms)]
    if clock == "realtime":
        args += ["--period-ms", "2", "--set", "steps=100000"]
    else:
        args += ["--set", "steps=100000000"]
    launcher = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    pids = {}
    while time.monotonic() - start < delay or len(pids) < 3:
        pids = node_pids(launcher.pid)
        if time.monotonic() - start > 30:
            launcher.kill()
            raise SystemExit("the nodes did not start within 30 s")
        time.sleep(0.001)
    killed_at = time.monotonic()
    os.kill(pids[victim], signal.SIGKILL)
    try:
        out, err = launcher.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        launcher.kill()
        out, err = launcher.communicate()
        print(f"the run did not end within 60 s of the kill of {victim}; its log ends:\n{err[-3000:]}")
        return 60.0, None, False, [], list(pids.values())
    took = time.monotonic() - killed_at
    run_id = re.search(r"run (r[0-9a-f-]+)", out + err)
    left = []
    if run_id:
        left = [f for f in os.listdir("/dev/shm") if f.startswith(f"etcnet_{run_id.group(1)}_")]
    alive = [p for p in pids.values() if os.path.exists(f"/proc/{p}") and open(f"/proc/{p}/stat").read().split()[2] != "Z"]
    named = f"{victim}-node failed" in (out + err) or f"{victim} failed" in (out + err)
    return took, launcher.returncode, named, left, alive


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--etcnet", default="target/release/etcnet")
    ap.add_argument("--peer-timeout-ms", type=int, default=1000)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    times, bad = [], 0
    for i in range(a.runs):
        clock = ["lockstep", "realtime"][i % 2]
        delay, victim = rng.uniform(0.0, 1.5), rng.choice(NODES)
        took, code, named, left, alive = one(a.etcnet, clock, delay, victim, a.peer_timeout_ms)
        ok = code == 1 and named and not left and not alive and took <= 1.5
        bad += not ok
        times.append(took)
        print(f"{i + 1:3} {clock:9} kill {victim:10} at {delay:4.2f} s: launcher exit {code} after {took:.3f} s"
              f"{'' if named else ', victim not named'}{f', left {left}' if left else ''}"
              f"{f', alive {alive}' if alive else ''}{'' if ok else '  <-- FAIL'}")
    print(f"kill -> launcher exit: median {statistics.median(times):.3f} s, max {max(times):.3f} s; "
          f"{a.runs - bad}/{a.runs} runs as promised (exit 1, victim named, nothing left, <= 1.5 s)")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
