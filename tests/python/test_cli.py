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
    assert listed == {"train", "eval", "export", "replay", "sweep", "bench", "bench-remote", "bench-learner", "bench-record"}
