"""`corral eval --team ...`: the evaluation study's table, files, statistics, determinism
across workers, and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import corral
from conftest import SCENARIOS
from corral.study import StudyConfig, catch_flags, compare, run_episode, run_study


def corral_eval(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "corral.cli", "eval", *args], capture_output=True, text=True)


def test_eval_with_greedy_s2m2_and_random_prints_the_table_and_writes_the_files(tmp_path):
    out = corral_eval("--team", "greedy", "--team", "s2m2", "--team", "random", "--runners", "flee",
                      "--scenario", str(SCENARIOS / "smoke-2v1.toml"), "--episodes", "3", "--horizons", "20,60",
                      "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    for team in ("greedy", "s2m2", "random"):
        assert any(line.startswith(f"| {team} |") for line in lines), out.stdout
    assert "| greedy vs random |" in out.stdout and "s2m2 catcher re-plans" in out.stdout
    report = json.loads((tmp_path / "eval.json").read_text())
    for team in ("greedy", "s2m2", "random"):
        h = report["teams"][team]["horizons"]
        assert h["20"]["n"] == 3 and len(h["60"]["values"]) == 3
        assert all(a <= b for a, b in zip(h["20"]["values"], h["60"]["values"]))  # cumulative
        assert h["60"]["mean"] == pytest.approx(np.mean(h["60"]["values"]))
    assert set(report["tests"]["greedy vs random"]["60"]) == {"mean_diff", "welch", "paired"}
    prov = report["provenance"]  # where the table came from
    assert prov["command"][:2] == ["cli.py", "eval"] and "--team" in prov["command"]
    assert prov["packages"]["numpy"] == np.__version__ and prov["machine"]["cores"] >= 1
    assert (tmp_path / "table.md").read_text().startswith("Catch steps")
    assert (tmp_path / "bridging.png").stat().st_size > 10_000
    rows = [json.loads(line) for line in (tmp_path / "replans.jsonl").read_text().splitlines()]
    assert len(rows) == report["teams"]["s2m2"]["replans"]["catcher"]["replans"]
    assert {"milps", "binaries", "milp_seconds", "pbs_nodes", "fallback", "episode"} <= set(rows[0])


@pytest.mark.filterwarnings("ignore:The optimal value found")  # the kernel of a constant subsample sits on its bounds
def test_the_bridging_fit_takes_the_same_evenly_spaced_episodes_of_every_horizon():
    """Above `GPR_MAX_POINTS` the kernel is fitted on the same episodes of every horizon, first
    to last, and the posterior on every point: its mean follows the data, not the subsample."""
    from corral.study.plots import GPR_MAX_POINTS, fit_rows, gpr_fit

    episodes, horizons = 200, 6
    x = np.repeat(np.arange(1.0, horizons + 1), episodes) * 100.0  # horizon-major blocks, as the plot builds them
    y = np.tile(np.arange(episodes, dtype=np.float64), horizons)  # y = the episode's index
    rows = fit_rows(len(x), horizons)
    assert rows is not None and len(rows) <= GPR_MAX_POINTS and len(rows) % horizons == 0
    per = y[rows].reshape(horizons, -1)
    assert (per == per[0]).all() and per[0][0] == 0 and per[0][-1] == episodes - 1  # same episodes, first to last
    assert (x[rows].reshape(horizons, -1) == np.arange(1.0, horizons + 1)[:, None] * 100.0).all()
    assert fit_rows(3 * 40, 3) is None  # few points: every one
    # Values whose subsample mean (every 4th of 1, 0, 0, 0, ...: all ones) differs from the
    # data's (0.25): the posterior on every point follows the data.
    y = np.tile((np.arange(episodes) % 4 == 0).astype(np.float64), horizons) * 100.0
    step = episodes // (GPR_MAX_POINTS // horizons)
    rows = np.concatenate([np.arange(0, episodes, step) + h * episodes for h in range(horizons)])
    assert y[rows].mean() == 100.0
    mean, _ = gpr_fit(x, y, np.array([350.0]), rows)
    assert abs(mean[0] - 25.0) < 5.0, mean


def test_per_step_catch_count_matches_the_simulators_metric():
    cfg = StudyConfig(scenario=str(SCENARIOS / "smoke-2v1.toml"), teams=["greedy"], episodes=2, horizons=[50, 120])
    r = run_episode(cfg, "greedy", 0)  # run_episode raises when the two counts differ
    assert r["metrics"] is not None and r["catch_steps"]["120"] == int(r["metrics"]["catch_steps"])
    assert r["catch_steps"]["120"] > 0


def test_catch_flags_use_the_catch_radius_and_alive_runners():
    state = {"catcher": np.array([[[0, 0], [10, 0]]], np.float32), "runner": np.array([[[1.9, 0], [5, 5]]], np.float32)}
    assert catch_flags(state, {"runner": np.array([[True, True]])}, 2.0).tolist() == [True]
    assert catch_flags(state, {"runner": np.array([[False, True]])}, 2.0).tolist() == [False]
    assert catch_flags(state, {"runner": np.array([[True, True]])}, 1.8).tolist() == [False]


def test_episodes_do_not_depend_on_the_worker_count():
    base = dict(scenario=str(SCENARIOS / "smoke-2v1.toml"), teams=["greedy"], episodes=2, horizons=[30])
    one = run_study(StudyConfig(**base, workers=1), progress=False)
    two = run_study(StudyConfig(**base, workers=2), progress=False)
    assert one["teams"]["greedy"]["horizons"] == two["teams"]["greedy"]["horizons"]


def test_paired_and_welch_tests_agree_with_hand_computation():
    a = np.array([10.0, 12.0, 14.0, 20.0])
    b = np.array([8.0, 11.0, 11.0, 15.0])
    r = compare(a, b)
    d = a - b
    assert r["paired"]["t"] == pytest.approx(d.mean() / (d.std(ddof=1) / 2.0))
    se = np.sqrt(a.var(ddof=1) / 4 + b.var(ddof=1) / 4)
    assert r["welch"]["t"] == pytest.approx((a.mean() - b.mean()) / se)
    assert 3.0 < r["welch"]["df"] < 6.0 and r["paired"]["df"] == 3


def test_unknown_team_is_one_line():
    out = corral_eval("--team", "bogus", "--scenario", str(SCENARIOS / "smoke-2v1.toml"))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "unknown team 'bogus'" in out.stderr


def test_missing_checkpoint_is_one_line(tmp_path):
    out = corral_eval("--team", f"learned:{tmp_path / 'nope.pt'}", "--scenario", str(SCENARIOS / "smoke-2v1.toml"))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "not found" in out.stderr


def test_checkpoint_of_another_layout_is_one_line(tmp_path):
    from corral.learner import PocaConfig, PocaLearner, save_checkpoint

    env = corral.VecEnv(SCENARIOS / "smoke-all.toml", 1, seed=0)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=0)
    path = save_checkpoint(tmp_path / "other.pt", learner, extra={"config": {"scenario": "scenarios/smoke-all.toml"}})
    out = corral_eval("--team", f"learned:{path}", "--scenario", str(SCENARIOS / "paper-sim.toml"),
                      "--episodes", "2", "--horizons", "5", "--no-progress")
    assert out.returncode == 2, out.stdout
    assert out.stderr.strip().count("\n") == 0, out.stderr
    assert "smoke-all" in out.stderr and "paper-sim" in out.stderr


def test_bridging_config_loads_and_names_the_bridging_arena(tmp_path):
    from conftest import ROOT
    from corral.study import config_from_args, parser

    cfg = config_from_args(parser().parse_args(["--config", str(ROOT / "configs/eval/bridging.toml"), "--episodes", "7"]))
    cfg.check()
    assert cfg.teams == ["s2m2", "greedy"] and cfg.episodes == 7 and cfg.horizons[-1] == 2500
    assert corral.load_scenario(cfg.scenario).id == "bridging_v1"
    bad = tmp_path / "bad.toml"
    bad.write_text('teams = ["greedy"]\nepisode = 3\n')
    with pytest.raises(ValueError, match="episode"):
        config_from_args(parser().parse_args(["--config", str(bad)]))


@pytest.mark.parametrize("team", ["greedy", "pursuit", "s2m2"])
def test_scripted_teams_run_on_their_sensors(team):
    cfg = StudyConfig(scenario=str(SCENARIOS / "smoke-all.toml"), teams=[team], episodes=2, horizons=[40],
                      observability="sensors")
    assert "comms.runner_positions" not in cfg.scenario_overrides()
    r = run_episode(cfg, team, 0)
    assert r["metrics"] is not None and 0 <= r["catch_steps"]["40"] <= 40


def test_learned_team_and_frozen_runners_play_from_a_checkpoint(tmp_path):
    from corral.learner import PocaConfig, PocaLearner, save_checkpoint

    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 1, seed=0)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=0)  # trains both teams
    path = save_checkpoint(tmp_path / "both.pt", learner, extra={"config": {"scenario": "scenarios/smoke-2v1.toml"}})
    cfg = StudyConfig(scenario=str(SCENARIOS / "smoke-2v1.toml"), teams=[f"learned:{path}", "greedy"],
                      runners=f"frozen:{path}", episodes=2, horizons=[10, 30])
    report = run_study(cfg, progress=False)
    for team in cfg.teams:
        assert report["teams"][team]["horizons"]["30"]["n"] == 2


def test_batched_study_plays_every_team_on_the_same_episodes_and_merges(tmp_path):
    """`batched`: episode i is env i of one VecEnv, for every team; an untrained team has
    the checkpoint's networks at their initial weights; two single-team reports merge
    into the two-team report (same values, same tests), and reports of other episodes
    refuse to merge."""
    from corral.learner import PocaConfig, PocaLearner, save_checkpoint
    from corral.study import merge_reports

    env = corral.VecEnv(SCENARIOS / "smoke-2v1.toml", 1, seed=0)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=5, teams=["catching"])
    with torch.no_grad():
        for p in learner.actors["catcher"].parameters():
            p.add_(0.3)  # "trained": away from the seed-5 initial weights
    path = save_checkpoint(tmp_path / "c.pt", learner, extra={"config": {"scenario": "scenarios/smoke-2v1.toml",
                                                                         "seed": 5}})
    base = dict(scenario=str(SCENARIOS / "smoke-2v1.toml"), episodes=4, horizons=[20, 60], batched=True)
    both = run_study(StudyConfig(**base, teams=["greedy", f"untrained:{path}"]), progress=False)
    one = run_study(StudyConfig(**base, teams=["greedy"]), progress=False)
    other = run_study(StudyConfig(**base, teams=[f"untrained:{path}"]), progress=False)
    assert one["teams"]["greedy"]["horizons"] == both["teams"]["greedy"]["horizons"]
    merged = merge_reports([one, other])
    assert merged["tests"].keys() == both["tests"].keys()
    # A merged report merges again (a row added later); its provenance stays one flat entry
    # per study played.
    third = run_study(StudyConfig(**base, teams=["pursuit"]), progress=False)
    stamped = [{**r, "provenance": {"commit": c}} for r, c in ((one, "a"), (other, "b"), (third, "c"))]
    again = merge_reports([merge_reports(stamped[:2]), stamped[2]])
    assert list(again["teams"]) == [*merged["teams"], "pursuit"] and again["merged_from"] == 3
    assert again["provenance"] == [{"commit": "a"}, {"commit": "b"}, {"commit": "c"}]
    for name, per_h in both["tests"].items():
        assert merged["tests"][name]["60"]["mean_diff"] == per_h["60"]["mean_diff"]
    fresh = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=5, teams=["catching"])
    from corral.baselines.checkpoints import checkpoint_sources

    untrained = checkpoint_sources(str(path), env, ["catcher"], 0, untrained=True)["catcher"]
    for a, b in zip(untrained.actor.parameters(), fresh.actors["catcher"].parameters()):
        assert torch.equal(a, b)
    moved = run_study(StudyConfig(**{**base, "seed": 1}, teams=["random"]), progress=False)
    with pytest.raises(ValueError, match="seed"):
        merge_reports([one, moved])



def test_reports_of_both_observabilities_merge_on_request_and_pair_the_same_episodes():
    """The paper's protocol (scripted teams fully observing, the learned team on its
    sensors) pairs rows of two studies: episode i starts from the same state under either
    observability, so `merge_reports(..., mixed_observability=True)` merges them, each row
    keeping its observability (and how it was played, batched or alone, which `corral
    repro` re-plays); without the flag the reports refuse to merge, naming the field. A
    batched and a per-episode study of the same observability merge as they are."""
    from corral.repro import study_of
    from corral.study import markdown, merge_reports

    base = dict(scenario=str(SCENARIOS / "smoke-2v1.toml"), episodes=3, horizons=[20, 60], seed=7)
    starts = []
    for observability in ("full", "sensors"):
        cfg = StudyConfig(**base, teams=["greedy"], observability=observability)
        env = corral.VecEnv(corral.load_scenario(cfg.scenario, **cfg.scenario_overrides()), 3, seed=7)
        starts.append({k: np.array(v) for k, v in env.reset()[1]["state"].items()})
    assert starts[0].keys() == starts[1].keys()
    assert all(np.array_equal(starts[0][k], starts[1][k]) for k in starts[0])
    full = run_study(StudyConfig(**base, teams=["greedy_full=greedy"], observability="full", batched=True),
                     progress=False)
    sensors = run_study(StudyConfig(**base, teams=["pursuit", "greedy"], observability="sensors"), progress=False)
    with pytest.raises(ValueError, match="differ in observability"):
        merge_reports([full, sensors])
    merged = merge_reports([full, sensors], mixed_observability=True)
    assert merged["config"]["observability"] == "mixed" and merged["config"]["batched"] == "mixed"
    assert [(t, e["observability"], e["batched"]) for t, e in merged["teams"].items()] == [
        ("greedy_full", "full", True), ("pursuit", "sensors", False), ("greedy", "sensors", False)]
    a = np.array(full["teams"]["greedy_full"]["horizons"]["60"]["values"], float)
    b = np.array(sensors["teams"]["greedy"]["horizons"]["60"]["values"], float)
    assert merged["tests"]["greedy_full vs greedy"]["60"]["mean_diff"] == pytest.approx((a - b).mean())
    assert "| greedy_full (full) |" in markdown(merged) and "each team's observability" in markdown(merged)
    again = study_of(merged, "greedy_full", None)
    assert (again.observability, again.batched, again.teams) == ("full", True, ["greedy_full=greedy"])
    alone = run_study(StudyConfig(**base, teams=["greedy_sensors_batched=greedy"], observability="sensors",
                                  batched=True), progress=False)
    same = merge_reports([sensors, alone])  # batched and one at a time: the same episodes
    assert same["config"]["observability"] == "sensors"
    assert same["teams"]["greedy_sensors_batched"]["horizons"] == sensors["teams"]["greedy"]["horizons"]
    again = merge_reports([merged, alone], mixed_observability=True)  # a merged report's rows keep their modes
    assert [(t, e["observability"], e["batched"]) for t, e in again["teams"].items()] == [
        ("greedy_full", "full", True), ("pursuit", "sensors", False), ("greedy", "sensors", False),
        ("greedy_sensors_batched", "sensors", True)]
    # S2M2's options (deterministic mode) stay with the rows they played, where the reports differ
    import copy

    solver = copy.deepcopy(alone)
    solver["config"]["s2m2"] = {"deterministic": True}
    kept = merge_reports([sensors, solver])
    assert kept["teams"]["greedy_sensors_batched"]["s2m2"] == {"deterministic": True}
    assert kept["teams"]["pursuit"]["s2m2"] == sensors["config"]["s2m2"]
    assert study_of(kept, "greedy_sensors_batched", None).s2m2 == {"deterministic": True}


def test_quiet_progress_prints_lines_with_the_count_and_the_time_left():
    import io

    from corral.study.pool import _QuietProgress

    out = io.StringIO()
    bar = _QuietProgress(3, every_s=0.0, out=out)
    for _ in range(3):
        bar.update()
    lines = out.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == ["eval: 1/3 episodes", "eval: 2/3 episodes", "eval: 3/3 episodes"]
    assert lines[-1].endswith("~0.0 min left")
    quiet = io.StringIO()
    bar = _QuietProgress(100, every_s=3600.0, out=quiet)
    bar.update(99)
    assert quiet.getvalue() == "", "no line before the interval, but for the last episode"
    bar.update()
    assert quiet.getvalue().startswith("eval: 100/100")


def test_a_batched_study_reports_progress_in_steps_of_its_batches(tmp_path):
    """`--batched --no-progress`: the count is the steps of each team's batch (all its
    episodes step together), so a long batch is not silent until its end."""
    out = corral_eval("--team", "greedy", "--team", "pursuit", "--runners", "flee", "--scenario",
                      str(SCENARIOS / "smoke-2v1.toml"), "--episodes", "3", "--horizons", "30", "--batched",
                      "--no-progress")
    assert out.returncode == 0, out.stderr
    lines = [line for line in out.stderr.splitlines() if line.startswith("eval: ")]
    assert lines and lines[-1].startswith("eval: 60/60 steps"), out.stderr


def _gone(pid: int) -> bool:
    """Whether process `pid` has exited (no such process, or a zombie awaiting its reaper)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def _wait_gone(pids, timeout_s: float = 10.0) -> bool:
    import time

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(_gone(p) for p in pids):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to see the workers exit")
def test_interrupted_study_terminates_its_workers_at_once():
    import multiprocessing as mp
    import os
    import time
    from concurrent.futures import ProcessPoolExecutor

    from corral.study.pool import _stop_workers, _watch_parent

    pool = ProcessPoolExecutor(2, mp_context=mp.get_context("spawn"), initializer=_watch_parent, initargs=(os.getpid(),))
    futures = [pool.submit(time.sleep, 60) for _ in range(4)]
    deadline = time.monotonic() + 60
    while len(pool._processes) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = list(pool._processes)
    assert len(pids) == 2
    t0 = time.monotonic()
    _stop_workers(pool)
    assert _wait_gone(pids), "workers still running after the study was interrupted"
    assert time.monotonic() - t0 < 30, "stopping waited for the running episodes"
    # No episode ran to its end (queued ones are cancelled, running ones die with their worker).
    assert not any(f.done() and not f.cancelled() and f.exception() is None for f in futures)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to see the worker exit")
