"""Shared fixtures of the Python tests."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def scenarios() -> Path:
    """The shipped scenario folder."""
    return SCENARIOS
