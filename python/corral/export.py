"""`corral export CHECKPOINT --onnx DIR`: one ONNX actor per kind of a checkpoint, plus a
JSON manifest, checked against PyTorch with onnxruntime.

Each `<kind>.onnx` maps one robot's observation to its action: named inputs in the
kind's layout order (`grid` u8 `(B, S, S)` bit masks, unpacked and OR-pooled inside the
graph; `vec` f32 `(B, V)`; per entity list `runners` f32 `(B, K, F)` and `runners_mask`
bool `(B, K)`, `team` / `team_mask` for communication robots), dynamic batch `B` (robots
of that kind, from any number of arenas), and one output `action` f32 `(B, A)`: the
deterministic action `tanh(mean)` in `[-1, 1]`, the action the simulator takes (it scales
each component to the kind's limits, see `corral.env`).

`manifest.json` (`format: corral-onnx/v1`): the scenario id and dt, the observation layout
version and grid categories (bit order), the checkpoint, and per kind its file, robot count,
input names, dtypes and shapes (`-1` for the batch), the action dim and the kind's layout
from the env spec (vector fields, entity fields, grid size), so a runtime can build the
inputs without Corral. `samples.safetensors` holds observations recorded during the check
(`<kind>/<input>`) with both actions (`<kind>/action_torch`, `<kind>/action_onnxruntime`),
so another runtime can be checked on the same rows (`corral-server policy check DIR`).

The check: the exported actors drive a seeded env of the scenario for `--steps` steps; at
every step the onnxruntime actions of every kind are compared with PyTorch's on the same
observations; the largest absolute difference is printed and must be <= 1e-5.

Needs the `export` extra (`onnx`, `onnxscript`, `onnxruntime`).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn

#: Manifest format tag.
FORMAT = "corral-onnx/v1"
#: Largest |onnxruntime − PyTorch| action difference the check accepts.
TOLERANCE = 1e-5
#: ONNX opset of the exported graphs (BitwiseAnd / BitwiseOr need 18).
OPSET = 18
#: Recorded observations with the PyTorch and onnxruntime actions, for checks of other
#: runtimes (`corral-server policy check DIR` runs them through tract).
SAMPLES = "samples.safetensors"
#: Every how many steps of the check the observations are recorded.
SAMPLE_EVERY = 5


class DeterministicActor(nn.Module):
    """An `Actor` as a function of its named observation tensors: `tanh(mean)`."""

    def __init__(self, actor: nn.Module, names: Sequence[str]) -> None:
        super().__init__()
        self.actor, self.names = actor, tuple(names)

    def forward(self, *inputs: Tensor) -> Tensor:
        mean, _ = self.actor(dict(zip(self.names, inputs)))
        return torch.tanh(mean)


def input_names(layout: Mapping[str, Any]) -> list[str]:
    """A kind's observation keys in the order of the ONNX inputs (from its spec layout)."""
    names = ["grid"] if int(layout.get("grid_size", 0) or 0) > 0 else []
    names.append("vec")
    for ent in layout.get("entities", []):
        names += [ent["name"], f"{ent['name']}_mask"]
    return names


def _need_onnx() -> Any:
    try:
        import onnxruntime  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as e:
        raise RuntimeError(f"corral export needs the export extra (pip install 'corral[export]'): {e}") from None
    import onnxruntime

    return onnxruntime


def scenario_of(checkpoint: Mapping[str, Any], path: Path) -> Any:
    """The scenario of a checkpoint's current stage (`training.config.checkpoint_play_scenario`)."""
    from corral.training.config import checkpoint_play_scenario
    from corral.training.run_state import checkpoint_record

    state = checkpoint_record(checkpoint.get("extra") or {}, str(path))
    if state.config is None:
        raise ValueError(f"{path}: no training config in the checkpoint; give --scenario")
    return checkpoint_play_scenario(state, path)


