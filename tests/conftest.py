"""Shared fixtures: the default config and the data from elsewhere (skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.config import Config, load_config
from app.sim.ball_states import shared_data_dir


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def shared_data(cfg: Config) -> Path:
    path = shared_data_dir(cfg.paths)
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path} (set TTBOT_SHARED_DATA)")
    return path
