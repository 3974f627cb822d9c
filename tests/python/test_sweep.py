"""`corral sweep`: one run per config, every final team evaluated on the same episodes,
`sweep.json` and `sweep.png`; a finished run is not trained again; bad input before any run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from conftest import write_tiny_config
from corral.cli import main as cli


def write_config(folder: Path, name: str, catchers: int) -> Path:
    return write_tiny_config(folder, name, 64, overrides=f'"robots.catcher.count" = {catchers}')


def test_a_sweep_trains_each_config_evaluates_on_the_same_episodes_and_plots(scenarios, tmp_path, capsys):
    torch.set_num_threads(1)
    configs = [str(write_config(tmp_path, f"size-{n}", n)) for n in (1, 3)]
    out = tmp_path / "sweep"
    assert cli(["sweep", *configs, "--out", str(out), "--episodes", "3", "--total-steps", "32", "--quiet"]) == 0
    report = json.loads((out / "sweep.json").read_text())
    assert report["key"] == "robots.catcher.count" and [r["x"] for r in report["rows"]] == [1, 3]
    assert set(report["provenance"]) >= {"commit", "dirty", "command", "packages", "machine"}
    for row in report["rows"]:
        assert row["env_steps"] == 32  # --total-steps reached every run
        ev = row["eval"]
        assert ev["n"] == 3 and len(ev["values"]) == 3 and ev["horizon"] == 25
        assert all(0 <= v <= 25 for v in ev["values"])
        # The default comparison: the run's untrained networks and greedy, on the same episodes.
        assert list(row["compare"]) == ["untrained", "greedy"]
        assert all(o["n"] == 3 and o["horizon"] == 25 and all(0 <= v <= 25 for v in o["values"])
                   for o in row["compare"].values())
        for o in row["compare"].values():  # the trained team's paired test against each, on the same episodes
            diff = sum(ev["values"]) / 3 - sum(o["values"]) / 3
            assert o["trained_vs"]["paired"]["df"] == 2 and abs(o["trained_vs"]["mean_diff"] - diff) < 1e-9
    assert (out / "sweep.png").stat().st_size > 0 and (out / "sweep_curves.png").stat().st_size > 0
    table = capsys.readouterr().out
    assert "| robots.catcher.count | catch steps mean | SD | n | untrained mean (SD) | paired p | greedy mean (SD) | paired p |" in table
    # Again: the finished runs are taken as they are; the evaluation is the same.
    stamp = {c: (out / Path(c).stem / "checkpoint.pt").stat().st_mtime_ns for c in configs}
    assert cli(["sweep", *configs, "--out", str(out), "--episodes", "3", "--total-steps", "32", "--quiet"]) == 0
    assert stamp == {c: (out / Path(c).stem / "checkpoint.pt").stat().st_mtime_ns for c in configs}
    again = json.loads((out / "sweep.json").read_text())
    assert [r["eval"]["values"] for r in again["rows"]] == [r["eval"]["values"] for r in report["rows"]]
    assert "finished before" in capsys.readouterr().err


@pytest.mark.parametrize("extra,message", [
    (["--key", "robots.catcher.speed"], "--key robots.catcher.speed: not a scenario key"),
    (["--episodes", "1"], "--episodes must be >= 2"),
    (["--compare", "hunter"], "--compare hunter: choose untrained, greedy, pursuit, s2m2, random, learned:PATH or none"),
    (["--compare", "learned:nowhere.pt"], "--compare learned:nowhere.pt: no checkpoint at nowhere.pt"),
    (["--compare", "greedy", "--compare", "greedy"], "--compare names a team twice"),
])
def test_bad_sweep_input_is_one_line_before_any_run(scenarios, tmp_path, capsys, extra, message):
    config = str(write_config(tmp_path, "size-2", 2))
    out = tmp_path / "sweep"
    assert cli(["sweep", config, "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_compare_none_evaluates_the_final_teams_alone_and_a_checkpoint_team_plays_every_size(scenarios, tmp_path):
    torch.set_num_threads(1)
    configs = [str(write_config(tmp_path, f"size-{n}", n)) for n in (2, 3)]
    out = tmp_path / "sweep"
    assert cli(["sweep", *configs, "--out", str(out), "--episodes", "2", "--total-steps", "16", "--quiet",
                "--compare", "none"]) == 0
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert all(r["compare"] == {} and r["eval"]["n"] == 2 for r in rows)
    # The size-2 run's final team as a compared team: at size 2 it is the trained team itself.
    team = f"learned:{out / 'size-2' / 'checkpoint.pt'}"
    assert cli(["sweep", *configs, "--out", str(out), "--episodes", "2", "--quiet", "--compare", team]) == 0
    again = json.loads((out / "sweep.json").read_text())["rows"]
    assert again[0]["compare"][team]["values"] == again[0]["eval"]["values"]
    assert again[1]["compare"][team]["n"] == 2 and again[1]["x"] == 3
