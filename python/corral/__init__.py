"""Corral: heterogeneous robot teams catching intelligent runners.

The simulator runs in Rust (``corral._core``); this package wraps it:

- :class:`Scenario` -- the one scenario config type (defined in Rust), loaded from
  ``scenarios/*.toml`` with dotted-key overrides.
- :class:`VecEnv` -- many arenas stepped in parallel, zero-copy numpy outputs;
  ``VecEnv.record`` / ``VecEnv.live`` give a :class:`Recording` (MCAP or live Foxglove view).
- :class:`ParallelEnv` -- a PettingZoo ``ParallelEnv`` view of one arena
  (needs the ``pettingzoo`` extra).
- :class:`RemoteVecEnv` -- the ``VecEnv`` interface over ``corral-server`` instances on
  other hosts, through Eclipse Zenoh (needs the ``remote`` extra).

Importing the package does no work: the PettingZoo view and the learner load on first use.
"""

from corral._core import LAYOUT_VERSION, Scenario, ScenarioError, categories
from corral.env import KINDS, Recording, VecEnv, load_scenario, metrics_dict

__all__ = [
    "KINDS",
    "LAYOUT_VERSION",
    "ParallelEnv",
    "Recording",
    "RemoteVecEnv",
    "Scenario",
    "ScenarioError",
    "VecEnv",
    "categories",
    "load_scenario",
    "metrics_dict",
]

__version__ = "0.1.0"


def __getattr__(name: str):
    if name == "ParallelEnv":
        from corral.pettingzoo import ParallelEnv

        return ParallelEnv
    if name == "RemoteVecEnv":
        from corral.remote import RemoteVecEnv

        return RemoteVecEnv
    raise AttributeError(f"module 'corral' has no attribute {name!r}")
