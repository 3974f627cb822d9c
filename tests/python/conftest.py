"""Shared fixtures of the Python tests."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def scenarios() -> Path:
    """The shipped scenario folder."""
    return SCENARIOS


@pytest.fixture(scope="session")
def server_bin() -> str:
    """The ``corral-server`` binary (``make test`` builds it before the Python tests run)."""
    from corral.bench import find_server

    try:
        return find_server()
    except RuntimeError as e:
        pytest.fail(str(e))
