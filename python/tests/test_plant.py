"""A plant written in Python served to the project's observer and controller nodes."""

import json
import os
import pathlib
import re
import signal
import socket
import threading
import time
import subprocess

import numpy as np
import pytest

import etcnet
from plants import DampedPendulum, PaperPlant


def leftovers(run_id):
    """What run `run_id` left in shared memory and the runtime directory."""
    runtime = pathlib.Path(os.environ.get("ETCNET_RUNTIME_DIR", f"/tmp/etcnet-{os.geteuid()}"))
    found = [p for p in pathlib.Path("/dev/shm").iterdir() if run_id in p.name]
    if runtime.exists():
        found += [p for p in runtime.rglob("*") if run_id in str(p)]
    return found


class Peers:
    """The observer and controller nodes of run `run_id`, started by hand (`etcnet node`)."""

    def __init__(self, binary, scenario, run_id, out, extra=()):
        """``extra``: more flags for both nodes, or a dict of them per node."""
        out.mkdir(parents=True, exist_ok=True)
        flags = extra if isinstance(extra, dict) else {"observer": extra, "controller": extra}
        path = out / "scenario.toml"
        path.write_text(scenario.toml())
        self.procs = {
            node: subprocess.Popen(
                [str(binary), "node", node, "--scenario", str(path), "--run-id", run_id, "--out", str(out), *flags[node]],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            )
            for node in ["observer", "controller"]
        }

    def wait(self):
        """Each node's exit code and stderr."""
        return {n: (p.wait(timeout=60), p.stderr.read()) for n, p in self.procs.items()}


def served(binary, tmp_path, run_id, plant, scenario, **kw):
    out = tmp_path / "out"
    peers = Peers(binary, scenario, run_id, out, kw.pop("extra", ()))
    try:
        report = etcnet.serve_plant(plant, scenario, run_id=run_id, out=out, **kw)
    finally:
        ends = peers.wait()
    return report, ends, out


def summary(cli, out):
    path = out / "summary.json"
    cli("report", out, "--summary", path)
    return json.loads(path.read_text())


def test_the_paper_s_plant_in_numpy_gives_the_built_in_plant_s_run_bit_for_bit(etcnet_bin, cli, tmp_path, run_id):
    s = etcnet.scenario("paper_kmax", {"steps": 400})
    plant = PaperPlant(s)
    report, ends, out = served(etcnet_bin, tmp_path, run_id, plant, s)
    assert {n: e[0] for n, e in ends.items()} == {"observer": 0, "controller": 0}
    assert report["steps"] == 400 and report.get("error") is None
    assert plant.steps == list(range(399)), "step(k, u) for k = 0..K-2: u(K-1) ends the run"
    got = summary(cli, out)
    want = etcnet.sim(s)
    assert (got["events"], got["mste"]) == (want.events, want.mste)
    assert got["mste"].hex() == want.mste.hex()
    assert [l["sent"] for l in got["links"]] == [l["sent"] for l in want.links]
    assert leftovers(run_id) == []


def test_a_damped_pendulum_is_tracked_by_the_service_pair(etcnet_bin, cli, tmp_path, run_id):
    s = etcnet.scenario("paper_kmax")
    report, ends, out = served(etcnet_bin, tmp_path, run_id, DampedPendulum(), s)
    assert [e[0] for e in ends.values()] == [0, 0]
    got = summary(cli, out)
    yd = etcnet.sim(s, baseline=False).trace["yd"]
    # Tracked: the mean squared tracking error is a few per cent of the reference's mean square
    # (an untracked output, y = 0, would make them equal), and the trigger saved frames.
    assert got["mste"] < 0.05 * float(np.mean(yd * yd)), got["mste"]
    assert got["events"] < 0.6 * s.steps
    assert got.get("warning") is None


class Raises:
    def __init__(self, at):
        self.at, self.y = at, 0.0

    def output(self):
        return self.y

    def step(self, k, u):
        if k == self.at:
            raise ValueError(f"the rig stalled at {k}")
        self.y = 0.5 * self.y + 0.1 * u


class Returns(Raises):
    def __init__(self, at, value):
        super().__init__(at)
        self.value, self.k = value, 0

    def output(self):
        return self.value if self.k == self.at else self.y

    def step(self, k, u):
        self.k = k + 1
        self.y = 0.5 * self.y + 0.1 * u


