"""Benchmark cases of the strategy engine: the DWA estimate and a whole plan."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ttbot.physics.model import BallState
from ttbot.settings import Config
from ttbot.strategy.dwa import DwaEstimator
from ttbot.strategy.learning import Learner, features_of
from ttbot.strategy.memory import Memory, ReturnRecord
from ttbot.strategy.planner import Planner
from ttbot.tools.bench_case import Case


def _synthetic_records(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Perceived balls at the hitting plane like the real incoming ones, and smooth residuals."""
    p = np.column_stack([rng.uniform(-0.6, 0.6, n), np.full(n, -1.2), rng.uniform(0.05, 0.45, n)])
    v = np.column_stack([rng.normal(0, 0.8, n), rng.uniform(-8, -3, n), rng.uniform(-1, 2.5, n)])
    residual = np.column_stack([0.05 * v[:, 0], 0.3 + 0.04 * (v[:, 1] + 5)]) + rng.normal(0, 0.05, (n, 2))
    return np.hstack([p, v]), residual


def _dwa_100k(cfg: Config, order: int | None = None) -> Callable[[], object]:
    rng = np.random.default_rng(cfg.strategy.seed)
    n = 100_000
    pv, residual = _synthetic_records(n, rng)
    names = features_of(cfg.strategy.learning)
    x = np.column_stack([pv[:, 0], pv[:, 2], pv[:, 3:6], np.zeros(n), np.full(n, 0.45), np.zeros((n, len(names) - 7))])
    settings = cfg.strategy.learning.settings()
    if order is not None:
        settings = replace(settings, order=order)
    est = DwaEstimator(x, residual, np.maximum(x.std(axis=0), 0.05), settings)
    queries = itertools.cycle(x[rng.choice(n, 1000)] + rng.normal(0, 0.01, (1000, x.shape[1])))
    return lambda: est.estimate(next(queries))


def _plan(cfg: Config) -> Callable[[], object]:
    rng = np.random.default_rng(cfg.strategy.seed)
    pv, residual = _synthetic_records(2000, rng)
    learner = Learner(Memory(":memory:"), cfg.strategy.learning)
    for row, r in zip(pv, residual, strict=True):
        learner.add(
            ReturnRecord(
                t=0.0,
                p_rein=row[:3],
                v_rein=row[3:],
                w_rein=np.zeros(3),
                target_xy=np.array([0.0, 0.45]),
                v_out=np.zeros(3),
                dv_out=np.zeros(3),
                landed_xy=np.array([0.0, 0.45]) + r,
                residual_xy=r,
            )
        )
    planner = Planner(cfg.strategy, cfg.physics, cfg.frames.landing, learner)
    balls = itertools.cycle([BallState.of(0.0, row[:3], row[3:]) for row in pv[:200]])
    return lambda: planner.plan(next(balls), cfg.mode, cid=cfg.sim.experiment.cid)


CASES = [
    Case("strategy.dwa_100k", _dwa_100k, target_s=100e-6),  # the configured estimator (local linear)
    Case("strategy.dwa_100k_average", lambda cfg: _dwa_100k(cfg, order=0), target_s=100e-6),  # the paper's
    Case("strategy.plan", _plan, target_s=1.5e-3),
]
