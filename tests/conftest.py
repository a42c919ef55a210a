"""Shared fixtures: the default config and the data from elsewhere (skipped when absent); no test
leaves a thread that would keep the interpreter from exiting."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ttbot.config import Config, load_config
from ttbot.sim.ball_states import shared_data_dir


@pytest.fixture(scope="session")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def shared_data(cfg: Config) -> Path:
    path = shared_data_dir(cfg.paths)
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path} (set TTBOT_SHARED_DATA)")
    return path


@pytest.fixture(autouse=True)
def no_thread_left_behind() -> Iterator[None]:
    """A non-daemon thread a test leaves running is joined at interpreter exit: pytest would never
    end (a CI run once sat 65 min after its summary on a thread blocked in zmq's Context.term)."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 5.0
    while (left := [t for t in threading.enumerate() if t not in before and t.is_alive() and not t.daemon]) and (
        time.monotonic() < deadline
    ):
        time.sleep(0.05)
    assert not left, f"threads still running after the test: {[t.name for t in left]}"
