"""Writes the export the Rust tests of corral-policy read (`fixtures/smoke-all/`): a small
random-weight learner of every kind of `scenarios/smoke-all.toml` (as in
`tests/python/test_export.py`), exported with `corral export`.

Run from the repo root after `make install`: `.venv/bin/python crates/policy/tests/make_fixture.py`.
"""

from pathlib import Path

import torch

import corral
from corral.cli import main as cli
from corral.learner import PocaConfig, PocaLearner
from corral.learner.checkpoint import save_checkpoint

ROOT = Path(__file__).resolve().parents[3]
OUT = Path(__file__).resolve().parent / "fixtures" / "smoke-all"


def main() -> None:
    torch.set_num_threads(1)
    scenario = ROOT / "scenarios" / "smoke-all.toml"
    env = corral.VecEnv(corral.load_scenario(scenario), 1)
    learner = PocaLearner(env.spec, PocaConfig(hidden=16, embed=16, heads=2, grid_target=8), seed=3)
    env.close()
    with torch.no_grad():  # weights far from the initial ones, so every input matters
        for p in learner.actors.parameters():
            p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())) * 0.3)
    ckpt = save_checkpoint(OUT.parent / "checkpoint.pt", learner)
    try:
        assert cli(["export", str(ckpt), "--onnx", str(OUT), "--scenario", str(scenario), "--steps", "10"]) == 0
    finally:
        ckpt.unlink()
    manifest = OUT / "manifest.json"
    manifest.write_text(manifest.read_text().replace(str(ckpt), "checkpoint.pt"))


if __name__ == "__main__":
    main()
