"""``etcnet.run``: the three processes launched by the project's own ``etcnet run``, the summary
it writes returned as a dict. The launcher, the nodes and the transport are the CLI's; this
module only starts it and reads what it writes."""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import tempfile

from etcnet import _etcnet


class RunError(RuntimeError):
    """A run that failed (a node failed, diverged or was stopped): the CLI's message, with the
    summary it wrote (``.summary``, or None) and its stderr (``.stderr``)."""

    def __init__(self, message, summary=None, stderr=""):
        super().__init__(message)
        self.summary = summary
        self.stderr = stderr


def binary(program=None):
    """The ``etcnet`` binary: ``program``, else $ETCNET_BIN, else ``etcnet`` on PATH."""
    given = program or os.environ.get("ETCNET_BIN")
    if given:
        path = pathlib.Path(given)
        if not path.is_file():
            raise FileNotFoundError(f"program: no etcnet binary at {path}")
        return path
    found = shutil.which("etcnet")
    if found is None:
        raise FileNotFoundError(
            "the etcnet binary is not on PATH: install it (cargo install --path .) or set ETCNET_BIN"
        )
    return pathlib.Path(found)


def _scenario_file(scenario, overrides, directory):
    s = scenario if isinstance(scenario, _etcnet.Scenario) else _etcnet.scenario(scenario, overrides)
    if overrides and isinstance(scenario, _etcnet.Scenario):
        s = scenario.replace(overrides)
    path = pathlib.Path(directory) / "scenario.toml"
    path.write_text(s.toml())
    return path


def _flag(name, value):
    return [f"--{name.replace('_', '-')}", str(value)]


def _wait(p, grace_s=30):
    """Waits for the CLI; on Ctrl-C it is asked to stop (SIGINT, as at a terminal) and waited for,
    then the KeyboardInterrupt goes on."""
    try:
        return p.communicate()
    except KeyboardInterrupt:
        p.send_signal(signal.SIGINT)
        try:
            p.communicate(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.communicate()
        raise


def run(
    scenario="paper_kmax",
    overrides=None,
    *,
    clock="lockstep",
    period_ms=None,
    transport="iceoryx2",
    timeout_s=None,
    baseline=True,
    trace=False,
    record=None,
    args=(),
    program=None,
):
    """Runs the plant, observer and controller as three processes (``etcnet run``) and returns
    what ``etcnet run --summary`` writes, as a dict; with ``trace=True`` its ``"trace"`` is the
    joined trace as numpy arrays. ``record`` names an MCAP file to record into; ``args`` are more
    ``etcnet run`` flags as strings. Raises ScenarioError for a bad scenario, ValueError for a bad
    flag (exit 2), RunError for a run that failed."""
    exe = binary(program)
    with tempfile.TemporaryDirectory(prefix="etcnet-run-") as d:
        cmd = [str(exe), "run", "--scenario", str(_scenario_file(scenario, overrides, d))]
        cmd += _flag("clock", clock) + _flag("transport", transport)
        if period_ms is not None:
            cmd += _flag("period_ms", period_ms)
        if timeout_s is not None:
            cmd += _flag("timeout_s", timeout_s)
        if not baseline:
            cmd.append("--no-baseline")
        if record is not None:
            cmd += ["--record", str(record)]
        summary_path = pathlib.Path(d) / "summary.json"
        trace_path = pathlib.Path(d) / "trace.csv"
        cmd += ["--summary", str(summary_path)]
        if trace:
            cmd += ["--trace", str(trace_path)]
        cmd += [str(a) for a in args]
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _, err = _wait(p)
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
        if p.returncode == 2:
            raise ValueError(_last_error(err))
        if p.returncode != 0:
            raise RunError(_last_error(err), summary, err)
        if summary is None:
            raise RunError("etcnet run wrote no summary", None, err)
        if trace:
            summary["trace"] = _etcnet.read_trace(trace_path)
        return summary


def _last_error(stderr):
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error") or "ERROR" in line]
    return (errors or lines or ["etcnet run failed"])[-1]