def test_workers_of_a_killed_study_end_themselves(tmp_path):
    # A parent killed with SIGKILL runs no cleanup: its workers must notice on their own.
    import os
    import signal
    import time

    script = tmp_path / "parent.py"
    script.write_text(
        "import multiprocessing as mp, os, sys, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from corral.study.pool import _watch_parent\n"
        "if __name__ == '__main__':\n"
        "    pool = ProcessPoolExecutor(1, mp_context=mp.get_context('spawn'), initializer=_watch_parent,\n"
        "                               initargs=(os.getpid(),))\n"
        "    pool.submit(time.sleep, 120)\n"
        "    while not pool._processes:\n"
        "        time.sleep(0.05)\n"
        "    print(list(pool._processes)[0], flush=True)\n"
        "    time.sleep(120)\n"
    )
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(parent.stdout.readline())
        time.sleep(0.5)
        assert not _gone(worker)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        assert _wait_gone([worker]), "the worker outlived its killed parent"
    finally:
        parent.kill()
        parent.stdout.close()


@pytest.mark.parametrize("batched", [False, True])
def test_trajectories_are_written_per_episode_as_csv_of_every_robot(tmp_path, batched):
    cfg = StudyConfig(scenario=str(SCENARIOS / "smoke-2v1.toml"), teams=["greedy"], episodes=2, horizons=[30],
                      batched=batched, trajectories=str(tmp_path))
    run_study(cfg, progress=False)
    files = sorted(p.name for p in tmp_path.glob("*.csv"))
    assert files == ["greedy-12345-env0.csv", "greedy-12345-env1.csv"]  # episode i is env i either way
    rows = [line.split(",") for line in (tmp_path / files[1]).read_text().splitlines()]
    assert rows[0] == ["t_s", "robot", "x", "y", "z", "theta"]
    robots = {r[1] for r in rows[1:]}
    assert robots == {"catcher_0", "catcher_1", "runner_0"}
    assert len(rows) - 1 == 3 * 31  # the reset state and 30 steps
    assert float(rows[-1][0]) == pytest.approx(3.0)
    # The same episode gives the same trajectory.
    again = tmp_path / "again"
    run_study(StudyConfig(**{**cfg.__dict__, "trajectories": str(again)}), progress=False)
    assert (again / files[1]).read_text() == (tmp_path / files[1]).read_text()


