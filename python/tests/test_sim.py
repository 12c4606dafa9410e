import csv
import json
import math
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import etcnet

FIGURES = ["steps", "events", "trigger_rate", "savings", "mste", "half_mste"]


def cli_summary(cli, tmp_path, pattern, overrides, scenario="paper"):
    out = tmp_path / f"summary-{pattern}.json"
    trace = tmp_path / f"trace-{pattern}.csv"
    sets = [a for k, v in overrides.items() for a in ("--set", f"{k}={v}")]
    cli("sim", "--scenario", scenario, "--pattern", pattern, *sets, "--summary", out, "--trace", trace)
    return json.loads(out.read_text()), trace


@pytest.mark.parametrize("pattern", ["networked", "centralized"])
def test_sim_gives_the_cli_s_summary_to_the_bit(cli, tmp_path, pattern):
    overrides = {"steps": 600, "trigger.kmax": 4}
    want, trace = cli_summary(cli, tmp_path, pattern, overrides)
    got = etcnet.sim(etcnet.scenario("paper", overrides), pattern=pattern)
    assert (got.scenario, got.pattern) == (want["scenario"], want["pattern"])
    for f in FIGURES:
        assert getattr(got, f) == want[f], f
        assert getattr(got.baseline, f) == want["time_triggered"][f], f
    # MSTE equal as bits, not merely as numbers.
    assert got.mste.hex() == float(want["mste"]).hex()
    assert got.links == want.get("links", [])
    assert got.warning == want.get("warning")
    assert got.diverged is None and got.baseline.baseline is None
    # The trace is the CSV trace, column by column, to the bit.
    with open(trace, newline="") as f:
        rows = list(csv.reader(f))
    header, rows = rows[0], rows[1:]
    assert list(got.trace) == header
    for i, name in enumerate(header):
        column = got.trace[name]
        assert len(column) == len(rows) == 600
        if name == "k":
            assert column.dtype == np.uint64
            assert column.tolist() == [int(r[i]) for r in rows]
        elif name == "event":
            assert column.dtype == np.bool_
            assert column.tolist() == [r[i] == "1" for r in rows]
            assert int(column.sum()) == got.events
        else:
            assert column.dtype == np.float64
            assert column.tobytes() == np.array([float(r[i]) for r in rows]).tobytes(), name


def test_the_trace_adds_up_to_the_figures():
    r = etcnet.sim("third_order", baseline=False)
    z1 = r.trace["z1"]
    assert r.baseline is None and r.warning is None
    assert len(z1) == r.steps == etcnet.scenario("third_order").steps
    assert math.isclose(float(np.mean(z1 * z1)), r.mste, rel_tol=1e-12)
    assert sorted(r.trace)[:3] == ["J", "event", "k"]
    assert etcnet.sim("paper", trace=False, baseline=False).trace is None


def test_a_divergence_is_reported_as_the_cli_reports_it(cli, tmp_path):
    out = tmp_path / "diverged.json"
    p = cli("sim", "--pattern", "centralized", "--set", "action.gamma_a=50", "--summary", out, check=False)
    assert p.returncode == 1
    want = json.loads(out.read_text())
    r = etcnet.sim(etcnet.scenario("paper", {"action.gamma_a": 50}), pattern="centralized")
    assert r.diverged == want["diverged"] and r.diverged.startswith("diverged at step ")
    assert r.baseline.diverged == want["time_triggered"]["diverged"]
    assert (r.steps, r.mste) == (want["steps"], want["mste"])
    assert len(r.trace["u"]) == r.steps


def test_bad_arguments_are_exceptions_naming_them():
    with pytest.raises(ValueError, match="pattern: unknown pattern `ring`"):
        etcnet.sim("paper", pattern="ring")
    with pytest.raises(TypeError, match="scenario: expected"):
        etcnet.sim(3.5)
    with pytest.raises(etcnet.ScenarioError, match="unknown scenario"):
        etcnet.sim("no_such")
    with pytest.raises(etcnet.ScenarioError, match="link.event.delay_ms") as e:
        etcnet.sim(etcnet.scenario("paper", {"link.event.delay_ms": 3.0}))
    assert e.value.key == "link.event.delay_ms"
    with pytest.raises(ValueError, match="trace=False"):
        etcnet.sim(etcnet.scenario("paper", {"steps": 100_000_000}))


def test_the_gil_is_released_while_it_runs():
    s = etcnet.scenario("paper", {"steps": 20_000})
    span = {}

    def work():
        span["start"] = time.perf_counter()
        etcnet.sim(s, baseline=False, trace=False)
        span["end"] = time.perf_counter()

    t = threading.Thread(target=work)
    seen = []
    t.start()
    while t.is_alive():
        seen.append(time.perf_counter())
    t.join()
    start, end = span["start"], span["end"]
    middle = [x for x in seen if start + 0.25 * (end - start) < x < end - 0.25 * (end - start)]
    # With the GIL held by the run this thread could not have run at all between those times.
    assert middle, f"no Python ran during the middle half of a {end - start:.3f} s run"


def test_a_signal_handler_s_exception_stops_a_run_in_process():
    class Alarm(Exception):
        pass

    def handler(signum, frame):
        raise Alarm()

    old = signal.signal(signal.SIGALRM, handler)
    long = etcnet.scenario("paper", {"steps": 50_000_000})
    start = time.perf_counter()
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.3)
        with pytest.raises(Alarm):
            etcnet.sim(long, trace=False, baseline=False)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    # 50 million steps take minutes; the run ended at the alarm.
    assert time.perf_counter() - start < 20


def test_ctrl_c_interrupts_a_run_with_keyboard_interrupt():
    code = (
        "import etcnet\n"
        "s = etcnet.scenario('paper', {'steps': 50_000_000})\n"
        "print('running', flush=True)\n"
        "etcnet.sim(s, trace=False, baseline=False)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout.readline() == "running\n"
    start = time.perf_counter()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode != 0
    assert "KeyboardInterrupt" in err
    assert time.perf_counter() - start < 30
