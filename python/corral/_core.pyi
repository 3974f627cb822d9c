"""Type stubs of the Rust extension module ``corral._core``."""

from os import PathLike
from typing import Any

import numpy as np

LAYOUT_VERSION: str

class ScenarioError(ValueError):
    """A scenario that cannot be used; ``file``, ``key`` and ``reason`` say why."""

    file: str
    key: str
    reason: str

class Scenario:
    """A validated scenario (the one config type, defined in Rust)."""

    @staticmethod
    def from_file(path: str | PathLike[str], **overrides: Any) -> Scenario: ...
    @staticmethod
    def from_toml(text: str, source: str = "<string>", **overrides: Any) -> Scenario: ...
    def replace(self, **overrides: Any) -> Scenario: ...
    def to_toml(self) -> str: ...
    def to_json(self) -> str: ...
    def to_dict(self) -> dict[str, Any]: ...
    def spec(self) -> dict[str, Any]: ...
    def spec_json(self) -> str: ...
    @property
    def id(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def counts(self) -> list[tuple[str, int]]: ...
    def __eq__(self, other: object) -> bool: ...

class VecArena:
    """``num_envs`` arenas of one scenario, stepped in parallel in Rust."""

    def __init__(
        self,
        scenario: Scenario,
        num_envs: int,
        seed: int = 0,
        threads: int | None = None,
        autoreset: str = "next_step",
        observations: bool = True,
        first_env: int = 0,
    ) -> None: ...
    def buffers(self) -> dict[str, np.ndarray]:
        """Read-only views of every output buffer, named `<kind>/<field>` or the per-env name."""
    def reset(self, seed: int | None = None, mask: np.ndarray | None = None) -> None: ...
    def step(
        self,
        catcher: np.ndarray | None = None,
        observer: np.ndarray | None = None,
        communication: np.ndarray | None = None,
        runner: np.ndarray | None = None,
    ) -> None: ...
    def spec_json(self) -> str: ...
    def obstacles(self, env: int) -> list[dict[str, Any]]: ...
    def start_recording(
        self, env: int, path: str | None = None, live: str | None = None, grids: str = "all", speed: float = 1.0
    ) -> tuple[int, int | None]:
        """Attaches an MCAP recording (`path`) or a live Foxglove view (`live="HOST:PORT"`) of env `env`."""
    def stop_recording(self, id: int) -> dict[str, Any]: ...
    def close(self) -> None: ...
    @property
    def closed(self) -> bool: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def threads(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def scenario(self) -> Scenario: ...

def categories() -> list[str]: ...
def bench(
    scenario: Scenario,
    envs: int = 64,
    steps: int = 1000,
    warmup: int = 50,
    threads: int | None = None,
    seed: int = 0,
    observations: bool = True,
) -> str: ...
def rust_rollout(
    scenario: Scenario,
    num_envs: int,
    seed: int,
    actions: list[dict[str, np.ndarray]],
    threads: int | None = None,
) -> list[dict[str, np.ndarray]]: ...