def test_s2m2_deterministic_studies_replay_and_record_their_mode(tmp_path):
    """Two runs of a study with `--s2m2-deterministic` give the same per-episode values, and
    eval.json says which mode ran."""
    reports = []
    for name in ("a", "b"):
        out = corral_eval("--team", "s2m2", "--runners", "flee", "--scenario", str(SCENARIOS / "smoke-2v1.toml"),
                          "--episodes", "2", "--horizons", "40", "--s2m2-deterministic", "--out", str(tmp_path / name),
                          "--no-progress")
        assert out.returncode == 0, out.stderr
        reports.append(json.loads((tmp_path / name / "eval.json").read_text()))
    a, b = reports
    assert a["config"]["s2m2"] == {"deterministic": True}
    assert a["teams"]["s2m2"]["horizons"]["40"]["values"] == b["teams"]["s2m2"]["horizons"]["40"]["values"]
    assert a["teams"]["s2m2"]["replans"]["catcher"]["replans"] > 0


def test_a_team_entry_NAME_eq_TEAM_names_its_row_and_a_bad_one_is_refused(tmp_path):
    out = corral_eval("--team", "scripted=greedy", "--team", "straight=pursuit", "--runners", "flee",
                      "--scenario", str(SCENARIOS / "smoke-2v1.toml"), "--episodes", "2", "--horizons", "20",
                      "--batched", "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    report = json.loads((tmp_path / "eval.json").read_text())
    assert list(report["teams"]) == ["scripted", "straight"] and "scripted vs straight" in report["tests"]
    assert report["config"]["teams"] == ["scripted=greedy", "straight=pursuit"]  # what played each row
    assert "| scripted |" in out.stdout
    bad = corral_eval("--team", "x=nope", "--scenario", str(SCENARIOS / "smoke-2v1.toml"), "--episodes", "2")
    assert bad.returncode != 0 and "unknown team 'x=nope'" in bad.stderr
    twice = corral_eval("--team", "a=greedy", "--team", "a=pursuit", "--scenario", str(SCENARIOS / "smoke-2v1.toml"),
                        "--episodes", "2")
    assert twice.returncode != 0 and "named twice" in twice.stderr


@pytest.mark.parametrize("observability", ["full", "sensors"])
def test_the_hybrid_team_plays_learned_observers_with_pursuit_catchers(tmp_path, observability):
    """`hybrid:PATH`: the checkpoint's observers and comm robots act as in `learned:PATH`
    (same actions on the same episode), its catchers as `pursuit`'s."""
    from corral.learner import PocaConfig, PocaLearner, save_checkpoint
    from corral.study.episodes import _sources

    sc = SCENARIOS / "smoke-all.toml"
    env = corral.VecEnv(sc, 1, seed=0)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2), seed=0)
    path = save_checkpoint(tmp_path / "team.pt", learner, extra={"config": {"scenario": str(sc)}})
    cfg = StudyConfig(scenario=str(sc), teams=[f"h=hybrid:{path}"], episodes=2, horizons=[30], observability=observability)
    cfg.check()
    env = corral.VecEnv(corral.load_scenario(sc, **cfg.scenario_overrides()), 1, seed=0)
    hybrid, _ = _sources(cfg, f"hybrid:{path}", env, 0)
    learned, _ = _sources(cfg, f"learned:{path}", env, 0)
    pursuit, _ = _sources(cfg, "pursuit", env, 0)
    obs, info = env.reset(seed=0)
    state = np.asarray(info["global_state"])
    for kind in ("observer", "communication"):
        assert np.array_equal(hybrid[kind].act(kind, obs[kind], state), learned[kind].act(kind, obs[kind], state))
    assert np.array_equal(hybrid["catcher"].act("catcher", obs["catcher"], state),
                          pursuit["catcher"].act("catcher", obs["catcher"], state))
    r = run_episode(cfg, f"h=hybrid:{path}", 0)
    assert 0 <= r["catch_steps"]["30"] <= 30


