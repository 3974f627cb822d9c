"""Same config, same seed, same thread count: the same run, bit for bit (issue: same command,
same result). Two `corral train` runs of a small multi-stage self-play config (scripted
stage, self-play with two kinds joining, the runners frozen mid-way) into two folders must
give identical checkpoints (weights, optimiser, normalisers, generators, curriculum and
self-play state), identical self-play pool files and the same summary once the wall-clock
fields are set aside."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from corral.learner import read_checkpoint
from corral.training import TrainConfig, train

TINY = {"hidden": 16, "embed": 16, "heads": 2, "epochs": 2, "num_minibatches": 2}
#: Summary and checkpoint fields that measure the machine, not the run.
CLOCK_KEYS = ("wall_time_s", "stage_wall_s", "sps", "hours", "session_s", "env_steps_per_s", "rollout_s", "update_s")


def _config(scenarios: Path, out: Path) -> TrainConfig:
    batch = 4 * 32
    overrides = {"robots.observer.count": 0, "robots.communication.count": 0, "comms.runner_positions": "given",
                 "episode.max_steps": 40}
    return TrainConfig.from_dict({
        "scenario": str(scenarios / "smoke-all.toml"), "output": str(out), "num_envs": 4, "num_steps": 32,
        "total_steps": 7 * batch, "threads": 1, "env_threads": 2, "checkpoint_every": 2, "eval_episodes": 2,
        "learner": TINY, "seed": 7,
        "selfplay": {"save_steps": batch, "freeze_step": 4 * batch},
        "curriculum": [
            {"name": "0 scripted flee runners", "steps": 2 * batch, "overrides": overrides,
             "policies": {"runner": {"policy": "flee", "speed": 0.5}}},
            {"name": "1 self-play", "steps": 2 * batch, "overrides": overrides},
            {"name": "2 + observers", "steps": 2 * batch,
             "overrides": {"robots.communication.count": 0, "episode.max_steps": 40}},
            {"name": "3 the full team", "overrides": {"episode.max_steps": 40}},
        ],
    })


def _without_clocks(x: Any, run: Path) -> Any:
    """`x` without the wall-clock fields, the run folder written as `<run>`."""
    if isinstance(x, dict):
        return {k: _without_clocks(v, run) for k, v in x.items() if not any(c in k for c in CLOCK_KEYS)}
    if isinstance(x, list):
        return [_without_clocks(v, run) for v in x]
    if isinstance(x, str):
        return x.replace(str(run), "<run>")
    return x


def _assert_same(a: Any, b: Any, where: str) -> None:
    """Recursive equality with tensors compared bitwise (dtype, shape and every element)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, where
        assert torch.equal(a, b), f"{where}: max difference {(a.double() - b.double()).abs().max().item()}"
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys {sorted(a)} vs {sorted(b)}"
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} vs {b!r}"  # NaN equals NaN here


def test_two_training_runs_of_one_config_are_bitwise_identical(scenarios, tmp_path):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        runs = []
        for name in ("a", "b"):
            out = tmp_path / name
            summary = train(_config(scenarios, out), out, progress=False)
            runs.append((out, summary))
    finally:
        torch.set_num_threads(threads)
    (a, sa), (b, sb) = runs
    assert [s["name"][0] for s in sa["stages"]] == list("0123"), "the run went through every stage"
    assert sa["selfplay"]["frozen_runner"] is not None, "the runners froze"
    _assert_same(_without_clocks(sa, a), _without_clocks(sb, b), "summary")
    ca, cb = read_checkpoint(a / "checkpoint.pt"), read_checkpoint(b / "checkpoint.pt")
    ca["extra"], cb["extra"] = _without_clocks(ca["extra"], a), _without_clocks(cb["extra"], b)
    _assert_same(ca, cb, "checkpoint")
    pool_a = sorted(p.relative_to(a) for p in (a / "selfplay").rglob("*") if p.is_file())
    pool_b = sorted(p.relative_to(b) for p in (b / "selfplay").rglob("*") if p.is_file())
    assert pool_a == pool_b and any(p.suffix == ".pt" for p in pool_a)
    for rel in pool_a:
        if rel.suffix == ".pt":
            _assert_same(torch.load(a / rel, weights_only=True), torch.load(b / rel, weights_only=True), str(rel))
        else:
            assert json.loads((a / rel).read_text()) == json.loads((b / rel).read_text()), rel
    assert (a / "actions.bin").read_bytes() == (b / "actions.bin").read_bytes(), "the logged actions"


def test_provenance_names_the_commit_command_packages_and_machine(tmp_path, monkeypatch):
    from corral.provenance import provenance, source

    p = provenance(["/some/where/corral", "train", "configs/paper.toml"])
    assert p["command"] == ["corral", "train", "configs/paper.toml"]
    assert p["packages"]["torch"] == torch.__version__.split("+")[0] or p["packages"]["torch"].startswith(
        torch.__version__.split("+")[0])
    assert p["packages"]["numpy"] and p["packages"]["python"]
    assert p["machine"]["cores"] >= 1 and p["machine"]["cpu"]
    # What selects different CPU kernels between machines (docs/reproducibility.md).
    assert p["machine"]["torch_cpu"] == torch.backends.cpu.get_cpu_capability()
    if Path("/proc/cpuinfo").exists():
        assert isinstance(p["machine"]["isa"], list) and p["machine"]["cpu_id"]
    here = Path(__file__).resolve().parent
    ours = source(here)
    if ours["commit"] is not None:  # a git checkout (the suite runs in one; an sdist would not)
        assert len(ours["commit"]) == 40 and isinstance(ours["dirty"], bool)
    assert source(tmp_path) == {"commit": None, "dirty": None}, "outside a checkout"


