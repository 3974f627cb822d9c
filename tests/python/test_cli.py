"""The ``corral`` console script."""

import json
import subprocess
import sys

from conftest import SCENARIOS


def test_bench_prints_one_json_object_with_both_figures():
    out = subprocess.run(
        [sys.executable, "-m", "corral.cli", "bench", "--scenario", str(SCENARIOS / "smoke-all.toml"),
         "--envs", "4", "--steps", "20", "--threads", "1", "--repeats", "1", "--json"],
        capture_output=True, text=True, check=True,
    )
    report = json.loads(out.stdout)
    for key in ("env_steps_per_s", "rust_env_steps_per_s", "python_over_rust", "copy_env_steps_per_s"):
        assert report[key] > 0, key


def test_bad_scenario_is_a_clear_error():
    out = subprocess.run(
        [sys.executable, "-m", "corral.cli", "bench", "--scenario", "nope.toml", "--steps", "1"],
        capture_output=True, text=True,
    )
    assert out.returncode == 2 and "nope.toml" in out.stderr


def test_help_lists_the_subcommands():
    out = subprocess.run([sys.executable, "-m", "corral.cli", "--help"], capture_output=True, text=True, check=True)
    listed = set(out.stdout.split("{", 1)[1].split("}", 1)[0].split(","))
    assert listed == {"train", "eval", "export", "replay", "sweep", "ablate", "router", "repro", "bench", "bench-remote",
                      "bench-learner", "bench-record"}


def test_bench_learner_times_the_config_scenario_with_its_overrides(tmp_path, monkeypatch):
    from corral import cli
    from corral.learner import bench as learner_bench

    (tmp_path / "c.toml").write_text(
        f'scenario = "{(SCENARIOS / "smoke-all.toml").as_posix()}"\nnum_envs = 3\nnum_steps = 5\n'
        '[overrides]\n"comms.max_runner_entries" = 1\n"episode.max_steps" = 77\n'
        '[learner]\nhidden = 16\n'
    )
    seen = {}

    def fake_run(scenario, **kw):
        seen["scenario"], seen["kw"] = scenario, kw
        return {"ok": True}

    monkeypatch.setattr(learner_bench, "run", fake_run)
    assert cli.main(["bench-learner", "--config", str(tmp_path / "c.toml"), "--json"]) == 0
    sc = seen["scenario"]
    assert sc.to_dict()["comms"]["max_runner_entries"] == 1 and sc.to_dict()["episode"]["max_steps"] == 77
    assert seen["kw"]["num_envs"] == 3 and seen["kw"]["num_steps"] == 5 and seen["kw"]["hidden"] == 16
    # A --scenario given on the command line is timed as it is.
    assert cli.main(["bench-learner", "--config", str(tmp_path / "c.toml"), "--scenario",
                     str(SCENARIOS / "smoke-2v1.toml"), "--json"]) == 0
    assert seen["scenario"] == str(SCENARIOS / "smoke-2v1.toml")
