"""`corral ablate`: configs × seeds, every final team on the same validation episodes,
run-level statistics over the seeds, `ablation.json`, the table and the plots; a finished
run is not trained again; bad input is one line before any run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

from conftest import ROOT, SCENARIOS, write_tiny_config
from corral.cli import main as cli


def write_config(folder: Path, name: str, lr: float) -> Path:
    return write_tiny_config(folder, name, 128, learner=f"lr = {lr}")


def test_an_ablation_trains_configs_by_seeds_and_compares_them_over_the_seeds(scenarios, tmp_path, capsys):
    torch.set_num_threads(1)
    configs = [str(write_config(tmp_path, name, lr)) for name, lr in (("ref", 3e-4), ("fast", 3e-2))]
    out = tmp_path / "ablate"
    args = ["ablate", *configs, "--seeds", "0,1", "--episodes", "3", "--runners", "flee", "--runners", "walk",
            "--horizon", "100", "--out", str(out), "--quiet"]
    assert cli(args) == 0
    report = json.loads((out / "ablation.json").read_text())
    assert list(report["variants"]) == ["ref", "fast"] and report["runners"] == ["flee", "walk"]
    figures = {}
    for name, v in report["variants"].items():
        assert [r["seed"] for r in v["runs"]] == [0, 1]
        weights = []
        for r in v["runs"]:
            assert r["env_steps"] == 128 and Path(r["run"]) == out / name / f"seed-{r['seed']}"
            assert r["curve"], "the run's training curve"
            weights.append(torch.load(Path(r["run"]) / "checkpoint.pt", weights_only=False)["learner"]["actors"])
            for e in r["eval"].values():
                assert e["n"] == 3 and e["horizon"] == 100 and all(0 <= x <= 100 for x in e["values"])
                assert e["mean"] == pytest.approx(np.mean(e["values"]))
        assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0]), "seed changes the run"
        for runner, s in v["summary"].items():  # the run-level figures are the runs' means
            assert s["runs"] == [r["eval"][runner]["mean"] for r in v["runs"]] and s["n"] == 2
        figures[name] = v["summary"]
    for runner in ("flee", "walk"):
        c = report["comparisons"]["fast vs ref"][runner]
        ref, fast = np.asarray(figures["ref"][runner]["runs"]), np.asarray(figures["fast"][runner]["runs"])
        assert c["seeds"] == [0, 1] and c["diff"] == pytest.approx((fast - ref).mean())
        if np.ptp(fast - ref) > 0:  # a paired test over seeds, with its interval around the difference
            assert c["paired"]["p"] == pytest.approx(stats.ttest_rel(fast, ref).pvalue)
            assert c["ci95"][0] < c["diff"] < c["ci95"][1]
    assert any(x for v in report["variants"].values() for r in v["runs"] for e in r["eval"].values()
               for x in e["values"]), "no catch anywhere: the figures above cannot differ"
    assert (out / "ablation.png").stat().st_size > 0 and (out / "ablation_curves.png").stat().st_size > 0
    table = (out / "table.md").read_text()
    assert "| fast vs ref | flee |" in table and table in capsys.readouterr().out
    # A finished ablation is read back, not trained or played again: the same report.
    mtime = (out / "ref" / "seed-0" / "checkpoint.pt").stat().st_mtime_ns
    assert len(json.loads((out / "ref" / "seed-0" / "ablate-eval.json").read_text())) == 2  # one per opponent
    assert cli(args) == 0
    assert (out / "ref" / "seed-0" / "checkpoint.pt").stat().st_mtime_ns == mtime
    again = json.loads((out / "ablation.json").read_text())
    assert again["variants"] == report["variants"] and again["comparisons"] == report["comparisons"]


def test_compared_teams_play_every_runs_episodes_and_each_variant_is_set_against_them(scenarios, tmp_path, capsys):
    """`--compare`: the scripted team and each run's own untrained networks play the episodes
    of every run; the run figure minus the team's is tested over the seeds and over each
    run's episodes (the team-size study, Fig. 14(a))."""
    torch.set_num_threads(1)
    configs = [str(write_tiny_config(tmp_path, "two", 128)),
               str(write_tiny_config(tmp_path, "three", 128, overrides='"robots.catcher.count" = 3'))]
    out = tmp_path / "ablate"
    args = ["ablate", *configs, "--seeds", "0,1", "--episodes", "4", "--horizon", "60", "--compare", "greedy",
            "--compare", "untrained", "--out", str(out), "--quiet"]
    assert cli(args) == 0
    report = json.loads((out / "ablation.json").read_text())
    assert report["compare"] == ["greedy", "untrained"]
    for name, v in report["variants"].items():
        runs = v["runs"]
        for r in runs:
            for team in ("greedy", "untrained"):
                e = r["compare"][team]["flee"]
                assert e["n"] == 4 and e["horizon"] == 60 and all(0 <= x <= 60 for x in e["values"])
                d = np.asarray(r["eval"]["flee"]["values"]) - np.asarray(e["values"])
                assert e["trained_minus"] == pytest.approx(d.mean())
                if np.ptp(d) > 0:
                    assert e["paired"]["p"] == pytest.approx(stats.ttest_rel(r["eval"]["flee"]["values"], e["values"]).pvalue)
        # greedy's episodes do not depend on the training seed: the same values in every run
        assert runs[0]["compare"]["greedy"]["flee"]["values"] == runs[1]["compare"]["greedy"]["flee"]["values"]
        for team in ("greedy", "untrained"):
            c = v["compared"][team]["flee"]
            figures = [r["compare"][team]["flee"]["mean"] for r in runs]
            assert c["summary"]["runs"] == figures
            assert c["trained_vs"]["diff"] == pytest.approx(np.mean([r["eval"]["flee"]["mean"] for r in runs]) - np.mean(figures))
        assert len(json.loads((Path(runs[0]["run"]) / "ablate-eval.json").read_text())) == 3  # trained, greedy, untrained
    greedy = {n: v["runs"][0]["compare"]["greedy"]["flee"]["values"] for n, v in report["variants"].items()}
    assert greedy["two"] != greedy["three"], "the compared team plays at each variant's team size"
    table = (out / "table.md").read_text()
    assert "| two | flee | greedy |" in table and "| three | flee | untrained |" in table
    assert (out / "ablation.png").stat().st_size > 0


