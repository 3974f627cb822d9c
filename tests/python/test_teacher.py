"""A curriculum stage's `teacher` (DAgger next to MA-POCA, `corral.training.teacher`): the
config is checked, the collector labels the first `envs` envs with the greedy team's
actions on the learner's own states and only where the team sees a runner, the imitation
term is the masked squared error of the squashed mean, it pulls the catchers towards the
teacher, and a run with a teacher stage resumes bit-for-bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import corral
from corral.baselines import make_team
from corral.learner import PocaLearner
from corral.learner.checkpoint import save_checkpoint
from corral.learner.losses import imitation_loss
from corral.learner.poca_config import PocaConfig
from corral.learner.rollout import Collector
from corral.train import main
from corral.training import TrainConfig, train
from corral.training.config import Stage, TeacherConfig, load_train_config
from corral.training.teacher import ScriptedTeacher
from test_training import TINY, Killed, assert_same_run, kill_at_update


@pytest.mark.parametrize("teacher,message", [
    ({"team": "s2m2"}, "teacher team must be one of"),
    ({"envs": 0}, "teacher envs must be >= 1"),
    ({"weight": -1.0}, "teacher weights must be >= 0"),
    ({"kinds": []}, "at least one learned kind"),
    ({"sensing": "radio"}, "sensing must be 'obs' or 'state'"),
    ({"assignment": "closest"}, "assignment must be 'nearest' or 'hungarian'"),
    ({"wieght": 1.0}, "wieght"),
    ("greedy", "teacher must be a table"),
    ({"team": "checkpoint"}, "a checkpoint teacher needs path"),
    ({"team": "pursuit", "path": "a.pt"}, "teacher path is for team = \"checkpoint\""),
    ({"team": "checkpoint", "path": "a.pt", "sensing": "state"}, "sensing must be 'obs'"),
])
def test_bad_teacher_tables_are_errors_naming_the_stage(teacher, message):
    with pytest.raises(ValueError, match="stage 's'") as e:
        Stage.from_dict({"name": "s", "teacher": teacher})
    assert message in str(e.value)


def test_the_teacher_weight_is_linear_over_the_stage_and_round_trips():
    tc = Stage.from_dict({"name": "s", "teacher": {"weight": 1.0, "final_weight": 0.2}}).teacher
    assert isinstance(tc, TeacherConfig) and tc.kinds == ["catcher"] and tc.envs == 32
    assert [tc.weight_at(p) for p in (-1.0, 0.0, 0.5, 1.0, 2.0)] == pytest.approx([1.0, 1.0, 0.6, 0.2, 0.2])
    values = {"scenario": "scenarios/smoke-all.toml", "curriculum": [{"name": "s", "teacher": {"envs": 3}}]}
    cfg = TrainConfig.from_dict(values)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_imitation_loss_is_the_squashed_mean_error_over_labelled_robots_that_acted():
    class Buf:
        teacher = {"catcher": torch.tensor([[[[0.5, -0.5], [0.9, 0.0]]], [[[0.0, 0.0], [-0.3, 0.3]]]])}  # (T=2, E=1, n=2, 2)
        teacher_mask = {"catcher": torch.tensor([[[True, False]], [[True, True]]])}

    mean = torch.zeros(2, 2, 2, requires_grad=True)  # (M=2 env-steps, n, A)
    acted = torch.tensor([[True, True], [True, False]])
    loss, share = imitation_loss(mean, Buf(), "catcher", torch.tensor([0, 1]), acted)
    # labelled & acted: (step 0, robot 0) and (step 1, robot 0); tanh(0) = 0
    assert float(loss.detach()) == pytest.approx(((0.5 ** 2 + 0.5 ** 2) + 0.0) / 2)
    assert float(share) == pytest.approx(2 / 3)
    loss.backward()
    assert torch.all(mean.grad[0, 1] == 0) and torch.all(mean.grad[1, 1] == 0)  # unlabelled / idle robots
    assert mean.grad[0, 0, 0] < 0 < mean.grad[0, 0, 1]  # descent moves tanh(μ) towards (0.5, -0.5)


def _env(scenarios: Path, n: int = 4, **overrides) -> corral.VecEnv:
    sc = corral.load_scenario(str(scenarios / "smoke-all.toml"), **{"episode.max_steps": 40, **overrides})
    return corral.VecEnv(sc, num_envs=n, seed=11, threads=1)


def test_the_collector_labels_the_first_envs_with_the_greedy_actions_where_a_runner_is_seen(scenarios):
    env = _env(scenarios)
    cfg = PocaConfig(**TINY)
    learner = PocaLearner(env.spec, cfg, seed=0)
    runners = {"runner": corral.learner.FleePolicy(env.spec, kind="runner", seed=1, speed=0.5)}
    tc = TeacherConfig(kinds=["catcher"], envs=3)
    teacher = ScriptedTeacher(tc, env, list(learner.kinds), seed=0)
    collector = Collector(env, learner, 16, runners, teacher)
    collector.reset(seed=4)
    reference = make_team("greedy", env, 0, sensing="obs")["catcher"]
    obs0, _, state0 = collector.latest()
    want = reference.act("catcher", {k: np.asarray(v)[:3] for k, v in obs0["catcher"].items()}, np.asarray(state0)[:3])
    buf = collector.collect()
    assert torch.allclose(buf.teacher["catcher"][0, :3], torch.from_numpy(want))
    mask = buf.teacher_mask["catcher"]
    assert not mask[:, 3:].any()  # only the first `envs` envs
    sees = buf.obs["catcher"]["runners_mask"][:-1, :3].flatten(2).any(-1)  # (T, 3)
    assert torch.equal(mask[:, :3], sees[..., None].expand(-1, -1, 2) & buf.alive["catcher"][:-1, :3])
    assert mask.any() and torch.all(buf.teacher["catcher"].abs() <= 1.0)
    blind = _env(scenarios, **{"comms.runner_positions": "relay", "robots.observer.count": 0,
                               "robots.communication.count": 0, "robots.catcher.grid": {"size": 2, "cell": 0.5}})
    learner_b = PocaLearner(blind.spec, cfg, seed=0)
    runners_b = {"runner": corral.learner.FleePolicy(blind.spec, kind="runner", seed=1, speed=0.5)}
    c = Collector(blind, learner_b, 4, runners_b, ScriptedTeacher(tc, blind, list(learner_b.kinds)))
    c.reset(seed=4)
    b = c.collect()
    sees_b = b.obs["catcher"]["runners_mask"][:-1, :3].flatten(2).any(-1)
    assert torch.equal(b.teacher_mask["catcher"][:, :3], sees_b[..., None].expand(-1, -1, 2))


def test_the_pursuit_teacher_is_the_greedy_catchers_after_their_nearest_runner_without_avoidance(scenarios):
    env = _env(scenarios)
    obs, info = env.reset(seed=2)
    state = np.asarray(info["global_state"])
    teacher = ScriptedTeacher(TeacherConfig(team="pursuit", envs=4), env, ["catcher", "observer", "communication"])
    act, labelled = teacher.label("catcher", obs["catcher"], state)
    ref = make_team("greedy", env, 0, sensing="obs", assignment="nearest", avoidance=False)["catcher"]
    assert np.array_equal(act, ref.act("catcher", obs["catcher"], state))
    assert labelled.shape == act.shape[:2]


def test_a_teacher_for_a_kind_that_is_not_learned_is_an_error(scenarios):
    env = _env(scenarios)
    with pytest.raises(ValueError, match=r"teacher kinds \['runner'\] are not learned"):
        ScriptedTeacher(TeacherConfig(kinds=["runner"]), env, ["catcher", "observer", "communication"])


def teacher_run(scenarios: Path, out: Path, weight: float, total: int = 16 * 30, **kw) -> TrainConfig:
    """Catchers, observer and comm robot against half-speed flee runners whose positions
    every catcher is given (so the teacher labels every step); one stage whose greedy
    teacher labels every env."""
    values = {"scenario": str(scenarios / "smoke-all.toml"), "output": str(out), "seed": 2, "num_envs": 2,
              "num_steps": 8, "total_steps": total, "checkpoint_every": 3, "eval_episodes": 1, "threads": 1,
              "env_threads": 1, "learner": {**TINY, "lr": 3e-3}, "overrides": {"episode.max_steps": 40, "comms.runner_positions": "given"},
              "policies": {"runner": {"policy": "flee", "speed": 0.5}},
              "curriculum": [{"name": "taught", "teacher": {"envs": 2, "weight": weight, "final_weight": weight}}], **kw}
    return TrainConfig.from_dict(values)


def _fit_error(learner: PocaLearner, buf) -> float:
    """Mean `‖tanh(μ) − a*‖²` of the catchers over the labelled robots of `buf`."""
    with torch.no_grad():
        t, e, n = buf.teacher_mask["catcher"].shape
        obs = {k: v[:t].flatten(0, 2) for k, v in buf.obs["catcher"].items()}
        mean, _ = learner.actors["catcher"](obs)
        err = ((torch.tanh(mean).view(t, e, n, -1) - buf.teacher["catcher"]) ** 2).sum(-1)
        return float(err[buf.teacher_mask["catcher"]].mean())


def test_the_imitation_term_pulls_the_catchers_towards_the_teacher(scenarios):
    """MA-POCA updates on one labelled rollout, with and without the imitation term, from the
    same weights: with it the catchers' squashed means come much closer to the greedy
    actions on that rollout; without it they do not."""
    torch.set_num_threads(1)
    env = _env(scenarios, 4, **{"comms.runner_positions": "given"})
    errors = {}
    for weight in (0.0, 5.0):
        runners = {"runner": corral.learner.FleePolicy(env.spec, kind="runner", seed=1, speed=0.5)}
        learner = PocaLearner(env.spec, PocaConfig(**{**TINY, "lr": 3e-3}), seed=0)
        collector = Collector(env, learner, 16, runners, ScriptedTeacher(TeacherConfig(envs=4), env, list(learner.kinds)))
        collector.reset(seed=4)
        buf = collector.collect()
        assert buf.teacher_mask["catcher"].all()  # positions given: every robot is labelled
        before = _fit_error(learner, buf)
        learner.imitation_weight = weight
        for _ in range(30):
            learner.update(buf)
        errors[weight] = (before, _fit_error(learner, buf))
    assert errors[0.0][0] == pytest.approx(errors[5.0][0])  # same start
    assert errors[5.0][1] < 0.5 * errors[5.0][0], errors
    assert errors[5.0][1] < 0.5 * errors[0.0][1], errors


def test_a_run_with_a_teacher_stage_killed_mid_stage_resumes_bit_for_bit(scenarios, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    full = train(teacher_run(scenarios, tmp_path / "full", 1.0, total=16 * 6), tmp_path / "full", progress=False)
    assert full["stages"][0]["name"] == "taught"
    kill_at_update(monkeypatch, 5)
    with pytest.raises(Killed):
        train(teacher_run(scenarios, tmp_path / "cut", 1.0, total=16 * 6), tmp_path / "cut", progress=False)
    monkeypatch.undo()
    assert main(["--resume", str(tmp_path / "cut"), "--quiet"]) == 0
    assert_same_run(tmp_path / "full", tmp_path / "cut")


def test_a_checkpoint_teacher_labels_every_robot_of_its_envs_with_the_checkpoints_deterministic_actions(scenarios, tmp_path):
    """`team = "checkpoint"`: the labels are the checkpoint's `tanh(mean)` in the learner's
    own states, for every living robot of the first `envs` envs, runner in sight or not;
    its path resolves against the config file; a missing file or kind is an error."""
    torch.set_num_threads(1)
    env = _env(scenarios, **{"comms.runner_positions": "relay", "robots.observer.count": 0,
                             "robots.communication.count": 0, "robots.catcher.grid": {"size": 2, "cell": 0.5}})
    anchor = PocaLearner(env.spec, PocaConfig(**TINY), seed=7)
    save_checkpoint(tmp_path / "anchor" / "checkpoint.pt", anchor)
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "run.toml").write_text(
        f'scenario = "{scenarios / "smoke-all.toml"}"\n[[curriculum]]\nname = "anchored"\n'
        'teacher = { team = "checkpoint", path = "../anchor/checkpoint.pt", envs = 3, weight = 1.0 }\n')
    tc = load_train_config(tmp_path / "cfg" / "run.toml").curriculum[0].teacher
    assert Path(tc.path).resolve() == (tmp_path / "anchor" / "checkpoint.pt").resolve()
    learner = PocaLearner(env.spec, PocaConfig(**TINY), seed=0)  # other weights than the anchor's
    runners = {"runner": corral.learner.FleePolicy(env.spec, kind="runner", seed=1, speed=0.5)}
    collector = Collector(env, learner, 16, runners, ScriptedTeacher(tc, env, list(learner.kinds)))
    collector.reset(seed=4)
    obs0, _, _ = collector.latest()
    first = {k: np.array(v)[:3] for k, v in obs0["catcher"].items()}  # copies: the env writes its arrays in place
    buf = collector.collect()
    want = anchor.snapshot("catcher", deterministic=True).act("catcher", first, None)
    assert torch.allclose(buf.teacher["catcher"][0, :3], torch.from_numpy(want), atol=1e-6)
    mine = learner.snapshot("catcher", deterministic=True).act("catcher", first, None)
    assert not np.allclose(want, mine, atol=1e-3)  # the labels are the anchor's, not the learner's own
    mask = buf.teacher_mask["catcher"]
    assert torch.equal(mask[:, :3], buf.alive["catcher"][:-1, :3]) and not mask[:, 3:].any()
    sees = buf.obs["catcher"]["runners_mask"][:-1, :3].flatten(2).any(-1)
    assert not sees.all()  # some labelled steps see no runner: the anchor holds the search too
    with pytest.raises(ValueError, match="is not a file"):
        ScriptedTeacher(TeacherConfig(team="checkpoint", path=str(tmp_path / "none.pt")), env, list(learner.kinds))
    with pytest.raises(ValueError, match=r"no policy for kinds \['catcher'\]"):
        only_obs = PocaLearner(_env(scenarios, **{"robots.catcher.count": 0}).spec, PocaConfig(**TINY), seed=0)
        save_checkpoint(tmp_path / "obs.pt", only_obs)
        ScriptedTeacher(TeacherConfig(team="checkpoint", path=str(tmp_path / "obs.pt")), env, list(learner.kinds))
