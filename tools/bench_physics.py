"""Benchmark cases of the physics model, on real incoming balls where the data is present."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from ttbot.physics.prediction import plane_crossing
from ttbot.physics.trajectory import Stop, cross_plane_batch
from ttbot.settings import Config
from ttbot.sim.ball_states import BallStates, load_ball_states, shared_data_dir
from ttbot.tools.bench_case import Case


def incoming_balls(cfg: Config, n: int) -> BallStates:
    """n real incoming balls (cycled if fewer); seeded synthetic ones if the data is absent."""
    path = shared_data_dir(cfg.paths) / cfg.sim.ball_states
    rng = np.random.default_rng(cfg.sim.seed)
    if path.exists():
        states = load_ball_states(path).towards_robot()
        pick = rng.choice(len(states), size=n, replace=n > len(states))
        return BallStates(states.p[pick], states.v[pick], states.w[pick], states.ids[pick])
    print(f"bench: {path} not found; using synthetic incoming balls")
    p = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(1.0, 1.6, n), rng.uniform(0.1, 0.5, n)])
    v = np.column_stack([rng.normal(0, 0.8, n), rng.uniform(-9, -4, n), rng.uniform(-1, 2, n)])
    w = rng.normal(0, 80, (n, 3))
    return BallStates(p, v, w, np.arange(n))


def _plane_crossing(cfg: Config) -> Callable[[], object]:
    balls = incoming_balls(cfg, 500)
    states = itertools.cycle([balls.state(i) for i in range(len(balls))])
    plane, bounces = cfg.hitting.plane_y_m, cfg.hitting.bounces_allowed
    return lambda: plane_crossing(next(states), cfg.physics, plane, bounces)


def _batch_1000(cfg: Config) -> Callable[[], object]:
    balls = incoming_balls(cfg, 1000)
    stop = Stop(plane_y=cfg.hitting.plane_y_m, bounces_allowed=cfg.hitting.bounces_allowed)
    return lambda: cross_plane_batch(balls.p, balls.v, balls.w, 0.0, cfg.physics, stop)


CASES = [
    Case("physics.plane_crossing", _plane_crossing, target_s=0.5e-3),
    Case("physics.batch_1000", _batch_1000, target_s=20e-3),
]