def test_a_metric_judges_the_same_runs_by_an_episode_metric_without_playing_them_again(scenarios, tmp_path, capsys):
    """`--metric comm_coverage` (the communication-reward variants): the run figure is the
    mean of the metric over the episodes, read from the evaluations kept per run, in
    `ablation-comm_coverage.json` beside the catch-step report, which it leaves as it was."""
    torch.set_num_threads(1)
    comm = '"robots.communication.count" = 1'
    configs = [str(write_tiny_config(tmp_path, name, 128, overrides=f'{comm}\n"rewards.comm_coverage" = {w}'))
               for name, w in (("both", 0.1), ("distance", 0.0))]
    out = tmp_path / "ablate"
    args = ["ablate", *configs, "--seeds", "0,1", "--episodes", "3", "--horizon", "40", "--out", str(out), "--quiet"]
    assert cli(args) == 0
    steps = json.loads((out / "ablation.json").read_text())
    kept = {r: (out / r / "seed-0" / "ablate-eval.json").stat().st_mtime_ns for r in ("both", "distance")}
    assert cli([*args, "--metric", "comm_coverage"]) == 0
    assert {r: (out / r / "seed-0" / "ablate-eval.json").stat().st_mtime_ns for r in kept} == kept, "nothing played again"
    assert json.loads((out / "ablation.json").read_text())["variants"] == steps["variants"]
    report = json.loads((out / "ablation-comm_coverage.json").read_text())
    assert report["metric"] == "comm_coverage" and steps["metric"] == "catch_steps"
    for name, v in report["variants"].items():
        for run, caught in zip(v["runs"], steps["variants"][name]["runs"]):
            e = run["eval"]["flee"]
            cached = next(iter(json.loads((Path(run["run"]) / "ablate-eval.json").read_text()).values()))
            assert e["values"] == cached["metrics"]["comm_coverage"] and len(e["values"]) == 3
            assert all(0.0 <= x <= 1.0 for x in e["values"]) and e["mean"] == pytest.approx(np.mean(e["values"]))
            assert caught["eval"]["flee"]["values"] == cached["values"], "catch steps stay the catch-step report's"
        assert v["summary"]["flee"]["runs"] == [r["eval"]["flee"]["mean"] for r in v["runs"]]
    table = (out / "table-comm_coverage.md").read_text()
    assert "`comm_coverage` of the final teams" in table
    cell = f"{report['variants']['both']['summary']['flee']['mean']:.3f}"
    assert f"| both | {cell} (" in table, "fractions print to the third decimal"
    assert (out / "ablation-comm_coverage.png").stat().st_size > 0


