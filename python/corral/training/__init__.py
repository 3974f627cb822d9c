"""Training runs of `corral train`, one module per concern:

- `config`: the typed `TrainConfig` (stages, self-play, scripted policies), parsed once;
- `curriculum`: the stage position as a pure state machine;
- `selfplay`: the asymmetric self-play pools, schedules, Ω, G and Elo;
- `sources`: the policies of untrained kinds and the learner carry-over;
- `replay`: the action log that restores the envs on resume;
- `log`: TensorBoard scalars, progress line, learning curves;
- `summary`: final evaluation, PNGs and the one `summary.json` schema;
- `loop`: the one training loop.

A config without stages is one stage; without `[selfplay]`, there is no pool.
"""

from .config import SelfPlayConfig, Stage, TrainConfig, load_train_config
from .loop import train

__all__ = ["SelfPlayConfig", "Stage", "TrainConfig", "load_train_config", "train"]
