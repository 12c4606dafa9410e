"""etcnet from Python, notebook style (docs/PYTHON.md): simulate the paper's scheme, plot the
tracking, sweep the trigger, and let the project's observer and controller nodes control a
damped pendulum written in Python.

    pip install ./python matplotlib
    python3 examples/python_notebook.py OUT_DIR      # writes OUT_DIR/tracking.png, pareto.png

The served-plant cell needs the etcnet binary (cargo build; ETCNET_BIN=target/debug/etcnet) and
is skipped without it.
"""

import math
import os
import shutil
import subprocess
import sys
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import etcnet  # noqa: E402

out = sys.argv[1] if len(sys.argv) > 1 else "python-example"
os.makedirs(out, exist_ok=True)

# %% A scenario: a shipped one with overrides, as `--set` takes them.
s = etcnet.scenario("paper_kmax", {"steps": 3000})
print(s, "trigger:", s.to_dict()["trigger"])

# %% The scheme in this process (networked pattern), against its time-triggered baseline.
r = etcnet.sim(s)
print(f"events {r.events} of {r.steps} ({100 * r.trigger_rate:.1f} %), MSTE {r.mste:.6f};"
      f" time-triggered MSTE {r.baseline.mste:.6f}")

# %% Plot the tracking and the events.
t = r.trace
fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
top.plot(t["k"], t["yd"], label="y_d (reference)", lw=1.2)
top.plot(t["k"], t["y"], label="y (plant output)", lw=1.0)
top.plot(t["k"], t["xhat1"], "--", label="x̂1 (observer)", lw=0.8)
top.set_ylabel("output")
top.legend(loc="upper right")
events = t["k"][t["event"]]
bottom.plot(t["k"], t["z1"], lw=0.8, label="z1 = y - y_d")
bottom.plot(events, np.full(len(events), 1.15 * t["z1"].min()), "|", ms=6, label=f"events ({len(events)})")
bottom.set_xlabel("step k")
bottom.set_ylabel("tracking error")
bottom.legend(loc="upper right")
fig.suptitle(f"{s.name}: {r.events} events in {r.steps} steps, MSTE {r.mste:.5f}")
fig.tight_layout()
fig.savefig(os.path.join(out, "tracking.png"), dpi=110)
print("wrote", os.path.join(out, "tracking.png"))

# %% A sweep of the trigger's gain and kmax: the trade-off of frames against tracking.
sw = etcnet.sweep("paper", {"trigger.gamma": [0.5, 1, 2.85, 5], "trigger.kmax": [2, 3, 5]},
                  overrides={"steps": 1500}, pattern="networked")
fig, ax = plt.subplots(figsize=(6, 4))
ok = ~sw["diverged"]
ax.scatter(sw["trigger_rate"][ok], sw["mste"][ok], c=np.where(sw["pareto"][ok], "C3", "C0"))
for rate, mste, g, k in zip(sw["trigger_rate"], sw["mste"], sw["trigger.gamma"], sw["trigger.kmax"]):
    ax.annotate(f"Γ={g}, kmax={k}", (rate, mste), fontsize=6)
ax.set_xlabel("trigger rate")
ax.set_ylabel("MSTE")
ax.set_yscale("log")
ax.set_title("sweep: red on the Pareto front")
fig.tight_layout()
fig.savefig(os.path.join(out, "pareto.png"), dpi=110)
print("wrote", os.path.join(out, "pareto.png"))


# %% A plant of your own, controlled by the project's observer and controller nodes.
class DampedPendulum:
    """x1(k+1) = 0.3 sin(x1) + 0.6 x2,  x2(k+1) = -0.3 sin(x1) + 0.5 x2 + u + 0.1 sin(u)."""

    def __init__(self):
        self.x = [0.0, 0.0]

    def output(self):
        return self.x[0]

    def state(self):
        return self.x

    def step(self, k, u):
        x1, x2 = self.x
        self.x = [0.3 * math.sin(x1) + 0.6 * x2, -0.3 * math.sin(x1) + 0.5 * x2 + u + 0.1 * math.sin(u)]


binary = os.environ.get("ETCNET_BIN") or shutil.which("etcnet")
if binary:
    with tempfile.TemporaryDirectory(prefix="etcnet-pendulum-") as run_dir:
        scenario_file = os.path.join(run_dir, "scenario.toml")
        with open(scenario_file, "w") as f:
            f.write(s.toml())
        run_id = f"pendulum{os.getpid()}"
        peers = [subprocess.Popen([binary, "node", node, "--scenario", scenario_file, "--run-id", run_id,
                                   "--out", run_dir], stderr=subprocess.DEVNULL) for node in ("observer", "controller")]
        report = etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, out=run_dir)
        print("pendulum: the plant node did", report["steps"], "steps; peers exited", [p.wait() for p in peers])
        print(subprocess.run([binary, "report", run_dir], capture_output=True, text=True).stdout)
else:
    print("no etcnet binary (set ETCNET_BIN): the served-plant cell is skipped")
