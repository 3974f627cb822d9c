"""The one training loop (`corral.training.loop`) on the real env with tiny networks: runs
killed mid-stage resume bit-for-bit (plain, and curriculum + self-play across the freeze),
checkpoints leave the envs alone, a plain run and the paper pipeline write one summary
schema, and the test-only fake env's spec has the real spec's layout."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

import corral
from corral.learner import PocaLearner, read_checkpoint
from corral.train import main
from corral.training import TrainConfig, load_train_config, train
from corral.training.policy_config import FleeConfig
from corral.training.summary import SCHEMA
from fake_env import FakeVecEnv

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TINY = {"hidden": 16, "embed": 16, "heads": 2, "epochs": 1, "num_minibatches": 2}
FLEE = {"runner": {"policy": "flee", "sense": "grid", "speed": 0.5}}


class Killed(Exception):
    """Stands in for SIGKILL: nothing after it runs, no checkpoint is written."""


def kill_at_update(monkeypatch, n: int) -> None:
    """The `n`-th `PocaLearner.update` of the process dies before updating (its rollout
    has stepped the envs and logged the actions)."""
    original = PocaLearner.update
    calls = {"n": 0}

    def update(self, buffer):
        calls["n"] += 1
        if calls["n"] == n:
            raise Killed
        return original(self, buffer)

    monkeypatch.setattr(PocaLearner, "update", update)


def assert_same_run(a: Path, b: Path) -> None:
    """Final weights, Adam state, normalisers, generators, curves and metrics are equal."""
    ca, cb = read_checkpoint(a / "checkpoint.pt"), read_checkpoint(b / "checkpoint.pt")
    la, lb = ca["learner"], cb["learner"]
    assert la["teams"] == lb["teams"] and la["updates"] == lb["updates"]
    for group in ("actors", "critics"):
        assert la[group].keys() == lb[group].keys()
        for key in la[group]:
            assert torch.equal(la[group][key], lb[group][key]), key
    sa, sb = la["optimizer"]["state"], lb["optimizer"]["state"]
    assert sa.keys() == sb.keys()
    for i in sa:
        assert all(torch.equal(sa[i][k], sb[i][k]) for k in sa[i]), i
    assert la["value_norm"] == lb["value_norm"]
    assert torch.equal(la["sample_generator"], lb["sample_generator"])
    assert torch.equal(la["update_generator"], lb["update_generator"])
    assert ca["extra"]["record"] == cb["extra"]["record"]
    assert ca["extra"]["env_steps"] == cb["extra"]["env_steps"]
    ja, jb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    assert ja["final_metrics"] == jb["final_metrics"]
    assert [s["final_train_metrics"] for s in ja["stages"]] == [s["final_train_metrics"] for s in jb["stages"]]
    assert [(s["name"], s["steps"]) for s in ja["stages"]] == [(s["name"], s["steps"]) for s in jb["stages"]]
    assert ja["selfplay"] == jb["selfplay"]


def plain(scenarios: Path, out: Path, **kw) -> TrainConfig:
    values = {"scenario": str(scenarios / "smoke-learn.toml"), "output": str(out), "seed": 3, "num_envs": 2,
              "num_steps": 8, "total_steps": 128, "checkpoint_every": 3, "eval_episodes": 2, "threads": 1,
              "env_threads": 1, "learner": TINY, "policies": FLEE, "overrides": {"episode.max_steps": 30}, **kw}
    return TrainConfig.from_dict(values)


@pytest.mark.parametrize("replay_limit", [1_000_000, 16], ids=["replayed", "reset-at-checkpoints"])
def test_plain_run_killed_mid_stage_resumes_bit_for_bit(scenarios, tmp_path, monkeypatch, replay_limit):
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "full", replay_limit=replay_limit), tmp_path / "full", progress=False)
    kill_at_update(monkeypatch, 5)  # the last checkpoint is at update 3
    with pytest.raises(Killed):
        train(plain(scenarios, tmp_path / "cut", replay_limit=replay_limit), tmp_path / "cut", progress=False)
    assert read_checkpoint(tmp_path / "cut" / "checkpoint.pt")["extra"]["update"] == 3
    monkeypatch.undo()
    assert main(["--resume", str(tmp_path / "cut"), "--quiet"]) == 0
    assert_same_run(tmp_path / "full", tmp_path / "cut")


def test_sim_probe_is_recorded_per_session_and_leaves_training_alone(scenarios, tmp_path, monkeypatch, capsys):
    """`--probe-sim`: each session's provenance entry holds the simulator's env-steps/s at its
    start and (when it finishes) its end, and the run trains as one without probes."""
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "plain"), tmp_path / "plain", progress=False)
    kill_at_update(monkeypatch, 5)
    with pytest.raises(Killed):
        train(plain(scenarios, tmp_path / "probed"), tmp_path / "probed", progress=False, probe_sim=True)
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["--resume", str(tmp_path / "probed"), "--quiet", "--probe-sim"]) == 0
    assert "simulator " in capsys.readouterr().out
    assert_same_run(tmp_path / "plain", tmp_path / "probed")
    sessions = json.loads((tmp_path / "probed" / "summary.json").read_text())["provenance"]
    assert len(sessions) == 2
    for s in sessions:
        probe = s["sim_probe"]
        assert probe["scenario"].startswith("smoke-learn") and probe["envs"] == 64 and probe["threads"] == 1
        assert probe["start"] > 0
    assert sessions[0]["sim_probe"]["end"] is None  # killed: it never reached its end
    assert sessions[1]["sim_probe"]["end"] > 0
    assert "sim_probe" not in json.loads((tmp_path / "plain" / "summary.json").read_text())["provenance"][0]


def test_checkpoints_do_not_touch_the_envs(scenarios, tmp_path):
    """A run that checkpoints after every update trains exactly as one that never does."""
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "often", checkpoint_every=1), tmp_path / "often", progress=False)
    train(plain(scenarios, tmp_path / "never", checkpoint_every=1000), tmp_path / "never", progress=False)
    assert_same_run(tmp_path / "often", tmp_path / "never")


def pipeline(scenarios: Path, out: Path, mix: bool = False) -> TrainConfig:
    """Three stages (catchers; + observers; + communication robot) of 2, 3 and 3 updates,
    runner snapshots every update and the runners frozen after update 4 (with `mix`, flee
    runners play instead of the frozen ones in half the episodes of stage 3)."""
    batch = 2 * 8
    short = {"episode.max_steps": 20}
    values = {
        "scenario": str(scenarios / "smoke-all.toml"), "output": str(out), "seed": 5, "num_envs": 2, "num_steps": 8,
        "total_steps": 8 * batch, "checkpoint_every": 3, "eval_episodes": 2, "threads": 1, "env_threads": 1,
        "learner": TINY, "selfplay": {"save_steps": batch, "freeze_step": 4 * batch, "window": 3},
        "curriculum": [
            {"name": "1", "steps": 2 * batch, "overrides": {"robots.observer.count": 0, "robots.communication.count": 0,
                                                            "comms.runner_positions": "given", **short}},
            {"name": "2", "steps": 3 * batch, "overrides": {"robots.communication.count": 0, **short}},
            {"name": "3", "overrides": short,
             **({"mix": {"runner": {"policy": "flee"}}, "mix_share": 0.5} if mix else {})},
        ],
    }
    return TrainConfig.from_dict(values)


@pytest.mark.parametrize("kill,mix", [(5, False), (7, False), (7, True)],
                         ids=["stage-2-after-the-freeze", "stage-3", "stage-3-mixed-with-flee-runners"])
def test_curriculum_selfplay_run_killed_mid_stage_resumes_bit_for_bit(scenarios, tmp_path, monkeypatch, kill, mix):
    torch.set_num_threads(1)
    full = train(pipeline(scenarios, tmp_path / "full", mix), tmp_path / "full", progress=False)
    assert [s["name"] for s in full["stages"]] == ["1", "2", "3"] and full["teams_trained"] == ["catching"]
    assert full["selfplay"]["frozen_runner"] is not None
    kill_at_update(monkeypatch, kill)
    with pytest.raises(Killed):
        train(pipeline(scenarios, tmp_path / "cut", mix), tmp_path / "cut", progress=False)
    monkeypatch.undo()
    assert main(["--resume", str(tmp_path / "cut"), "--quiet"]) == 0
    assert_same_run(tmp_path / "full", tmp_path / "cut")
    files = {d: sorted(p.name for p in (tmp_path / d / "selfplay" / "runner").glob("*.pt")) for d in ("full", "cut")}
    assert files["full"] == files["cut"]


def record_update_teams(monkeypatch) -> list[list[str]]:
    """The teams of every learner update from here on, in order."""
    seen: list[list[str]] = []
    original = PocaLearner.update

    def update(self, buffer):
        seen.append(list(self.teams))
        return original(self, buffer)

    monkeypatch.setattr(PocaLearner, "update", update)
    return seen


def test_demo_and_paper_short_share_one_loop_and_one_summary_schema(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    seen = record_update_teams(monkeypatch)
    summaries, configs = {}, {}
    for name in ("demo", "paper-short"):
        cfg = configs[name] = load_train_config(CONFIGS / f"{name}.toml")
        cfg.num_envs, cfg.num_steps, cfg.total_steps, cfg.eval_episodes = 2, 8, 16, 1
        cfg.learner.hidden, cfg.learner.embed, cfg.learner.heads = 16, 16, 2
        cfg.overrides = {**cfg.overrides, "episode.max_steps": 10}
        summaries[name] = train(cfg, tmp_path / name, progress=False)
        on_disk = json.loads((tmp_path / name / "summary.json").read_text())
        assert on_disk == summaries[name]
    demo, paper = summaries["demo"], summaries["paper-short"]
    assert demo["schema"] == paper["schema"] == SCHEMA
    assert demo.keys() == paper.keys()
    assert demo["stages"][0].keys() <= paper["stages"][0].keys()
    assert [s["name"] for s in demo["stages"]] == ["train"] and demo["selfplay"] is None
    assert paper["selfplay"]["pools"]["runner"] and seen == [["catching"], ["catching", "runner"]]
    for name, summary in summaries.items():
        assert TrainConfig.from_dict(summary["config"]) == configs[name]


def test_run_level_scripted_policies_keep_the_selfplay_pool_out(scenarios, tmp_path, monkeypatch):
    """A config that extends a self-play config (its `[selfplay]` table inherited) and scripts
    the runners in `[policies]` trains the catching team against those runners in every
    stage: the pool does not play (before, it played and both teams learned)."""
    torch.set_num_threads(1)
    seen = record_update_teams(monkeypatch)
    cfg = load_train_config(CONFIGS / "paper-short.toml")
    assert cfg.selfplay is not None
    cfg.num_envs, cfg.num_steps, cfg.total_steps, cfg.eval_episodes = 2, 8, 48, 1
    cfg.learner.hidden, cfg.learner.embed, cfg.learner.heads = 16, 16, 2
    cfg.overrides = {**cfg.overrides, "episode.max_steps": 10}
    cfg.curriculum = cfg.curriculum[:1] + [replace(cfg.curriculum[-1], steps=None)]
    cfg.selfplay = replace(cfg.selfplay, freeze_step=32, save_steps=16)
    cfg.policies = {"runner": FleeConfig()}
    summary = train(cfg, tmp_path / "run", progress=False)
    assert seen == [["catching"]] * 3 and summary["teams_trained"] == ["catching"]
    assert summary["selfplay"] is None and not (tmp_path / "run" / "selfplay").exists()


def _layout(value):
    """Keys and value types of a spec, recursively (list entries by their first element)."""
    if isinstance(value, dict):
        return {k: _layout(v) for k, v in value.items() if k != "buffers"}
    if isinstance(value, list):
        return [_layout(value[0])] if value else []
    return type(value).__name__


def test_fake_env_spec_has_the_layout_of_the_real_spec(scenarios):
    real = corral.VecEnv(corral.load_scenario(str(scenarios / "smoke-all.toml")), 1).spec
    fake = FakeVecEnv({"catcher": 2, "observer": 1, "communication": 1, "runner": 2}).spec
    assert _layout(fake) == _layout(real)
    for key in ("categories", "reward_terms", "metrics", "state_robot_fields", "teams", "state_fields"):
        assert fake[key] == real[key], key
    assert [(k["kind"], k["team"], k["act_dim"], k["vec_fields"]) for k in fake["kinds"]] == \
        [(k["kind"], k["team"], k["act_dim"], k["vec_fields"]) for k in real["kinds"]]
    assert [[(e["name"], e["fields"]) for e in k["entities"]] for k in fake["kinds"]] == \
        [[(e["name"], e["fields"]) for e in k["entities"]] for k in real["kinds"]]
    # The buffers, their roles, dtypes and per-robot shapes (robot counts, grid sides and
    # list capacities are the fake's own).
    for f, r in zip(fake["kinds"], real["kinds"]):
        assert sorted(f["buffers"]) == sorted(r["buffers"]), f["kind"]
        for name, b in f["buffers"].items():
            rb = r["buffers"][name]
            assert (b["dtype"], b["role"], len(b["shape"])) == (rb["dtype"], rb["role"], len(rb["shape"])), (f["kind"], name)
            if name not in ("grid", "grid_channels", "runners", "runners_mask", "team", "team_mask"):
                assert b["shape"][1:] == rb["shape"][1:], (f["kind"], name)
    assert {k: (b["dtype"], b["role"], len(b["shape"])) for k, b in fake["buffers"].items()} == \
        {k: (b["dtype"], b["role"], len(b["shape"])) for k, b in real["buffers"].items()}


def test_init_starts_a_new_run_from_a_checkpoints_weights(scenarios, tmp_path, capsys):
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "a"), tmp_path / "a", progress=False)
    a = read_checkpoint(tmp_path / "a" / "checkpoint.pt")["learner"]
    # lr 0: Adam leaves the weights where the warm start put them.
    frozen = {**TINY, "lr": 0.0}
    cfg = plain(scenarios, tmp_path / "b", init=str(tmp_path / "a" / "checkpoint.pt"), learner=frozen, seed=11)
    capsys.readouterr()
    train(cfg, tmp_path / "b", progress=False)
    assert "[train] init:" not in capsys.readouterr().err  # quiet means quiet
    b = read_checkpoint(tmp_path / "b" / "checkpoint.pt")
    assert b["extra"]["env_steps"] == 128 and b["extra"]["update"] == 8, "a new run, not a resumed one"
    for group in ("actors", "critics"):
        assert a[group].keys() == b["learner"][group].keys()
        assert all(torch.equal(a[group][k], b["learner"][group][k]) for k in a[group]), group
    # Without init the same seed-11 run starts elsewhere.
    train(plain(scenarios, tmp_path / "c", learner=frozen, seed=11), tmp_path / "c", progress=False)
    c = read_checkpoint(tmp_path / "c" / "checkpoint.pt")["learner"]
    assert not all(torch.equal(a["actors"][k], c["actors"][k]) for k in a["actors"])


def test_init_optimizer_continues_the_checkpoints_adam_state(scenarios, tmp_path, capsys):
    """`init_optimizer`: a run started from a checkpoint takes its Adam moments and step counts
    (as a stage change inside one run does), so its optimiser continues where the checkpoint's
    stopped; without it Adam starts at step 0."""
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "a"), tmp_path / "a", progress=False)
    ckpt = str(tmp_path / "a" / "checkpoint.pt")
    a = read_checkpoint(ckpt)["learner"]["optimizer"]["state"]
    steps_a = {int(v["step"]) for v in a.values()}
    assert len(steps_a) == 1 and steps_a.pop() > 0
    one = {"total_steps": 16}  # one update of 2 envs x 8 steps
    runs = {}
    for name, carry in (("b", True), ("c", False)):
        capsys.readouterr()
        train(plain(scenarios, tmp_path / name, init=ckpt, init_optimizer=carry, **one), tmp_path / name, progress=True)
        assert ("[train] init_optimizer: Adam state of" in capsys.readouterr().err) == carry
        runs[name] = read_checkpoint(tmp_path / name / "checkpoint.pt")["learner"]["optimizer"]["state"]
    steps_a = int(next(iter(a.values()))["step"])
    fresh = {int(v["step"]) for v in runs["c"].values()}
    assert len(fresh) == 1 and 0 < fresh.pop() < steps_a
    per_update = int(next(iter(runs["c"].values()))["step"])
    assert {int(v["step"]) for v in runs["b"].values()} == {steps_a + per_update}
    # The second moment carried: after k Adam steps b's is at least β2^k times a's (plus the
    # new g² ≥ 0, β2 = 0.999).
    decay = 0.999 ** per_update * (1 - 1e-5)
    b2 = [runs["b"][i]["exp_avg_sq"] for i in sorted(a)]
    assert all(bool((x >= decay * a[i]["exp_avg_sq"]).all()) for x, i in zip(b2, sorted(a)))
    c2 = [runs["c"][i]["exp_avg_sq"] for i in sorted(a)]
    assert not all(bool((x >= decay * a[i]["exp_avg_sq"]).all()) for x, i in zip(c2, sorted(a)))
    with pytest.raises(ValueError, match="init_optimizer takes the Adam state of `init`"):
        plain(scenarios, tmp_path / "d", init_optimizer=True)


def test_init_from_another_architecture_or_a_missing_file_is_one_line(scenarios, tmp_path):
    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "a"), tmp_path / "a", progress=False)
    ckpt = str(tmp_path / "a" / "checkpoint.pt")
    wider = {**TINY, "hidden": 32}
    with pytest.raises(ValueError, match=r"init .*checkpoint.pt: checkpoint has hidden=16, this learner 32"):
        train(plain(scenarios, tmp_path / "b", init=ckpt, learner=wider), tmp_path / "b", progress=False)
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        train(plain(scenarios, tmp_path / "c", init=str(tmp_path / "nope.pt")), tmp_path / "c", progress=False)
    with pytest.raises(ValueError, match="--init starts a new run"):
        main(["--resume", str(tmp_path / "a"), "--init", ckpt, "--quiet"])


def test_a_learner_that_reads_the_runner_velocity_needs_a_scenario_that_reports_it(scenarios, tmp_path):
    torch.set_num_threads(1)
    with pytest.raises(ValueError, match=r'runner_velocity.*"comms.runner_velocity" = true'):
        train(plain(scenarios, tmp_path / "a", learner={**TINY, "runner_velocity": True}), tmp_path / "a", progress=False)
    reported = {"episode.max_steps": 30, "comms.runner_velocity": True}
    train(plain(scenarios, tmp_path / "b", learner={**TINY, "runner_velocity": True}, overrides=reported), tmp_path / "b",
          progress=False)
    assert read_checkpoint(tmp_path / "b" / "checkpoint.pt")["learner"]["config"]["runner_velocity"] is True


def test_init_carries_through_the_selfplay_pool_and_every_stage_of_a_curriculum(scenarios, tmp_path, capsys):
    torch.set_num_threads(1)
    train(pipeline(scenarios, tmp_path / "a"), tmp_path / "a", progress=False)
    a = read_checkpoint(tmp_path / "a" / "checkpoint.pt")["learner"]
    assert a["teams"] == ["catching"], "the runners froze: the checkpoint holds the catching team only"
    cfg = pipeline(scenarios, tmp_path / "b")
    cfg.init = str(tmp_path / "a" / "checkpoint.pt")
    cfg.learner = replace(cfg.learner, lr=0.0)  # the weights stay where the warm start put them
    train(cfg, tmp_path / "b", progress=True)
    assert "[train] init:" in capsys.readouterr().err
    b = read_checkpoint(tmp_path / "b" / "checkpoint.pt")["learner"]
    for group in ("actors", "critics"):
        assert a[group].keys() == b[group].keys()
        assert all(torch.equal(a[group][k], b[group][k]) for k in a[group]), group


def test_record_every_writes_an_evaluation_episode_per_checkpoint_and_leaves_training_alone(scenarios, tmp_path):
    """`record_every = 1`: an MCAP evaluation episode of the current stage at every checkpoint
    (updates 3 and 6 of the self-play pipeline), and the run trains exactly as without."""
    pytest.importorskip("mcap.reader", reason="the mcap package is not installed (pip install 'corral[replay]')")
    from mcap.reader import make_reader

    torch.set_num_threads(1)
    train(pipeline(scenarios, tmp_path / "plain"), tmp_path / "plain", progress=False)
    cfg = replace(pipeline(scenarios, tmp_path / "rec"), record_every=1)
    train(cfg, tmp_path / "rec", progress=False)
    assert_same_run(tmp_path / "plain", tmp_path / "rec")
    files = sorted((tmp_path / "rec" / "recordings").glob("*.mcap"))
    assert [p.name for p in files] == ["step-000000048.mcap", "step-000000096.mcap"]
    for path, comms in zip(files, (0, 1)):  # stage 2 (no comm robot), then stage 3
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert ("/corral/v1/grid/comm_0" in topics) == bool(comms), topics
        # One 20-step episode: its reset frame and 20 steps.
        steps = sum(n for c, n in summary.statistics.channel_message_counts.items()
                    if summary.channels[c].topic == "/corral/v1/step")
        assert steps == 21
    with pytest.raises(ValueError, match="record_every"):
        replace(cfg, record_every=-1).__post_init__()


def test_a_checkpoints_scenario_is_found_from_any_folder(tmp_path, monkeypatch):
    """The stored scenario path is relative to where the run started (the repo root); a
    checkpoint inside the repo is evaluated from another folder (issue: `corral eval` of a
    shipped checkpoint failed outside the root)."""
    from corral.training.config import checkpoint_scenario

    repo = tmp_path / "repo"
    (repo / "scenarios").mkdir(parents=True)
    (repo / "scenarios" / "s.toml").write_text("x")
    (repo / "models" / "m").mkdir(parents=True)
    ckpt = repo / "models" / "m" / "checkpoint.pt"
    stored = "configs/../scenarios/s.toml"  # `configs/` need not exist: the path is read lexically
    monkeypatch.chdir(tmp_path)
    assert Path(checkpoint_scenario(stored, ckpt)) == repo / "scenarios" / "s.toml"
    monkeypatch.chdir(repo)  # from where the run started, the path is taken as it is
    (repo / "configs").mkdir()
    assert checkpoint_scenario(stored, ckpt) == stored
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"configs/\.\./scenarios/gone\.toml.*--scenario"):
        checkpoint_scenario("configs/../scenarios/gone.toml", ckpt)
    # The shipped team evaluates from a folder other than the root.
    from corral.evaluate import evaluate

    monkeypatch.chdir(tmp_path)
    root = Path(__file__).resolve().parents[2]
    report = evaluate(str(root / "models" / "paper-sim" / "checkpoint.pt"), 1, steps=5, runner="flee", num_envs=1)
    assert report["episodes"] == 1 and report["scenario"] == "paper-sim_v1"
    # Its config's checkpoint policies (the frozen runners) are found the same way.
    from corral.learner.checkpoint import read_checkpoint
    from corral.training.config import checkpoint_config
    from corral.training.policy_config import CheckpointPolicyConfig

    ckpt = root / "models" / "paper-sim" / "stage6" / "checkpoint.pt"  # warm-started: π_r^T is a checkpoint policy
    cfg = checkpoint_config(read_checkpoint(ckpt)["extra"]["config"], ckpt)
    paths = [p.path for st in cfg.curriculum for p in [*st.policies.values(), *st.mix.values()]
             if isinstance(p, CheckpointPolicyConfig)]
    paths += [p.path for p in cfg.policies.values() if isinstance(p, CheckpointPolicyConfig)]
    assert paths and all(Path(p).is_file() for p in paths)



def test_run_state_is_one_versioned_record(scenarios, tmp_path):
    """A run's checkpoint carries `RunState` (schema and every field); a checkpoint written
    before the schema key (the shipped `models/paper-sim`) reads as this version; another
    schema or an unknown key is refused naming the file."""
    from corral.training.run_state import SCHEMA, RunState

    torch.set_num_threads(1)
    train(plain(scenarios, tmp_path / "run"), tmp_path / "run", progress=False)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    extra = read_checkpoint(ckpt)["extra"]
    assert extra["schema"] == SCHEMA and set(extra) == set(RunState().to_dict())
    state = RunState.read(ckpt)
    assert state.env_steps == 128 and state.stage_index == 0 and state.config["seed"] == 3
    assert RunState.from_dict(state.to_dict()).to_dict() == state.to_dict()
    old = RunState.read(Path(__file__).resolve().parents[2] / "models" / "paper-sim" / "checkpoint.pt")
    assert old.schema == SCHEMA and old.env_steps > 0 and old.config is not None
    with pytest.raises(ValueError, match=r"x\.pt: run state schema 'corral-run-state/v9'"):
        RunState.from_dict({**extra, "schema": "corral-run-state/v9"}, "x.pt")
    with pytest.raises(ValueError, match=r"x\.pt: unknown run state key\(s\) \['teleport'\]"):
        RunState.from_dict({**extra, "teleport": 1}, "x.pt")


def test_frozen_runner_exports_are_their_own_record_and_play_as_runners(scenarios):
    """`checkpoint_record` tells a frozen-runner export (`FrozenRunners`; the shipped
    `runners_frozen.pt`, written before the schema key) from a run's `RunState`, and the
    shipped π_r^T plays as `frozen:` runners on the scenario it was trained for."""
    from corral.baselines.checkpoints import checkpoint_sources
    from corral.training.run_state import FROZEN_SCHEMA, FrozenRunners, RunState, checkpoint_record

    models = Path(__file__).resolve().parents[2] / "models"
    frozen = models / "paper-selfplay" / "runners_frozen.pt"
    record = checkpoint_record(read_checkpoint(frozen)["extra"], str(frozen))
    assert isinstance(record, FrozenRunners) and record.schema == FROZEN_SCHEMA and record.config is not None
    run = models / "paper-selfplay" / "checkpoint.pt"
    assert isinstance(checkpoint_record(read_checkpoint(run)["extra"], str(run)), RunState)
    with pytest.raises(ValueError, match=r"f\.pt: unknown frozen-runner key\(s\) \['teleport'\]"):
        checkpoint_record({"frozen_runner": 3, "teleport": 1}, "f.pt")
    env = corral.VecEnv(scenarios / "paper-sim.toml", 2, seed=0)
    runner = checkpoint_sources(str(frozen), env, ["runner"], 0)["runner"]
    obs, info = env.reset()
    act = runner.act("runner", obs["runner"], info["global_state"])
    assert np.asarray(act).shape == (2, 2, 2) and np.isfinite(act).all()
    env.close()


def test_a_run_warns_when_its_threads_and_the_machines_load_oversubscribe_the_cores():
    from corral.training.loop import busy_cores

    assert busy_cores(1, load=1.0, cores=2) is None       # one job beside this one, one thread each
    assert busy_cores(0, load=0.1, cores=2) is None       # quiet machine, one thread per core
    warning = busy_cores(0, load=1.2, cores=2)           # a job running, this run wants both cores
    assert warning is not None and "1.2 of 2 busy" in warning and "threads = 1" in warning
    assert busy_cores(2, load=2.0, cores=16) is None      # plenty of cores


def test_cpu_busy_sees_a_spinning_thread_and_stays_within_the_cores():
    """`cpu_busy` (what `busy_cores` reads by default) counts a thread that spins through its
    interval: at least half a core busy, whatever else runs, and never more than the cores."""
    import os
    import threading
    import time

    from corral.training.loop import cpu_busy

    if not os.path.exists("/proc/stat"):
        pytest.skip("cpu_busy reads /proc/stat (Linux only); elsewhere busy_cores uses the load average")
    stop = time.monotonic() + 1.0

    def spin() -> None:
        while time.monotonic() < stop:
            pass

    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        busy = cpu_busy(0.5)
    finally:
        spinner.join()
    assert busy is not None and 0.5 <= busy <= (os.cpu_count() or 1) + 1e-6