def test_summary_and_checkpoint_record_each_session_of_a_run(scenarios, tmp_path):
    """A resumed run lists both sessions' provenance, newest last."""
    from corral.learner import read_checkpoint

    torch.set_num_threads(1)
    out = tmp_path / "run"
    values = {"scenario": str(scenarios / "smoke-2v1.toml"), "output": str(out), "num_envs": 2, "num_steps": 8,
              "total_steps": 16, "threads": 1, "env_threads": 1, "checkpoint_every": 1, "eval_episodes": 1,
              "learner": {"hidden": 16, "embed": 16, "heads": 2, "epochs": 1, "num_minibatches": 1}}
    first = train(TrainConfig.from_dict(values), out, progress=False)
    assert len(first["provenance"]) == 1 and first["provenance"][0]["packages"]["torch"]
    second = train(TrainConfig.from_dict({**values, "total_steps": 32}), out, resume=True, progress=False)
    assert len(second["provenance"]) == 2
    assert len(read_checkpoint(out / "checkpoint.pt")["extra"]["provenance"]) == 2
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["provenance"] == second["provenance"]


def test_extends_can_remove_an_inherited_table_or_key(tmp_path):
    import pytest

    from corral.training import load_train_config

    configs = Path(__file__).resolve().parents[2] / "configs"
    paper = load_train_config(configs / "paper-v1.toml")
    from corral.learner import PocaConfig

    default_epochs = PocaConfig().epochs
    assert paper.selfplay is not None and "episode.max_steps" in paper.overrides
    assert paper.learner.epochs != default_epochs  # so removing the key shows
    child = tmp_path / "child.toml"
    child.write_text(f'extends = "{(configs / "paper-v1.toml").as_posix()}"\n'
                     'remove = ["selfplay", "overrides/episode.max_steps", "learner/epochs"]\n'
                     '[learner]\nnum_minibatches = 2\n')
    cfg = load_train_config(child)
    assert cfg.selfplay is None and "episode.max_steps" not in cfg.overrides
    assert cfg.learner.epochs == default_epochs and cfg.learner.num_minibatches == 2  # the default back, a key set on top
    assert cfg.learner.lr == paper.learner.lr and cfg.curriculum == paper.curriculum  # the rest inherited
    for remove, error in (('["learner/nope"]', "no key 'learner/nope'"), ('["nope/x"]', "no table 'nope'"),
                          ('"selfplay"', "must be a list")):
        child.write_text(f'extends = "{(configs / "paper-v1.toml").as_posix()}"\nremove = {remove}\n')
        with pytest.raises(ValueError, match=error):
            load_train_config(child)
    alone = tmp_path / "alone.toml"
    alone.write_text('scenario = "x.toml"\nremove = ["selfplay"]\n')
    with pytest.raises(ValueError, match="no `extends`"):
        load_train_config(alone)


def test_scripted_policies_give_env_i_the_same_draws_in_any_batch():
    """FleePolicy (its noise and random walk) and RandomPolicy: env i's actions over steps
    depend on (seed, i) only, not on the batch size."""
    import numpy as np

    import corral
    from corral.learner import FleePolicy, RandomPolicy

    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    big = corral.VecEnv(scenarios / "smoke-2v1.toml", 5, seed=3)
    obs, info = big.reset()
    flee5, flee3 = FleePolicy(big.spec, seed=9, noise=0.5), FleePolicy(big.spec, seed=9, noise=0.5)
    walk5, walk3 = RandomPolicy(2, seed=4, hold=3), RandomPolicy(2, seed=4, hold=3)
    state = np.array(info["global_state"])
    for t in range(8):
        o = {k: np.array(v) for k, v in obs["runner"].items()}
        first = {k: v[:3] for k, v in o.items()}
        st = None if t < 4 else state  # without a state the flee policy random-walks
        assert np.array_equal(flee5.act("runner", o, st)[:3], flee3.act("runner", first, None if st is None else st[:3]))
        assert np.array_equal(walk5.act("runner", o, None)[:3], walk3.act("runner", first, None))
        obs, _, _, _, info = big.step({k: np.zeros((5, big.counts[k], big.act_dims[k]), np.float32) for k in big.kinds})
        state = np.array(info["global_state"])
    other = RandomPolicy(2, seed=5, hold=3)
    assert not np.array_equal(other.act("runner", o, None), RandomPolicy(2, seed=4, hold=3).act("runner", o, None))


