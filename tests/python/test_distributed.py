"""Data-parallel training (`corral.learner.distributed`): two gloo ranks on CPU holding two
envs each take the update one process takes on the four envs together — the same gradients
at the first minibatch and the same weights, Adam state and value normalisers after a whole
update (two epochs of three minibatches, a rollout across resets and removals, a teacher's
imitation term), within 1e-5."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from conftest import free_port
from fake_env import FakeVecEnv
from corral.learner import PocaConfig, PocaLearner
from corral.learner.checkpoint import read_checkpoint
from corral.learner.distributed import Reducer
from corral.learner.rollout import Collector

ALL_KINDS = {"catcher": 2, "observer": 1, "communication": 1, "runner": 2}
CONFIG = PocaConfig(hidden=32, embed=32, heads=2, epochs=2, num_minibatches=3)
ENVS, WORLD = 4, 2

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rollout():
    """One rollout of 4 envs (resets and removals in it) with teacher labels on half the
    catchers' steps, and the spec."""
    env = FakeVecEnv(ALL_KINDS, num_envs=ENVS, max_steps=7, grid={"observer": 24}, remove_caught=True, seed=0)
    learner = PocaLearner(env.spec, CONFIG, seed=0)
    collector = Collector(env, learner, num_steps=12)
    collector.reset(seed=1)
    buf = collector.collect()
    buf.add_teacher(["catcher"])
    gen = torch.Generator().manual_seed(5)
    buf.teacher["catcher"].uniform_(-1.0, 1.0, generator=gen)
    buf.teacher_mask["catcher"].copy_(torch.rand(buf.teacher_mask["catcher"].shape, generator=gen) < 0.5)
    assert buf.reset.any() and (~buf.alive["runner"]).any()
    return env.spec, buf


def _env_slice(buf, lo: int, hi: int):
    """Envs `lo … hi − 1` of a rollout buffer as a buffer of their own (contiguous copies):
    a data-parallel rank's share of the larger rollout."""
    out = copy.copy(buf)
    out.num_envs = hi - lo
    cut = lambda x: x[:, lo:hi].contiguous()  # noqa: E731
    out.obs = {k: {key: cut(v) for key, v in d.items()} for k, d in buf.obs.items()}
    for name in ("alive", "u", "action", "logp", "reward", "teacher", "teacher_mask"):
        setattr(out, name, {k: cut(v) for k, v in getattr(buf, name).items()})
    for name in ("team_reward", "terminated", "truncated", "reset"):
        setattr(out, name, cut(getattr(buf, name)))
    return out


def _update(spec, buf, reducer=None):
    """A fresh learner's update on `buf`; its state after it and the gradients the
    optimiser stepped with first."""
    learner = PocaLearner(spec, CONFIG, seed=0)
    learner.imitation_weight = 0.5
    learner.attach(reducer)
    first: list[list[torch.Tensor]] = []
    step = learner.optimizer.step

    def record(*a, **kw):
        if not first:
            first.append([p.grad.clone() for p in learner.parameters()])
        return step(*a, **kw)

    learner.optimizer.step = record
    learner.update(buf)
    return {"state": learner.state_dict(), "grads": first[0]}


def _rank(rank: int, port: int, src: str, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD)
    try:
        data = torch.load(src, weights_only=False)
        share = ENVS // WORLD
        got = _update(data["spec"], _env_slice(data["buffer"], rank * share, (rank + 1) * share), Reducer())
        torch.save(got, out.format(rank))
    finally:
        dist.destroy_process_group()


def _close(a, b, path=""):
    if isinstance(a, torch.Tensor):
        assert a.shape == b.shape, path
        if a.is_floating_point():
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5, msg=path)
        else:
            assert torch.equal(a, b), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-5, abs=1e-6), path
    else:
        assert a == b, path


def test_two_ranks_of_two_envs_update_like_one_process_of_four(tmp_path):
    spec, buf = _rollout()
    one = _update(spec, buf)
    src = tmp_path / "rollout.pt"
    torch.save({"spec": spec, "buffer": buf}, src)
    out = str(tmp_path / "rank-{}.pt")
    mp.start_processes(_rank, args=(free_port(), str(src), out), nprocs=WORLD, join=True, start_method="spawn")
    ranks = [torch.load(out.format(r), weights_only=False) for r in range(WORLD)]
    for r, got in enumerate(ranks):
        _close(one["grads"], got["grads"], f"rank {r} first gradients")
        for key in ("actors", "critics", "value_norm", "updates"):
            _close(one["state"][key], got["state"][key], f"rank {r} {key}")
        _close(one["state"]["optimizer"]["state"], got["state"]["optimizer"]["state"], f"rank {r} adam")
    # The ranks hold the same weights bitwise (the same summed gradients on each).
    _close(ranks[0]["state"]["actors"], ranks[1]["state"]["actors"])
    assert any(not torch.equal(a, b) for a, b in zip(one["grads"], [torch.zeros_like(g) for g in one["grads"]]))


# ----------------------------------------------------------------------------- corral train

