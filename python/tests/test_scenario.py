import math

import pytest

import etcnet


def test_the_shipped_scenarios_load_and_overrides_apply():
    assert "paper" in etcnet.scenarios()
    s = etcnet.scenario("paper", {"trigger.kmax": 3, "steps": 500})
    assert (s.name, s.n, s.steps) == ("paper", 2, 500)
    d = s.to_dict()
    assert d["steps"] == 500
    assert d["trigger"]["kmax"] == 3
    # Every default is written out, as `etcnet scenario show` resolves it.
    assert "gamma_term" in d["trigger"]
    assert etcnet.scenario("paper").to_dict()["steps"] == 3000


def test_none_removes_an_optional_key_and_a_string_is_read_as_the_command_line_reads_it():
    s = etcnet.scenario("paper_kmax", {"trigger.kmax": None})
    assert "kmax" not in s.to_dict()["trigger"]
    # `--set steps=700` and {"steps": "700"} are the same override.
    assert etcnet.scenario("paper", {"steps": "700"}).steps == 700
    assert etcnet.scenario("paper", {"trigger.mode": "time"}).to_dict()["trigger"]["mode"] == "time"


def test_a_float_override_keeps_its_bits():
    gamma = 0.1 + 0.2
    s = etcnet.scenario("paper", {"trigger.gamma": gamma})
    assert s.to_dict()["trigger"]["gamma"] == gamma


def test_toml_loads_back_to_the_same_scenario(tmp_path):
    s = etcnet.scenario("third_order", {"steps": 42, "trigger.kmax": 5})
    path = tmp_path / "mine.toml"
    path.write_text(s.toml())
    back = etcnet.scenario(path)
    assert back == s
    assert back.to_dict() == s.to_dict()
    assert s.replace({"steps": 43}).steps == 43


@pytest.mark.parametrize(
    "overrides, key, words",
    [
        ({"trigger.kmax": "abc"}, "trigger.kmax", "expected u64"),
        ({"steps": 0}, "steps", "must be in"),
        ({"trigger.nope": 1}, "trigger.nope", "unknown field `nope`"),
        ({"trigger.gamma": math.nan}, "trigger.gamma", ""),
        ({"plant.x0": [1e7, 0.0]}, "plant.x0[0]", "must be in [-1e6, 1e6]"),
        ({"reference.sine.9.amplitude": 1.0}, "reference.sine.9.amplitude", "not an index"),
    ],
)
def test_a_bad_value_or_key_is_a_scenario_error_naming_the_key(overrides, key, words):
    with pytest.raises(etcnet.ScenarioError) as e:
        etcnet.scenario("paper", overrides)
    assert e.value.key == key
    assert key in str(e.value)
    assert words in str(e.value)
    # It is a ValueError too, as bad values are in Python.
    assert isinstance(e.value, ValueError)


def test_a_missing_file_or_unknown_name_is_a_scenario_error(tmp_path):
    with pytest.raises(etcnet.ScenarioError, match="cannot read scenario file .*missing.toml"):
        etcnet.scenario(tmp_path / "missing.toml")
    with pytest.raises(etcnet.ScenarioError, match="unknown scenario `nope`.*paper"):
        etcnet.scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text("steps = [")
    with pytest.raises(etcnet.ScenarioError, match="not valid TOML"):
        etcnet.scenario(bad)


def test_wrong_types_are_type_errors_naming_the_argument():
    with pytest.raises(TypeError, match="name_or_path"):
        etcnet.scenario(3)
    with pytest.raises(TypeError, match="dotted str"):
        etcnet.scenario("paper", {3: 1})
    with pytest.raises(TypeError, match="`steps`.*got object"):
        etcnet.scenario("paper", {"steps": object()})
    with pytest.raises(TypeError):
        etcnet.scenario("paper", [("steps", 3)])
    with pytest.raises(etcnet.ScenarioError, match="steps.*out of range"):
        etcnet.scenario("paper", {"steps": 2**70})