def test_an_evaluated_checkpoint_acts_in_env_i_of_a_small_batch_as_in_a_large_one(tmp_path):
    """A checkpoint's policies under evaluation (`checkpoint_sources`, so `learned:`,
    `hybrid:` and `frozen:` rows) give env i the same actions, bit for bit, in a batch of 1,
    2 or 3 envs as in one of 40 (unpadded, a batch of 1–3 envs rounds otherwise in torch's
    CPU matrix products), so a study's learned rows replay in part (`corral repro --episodes K`)."""
    import numpy as np

    import corral
    from corral.baselines.checkpoints import checkpoint_sources
    from corral.learner import PocaConfig, PocaLearner, save_checkpoint

    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    sc = scenarios / "paper-sim.toml"
    big = corral.VecEnv(sc, 40, seed=11)
    learner = PocaLearner(big.spec, PocaConfig(), seed=3)  # the shipped teams' network sizes
    path = save_checkpoint(tmp_path / "team.pt", learner, extra={"config": {"scenario": str(sc)}})
    kinds = ("catcher", "observer", "communication", "runner")
    sources = checkpoint_sources(str(path), big, kinds, seed=0)
    rng = np.random.default_rng(5)
    big.reset()
    for _ in range(3):
        obs = big.step({k: rng.uniform(-1, 1, a.shape).astype(np.float32) for k, a in big.zero_actions().items()})[0]
        for kind in kinds:
            o = {key: np.asarray(v) for key, v in obs[kind].items()}
            ref = sources[kind].act(kind, o, None)
            for envs in (1, 2, 3):
                part = sources[kind].act(kind, {key: v[:envs] for key, v in o.items()}, None)
                assert np.array_equal(part, ref[:envs]), (kind, envs, float(np.abs(part - ref[:envs]).max()))


def test_a_batched_study_of_8_episodes_is_the_first_8_of_one_of_32_and_the_per_episode_study():
    from corral.study import StudyConfig, run_batched, run_episode

    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    for runners in ("flee", "walk"):
        for team in ("greedy", "pursuit", "random"):
            rows = {}
            for n in (8, 32):
                cfg = StudyConfig(scenario=str(scenarios / "smoke-2v1.toml"), teams=[team], runners=runners,
                                  episodes=n, horizons=[30, 60], seed=777, batched=True)
                rows[n] = run_batched(cfg, team)
            alone = [run_episode(cfg, team, i) for i in (0, 5)]  # one env at a time, the same episodes
            for a, b in zip(alone, (rows[8][0], rows[8][5])):
                assert a["catch_steps"] == b["catch_steps"], (runners, team, "per-episode", a["index"])
                _assert_same(a["metrics"], b["metrics"], f"{runners} {team} per-episode {a['index']}")
            for a, b in zip(rows[8], rows[32][:8]):
                assert a["catch_steps"] == b["catch_steps"], (runners, team, a["index"])
                _assert_same(a["metrics"], b["metrics"], f"{runners} {team} {a['index']}")
            assert any(r["catch_steps"]["60"] > 0 for r in rows[32]) or team == "random", (runners, team)


def test_corral_repro_replays_a_stored_study_and_names_a_differing_episode(tmp_path, capsys):
    from corral import repro
    from corral.study import StudyConfig, run_study

    scenarios = Path(__file__).resolve().parents[2] / "scenarios"
    out = tmp_path / "study"
    cfg = StudyConfig(scenario=str(scenarios / "smoke-2v1.toml"), teams=["scripted=greedy", "random"],
                      runners="flee", episodes=4, horizons=[20, 50], seed=31, batched=True, out=str(out))
    run_study(cfg, progress=False)
    path = out / "eval.json"
    assert repro.main([str(path), "--team", "scripted"]) == 0
    assert "scripted at 50 steps: 4/4 episodes equal: equal" in capsys.readouterr().out
    assert repro.main([str(path), "--team", "random", "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["equal"] is True
    # A stored value the code does not play: named, exit 1.
    report = json.loads(path.read_text())
    report["teams"]["scripted"]["horizons"]["50"]["values"][2] += 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(report))
    assert repro.main([str(bad), "--team", "scripted"]) == 1
    text = capsys.readouterr().out
    assert "DIFFERS from episode 2" in text and "not reproduced" in text
    assert repro.main([str(path), "--team", "nobody"]) == 2
    assert "its teams are ['random', 'scripted']" in capsys.readouterr().err


def test_every_shipped_report_carries_its_provenance():
    """Every training summary, evaluation study and ablation under `models/` names what made
    it: a recorded `corral.provenance` entry (commit, command, machine), or for the files
    written before runs recorded one, an entry reconstructed from git and marked so."""
    from conftest import ROOT

    reports = [p for p in sorted((ROOT / "models").rglob("*.json"))
               if isinstance(d := json.loads(p.read_text()), dict) and {"teams", "env_steps", "variants", "rows"} & set(d)]
    assert len(reports) >= 20
    for path in reports:
        prov = json.loads(path.read_text()).get("provenance")
        entries = prov if isinstance(prov, list) else [prov]
        assert prov and all(isinstance(e, dict) for e in entries), path
        for e in entries:
            assert ("commit" in e and "machine" in e) or (e.get("reconstructed") and len(e["shipped_in"]) == 40), path