@pytest.mark.parametrize(
    "plant, exception, words",
    [
        (Raises(7), ValueError, "the rig stalled at 7"),
        (Returns(5, float("nan")), TypeError, "Returns.output() returned nan, not a finite float"),
        (Returns(5, "0.3"), TypeError, "Returns.output() returned '0.3' (str), not a finite float"),
    ],
)
def test_a_failing_plant_fails_the_run_naming_the_plant_and_the_step(
    etcnet_bin, tmp_path, run_id, plant, exception, words
):
    s = etcnet.scenario("paper_kmax", {"steps": 100})
    with pytest.raises(exception, match=words.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")) as e:
        served(etcnet_bin, tmp_path, run_id, plant, s)
    step = 7 if isinstance(plant, Raises) and not isinstance(plant, Returns) else 5
    notes = "\n".join(getattr(e.value, "__notes__", []))
    assert f"the plant node ({type(plant).__name__}) stopped" in notes
    assert f"at step {step}" in notes
    assert leftovers(run_id) == []


def test_the_peers_of_a_failed_plant_exit_naming_it(etcnet_bin, tmp_path, run_id):
    s = etcnet.scenario("paper_kmax", {"steps": 100})
    out = tmp_path / "out"
    peers = Peers(etcnet_bin, s, run_id, out)
    with pytest.raises(ValueError):
        etcnet.serve_plant(Raises(3), s, run_id=run_id, out=out)
    ends = peers.wait()
    # Both exit 1 at once, on the plant's last word: the observer names the plant and its
    # failure, and the controller the observer's end with the plant's failure in it.
    assert [code for code, _ in ends.values()] == [1, 1]
    assert "plant-node ended: it failed: the plant model failed at step 3" in ends["observer"][1]
    assert "observer-node ended: it failed: plant-node ended: it failed: the plant model failed at step 3" in ends["controller"][1]
    assert leftovers(run_id) == []


def test_bad_arguments_are_exceptions_naming_them(run_id):
    s = etcnet.scenario("paper_kmax", {"steps": 10})
    with pytest.raises(TypeError, match="no method output"):
        etcnet.serve_plant(object(), s, run_id=run_id)
    with pytest.raises(ValueError, match="clock: unknown clock `fast`"):
        etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, clock="fast")
    with pytest.raises(ValueError, match="transport: unknown transport"):
        etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, transport="udp")
    with pytest.raises(etcnet.ScenarioError, match="unknown scenario"):
        etcnet.serve_plant(DampedPendulum(), "nope", run_id=run_id)
    if "zenoh" in etcnet.TRANSPORTS:
        with pytest.raises(ValueError, match="no-such-endpoint"):
            etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, transport="zenoh", listen="no-such-endpoint")
    else:
        with pytest.raises(ValueError, match="zenoh is not in this build"):
            etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, transport="zenoh")
    with pytest.raises(ValueError, match="period-ms"):
        etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, clock="realtime", period_ms=-1)
    with pytest.raises(ValueError, match="run id|run_id"):
        etcnet.serve_plant(DampedPendulum(), s, run_id="bad/id")
    with pytest.raises(TypeError, match="run_id"):
        etcnet.serve_plant(DampedPendulum(), s, run_id=3)


JOIN = re.compile(r'etcnet\.serve_plant\(plant, "([^"]+)", run_id="([^"]+)", out="([^"]+)"')


class ExternalRun:
    """`etcnet run --plant external ...`, and where its plant is to join (read off its stderr)."""

    def __init__(self, binary, tmp_path, *args):
        self.summary = tmp_path / "run.json"
        self.p = subprocess.Popen(
            [str(binary), "run", "--plant", "external", "--summary", str(self.summary), *map(str, args)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.stderr = ""
        for line in self.p.stderr:
            self.stderr += line
            m = JOIN.search(line)
            if m:
                self.scenario, self.run_id, self.out = m.groups()
                return
        raise AssertionError(f"etcnet run never said where to join:\n{self.stderr}")

    def wait(self):
        out, err = self.p.communicate(timeout=120)
        self.stderr += err
        return self.p.returncode, out


def test_etcnet_run_plant_external_waits_for_a_python_plant(etcnet_bin, run_id, tmp_path):
    s = etcnet.scenario("paper_kmax", {"steps": 300})
    path = tmp_path / "s.toml"
    path.write_text(s.toml())
    run = ExternalRun(etcnet_bin, tmp_path, "--scenario", path)
    report = etcnet.serve_plant(PaperPlant(s), run.scenario, run_id=run.run_id, out=run.out)
    code, table = run.wait()
    assert code == 0, run.stderr
    got = json.loads(run.summary.read_text())
    want = etcnet.sim(s, baseline=False)
    assert (got["events"], got["mste"]) == (want.events, want.mste)
    assert got["run_id"] == run.run_id and report["steps"] == 300
    assert "time_triggered" not in got or got["time_triggered"] is None
    assert "events" in table and leftovers(run.run_id) == []


def test_etcnet_run_plant_external_names_a_failed_python_plant(etcnet_bin, tmp_path):
    s = etcnet.scenario("paper_kmax", {"steps": 100})
    path = tmp_path / "s.toml"
    path.write_text(s.toml())
    run = ExternalRun(etcnet_bin, tmp_path, "--scenario", path)
    with pytest.raises(ValueError, match="the rig stalled at 6"):
        etcnet.serve_plant(Raises(6), run.scenario, run_id=run.run_id, out=run.out)
    code, _ = run.wait()
    assert code == 1
    assert "error: plant-node failed" in run.stderr, run.stderr
    assert "the plant model failed at step 6: Raises.step(6, " in run.stderr, run.stderr
    assert leftovers(run.run_id) == []


def test_a_python_plant_in_real_time(etcnet_bin, tmp_path, run_id):
    s = etcnet.scenario("paper_kmax", {"steps": 200})
    plant = DampedPendulum()
    extra = ["--clock", "realtime", "--period-ms", "5"]
    report, ends, out = served(etcnet_bin, tmp_path, run_id, plant, s, clock="realtime", period_ms=5, extra=extra)
    assert [e[0] for e in ends.values()] == [0, 0], ends
    # The plant is the sampling clock: 200 instants, each sampled or (woken late) skipped.
    assert report["steps"] == 200
    assert report["lateness_ns"] or report["skipped_steps"] >= 0
    assert leftovers(run_id) == []


def test_ctrl_c_stops_a_plant_waiting_for_its_peers(run_id):
    s = etcnet.scenario("paper_kmax", {"steps": 10})

    class Stopped(Exception):
        pass

    def handler(signum, frame):
        raise Stopped()

    old = signal.signal(signal.SIGINT, handler)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT))
    start = time.perf_counter()
    try:
        timer.start()
        # Nobody comes: without the signal it would wait the whole connect timeout.
        with pytest.raises(Stopped):
            etcnet.serve_plant(DampedPendulum(), s, run_id=run_id, connect_timeout_ms=60_000)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, old)
    assert time.perf_counter() - start < 20
    assert leftovers(run_id) == []


