"""Benchmark cases of the arm: inverse kinematics and strike planning."""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np

from app.arm.kinematics import ArmModel
from app.arm.strike import plan_strike
from app.config import Config, config_dir
from app.errors import PlanningRefusal
from tools.bench import Case


def _targets(cfg: Config) -> tuple[ArmModel, list[tuple[np.ndarray, np.ndarray]]]:
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    rng = np.random.default_rng(0)
    out = []
    for _ in range(50):
        c = np.array([rng.uniform(0.3, 0.6), cfg.hitting.plane_y_m, rng.uniform(0.25, 0.45)])
        n = np.array([rng.normal(0, 0.1), 0.95, rng.uniform(0.1, 0.4)])
        if arm.solve(c, n / np.linalg.norm(n)).ok:
            out.append((c, n / np.linalg.norm(n)))
    return arm, out


def _ik(cfg: Config) -> Callable[[], object]:
    arm, targets = _targets(cfg)
    cycle = itertools.cycle(targets)
    return lambda: arm.solve(*next(cycle))


def _plan(cfg: Config) -> Callable[[], object]:
    arm, targets = _targets(cfg)
    cycle = itertools.cycle(targets)

    def one() -> object:
        c, n = next(cycle)
        try:
            return plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, c, n, 1.5 * n)
        except PlanningRefusal as refusal:  # a refusal is an answer too: its time counts
            return refusal

    return one


CASES = [
    Case("arm.ik", _ik, target_s=2e-3),
    Case("arm.plan", _plan, target_s=2e-3),
]
