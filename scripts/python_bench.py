"""The Python package against the CLI, side by side in one run (BENCHMARKS.md, "Python"):

1. etcnet.sim against `etcnet sim` (one process each, the same scenario and pattern, with the
   time-triggered baseline, no trace), alternated, the median of each;
2. a plant written in Python served over iceoryx2 in lock-step against the built-in plant node:
   the plant node's loop time per step (its report's loop_ns / steps), alternated.

    python3 scripts/python_bench.py target/release/etcnet [ROUNDS]
"""

import math
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "python" / "tests"))

import etcnet  # noqa: E402
from plants import PaperPlant  # noqa: E402

binary = sys.argv[1]
rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 5


class FloatPaperPlant:
    """The paper's plant on Python floats (no numpy)."""

    def __init__(self):
        self.x1, self.x2 = 0.0, 0.0

    def output(self):
        return self.x1

    def state(self):
        return (self.x1, self.x2)

    def step(self, k, u):
        x1, x2 = self.x1, self.x2
        d = 0.01 * math.cos(0.01 * k) * math.cos(x1)
        self.x1 = 0.2 * x1 * x1 * x2 / (1.0 + x1 * x1) + 0.5 * x2
        self.x2 = x1 / (1.0 + x1 * x1 + x2 * x2) + u + 0.2 * math.sin(u) + d


def sim_times(steps):
    s = etcnet.scenario("paper_kmax", {"steps": steps})
    cli, py, py_trace = [], [], []
    for _ in range(rounds):
        t = time.perf_counter()
        subprocess.run([binary, "sim", "--scenario", "paper_kmax", "--set", f"steps={steps}", "--pattern", "networked"],
                       check=True, capture_output=True)
        cli.append(time.perf_counter() - t)
        t = time.perf_counter()
        etcnet.sim(s, pattern="networked", trace=False)
        py.append(time.perf_counter() - t)
        t = time.perf_counter()
        etcnet.sim(s, pattern="networked", trace=True)
        py_trace.append(time.perf_counter() - t)
    return statistics.median(cli), statistics.median(py), statistics.median(py_trace)


def plant_step_ns(steps, which, tag):
    s = etcnet.scenario("paper_kmax", {"steps": steps})
    with tempfile.TemporaryDirectory(prefix="etcnet-bench-") as d:
        path = pathlib.Path(d) / "s.toml"
        path.write_text(s.toml())
        run_id = f"pb{os.getpid()}{tag}"
        nodes = ["observer", "controller"] + (["plant"] if which == "builtin" else [])
        procs = [subprocess.Popen([binary, "node", n, "--scenario", str(path), "--run-id", run_id, "--out", d],
                                  stderr=subprocess.DEVNULL) for n in nodes]
        if which == "numpy":
            etcnet.serve_plant(PaperPlant(s), s, run_id=run_id, out=d)
        elif which == "float":
            etcnet.serve_plant(FloatPaperPlant(), s, run_id=run_id, out=d)
        codes = [p.wait(timeout=600) for p in procs]
        assert codes == [0] * len(nodes), codes
        report = etcnet.read_report(pathlib.Path(d) / "plant.report")
        return report["loop_ns"] / report["steps"]


steps = 30_000
cli, py, py_trace = sim_times(steps)
print(f"sim, paper_kmax, {steps} steps, networked, with baseline; median of {rounds}:")
print(f"  etcnet sim (CLI, process)     {cli:.3f} s")
print(f"  etcnet.sim(trace=False)       {py:.3f} s   ratio {py / cli:.3f}")
print(f"  etcnet.sim(trace=True)        {py_trace:.3f} s   ratio {py_trace / cli:.3f}")

steps = 20_000
times = {w: [] for w in ["builtin", "numpy", "float"]}
for r in range(rounds):
    for w in times:
        times[w].append(plant_step_ns(steps, w, f"{w[0]}{r}"))
print(f"plant node loop per lock-step step over iceoryx2, paper_kmax, {steps} steps; median of {rounds}:")
base = statistics.median(times["builtin"])
for w, label in [("builtin", "built-in plant (etcnet node plant)"), ("numpy", "Python plant, numpy state"),
                 ("float", "Python plant, floats")]:
    m = statistics.median(times[w])
    print(f"  {label:36s} {m / 1000:8.1f} us/step   x{m / base:.2f}")