def export_onnx(checkpoint: str | Path, out: str | Path, scenario: Any = None, steps: int = 50,
                seed: int = 0) -> dict[str, Any]:
    """Writes `<kind>.onnx` for every actor of `checkpoint` and `manifest.json` into `out`,
    checks them against PyTorch over `steps` env steps; returns the manifest (with the
    check's largest difference per kind)."""
    ort = _need_onnx()
    import corral
    from corral.learner.checkpoint import learner_from_checkpoint, read_checkpoint

    path, out = Path(checkpoint), Path(out)
    payload = read_checkpoint(path)
    if scenario is None:
        scenario = scenario_of(payload, path)
    env = corral.VecEnv(scenario, 2, seed=seed, threads=1)
    try:
        learner = learner_from_checkpoint(path, env.spec)
        kinds = [k for k in env.kinds if k in learner.actors]
        if not kinds:
            raise ValueError(f"{path}: none of its actors ({sorted(learner.actors)}) acts in {scenario.id}")
        out.mkdir(parents=True, exist_ok=True)
        obs, _ = env.reset()
        layouts = {k["kind"]: k for k in env.spec["kinds"]}
        manifest: dict[str, Any] = {"format": FORMAT, "scenario_id": scenario.id,
                                    "layout_version": env.spec["version"], "categories": list(env.spec["categories"]),
                                    "dt": float(scenario.to_dict()["arena"]["dt"]), "checkpoint": str(path),
                                    "opset": OPSET, "kinds": {}, "samples": SAMPLES}
        modules = {}
        for kind in kinds:
            names = input_names(layouts[kind])
            module = DeterministicActor(learner.actors[kind], names).eval()
            example = tuple(_flat(obs[kind][n]) for n in names)
            batch = torch.export.Dim("batch", min=1, max=1 << 20)
            onnx_path = out / f"{kind}.onnx"
            # The exporter prints its progress and warns about the shared batch axis name.
            with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), _quiet_logger("torch.onnx"):
                warnings.simplefilter("ignore")
                torch.onnx.export(module, example, str(onnx_path), input_names=names, output_names=["action"],
                                  dynamic_shapes=(tuple({0: batch} for _ in names),), opset_version=OPSET,
                                  dynamo=True, external_data=False, verbose=False)
            modules[kind] = module
            manifest["kinds"][kind] = {
                "file": onnx_path.name, "count": int(layouts[kind]["count"]),
                "inputs": [{"name": n, "dtype": str(example[i].numpy().dtype), "shape": [-1, *example[i].shape[1:]]}
                           for i, n in enumerate(names)],
                "output": {"name": "action", "dtype": "float32", "shape": [-1, int(layouts[kind]["act_dim"])]},
                "layout": {key: v for key, v in layouts[kind].items() if key != "buffers"},
            }
        sessions = {k: ort.InferenceSession(str(out / f"{k}.onnx"), providers=["CPUExecutionProvider"]) for k in kinds}
        worst = {k: 0.0 for k in kinds}
        recorded: dict[str, list[np.ndarray]] = {}
        rng = np.random.default_rng(seed)
        for step in range(max(steps, 1)):
            actions = {}
            for kind in env.kinds:
                n_robots, dim = int(layouts[kind]["count"]), int(layouts[kind]["act_dim"])
                if kind not in sessions:
                    actions[kind] = rng.uniform(-1, 1, (env.num_envs, n_robots, dim)).astype(np.float32)
                    continue
                names = modules[kind].names
                feed = {n: _flat(obs[kind][n]).numpy() for n in names}
                got = sessions[kind].run(["action"], feed)[0]
                with torch.no_grad():
                    ref = modules[kind](*(torch.from_numpy(feed[n]) for n in names)).numpy()
                worst[kind] = max(worst[kind], float(np.abs(got - ref).max(initial=0.0)))
                if step % SAMPLE_EVERY == 0:
                    for key, value in [*feed.items(), ("action_torch", ref), ("action_onnxruntime", got)]:
                        recorded.setdefault(f"{kind}/{key}", []).append(value)
                actions[kind] = got.reshape(env.num_envs, n_robots, dim)
            obs, _, _, _, _ = env.step(actions)
    finally:
        env.close()
    for kind, diff in worst.items():
        manifest["kinds"][kind]["check_max_abs_diff"] = diff
    from safetensors.numpy import save_file

    save_file({k: np.ascontiguousarray(np.concatenate(v)) for k, v in recorded.items()}, str(out / SAMPLES))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    bad = {k: d for k, d in worst.items() if not d <= TOLERANCE}
    if bad:
        raise ValueError(f"onnxruntime differs from PyTorch by more than {TOLERANCE}: {bad}")
    return manifest


@contextlib.contextmanager
def _quiet_logger(name: str) -> Any:
    """Only errors from logger `name` (the exporter logs every op it cannot register)."""
    import logging

    logger = logging.getLogger(name)
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _flat(x: Any) -> Tensor:
    """`(E, n, ...)` env arrays → `(E·n, ...)` robot rows (a copy: the env reuses its buffers)."""
    t = torch.from_numpy(np.array(x))
    return t.flatten(0, 1)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral export", description=(
        "Export a checkpoint's actors as ONNX (one file per kind, dynamic batch, deterministic actions) "
        "with a JSON manifest, checked against PyTorch with onnxruntime."))
    p.add_argument("checkpoint", help="checkpoint.pt of a run")
    p.add_argument("--onnx", required=True, metavar="DIR", help="output folder for <kind>.onnx and manifest.json")
    p.add_argument("--scenario", help="scenario file (default: the scenario of the checkpoint's stage)")
    p.add_argument("--steps", type=int, default=50, help="env steps of the onnxruntime check (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the check's env (default: %(default)s)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `corral export`."""
    args = parser().parse_args(argv)
    import corral

    if args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    scenario = corral.load_scenario(args.scenario) if args.scenario else None
    manifest = export_onnx(args.checkpoint, args.onnx, scenario, steps=args.steps, seed=args.seed)
    for kind, entry in manifest["kinds"].items():
        ins = ", ".join(f"{i['name']} {i['dtype']} {tuple(i['shape'])}" for i in entry["inputs"])
        print(f"{kind}: {Path(args.onnx) / entry['file']} ({ins}) -> action {tuple(entry['output']['shape'])}; "
              f"max |onnxruntime - torch| {entry['check_max_abs_diff']:.2e} over {args.steps} steps")
    print(f"wrote {Path(args.onnx) / 'manifest.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
