"""`corral export CHECKPOINT --onnx DIR`: one ONNX actor per kind with a manifest; the
onnxruntime actions equal PyTorch's on recorded observations (any batch size); bad input is
one line."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import corral
from corral.cli import main as cli
from corral.learner import PocaConfig, PocaLearner
from corral.learner.checkpoint import save_checkpoint

ort = pytest.importorskip("onnxruntime", reason="the export extra (onnxruntime) is not installed")
pytest.importorskip("onnxscript", reason="the export extra (onnxscript) is not installed")


SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A small random-weight checkpoint of every kind of smoke-all (grids pooled inside the
    graph: grid_target 8), exported once."""
    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("export")
    scenario = SCENARIOS / "smoke-all.toml"
    env = corral.VecEnv(corral.load_scenario(scenario), 1)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2, grid_target=8), seed=3)
    env.close()
    with torch.no_grad():  # weights far from the initial ones, so every input matters
        for p in learner.actors.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())) * 0.3)
    ckpt = save_checkpoint(folder / "checkpoint.pt", learner)
    out = folder / "onnx"
    assert cli(["export", str(ckpt), "--onnx", str(out), "--scenario", str(scenario), "--steps", "10"]) == 0
    return learner, out, scenario


def test_every_kind_is_exported_with_a_manifest_a_runtime_can_read(exported, capsys):
    learner, out, _ = exported
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "corral-onnx/v1" and manifest["scenario_id"] == "smoke-all_v1"
    assert sorted(manifest["kinds"]) == sorted(learner.actors)
    for kind, entry in manifest["kinds"].items():
        session = ort.InferenceSession(str(out / entry["file"]))
        got = [(i.name, i.shape[1:]) for i in session.get_inputs()]
        assert got == [(i["name"], i["shape"][1:]) for i in entry["inputs"]]
        assert session.get_inputs()[0].shape[0] == "batch"  # dynamic batch
        assert [o.name for o in session.get_outputs()] == ["action"]
        assert entry["check_max_abs_diff"] <= 1e-5
        assert not list(out.glob(f"{kind}.onnx.data"))  # one self-contained file per kind
    names = [i["name"] for i in manifest["kinds"]["communication"]["inputs"]]
    assert names == ["grid", "vec", "runners", "runners_mask", "team", "team_mask"]
    assert manifest["kinds"]["catcher"]["inputs"][0] == {"name": "grid", "dtype": "uint8", "shape": [-1, 16, 16]}


@pytest.mark.parametrize("envs", [1, 5])
def test_onnxruntime_actions_equal_pytorch_on_recorded_observations(exported, envs):
    learner, out, scenario = exported
    manifest = json.loads((out / "manifest.json").read_text())
    env = corral.VecEnv(corral.load_scenario(scenario), envs, seed=11)
    sessions = {k: ort.InferenceSession(str(out / e["file"])) for k, e in manifest["kinds"].items()}
    rng = np.random.default_rng(0)
    obs, _ = env.reset()
    worst = 0.0
    for _ in range(15):
        for kind, entry in manifest["kinds"].items():
            feed = {i["name"]: np.array(obs[kind][i["name"]]).reshape(-1, *np.asarray(obs[kind][i["name"]]).shape[2:])
                    for i in entry["inputs"]}
            got = sessions[kind].run(["action"], feed)[0]
            with torch.no_grad():
                mean, _ = learner.actors[kind]({k: torch.from_numpy(v) for k, v in feed.items()})
            worst = max(worst, float(np.abs(got - torch.tanh(mean).numpy()).max()))
            assert got.shape == (envs * entry["count"], entry["output"]["shape"][1])
        actions = {k: rng.uniform(-1, 1, (envs, n, env.act_dims[k])).astype(np.float32)
                   for k, n in ((k, manifest["kinds"][k]["count"]) for k in env.kinds)}
        obs, *_ = env.step(actions)
    env.close()
    assert worst <= 1e-5


def test_a_checkpoint_of_another_layout_or_no_checkpoint_is_one_line(tmp_path, capsys):
    assert cli(["export", str(tmp_path / "none.pt"), "--onnx", str(tmp_path / "x")]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    # A checkpoint trained before runner entries had their `assigned` field.
    scenario = SCENARIOS / "smoke-all.toml"
    env = corral.VecEnv(corral.load_scenario(scenario), 1)
    spec = copy.deepcopy(env.spec)
    env.close()
    for kind in spec["kinds"]:
        for ent in kind["entities"]:
            if ent["name"] == "runners":
                ent["fields"] = [f for f in ent["fields"] if f != "assigned"]
    old = save_checkpoint(tmp_path / "old.pt", PocaLearner(spec, PocaConfig(hidden=16, embed=16, heads=2), seed=0))
    assert cli(["export", str(old), "--onnx", str(tmp_path / "y"), "--scenario", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert "do not fit the observations of this scenario" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "y").exists()


def test_the_recorded_samples_hold_every_input_and_both_reference_actions(exported):
    from safetensors.numpy import load_file

    learner, out, _ = exported
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["layout_version"] == corral.LAYOUT_VERSION
    assert manifest["categories"] == corral.categories()
    samples = load_file(str(out / manifest["samples"]))
    for kind, entry in manifest["kinds"].items():
        rows = samples[f"{kind}/action_torch"].shape[0]
        assert rows == 2 * entry["count"] * 2  # 2 envs, steps 0 and 5 of the 10-step check
        for spec in entry["inputs"]:
            x = samples[f"{kind}/{spec['name']}"]
            assert str(x.dtype) == spec["dtype"] and x.shape == (rows, *spec["shape"][1:])
        session = ort.InferenceSession(str(out / entry["file"]))
        feed = {i["name"]: samples[f"{kind}/{i['name']}"] for i in entry["inputs"]}
        again = session.run(["action"], feed)[0]
        np.testing.assert_array_equal(again, samples[f"{kind}/action_onnxruntime"])
        assert np.abs(samples[f"{kind}/action_torch"] - again).max() <= 1e-5


def test_tract_in_corral_server_acts_like_pytorch_and_onnxruntime_on_the_samples(exported, server_bin):
    import subprocess

    _, out, scenario = exported
    run = subprocess.run([server_bin, "policy", "check", str(out), "--scenario", str(scenario)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    lines = run.stdout.splitlines()
    assert any(line.startswith("fits scenario smoke-all_v1") for line in lines)
    for kind in ("catcher", "observer", "communication", "runner"):
        for reference in ("torch", "onnxruntime"):
            [line] = [x for x in lines if x.startswith(f"{kind}:") and f"tract - {reference}|" in x]
            assert float(line.rsplit(" ", 1)[1]) <= 1e-5, line


def test_corral_server_rejects_an_export_for_other_observations_with_one_line(exported, server_bin):
    import subprocess

    _, out, _ = exported
    run = subprocess.run([server_bin, "policy", "check", str(out), "--scenario", str(SCENARIOS / "paper-sim.toml")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    err = run.stderr.strip().splitlines()
    assert len(err) == 1 and "does not fit scenario paper-sim_v1" in err[0] and "grid size" in err[0], err
