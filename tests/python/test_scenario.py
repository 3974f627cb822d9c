"""corral.Scenario: loading, overrides, dict view, and the same errors as Rust."""

import pytest

import corral
from conftest import SCENARIOS


def test_every_shipped_scenario_loads():
    files = sorted(SCENARIOS.glob("*.toml"))
    assert len(files) >= 6
    for f in files:
        s = corral.Scenario.from_file(f)
        assert s.id.endswith("_v1"), f


def test_overrides_apply_and_leave_the_original_alone():
    s = corral.Scenario.from_file(SCENARIOS / "paper-sim.toml")
    t = s.replace(**{"arena.obstacles.count": 5, "robots.runner.max_speed": 1.5})
    assert t.to_dict()["arena"]["obstacles"]["count"] == 5
    assert t.to_dict()["robots"]["runner"]["max_speed"] == 1.5
    assert s.to_dict()["arena"]["obstacles"]["count"] == 20
    u = corral.Scenario.from_file(SCENARIOS / "paper-sim.toml", **{"arena.obstacles.count": 5})
    assert u.to_dict()["arena"]["obstacles"] == t.to_dict()["arena"]["obstacles"]


def test_dict_view_and_toml_round_trip():
    s = corral.Scenario.from_file(SCENARIOS / "indoor.toml")
    d = s.to_dict()
    assert d["id"] == "indoor_v1" and d["robots"]["catcher"]["count"] == 3
    assert corral.Scenario.from_toml(s.to_toml()) == s
    assert dict(s.counts) == {"catcher": 3, "observer": 2, "communication": 1, "runner": 2}


def test_unknown_key_error_names_file_key_and_reason():
    with pytest.raises(corral.ScenarioError) as e:
        corral.Scenario.from_toml("[robots.catcher]\nmax_spead = 1.0\n", source="mine.toml")
    assert e.value.file == "mine.toml"
    assert e.value.key == "robots.catcher.max_spead"
    assert "unknown field" in e.value.reason
    assert isinstance(e.value, ValueError)


def test_override_typo_and_bad_value_are_errors():
    s = corral.Scenario.from_file(SCENARIOS / "smoke-2v1.toml")
    with pytest.raises(corral.ScenarioError, match="widht"):
        s.replace(**{"arena.widht": 3.0})
    with pytest.raises(corral.ScenarioError) as e:
        s.replace(**{"robots.runner.max_speed": -2.0})
    assert e.value.key == "robots.runner.max_speed"
    with pytest.raises(TypeError, match="arena.width"):
        s.replace(**{"arena.width": object()})


def test_python_errors_match_the_rust_messages():
    with pytest.raises(corral.ScenarioError) as e:
        corral.Scenario.from_toml("[arena]\nwidth = \"wide\"\n", source="t.toml")
    assert str(e.value) == f"t.toml: `{e.value.key}`: {e.value.reason}"
    assert e.value.key == "arena.width"


def test_missing_file_is_an_error():
    with pytest.raises(corral.ScenarioError, match="cannot read"):
        corral.Scenario.from_file(SCENARIOS / "nope.toml")


def test_categories_are_in_bit_order():
    assert corral.categories() == [
        "wall", "static_obstacle", "moving_obstacle", "catcher", "observer", "communication", "runner",
    ]
