"""The waiting posture search: batched manipulability over the paper's joint box."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.posture import penalty, search
from ttbot.config import config_dir
from ttbot.tools.cli import main


@pytest.fixture(scope="module")
def arm(cfg) -> ArmModel:
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


def manipulability(arm: ArmModel, q: np.ndarray) -> float:
    J = pin.computeFrameJacobian(arm.model, arm.data, q, arm.frame, pin.LOCAL_WORLD_ALIGNED)
    return float(np.sqrt(np.linalg.det(J @ J.T)))


def test_manipulability_does_not_depend_on_the_first_joint(arm):
    q = np.radians([40, -40, 90, 70, 85, 5, 30])
    other = q.copy()
    other[0] += 0.4
    assert manipulability(arm, q) == pytest.approx(manipulability(arm, other), rel=1e-9)


def test_the_batched_search_agrees_with_one_configuration_at_a_time(arm, cfg):
    res = search(arm, cfg.posture, penalised=False, step_deg=10.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        idx = tuple(int(rng.integers(len(g))) for g in res.grid)
        q = np.array([g[i] for g, i in zip(res.grid, idx, strict=True)])
        assert res.values[idx] == pytest.approx(manipulability(arm, q), rel=1e-9)
        assert res.centres[idx] == pytest.approx(arm.racket(q)[0], abs=1e-9)


def test_the_penalty_vanishes_at_the_limits_and_is_near_one_mid_range(arm, cfg):
    mid = 0.5 * (arm.q_min + arm.q_max)
    at_limit = mid.copy()
    at_limit[3] = arm.q_max[3]
    assert penalty(mid, arm.q_min, arm.q_max, cfg.posture.mu, cfg.posture.rho) > 0.9
    assert penalty(at_limit, arm.q_min, arm.q_max, cfg.posture.mu, cfg.posture.rho) < 0.5


def test_posture_command_searches_the_whole_box(capsys):
    assert main(["posture", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["configurations"] == 275_625
    assert len(out["optimum_deg"]) == 7 and out["manipulability"] > 0
    assert main(["posture", "--no-penalty", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert plain["manipulability"] >= out["manipulability"]  # the penalty only lowers it
