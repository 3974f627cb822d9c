"""End-to-end tests of `corral train` on the real env: the catchers learn to catch on a
smoke scenario; config errors name the key and the file. (Resume and the shared loop:
`test_training.py`.)"""

from __future__ import annotations

import json

import numpy as np
import pytest

import corral
from corral.learner import PocaLearner, RandomPolicy
from corral.training import TrainConfig, load_train_config, train
from corral.training.summary import final_evaluation

# The learning smoke setup (scenarios/smoke-learn.toml: 2 catchers, 1 runner, 10 m arena),
# the runner fleeing at half speed from the catchers it sees (its own grid).
SMOKE = {
    "policies": {"runner": {"policy": "flee", "sense": "grid", "speed": 0.5}},
}


def _config(scenarios, out, **kw) -> TrainConfig:
    values = {"scenario": str(scenarios / "smoke-learn.toml"), "output": str(out), "env_threads": 1, **SMOKE, **kw}
    return TrainConfig.from_dict(values)


def test_trained_catchers_catch_3x_more_than_untrained_and_beat_random(scenarios, tmp_path):
    cfg = _config(scenarios, tmp_path / "run", seed=0, num_envs=16, num_steps=64, total_steps=80_000,
                  checkpoint_every=1000, eval_episodes=16)
    summary = train(cfg, tmp_path / "run", progress=False)
    scenario = corral.load_scenario(cfg.scenario, **cfg.overrides)
    spec = corral.VecEnv(scenario, 1).spec
    untrained = PocaLearner(spec, cfg.learner, seed=cfg.seed, teams=["catching"])
    catch = "catch_steps"

    def mean_catch(sources) -> float:
        result = final_evaluation(cfg, scenario, sources)
        return float(np.mean(result["metrics"][:, result["metric_names"].index(catch)]))

    trained = summary["final_metrics"][catch]["mean"]
    # The untrained policy played deterministically (tanh of its mean) and sampling.
    before = mean_catch({"catcher": untrained.snapshot("catcher", deterministic=True)})
    before_sampled = mean_catch({"catcher": untrained.snapshot("catcher", deterministic=False, seed=1)})
    random = mean_catch({"catcher": RandomPolicy(2, seed=1)})
    print(f"\ncatch steps per episode (16 episodes of 200 steps): trained {trained:.1f}, "
          f"untrained {before:.1f} (sampling {before_sampled:.1f}), random {random:.1f}; "
          f"{summary['env_steps']} env steps in {summary['wall_time_s']:.0f} s ({summary['sps']:.0f} env-steps/s)")
    assert trained >= 3.0 * max(before, before_sampled)
    assert trained > random
    assert trained >= 30.0
    for name in ("summary.json", "learning_curve.png", "trajectories.png", "checkpoint.pt", "config.json"):
        assert (tmp_path / "run" / name).stat().st_size > 0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["env_steps"] == summary["env_steps"]


def test_training_config_errors_name_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('scenario = "x.toml"\nnum_envz = 4\n')
    with pytest.raises(ValueError, match="num_envz"):
        load_train_config(path)
    path.write_text('scenario = "x.toml"\n[learner]\nlrr = 1.0\n')
    with pytest.raises(ValueError, match="lrr"):
        load_train_config(path)
    path.write_text('scenario = "x.toml"\n[policies.runner]\npolicy = "chase"\n')
    with pytest.raises(ValueError, match="chase"):
        load_train_config(path)
    cases = {
        '[policies.runner]\npolicy = "flee"\nsped = 0.5\n': r"\[policies.runner\].*'sped'",
        '[selfplay]\nfreeze = 10\n': r"\[selfplay\].*'freeze'",
        '[[curriculum]]\nname = "a"\nstep = 10\n': r"'a'.*'step'",
    }
    for body, words in cases.items():
        path.write_text('scenario = "x.toml"\n' + body)
        with pytest.raises(ValueError, match=words) as err:
            load_train_config(path)
        assert str(path) in str(err.value)


def test_scripted_stage_then_selfplay_team_catches_a_runner_as_fast_as_it(scenarios, tmp_path):
    """The paper pipeline's real path on the smoke arena: a stage against a scripted runner
    fleeing at full speed (as fast as the catchers) with the approach shaping, then
    time-constrained self-play (the runner learns, then freezes). The trained catchers,
    played deterministically against the full-speed flee runner, must catch clearly more
    than the untrained ones on the same evaluation episodes."""
    from corral.learner.checkpoint import policy_from_checkpoint

    run = tmp_path / "run"
    flee = {"policy": "flee", "sense": "grid", "speed": 1.0}
    cfg = TrainConfig.from_dict({
        "scenario": str(scenarios / "smoke-learn.toml"), "output": str(run), "env_threads": 1, "seed": 3,
        "num_envs": 16, "num_steps": 64, "total_steps": 73_728, "checkpoint_every": 1000, "eval_episodes": 16,
        "curriculum": [
            {"name": "scripted", "steps": 40_960, "policies": {"runner": flee},
             "overrides": {"rewards.approach": 0.5}},
            {"name": "self-play", "overrides": {"rewards.approach": 0.25}},
        ],
        "selfplay": {"schedule": "time-constrained", "freeze_step": 57_344, "save_steps": 8_192},
    })
    summary = train(cfg, run, progress=False)
    assert [s["name"] for s in summary["stages"]] == ["scripted", "self-play"]
    assert summary["teams_trained"] == ["catching"], "the runners froze before the end"
    scenario = corral.load_scenario(cfg.scenario)
    spec = corral.VecEnv(scenario, 1).spec
    eval_cfg = TrainConfig.from_dict({**cfg.to_dict(), "curriculum": [], "selfplay": None, "seed": 1000,
                                      "policies": {"runner": flee}})
    trained = policy_from_checkpoint(str(run / "checkpoint.pt"), spec, "catcher", deterministic=True)
    untrained = PocaLearner(spec, cfg.learner, seed=cfg.seed, teams=["catching"]).snapshot("catcher", deterministic=True)
    col = "catch_steps"

    def catches(source) -> np.ndarray:
        result = final_evaluation(eval_cfg, scenario, {"catcher": source})
        return result["metrics"][:, result["metric_names"].index(col)]

    after, before = catches(trained), catches(untrained)
    print(f"\ncatch steps vs a full-speed flee runner (16 episodes, seeds disjoint from training): trained "
          f"{after.mean():.1f} (SD {after.std():.1f}), untrained {before.mean():.1f} (SD {before.std():.1f}); "
          f"{summary['env_steps']} env steps in {summary['wall_time_s']:.0f} s")
    assert after.mean() >= 2.0 * before.mean() + 10.0
