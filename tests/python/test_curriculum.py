"""Curriculum (`corral.training.curriculum`): advance rules, checkpointed position, weights
and Adam moments carried over a stage that adds a robot kind, every shipped config loading,
and a short end-to-end run through three stages with self-play freezing and a resume."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import corral
from corral.learner import Collector, FleePolicy, PocaConfig, PocaLearner, read_checkpoint
from corral.training import SelfPlayConfig, Stage, TrainConfig, load_train_config, train
from corral.training.curriculum import Curriculum
from corral.training.sources import MixedSource, carry_over

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
NAMES = ["success", "catch_steps"]
TINY = {"hidden": 16, "embed": 16, "heads": 2, "epochs": 1, "num_minibatches": 1}


def test_stage_advances_on_its_step_budget():
    cur = Curriculum([Stage("a", steps=1000), Stage("b", steps=500), Stage("c")])
    assert not cur.due(999) and cur.due(1000)
    cur.advance(1024)
    assert cur.stage.name == "b" and not cur.due(1500) and cur.due(1524)
    cur.advance(1600)
    assert cur.last and not cur.due(10**9)  # the last stage runs to total_steps
    assert [h["name"] for h in cur.history] == ["a", "b"]


def test_stage_advances_when_metric_threshold_holds_over_the_window():
    cur = Curriculum([Stage("a", metric="success", threshold=0.5, window=4, min_steps=100), Stage("b")])
    rows = lambda *s: [np.array([v, 0.0], np.float32) for v in s]  # noqa: E731
    cur.observe(rows(1.0, 1.0, 1.0), NAMES)
    assert not cur.due(1000)  # window not full
    cur.observe(rows(0.0), NAMES)
    assert cur.due(1000) and not cur.due(50)  # mean 0.75 >= 0.5, but not before min_steps
    cur.observe(rows(0.0, 0.0), NAMES)
    assert not cur.due(1000)  # mean over the last 4 is 0.5 -> still >= 0.5
    cur.observe(rows(0.0), NAMES)
    assert not cur.due(1000)
    below = Curriculum([Stage("a", metric="catch_steps", threshold=10.0, above=False, window=2), Stage("b")])
    below.observe([np.array([0.0, 5.0]), np.array([0.0, 8.0])], NAMES)
    assert below.due(1)


def test_curriculum_position_round_trips_through_state_dict():
    stages = [Stage("a", metric="success", threshold=0.9, window=3), Stage("b")]
    cur = Curriculum(stages)
    cur.observe([np.array([1.0, 0.0])], NAMES)
    again = Curriculum(stages)
    again.load_state_dict(json.loads(json.dumps(cur.state_dict())))
    assert list(again.values) == [1.0] and again.index == 0
    cur.advance(64)
    again.load_state_dict(cur.state_dict())
    assert again.stage.name == "b" and again.stage_start == 64


def test_stage_rule_errors_name_the_stage():
    with pytest.raises(ValueError, match="'x'.*metric and threshold"):
        Stage("x", metric="success")
    with pytest.raises(ValueError, match="unknown keys"):
        Stage.from_dict({"name": "y", "step": 3})


def _env(scenarios, **ov):
    return corral.VecEnv(corral.load_scenario(str(scenarios / "smoke-all.toml"), **ov), 2, seed=0, threads=1)


def test_stage_that_adds_kinds_keeps_the_trained_weights_of_the_others(scenarios):
    torch.set_num_threads(1)
    cfg = PocaConfig(**TINY)
    small = _env(scenarios, **{"robots.observer.count": 0, "robots.communication.count": 0})
    old = PocaLearner(small.spec, cfg, seed=0, teams=["catching"])
    col = Collector(small, old, 16, {"runner": FleePolicy(small.spec)})
    col.reset(seed=0)
    old.update(col.collect())  # trained weights, not the init
    big = _env(scenarios)
    new = PocaLearner(big.spec, cfg, seed=5, teams=["catching"])
    fresh_obs = {k: v.clone() for k, v in new.actors["observer"].state_dict().items()}
    copied = carry_over(old, new)
    for k, v in old.actors["catcher"].state_dict().items():
        assert torch.equal(new.actors["catcher"].state_dict()[k], v), k
    for k, v in old.critics["catching"].state_dict().items():  # every old critic entry fits the bigger team
        assert torch.equal(new.critics["catching"].state_dict()[k], v), k
    assert any(k.startswith("critics.catching.attention") for k in copied)
    assert set(new.actors) == {"catcher", "observer", "communication"}
    for k, v in new.actors["observer"].state_dict().items():
        assert torch.equal(v, fresh_obs[k])  # new kinds start fresh
    assert new.value_norm["catching"].state_dict() == old.value_norm["catching"].state_dict()
    # Adam moments and step counts of every parameter that carries over; none for new ones
    for group, name in (("actors", "catcher"), ("critics", "catching")):
        theirs = dict(getattr(old, group)[name].named_parameters())
        for key, p in getattr(new, group)[name].named_parameters():
            if key in theirs and theirs[key].shape == p.shape:
                mine, prev = new.optimizer.state[p], old.optimizer.state[theirs[key]]
                assert mine.keys() == prev.keys() == {"step", "exp_avg", "exp_avg_sq"}, key
                assert all(torch.equal(mine[k], prev[k]) for k in mine), key
                assert float(mine["step"]) == 1.0
    assert all(p not in new.optimizer.state for p in new.actors["observer"].parameters())
    assert torch.equal(new.sample_generator.get_state(), old.sample_generator.get_state())
    col = Collector(big, new, 16, {"runner": FleePolicy(big.spec)})
    col.reset(seed=0)
    stats = new.update(col.collect())  # the critic takes the larger team
    # every loss, entropy, KL and grad norm is finite (explained variance is NaN for constant returns)
    assert all(np.isfinite(v) for k, v in stats.items() if not k.endswith("explained_variance")), stats


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_config_loads_with_every_stage_scenario(path):
    cfg = load_train_config(path)
    assert Path(cfg.scenario).exists()
    assert cfg.selfplay is None or isinstance(cfg.selfplay, SelfPlayConfig)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg  # the stored form reads back the same
    for stage in Curriculum(cfg.stages).stages:
        corral.load_scenario(cfg.scenario, **{**stage.overrides, **cfg.overrides})
    text = path.read_text()
    if path.name != "demo.toml":
        assert "Fig." in text or "§" in text  # names what of the paper it reproduces


#: Learner fields `configs/paper-v1.toml` changed on 2026-12-21 that the configs warm-starting
#: from the shipped teams keep at the values those teams were trained with.
CHANGED_2026_12_21 = ("critic_ff", "epochs", "num_minibatches")


def _as_trained(learner: PocaConfig, init: str) -> PocaConfig:
    """`learner` with the `CHANGED_2026_12_21` fields of the checkpoint `init` was saved with."""
    saved = PocaConfig.saved(read_checkpoint(init)["learner"]["config"])  # old ones predate some keys
    return replace(learner, **{k: saved[k] for k in CHANGED_2026_12_21})


def test_ablation_overrides_extend_the_paper_config():
    paper = load_train_config(CONFIGS / "paper-v1.toml")  # the shipped paper-sim team's pipeline
    assert [s.name[0] for s in paper.curriculum] == list("000123456")
    assert [bool(s.policies) for s in paper.curriculum] == [True] * 3 + [False] * 6  # scripted, then self-play
    assert [bool(s.mix) for s in paper.curriculum] == [False] * 6 + [True] * 3  # flee runners mixed in after the freeze
    assert [s.teacher is not None for s in paper.curriculum] == [False] * 7 + [True] * 2  # a pursuit teaches in 5, 6
    # configs/paper-dagger.toml is the pipeline's stage 5 on its own, from the stage-4 team, and
    # configs/paper-stage6.toml its stage 6, from the stage-5 team: the same stages, arena, learner
    # and steps (a stage ends at the first whole batch past its `steps`; the last one runs
    # from there to total_steps)
    batch = paper.num_envs * paper.num_steps
    ran = sum(-(-s.steps // batch) * batch for s in paper.curriculum[:-1])
    alone_stages = (("paper-dagger", "stage4", paper.curriculum[-2]), ("paper-stage6", "stage5", paper.curriculum[-1]))
    for name, init, stage in alone_stages:
        alone = load_train_config(CONFIGS / f"{name}.toml")
        assert alone.init.endswith(f"models/paper-sim/{init}/checkpoint.pt") and Path(alone.init).exists(), name
        (only,) = alone.curriculum
        assert (only.teacher, only.mix, only.mix_share) == (stage.teacher, stage.mix, stage.mix_share), name
        assert {**alone.overrides, **only.overrides} == {**paper.overrides, **stage.overrides}, name  # the same arena
        # The learner is the paper's but for what the init checkpoint was trained with: the
        # shipped stage-4/5 teams predate paper-v1.toml's "pooled" critic and single pass
        # (2026-12-21); the arch fields must match the checkpoint's to load it.
        assert alone.learner == _as_trained(paper.learner, alone.init), name
        budget = stage.steps or paper.total_steps - ran
        assert alone.total_steps == budget, name
    assert load_train_config(CONFIGS / "no-curriculum.toml").curriculum == []
    assert load_train_config(CONFIGS / "diff-beha.toml").learner.diff_beha
    base = paper.overrides  # the ablations add their key to the paper's overrides
    assert load_train_config(CONFIGS / "no-location.toml").overrides == {**base, "comms.runner_positions": "none"}
    assert load_train_config(CONFIGS / "comm-distance-only.toml").overrides == {**base, "rewards.comm_coverage": 0.0}
    # The team-size sweep: every size from the stage-5 team's catchers, the same budget, runners and learner
    sweep = load_train_config(CONFIGS / "scale-base.toml")
    assert sweep.init.endswith("models/paper-sim/stage5/checkpoint.pt") and Path(sweep.init).exists()
    assert sweep.curriculum == [] and sweep.learner == _as_trained(paper.learner, sweep.init)
    assert sweep.policies["runner"].policy == "flee"
    for n in range(2, 8):
        scaled = load_train_config(CONFIGS / f"scale-{n}.toml")
        assert scaled.overrides == {**sweep.overrides, "robots.catcher.count": n}
        assert (scaled.total_steps, scaled.init, scaled.learner, scaled.policies) == (
            sweep.total_steps, sweep.init, sweep.learner, sweep.policies)
    large = load_train_config(CONFIGS / "large-50v20.toml")
    assert large.scenario.endswith("large-50v20.toml") and len(large.curriculum) == 3


def test_the_paper_config_self_plays_every_level_and_ends_teacher_free_for_30_percent():
    """`configs/paper.toml` (the self-play issue's pipeline): the paper's budget, the runners
    learning 9e5 steps at each of the three levels, every teacher annealed to 0, and a last
    stage without a teacher of at least 30 % of the steps; its stages those of the
    validated candidate `paper-selfplay-diff-beha.toml` but for their lengths."""
    paper = load_train_config(CONFIGS / "paper.toml")
    assert paper.total_steps >= 10_540_000 and paper.learner.diff_beha
    assert paper.selfplay is not None and paper.selfplay.schedule == "per-level"
    levels = [s for s in paper.curriculum if s.runner_steps]
    assert [s.name[0] for s in levels] == list("123") and all(s.runner_steps == 900_000 for s in levels)
    assert all(s.teacher.final_weight == 0.0 for s in paper.curriculum if s.teacher is not None)
    last = paper.curriculum[-1]
    batch = paper.num_envs * paper.num_steps
    ran = sum(-(-s.steps // batch) * batch for s in paper.curriculum[:-1])
    assert last.teacher is None and (paper.total_steps - ran) >= 0.3 * paper.total_steps
    candidate = load_train_config(CONFIGS / "paper-selfplay-diff-beha.toml")
    assert paper.learner == candidate.learner and paper.overrides == candidate.overrides
    strip = lambda s: replace(s, steps=None, runner_steps=None)  # noqa: E731
    assert [strip(s) for s in paper.curriculum] == [strip(s) for s in candidate.curriculum]


def test_short_pipeline_runs_three_stages_freezes_the_runners_and_resumes(scenarios, tmp_path):
    """The paper's pipeline in miniature: stage 1 catchers (positions given), stage 2
    observers (relay), stage 3 communication robot, runners frozen at T mid-way."""
    torch.set_num_threads(1)
    batch = 4 * 32
    values = {
        "scenario": str(scenarios / "smoke-all.toml"), "output": str(tmp_path / "run"), "num_envs": 4,
        "num_steps": 32, "total_steps": 6 * batch, "threads": 1, "env_threads": 1, "checkpoint_every": 2,
        "eval_episodes": 2, "learner": TINY,
        "selfplay": {"save_steps": batch, "freeze_step": 3 * batch},
        "curriculum": [
            {"name": "1", "steps": 2 * batch, "overrides": {"robots.observer.count": 0, "robots.communication.count": 0,
                                                            "comms.runner_positions": "given", "episode.max_steps": 40}},
            {"name": "2", "steps": 2 * batch, "overrides": {"robots.communication.count": 0, "episode.max_steps": 40}},
            {"name": "3", "overrides": {"episode.max_steps": 40}},
        ],
    }
    cfg = TrainConfig.from_dict({**values, "total_steps": 4 * batch})
    out = tmp_path / "run"
    train(cfg, out, progress=False)
    mid = read_checkpoint(out / "checkpoint.pt")
    assert mid["extra"]["curriculum"]["index"] == 1 and mid["learner"]["teams"] == ["catching"]
    frozen_id = mid["extra"]["selfplay"]["frozen_runner"]
    frozen_file = out / "selfplay" / "runner" / f"{frozen_id:06d}.pt"
    frozen = torch.load(frozen_file, weights_only=True)["runner"]
    cfg = TrainConfig.from_dict(values)
    summary = train(cfg, out, resume=True, progress=False)
    assert [s["name"] for s in summary["stages"]] == ["1", "2", "3"]
    assert [s["steps"] for s in summary["stages"]] == [2 * batch, 2 * batch, 2 * batch]
    for s in summary["stages"]:
        assert s["sps"] == pytest.approx(s["steps"] / s["wall_time_s"]), "per-stage throughput"
    sp = summary["selfplay"]
    assert sp["frozen_runner"] == frozen_id
    runner_steps = [s["step"] for s in sp["pools"]["runner"]]
    assert max(runner_steps) == 3 * batch  # no runner snapshot after T
    assert max(s["step"] for s in sp["pools"]["catching"]) == 6 * batch
    assert {s["id"] for s in sp["pools"]["runner"]} >= {frozen_id}
    assert summary["teams_trained"] == ["catching"]
    assert "success" in summary["stages"][-1]["final_train_metrics"]
    assert "catching" in summary["stages"][0]["elo"]
    index = json.loads((out / "selfplay" / "runner" / "index.json").read_text())
    assert [s["id"] for s in index["snapshots"]] == [s["id"] for s in sp["pools"]["runner"]]
    # π_r^T stays on disk unchanged, and the learner no longer trains a runner actor
    again = torch.load(frozen_file, weights_only=True)["runner"]
    assert frozen.keys() == again.keys() and all(torch.equal(frozen[k], again[k]) for k in frozen)
    end = read_checkpoint(out / "checkpoint.pt")
    assert "runner" not in {k.split(".")[0] for k in end["learner"]["actors"]}


class Const:
    """A source that plays one constant action and counts its calls."""

    def __init__(self, value: float) -> None:
        self.value, self.calls = value, 0

    def act(self, kind, obs, state):
        self.calls += 1
        e, n = obs["vec"].shape[:2]
        return np.full((e, n, 2), self.value, np.float32)

    def state_dict(self):
        return {"calls": self.calls}

    def load_state_dict(self, state):
        self.calls = state["calls"]


def test_a_mixed_source_plays_the_alternative_in_its_share_of_the_episodes():
    mixed = MixedSource({"runner": Const(0.0)}, {"runner": Const(1.0)}, 0.25, 64, seed=1)
    obs = {"vec": np.zeros((64, 2, 3), np.float32)}
    shares = []
    for _ in range(200):
        a = mixed.act("runner", obs, None)
        # an env's rows come from one source: the alternative exactly where it plays
        assert np.array_equal(a[:, 0, 0] == 1.0, mixed.use_alt) and (a == a[:, :1, :1]).all()
        shares.append(mixed.use_alt.mean())
        before = mixed.use_alt.copy()
        reset = np.zeros(64, bool)
        reset[:16] = True
        mixed.on_reset(reset)
        assert np.array_equal(mixed.use_alt[16:], before[16:])  # only restarted episodes redraw
    assert mixed.bases["runner"].calls == mixed.alts["runner"].calls == 200  # both act every step
    assert abs(np.mean(shares) - 0.25) < 0.05
    info = {"episode_done": np.ones(64, bool), "reset": np.ones(64, bool)}
    assert np.array_equal(mixed.without_alt(info)["episode_done"], ~mixed.use_alt)
    again = MixedSource({"runner": Const(0.0)}, {"runner": Const(1.0)}, 0.25, 64, seed=99)
    again.load_state_dict(mixed.state_dict())
    mixed.on_reset(np.ones(64, bool))
    again.on_reset(np.ones(64, bool))
    assert np.array_equal(again.use_alt, mixed.use_alt) and again.alts["runner"].calls == 200


@pytest.mark.parametrize("stage,message", [
    ({"mix_share": 0.5}, "mix_share without mix"),
    ({"mix": {"runner": {"policy": "flee"}}}, "mix_share must be in (0, 1)"),
    ({"mix": {"runner": {"policy": "flee"}}, "mix_share": 1.0}, "mix_share must be in (0, 1)"),
    ({"mix": {"runner": {"policy": "learn"}}, "mix_share": 0.5}, "'learn' is not one"),
    ({"mix": {"runner": {"policy": "fly"}}, "mix_share": 0.5}, "policy must be one of"),
])
def test_bad_mix_stages_are_errors_naming_the_stage(stage, message):
    with pytest.raises(ValueError, match="stage 's'") as e:
        Stage.from_dict({"name": "s", **stage})
    assert message in str(e.value)


def test_a_mix_for_a_kind_that_still_learns_is_an_error(scenarios, tmp_path):
    values = {"scenario": str(scenarios / "smoke-all.toml"), "output": str(tmp_path), "num_envs": 2, "num_steps": 8,
              "total_steps": 32, "eval_episodes": 1, "threads": 1, "env_threads": 1, "learner": TINY,
              "selfplay": {"save_steps": 16, "freeze_step": 10_000},
              "curriculum": [{"name": "s", "mix": {"runner": {"policy": "flee"}}, "mix_share": 0.5}]}
    with pytest.raises(ValueError, match=r"stage 's': mix \['runner'\] while they learn"):
        train(TrainConfig.from_dict(values), tmp_path, progress=False)


def test_a_config_extending_a_shipped_one_from_another_folder_finds_its_files(tmp_path):
    """The base's relative paths (scenario, `init`, a checkpoint runner) are its own, not
    the extending file's: before, `init` and policy paths were looked up from the extending
    file's folder, and a sweep config written elsewhere could not find its checkpoint."""
    for name in ("scale-3", "paper-dagger"):
        mine = tmp_path / "mine" / f"{name}.toml"
        mine.parent.mkdir(exist_ok=True)
        mine.write_text(f'extends = "{(CONFIGS / name).with_suffix(".toml")}"\n[learner]\nlr = 3e-4\n')
        shipped, cfg = load_train_config(CONFIGS / f"{name}.toml"), load_train_config(mine)
        assert cfg.learner.lr == 3e-4
        assert Path(cfg.scenario).resolve() == Path(shipped.scenario).resolve()
        assert cfg.init and Path(cfg.init).resolve() == Path(shipped.init).resolve() and Path(cfg.init).is_file()
        for kind, pol in shipped.policies.items():
            if getattr(pol, "path", None):
                assert Path(cfg.policies[kind].path).resolve() == Path(pol.path).resolve()
                assert Path(cfg.policies[kind].path).is_file()


def _per_level(scenarios, out, total):
    batch = 4 * 32
    return TrainConfig.from_dict({
        "scenario": str(scenarios / "smoke-all.toml"), "output": str(out), "num_envs": 4, "num_steps": 32,
        "total_steps": total * batch, "threads": 1, "env_threads": 1, "checkpoint_every": 1, "eval_episodes": 2,
        "learner": TINY, "selfplay": {"schedule": "per-level", "save_steps": batch},
        "curriculum": [
            {"name": "catchers", "steps": 3 * batch, "runner_steps": 2 * batch,
             "overrides": {"robots.observer.count": 0, "robots.communication.count": 0,
                           "comms.runner_positions": "given", "episode.max_steps": 40}},
            {"name": "full team", "runner_steps": 2 * batch, "overrides": {"episode.max_steps": 40}},
        ],
    }), batch


def _snapshot(out, sid):
    return torch.load(out / "selfplay" / "runner" / f"{sid:06d}.pt", weights_only=True)["runner"]


def test_per_level_self_play_trains_the_runners_in_every_level_and_freezes_the_last(scenarios, tmp_path):
    """`schedule = "per-level"`: in each of two levels the runners learn for the stage's
    `runner_steps` (their weights change in both), then freeze; a level row records each
    freeze; π_r^T (the summary's, the exported `runners_frozen.pt`) is the last level's;
    no runner snapshot falls outside the learning windows; a run killed inside the second
    level's learning window resumes to the same checkpoint bit for bit (the runners'
    critic, parked at the first freeze, comes back with it)."""
    torch.set_num_threads(1)
    cfg, batch = _per_level(scenarios, tmp_path / "run", 6)
    summary = train(cfg, tmp_path / "run", progress=False)
    sp = summary["selfplay"]
    levels = sp["levels"]
    assert [(r["stage"], r["start_step"], r["freeze_step"]) for r in levels] == [(0, 0, 2 * batch), (1, 3 * batch, 5 * batch)]
    for r in levels:
        assert sum(r["episodes"].values()) > 0 and r["runner_elo"] > 0
    assert sp["frozen_runner"] == levels[-1]["frozen_runner"]
    steps = sorted(s["step"] for s in sp["pools"]["runner"])
    assert all(s <= 2 * batch or 3 * batch <= s <= 5 * batch for s in steps), steps
    out = tmp_path / "run"
    first = {s["step"]: s["id"] for s in sp["pools"]["runner"]}[0]
    w0, w1, w2 = (_snapshot(out, i) for i in (first, levels[0]["frozen_runner"], levels[1]["frozen_runner"]))
    assert any(not torch.equal(w0[k], w1[k]) for k in w0), "the runners did not learn in level 1"
    assert any(not torch.equal(w1[k], w2[k]) for k in w1), "the runners did not learn in level 2"
    exported = torch.load(out / "runners_frozen.pt", weights_only=True)
    actors = exported["learner"]["actors"] if "learner" in exported else exported
    got = {k[len("runner."):]: v for k, v in actors.items() if k.startswith("runner.")}
    assert got.keys() == w2.keys() and all(torch.equal(got[k], w2[k]) for k in w2)

    # The same run in pieces: to the end of level 1's learning, to the end of level 1 (the
    # runners' critic parked in the checkpoint), into level 2 (given back), to the end.
    again = tmp_path / "again"
    ckpts = {}
    for i, n in enumerate((2, 3, 4, 6)):
        last = train(_per_level(scenarios, again, n)[0], again, resume=i > 0, progress=False)
        ckpts[n] = read_checkpoint(again / "checkpoint.pt")
    critic = {k: v for k, v in ckpts[2]["learner"]["critics"].items() if k.startswith("runner.")}
    parked = ckpts[3]["extra"]["parked"]["runner"]
    assert ckpts[3]["learner"]["teams"] == ["catching"] and critic.keys() == parked["critics"].keys()
    assert all(torch.equal(critic[k], parked["critics"][k]) for k in critic)
    assert ckpts[4]["learner"]["teams"] == ["catching", "runner"] and "runner" not in ckpts[4]["extra"]["parked"]
    count = lambda c: sum(n["count"] for n in c["learner"]["value_norm"]["runner"].values())  # noqa: E731
    assert count(ckpts[4]) > count(ckpts[2]), "the runners' value normaliser started afresh in level 2"
    assert last["selfplay"]["levels"] == levels
    # Each stage's end is kept: stage 0's team is the one of the checkpoint at its end.
    assert [s["checkpoint"] for s in summary["stages"]] == ["stages/stage-0.pt", "stages/stage-1.pt"]
    end0 = read_checkpoint(out / "stages" / "stage-0.pt")
    assert end0["extra"]["env_steps"] == 3 * batch and end0["collector"] is None
    for group in ("actors", "critics"):
        assert all(torch.equal(v, ckpts[3]["learner"][group][k]) for k, v in end0["learner"][group].items())
    final = read_checkpoint(out / "stages" / "stage-1.pt")["learner"]["actors"]
    assert all(torch.equal(v, read_checkpoint(out / "checkpoint.pt")["learner"]["actors"][k]) for k, v in final.items())
    a, b = read_checkpoint(out / "checkpoint.pt")["learner"], ckpts[6]["learner"]
    for group in ("actors", "critics"):
        assert a[group].keys() == b[group].keys()
        assert all(torch.equal(a[group][k], b[group][k]) for k in a[group]), group


def test_per_level_config_errors_name_what_is_wrong(scenarios, tmp_path):
    cfg, _ = _per_level(scenarios, tmp_path, 6)
    values = cfg.to_dict()
    with pytest.raises(ValueError, match="only the \\[selfplay\\] schedule \"per-level\" reads"):
        TrainConfig.from_dict({**values, "selfplay": {"schedule": "time-constrained"}})
    with pytest.raises(ValueError, match="needs runner_steps in at least one"):
        TrainConfig.from_dict({**values, "curriculum": [{**s, "runner_steps": None} for s in values["curriculum"]]})
    with pytest.raises(ValueError, match="exceed the stage's steps"):
        TrainConfig.from_dict({**values, "curriculum": [{**values["curriculum"][0], "runner_steps": 10**6},
                                                         values["curriculum"][1]]})