def test_every_row_carries_the_catching_teams_reward_by_term(tmp_path):
    """A row's `rewards` is the catching team's scenario reward summed over the episode, per
    term (the spec's names) and in total; the batched and the per-episode modes give the
    same sums; the report keeps each term's values and the table shows them."""
    from corral.study import markdown

    base = dict(scenario=str(SCENARIOS / "smoke-all.toml"), episodes=3, horizons=[150], teams=["pursuit", "greedy"])
    batched = run_study(StudyConfig(**base, batched=True), progress=False)
    alone = run_study(StudyConfig(**base), progress=False)
    terms = corral.VecEnv(SCENARIOS / "smoke-all.toml", 1).spec["reward_terms"]
    for team in ("pursuit", "greedy"):
        rb, ra = batched["teams"][team]["rewards"], alone["teams"][team]["rewards"]
        assert set(rb) == {*terms, "total"}
        for k in rb:
            assert rb[k]["values"] == pytest.approx(ra[k]["values"], abs=1e-9), (team, k)
        total = np.sum([rb[k]["values"] for k in terms], axis=0)
        assert rb["total"]["values"] == pytest.approx(total.tolist())
        assert rb["evade"]["values"] == [0.0] * 3, "the runners' own term is not the catching team's"
        # w_catch = 1 per (catcher, runner) pair in the radius: at least one per catch step.
        steps = batched["teams"][team]["horizons"]["150"]["values"]
        assert all(c >= s and (c > 0) == (s > 0) for c, s in zip(rb["catch"]["values"], steps))
    assert any(batched["teams"]["pursuit"]["horizons"]["150"]["values"]), "no catch: the check above cannot fail"
    assert "The catching team's reward per episode by term" in markdown(batched)
