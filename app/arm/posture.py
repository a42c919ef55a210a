"""The waiting posture: the most manipulable configuration in a joint box (paper section 2).

Manipulability M = sqrt(det(J J^T)) of the racket's 6 x 7 Jacobian, penalised near the joint
limits (paper-notes section 1: the paper's form is lost; this is the usual one)
    M~ = M (1 - exp(-mu prod_i ((q_i - qmin_i)(qmax_i - q_i) + rho) / (qmax_i - qmin_i)^2)).
The grid search batches the work: M does not depend on the first joint (a rotation of the
whole arm about the shoulder: J J^T turns by a rotation, its determinant stays), so the
Jacobians are computed once per configuration of joints 2-7, stacked into one array, and
their determinants taken in one call; the penalty and the first joint are broadcast after.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ttbot.arm.kinematics import ArmModel
from ttbot.schema import param


@dataclass(frozen=True)
class PostureConfig:
    """The joint box of the grid search and the joint-limit penalty."""

    # the paper's joint box
    lower_deg: tuple[float, ...] = param((30.0, -60.0, 80.0, 60.0, 80.0, -10.0, 25.0), length=7)
    # the joint box's upper corner [deg]
    upper_deg: tuple[float, ...] = param((60.0, -30.0, 100.0, 100.0, 100.0, 10.0, 45.0), length=7)
    step_deg: float = param(5.0, gt=0.0, le=90.0)  # 7 * 7 * 5 * 9 * 5 * 5 * 5 = 275,625 configurations
    mu: float = param(40000.0, gt=0.0)  # sharpness of the penalty
    rho: float = param(0.01, gt=0.0)  # keeps the product positive at a limit


@dataclass(frozen=True)
class PostureResult:
    """The best configuration [rad], its (penalised) manipulability, and the search's size."""

    q: np.ndarray
    manipulability: float
    configurations: int
    seconds: float
    grid: list[np.ndarray]  # the joint values searched, per joint [rad]
    values: np.ndarray  # manipulability of every configuration, shape of the grid
    centres: np.ndarray  # racket centre [m] (world) of every configuration, grid shape + (3,)


def penalty(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, mu: float, rho: float) -> np.ndarray:
    """1 - exp(-mu prod_i ((q_i - qmin_i)(qmax_i - q_i) + rho) / (qmax_i - qmin_i)^2), q (..., 7)."""
    span = q_max - q_min
    prod = np.prod(((q - q_min) * (q_max - q) + rho) / span**2, axis=-1)
    return 1.0 - np.exp(-mu * prod)


def joint_grid(cfg: PostureConfig, step_deg: float | None = None) -> list[np.ndarray]:
    step = cfg.step_deg if step_deg is None else step_deg
    return [np.radians(np.arange(lo, hi + 1e-9, step)) for lo, hi in zip(cfg.lower_deg, cfg.upper_deg, strict=True)]


def search(
    arm: ArmModel, cfg: PostureConfig, *, penalised: bool = True, step_deg: float | None = None
) -> PostureResult:
    """Grid search of the joint box for the most manipulable configuration."""
    start = time.perf_counter()
    grid = joint_grid(cfg, step_deg)
    rest = np.stack(np.meshgrid(*grid[1:], indexing="ij"), axis=-1).reshape(-1, 6)
    model, data, frame = arm.model, arm.data, arm.frame
    jac = np.empty((len(rest), 6, 7))
    pos = np.empty((len(rest), 3))
    q = np.zeros(7)
    q[0] = grid[0][0]
    for k, tail in enumerate(rest):
        q[1:] = tail
        pin.computeJointJacobians(model, data, q)  # one kinematic pass: joint placements and Jacobians
        pos[k] = pin.updateFramePlacement(model, data, frame).translation
        jac[k] = pin.getFrameJacobian(model, data, frame, pin.LOCAL)
    m = np.sqrt(np.clip(np.linalg.det(jac @ jac.transpose(0, 2, 1)), 0.0, None))  # one batched det
    shape = tuple(len(g) for g in grid)
    values = np.broadcast_to(m.reshape(1, *shape[1:]), shape).copy()
    full = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1)
    if penalised:
        values *= penalty(full, arm.q_min, arm.q_max, cfg.mu, cfg.rho)

    # the racket centre for every first joint: turn the centres found at grid[0][0] about joint 1
    def joint1(q1: float) -> pin.SE3:
        pin.forwardKinematics(model, data, np.r_[q1, np.zeros(6)])
        return data.oMi[1].copy()

    ref = joint1(grid[0][0])
    centres = np.empty((*shape, 3))
    for i, q1 in enumerate(grid[0]):
        turn = joint1(q1).rotation @ ref.rotation.T
        local = (pos - ref.translation) @ turn.T + ref.translation
        centres[i] = (local @ arm.R_ws.T + arm.t_ws).reshape(*shape[1:], 3)
    best = np.unravel_index(int(np.argmax(values)), shape)
    q_best = np.array([g[i] for g, i in zip(grid, best, strict=True)])
    return PostureResult(
        q_best, float(values[best]), int(values.size), time.perf_counter() - start, grid, values, centres
    )