@pytest.mark.parametrize("extra, message", [
    (["--seeds", "0,x"], "--seeds '0,x': comma-separated integers"),
    (["--seeds", "1,1"], "names a seed twice"),
    (["--runners", "frozen:nowhere.pt"], "--runners frozen:nowhere.pt: no checkpoint"),
    (["--runners", "teleport"], "--runners teleport: choose flee, flee-grid, walk, frozen:PATH or frozen-of:VARIANT"),
    (["--runners", "frozen-of:nope"], "--runners frozen-of:nope: 'nope' is not one of the variants (ref)"),
    (["--episodes", "1"], "--episodes must be >= 2"),
    (["--metric", "speed"], "--metric speed: choose catch_steps or one of success,"),
])
def test_bad_ablation_input_is_one_line_before_any_run(scenarios, tmp_path, capsys, extra, message):
    config = str(write_config(tmp_path, "ref", 3e-4))
    assert cli(["ablate", config, "--out", str(tmp_path / "a"), *extra]) != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_a_run_cut_short_of_its_curriculum_is_evaluated_on_the_stage_it_ended_in():
    """Fig. 13's reduced-budget arms end in stage 0c of the paper pipeline (catchers only,
    positions given or not): their teams are evaluated there, not on the last stage's full
    team (whose observers and relay their networks never saw)."""
    from corral.ablate import evaluation_overrides, parser
    from corral.training.config import load_train_config
    from corral.training.run_state import RunState

    args = parser().parse_args(["x.toml", "--horizon", "1000"])
    for name, positions in (("fig13-location", "given"), ("fig13-no-location", "none")):
        cfg = load_train_config(ROOT / "configs" / f"{name}.toml")
        ended = evaluation_overrides(cfg, args, RunState(curriculum={"index": 2}))
        assert ended["robots.observer.count"] == 0 and ended["robots.communication.count"] == 0
        assert ended["comms.runner_positions"] == positions and ended["episode.max_steps"] == 1000
        last = evaluation_overrides(cfg, args, RunState(curriculum={"index": len(cfg.stages) - 1}))
        assert "robots.observer.count" not in last


def write_selfplay_config(folder: Path, name: str, curriculum: bool) -> Path:
    """`folder/<name>.toml`: seconds of self-play on `smoke-all` (the runners learn, then
    freeze); with `curriculum`, two per-level stages (catchers alone, then the full team),
    without, the full team from the first step and one freeze (Fig. 10's two groups)."""
    path = folder / f"{name}.toml"
    head = f'''scenario = "{SCENARIOS / 'smoke-all.toml'}"
seed = 1
num_envs = 2
num_steps = 16
total_steps = 192
eval_episodes = 2
threads = 1
env_threads = 1
learner = {{ hidden = 16, embed = 16, heads = 2, epochs = 1, num_minibatches = 1 }}

[overrides]
"episode.max_steps" = 40
'''
    stages = '''
[selfplay]
schedule = "per-level"
save_steps = 32

[[curriculum]]
name = "catchers"
steps = 96
runner_steps = 64
overrides = { "robots.observer.count" = 0, "robots.communication.count" = 0, "comms.runner_positions" = "given" }

[[curriculum]]
name = "full team"
runner_steps = 64
''' if curriculum else '''
[selfplay]
freeze_step = 96
save_steps = 32
'''
    path.write_text(head + stages)
    return path


def test_cross_play_sets_each_groups_catchers_against_the_frozen_runners_of_the_same_seed(scenarios, tmp_path):
    """Fig. 10's protocol: `--runners frozen-of:VARIANT` plays, for the run of seed s, the
    frozen runners of VARIANT's run of seed s, also for a variant listed after the one
    being evaluated (the evaluations are keyed by the checkpoint they played)."""
    torch.set_num_threads(1)
    configs = [str(write_selfplay_config(tmp_path, "curr", True)), str(write_selfplay_config(tmp_path, "flat", False))]
    out = tmp_path / "ablate"
    args = ["ablate", *configs, "--seeds", "0,1", "--episodes", "3", "--horizon", "40", "--runners", "frozen-of:flat",
            "--runners", "frozen-of:curr", "--out", str(out), "--quiet"]
    assert cli(args) == 0
    report = json.loads((out / "ablation.json").read_text())
    assert report["runners"] == ["frozen-of:flat", "frozen-of:curr"]
    frozen = {}
    for name, v in report["variants"].items():
        for r in v["runs"]:
            for group in ("flat", "curr"):
                path = out / group / f"seed-{r['seed']}" / "runners_frozen.pt"
                assert r["opponents"][f"frozen-of:{group}"] == f"frozen:{path}"
                frozen[(group, r["seed"])] = torch.load(path, weights_only=False)["learner"]["actors"]
            # What was played is keyed by the runner checkpoint: this seed's of each group.
            played = [json.loads(k)["runners"] for k in json.loads((Path(r["run"]) / "ablate-eval.json").read_text())]
            assert sorted(played) == sorted(f"frozen:{out / g / ('seed-%d' % r['seed']) / 'runners_frozen.pt'}"
                                            for g in ("flat", "curr"))
    for group in ("flat", "curr"):  # each seed's runners are their own: the opponent follows the seed
        a, b = frozen[(group, 0)], frozen[(group, 1)]
        assert any(not torch.equal(a[k], b[k]) for k in a if k.startswith("runner."))
    assert "vs frozen-of:flat" in (out / "table.md").read_text()


def test_cross_play_with_a_run_that_never_froze_names_the_run(scenarios, tmp_path, capsys):
    config = str(write_config(tmp_path, "ref", 3e-4))
    out = tmp_path / "a"
    assert cli(["ablate", config, "--seeds", "0", "--episodes", "2", "--runners", "frozen-of:ref", "--out", str(out),
                "--quiet"]) != 0
    assert f"the run {out / 'ref' / 'seed-0'} has no runners_frozen.pt" in capsys.readouterr().err
