"""sweep, fleet, recordings and run against the CLI's own output."""

import csv
import json

import numpy as np
import pytest

import etcnet


def test_sweep_gives_the_cli_s_sweep_csv(cli, tmp_path):
    grid = {"trigger.gamma": [0, 0.5, 2.85], "trigger.kmax": [3, None]}
    cli(
        "sweep", "--set", "steps=300", "--grid", "trigger.gamma=0,0.5,2.85", "--grid", "trigger.kmax=3,none",
        "--out", tmp_path,
    )
    with open(tmp_path / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = etcnet.sweep("paper", grid, overrides={"steps": 300})
    assert list(got) == list(rows[0])
    assert len(got["mste"]) == len(rows) == 6
    for key in grid:
        assert got[key] == [r[key] for r in rows]
    assert got["events"].tolist() == [int(r["events"]) for r in rows]
    assert got["mste"].tobytes() == np.array([float(r["mste"]) for r in rows]).tobytes()
    assert got["trigger_rate"].tolist() == [float(r["trigger_rate"]) for r in rows]
    for flag in ["diverged", "deadlocked", "pareto"]:
        assert got[flag].tolist() == [r[flag] == "1" for r in rows], flag
    assert got["pareto"].any()


def test_a_bad_grid_is_an_error_naming_it():
    with pytest.raises(TypeError, match="grid: `steps`: expected a list"):
        etcnet.sweep("paper", {"steps": "300"})
    with pytest.raises(etcnet.ScenarioError, match="trigger.kmax=abc"):
        etcnet.sweep("paper", {"trigger.kmax": ["abc"]})
    with pytest.raises(etcnet.ScenarioError, match="no values"):
        etcnet.sweep("paper", {"trigger.kmax": []})
    with pytest.raises(ValueError, match="more than 100000 points"):
        etcnet.sweep("paper", {f"k{i}": list(range(10)) for i in range(6)})


def test_fleet_gives_the_cli_s_summary_with_per_loop_arrays(cli, tmp_path):
    out = tmp_path / "fleet.json"
    vary = ["plant.x0.0=uniform(-0.2,0.2)"]
    cli("fleet", "--loops", "4", "--set", "steps=200", "--set", "medium.capacity=2", "--vary", vary[0], "--seed", "7", "--summary", out)
    want = json.loads(out.read_text())
    got = etcnet.fleet("paper_watch", 4, overrides={"steps": 200, "medium.capacity": 2}, vary=vary, seed=7)
    for key in ["loops", "steps", "events", "mste", "dropped", "delayed", "diverged", "medium", "vary", "capacity"]:
        assert got[key] == want[key], key
    per = got["per_loop"]
    assert per["events"].tolist() == [l["events"] for l in want["per_loop"]]
    assert per["mste"].tolist() == [l["mste"] for l in want["per_loop"]]
    assert per["dropped"].tolist() == [l["medium"]["dropped"] for l in want["per_loop"]]
    assert per["mste"].dtype == np.float64 and len(per["offered"]) == 4
    with pytest.raises(etcnet.ScenarioError, match="vary"):
        etcnet.fleet("paper_watch", 2, vary=["plant.x0.0"])


@pytest.fixture
def recording(cli, tmp_path):
    path = tmp_path / "run.mcap"
    trace = tmp_path / "trace.csv"
    cli("sim", "--pattern", "networked", "--set", "steps=80", "--record", path, "--trace", trace)
    return path, trace


def test_a_recording_reads_as_per_topic_arrays(recording):
    path, trace = recording
    rec = etcnet.read_recording(path)
    assert rec["run"]["clock"] == "lockstep"
    assert etcnet.scenario("paper", {"steps": 80}).to_dict()["steps"] == 80
    outputs = rec["topics"]["/output/observer"]
    y = etcnet.read_trace(trace)["y"]
    assert outputs["k"].tolist() == list(range(80))
    # The frames carry y(k) exactly as the trace has it.
    assert outputs["y"].tobytes() == y.tobytes()
    assert (outputs["received_ns"] >= outputs["sent_ns"]).all()
    events = rec["topics"]["/event/controller"]
    assert events["xhat"].shape == (len(events["k"]), 2)
    assert "/shell/plant" in rec["topics"]


def test_replay_is_bit_for_bit_and_an_override_shows_the_divergence(recording):
    path, _ = recording
    r = etcnet.replay(path, "controller")
    assert r["identical"] and r["first_difference"] is None
    assert r["recorded"] == r["replayed"] > 0
    moved = etcnet.replay(path, "controller", {"action.w0": 0.01})
    control = [d for d in moved["divergence"] if d["channel"] == "control"]
    assert control and control[0]["differing"] > 0


def test_a_bad_recording_path_or_node_is_an_error_naming_it(tmp_path, recording):
    with pytest.raises(OSError, match="missing.mcap"):
        etcnet.read_recording(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="junk.mcap"):
        etcnet.read_recording(junk)
    with pytest.raises(ValueError, match="node: unknown node `sensor`"):
        etcnet.replay(recording[0], "sensor")


def test_run_gives_the_cli_s_summary_and_the_in_process_numbers(etcnet_bin, monkeypatch):
    monkeypatch.setenv("ETCNET_BIN", str(etcnet_bin))
    got = etcnet.run("paper_kmax", {"steps": 200}, trace=True)
    s = etcnet.sim(etcnet.scenario("paper_kmax", {"steps": 200}))
    # Three processes over iceoryx2, lock-step: the in-process run's numbers to the bit.
    assert (got["events"], got["mste"]) == (s.events, s.mste)
    assert got["time_triggered"]["mste"] == s.baseline.mste
    assert got["trace"]["u"].tobytes() == s.trace["u"].tobytes()
    assert got["links"] == [dict(l) for l in got["links"]] and got["clock"] == "lockstep"


def test_run_refuses_a_bad_flag_and_a_missing_binary(etcnet_bin, monkeypatch):
    monkeypatch.setenv("ETCNET_BIN", str(etcnet_bin))
    with pytest.raises(ValueError, match="clock"):
        etcnet.run("paper_kmax", {"steps": 20}, clock="sometimes")
    monkeypatch.setenv("ETCNET_BIN", "/nonexistent/etcnet")
    with pytest.raises(FileNotFoundError, match="program"):
        etcnet.run("paper_kmax", {"steps": 20})
