"""The compiled rollout kernel against its reference, flight.rk4_run in Python floats: the same bits."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from ttbot.physics.flight import Coefficients, rk4_run
from ttbot.physics.flight_jit import rk4_run_compiled


def random_states(rng: np.random.Generator, n: int) -> list[tuple[float, ...]]:
    """Balls around the table: positions of metres, speeds up to ~20 m/s, spins up to ~300 rad/s."""
    p = rng.normal(0.0, 1.0, (n, 3))
    v = rng.normal(0.0, 6.0, (n, 3))
    w = rng.normal(0.0, 100.0, (n, 3))
    return [tuple(row) for row in np.hstack([p, v, w]).tolist()]


@pytest.mark.parametrize("plane_y", [0.0, None])
def test_the_compiled_rollout_gives_the_python_floats_bits_on_many_random_states(cfg, plane_y):
    c = Coefficients.of(cfg.physics.ball)
    rng = np.random.default_rng(7)
    for s in random_states(rng, 4000):
        h, n = float(rng.uniform(0.001, 0.02)), int(rng.integers(1, 30))
        assert rk4_run_compiled(s, h, n, c, plane_y) == rk4_run(s, h, n, c, plane_y)


def test_the_compiled_rollout_gives_the_same_bits_for_a_ball_at_rest_without_spin_and_at_the_plane(cfg):
    c = Coefficients.of(cfg.physics.ball)
    for s in [
        (0.0,) * 9,
        (0.1, 0.0, 0.3, 0.0, 0.0, 0.0, 50.0, 0.0, 0.0),
        (0.0, 0.0, 0.2, 0.0, 3.0, 1.0, 0.0, 0.0, 0.0),
    ]:
        for plane_y in (0.0, None):
            assert rk4_run_compiled(s, 0.01, 12, c, plane_y) == rk4_run(s, 0.01, 12, c, plane_y)


def test_only_a_planner_imports_numba_not_the_commands_nor_the_services_modules():
    """The CLI's modules and every service's (what the zygote imports before it forks) go without
    numba's 0.3-0.5 s and ~80 MB; making a Planner brings it."""
    code = (
        "import sys\n"
        "from ttbot.services.registry import SERVICES, factory\n"
        "from ttbot.tools.commands import build_parser\n"
        "import ttbot.tools.cli\n"
        "build_parser()\n"
        "[factory(name) for name in SERVICES]\n"
        "assert 'numba' not in sys.modules, 'numba imported'\n"
        "from ttbot.settings import load_config\n"
        "from ttbot.strategy.planner import Planner\n"
        "cfg = load_config()\n"
        "planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing)\n"
        "from ttbot.physics.flight_jit import rk4_run_compiled\n"
        "assert planner.rollout is rk4_run_compiled\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