def _train_config(folder, scenarios) -> str:
    """A 3-stage self-play run of seconds on `smoke-all` (scripted flee runners, self-play
    with the runners frozen mid-way, the observers joining), 4 envs, checkpoints every 2
    updates."""
    batch = 4 * 16
    path = folder / "dp.toml"
    path.write_text(f'''scenario = "{scenarios / 'smoke-all.toml'}"
seed = 3
num_envs = 4
num_steps = 16
total_steps = {8 * batch}
threads = 1
env_threads = 1
checkpoint_every = 2
eval_episodes = 2
learner = {{ hidden = 16, embed = 16, heads = 2, epochs = 1, num_minibatches = 2 }}

[selfplay]
save_steps = {batch}
freeze_step = {5 * batch}

[[curriculum]]
name = "0 scripted flee runners"
steps = {2 * batch}
policies = {{ runner = {{ policy = "flee", speed = 0.5 }} }}
overrides = {{ "robots.observer.count" = 0, "robots.communication.count" = 0, "comms.runner_positions" = "given", "episode.max_steps" = 30 }}

[[curriculum]]
name = "1 self-play"
steps = {3 * batch}
overrides = {{ "robots.observer.count" = 0, "robots.communication.count" = 0, "comms.runner_positions" = "given", "episode.max_steps" = 30 }}

[[curriculum]]
name = "2 + observers"
overrides = {{ "robots.communication.count" = 0, "episode.max_steps" = 30 }}
''')
    return str(path)


def _torchrun(*args: str, launcher: bool = False) -> None:
    """`corral train ARGS` on two ranks: by torchrun, or by `corral train --nproc 2`."""
    cmd = ([sys.executable, "-m", "corral", "train", "--nproc", "2"] if launcher else
           [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node=2", "-m", "corral", "train"])
    done = subprocess.run([*cmd, *args, "--quiet"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]


def test_a_two_rank_corral_train_run_resumes_bit_for_bit(scenarios, tmp_path):
    from test_reproducible import _assert_same, _without_clocks

    config = _train_config(tmp_path, scenarios)
    whole, pieces = tmp_path / "whole", tmp_path / "pieces"
    _torchrun(config, "--output", str(whole))
    _torchrun(config, "--output", str(pieces), "--total-steps", str(4 * 64))  # stops inside self-play
    _torchrun("--resume", str(pieces), "--total-steps", str(8 * 64), launcher=True)
    summary = json.loads((whole / "summary.json").read_text())
    assert summary["env_steps"] == 8 * 64 and [s["name"][0] for s in summary["stages"]] == list("012")
    assert summary["ranks"] == 2 and summary["collective_s_per_update"] > 0
    assert summary["selfplay"]["frozen_runner"] is not None
    # Rank 0 wrote the run; rank 1 only its own state, action log and pool copy.
    assert (whole / "tb").is_dir() and not (whole / "ranks" / "rank-1" / "tb").exists()
    assert sorted(p.name for p in (whole / "ranks" / "rank-1").glob("state-*.pt")) == ["state-8.pt"]
    assert (whole / "ranks" / "rank-1" / "actions.bin").stat().st_size > 0
    a, b = read_checkpoint(whole / "checkpoint.pt"), read_checkpoint(pieces / "checkpoint.pt")
    for c, run in ((a, whole), (b, pieces)):
        c["extra"] = _without_clocks({k: v for k, v in c["extra"].items() if k != "provenance"}, run)
    _assert_same(a, b, "rank 0's checkpoint")
    ra = torch.load(whole / "ranks" / "rank-1" / "state-8.pt", weights_only=False)
    rb = torch.load(pieces / "ranks" / "rank-1" / "state-8.pt", weights_only=False)
    _assert_same(ra, rb, "rank 1's state")
    # Every rank keeps the same pool: the same snapshots, weights and Elo (decided alike
    # from every rank's games).
    lead, other = whole / "selfplay", whole / "ranks" / "rank-1" / "selfplay"
    files = sorted(p.relative_to(lead) for p in lead.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(other) for p in other.rglob("*") if p.is_file())
    assert any(f.suffix == ".pt" for f in files)
    for rel in files:
        if rel.suffix == ".pt":
            _assert_same(torch.load(lead / rel, weights_only=True), torch.load(other / rel, weights_only=True), str(rel))
        else:
            assert json.loads((lead / rel).read_text()) == json.loads((other / rel).read_text()), rel
    # The ranks played different envs and drew their own actions.
    assert (whole / "actions.bin").read_bytes() != (whole / "ranks" / "rank-1" / "actions.bin").read_bytes()


def test_a_rank_count_that_does_not_split_num_envs_is_one_line(scenarios, tmp_path):
    from corral.training.parallel import Ranks

    with pytest.raises(ValueError, match="num_envs = 5 does not split over 2 ranks"):
        Ranks(rank=1, world=2).share(5)
    assert Ranks(rank=1, world=2).share(8) == (4, 4)


def test_corral_train_nproc_that_does_not_split_num_envs_is_one_line_before_torchrun(tmp_path, capsys):
    from corral.cli import main as cli
    from conftest import write_tiny_config

    config = write_tiny_config(tmp_path, "odd", total_steps=32)  # num_envs = 2
    assert cli(["train", "--nproc", "3", str(config)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"corral train: error: num_envs = 2 of {config} does not split over --nproc 3: choose a multiple of 3"