def free_endpoints(n):
    """n loopback TCP endpoints on ports the kernel gave (free when this returns)."""
    socks = [socket.socket() for _ in range(n)]
    for sock in socks:
        sock.bind(("127.0.0.1", 0))
    ports = [sock.getsockname()[1] for sock in socks]
    for sock in socks:
        sock.close()
    return [f"tcp/127.0.0.1:{p}" for p in ports]


def zenoh_or_skip():
    if "zenoh" not in etcnet.TRANSPORTS:
        message = 'this build of the package has no Zenoh (MATURIN_PEP517_ARGS="--features zenoh" pip install ./python)'
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)


def test_the_paper_s_plant_over_zenoh_gives_the_iceoryx2_run_bit_for_bit(etcnet_bin, cli, tmp_path, run_id):
    zenoh_or_skip()
    s = etcnet.scenario("paper_kmax", {"steps": 400})
    plant_at, observer_at, controller_at = free_endpoints(3)
    zenoh = ["--transport", "zenoh"]
    extra = {
        "observer": [*zenoh, "--listen", observer_at, "--connect", plant_at, "--connect", controller_at],
        "controller": [*zenoh, "--listen", controller_at, "--connect", plant_at, "--connect", observer_at],
    }
    plant = PaperPlant(s)
    report, ends, out = served(
        etcnet_bin, tmp_path, run_id, plant, s,
        transport="zenoh", listen=plant_at, connect=[observer_at, controller_at], extra=extra,
    )
    assert {n: e[0] for n, e in ends.items()} == {"observer": 0, "controller": 0}, ends
    assert report["steps"] == 400 and report.get("error") is None
    assert plant.steps == list(range(399))
    got = summary(cli, out)
    # The iceoryx2 run is etcnet.sim's to the bit (the test above): so is this one.
    want = etcnet.sim(s)
    assert (got["events"], got["mste"].hex()) == (want.events, want.mste.hex())
    assert [l["sent"] for l in got["links"]] == [l["sent"] for l in want.links]
    assert leftovers(run_id) == []


def test_a_failing_plant_over_zenoh_fails_the_run_naming_the_plant_and_its_peers_exit(etcnet_bin, tmp_path, run_id):
    zenoh_or_skip()
    s = etcnet.scenario("paper_kmax", {"steps": 100})
    plant_at, observer_at, controller_at = free_endpoints(3)
    zenoh = ["--transport", "zenoh", "--peer-timeout-ms", "1000"]
    extra = {
        "observer": [*zenoh, "--listen", observer_at, "--connect", plant_at, "--connect", controller_at],
        "controller": [*zenoh, "--listen", controller_at, "--connect", plant_at, "--connect", observer_at],
    }
    out = tmp_path / "out"
    peers = Peers(etcnet_bin, s, run_id, out, extra)
    with pytest.raises(ValueError, match="the rig stalled at 3") as e:
        etcnet.serve_plant(Raises(3), s, run_id=run_id, out=out, transport="zenoh",
                           listen=plant_at, connect=[observer_at, controller_at])
    ends = peers.wait()
    notes = "\n".join(getattr(e.value, "__notes__", []))
    assert "the plant node (Raises) stopped" in notes and "at step 3" in notes
    assert [code for code, _ in ends.values()] == [1, 1], ends
    assert "plant-node" in ends["observer"][1], ends["observer"][1]
