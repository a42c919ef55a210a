"""Kinematics of the 7-DoF arm with pinocchio: racket pose, Jacobians, inverse kinematics.

The model is the URDF in config/robot/; the shoulder (the URDF's base) stands in the world
frame where frames.shoulder puts it. The racket frame's z axis is the face normal.
Inverse kinematics asks for the racket centre and normal only (rotation about the normal is
free): a 5-D task for 7 joints, solved by damped least squares, the two spare degrees of
freedom pulling towards the waiting posture through the task's null space.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from ttbot.frames import Transform
from ttbot.physics.contact import cross
from ttbot.schema import param


@dataclass(frozen=True, kw_only=True)
class ArmConfig:
    """The arm model, its limits and the inverse kinematics settings."""

    urdf: str  # relative to the config folder
    racket_frame: str  # the URDF frame at the racket's face centre
    acceleration_limit_radps2: tuple[float, ...] = param(length=7, gt=0.0)  # per joint [rad/s^2] (the URDF has none)
    waiting_deg: tuple[float, ...] = param(length=7)  # the waiting posture (paper section 2)
    ik_iterations: int = param(100, ge=1, le=1000)  # damped least squares IK's iterations at most
    ik_damping: float = param(0.02, gt=0.0)  # damped least squares IK's lambda
    ik_tolerance_m: float = param(0.0001, gt=0.0)  # position tolerance; the normal's is this per metre [rad]
    ik_nullspace_gain: float = param(0.1, ge=0.0, le=1.0)  # pull towards the waiting posture in the null space
    contact_slack_m: float = param(0.05, ge=0.0, le=0.06)  # the ball may meet the face this far off its centre


@dataclass(frozen=True)
class IkResult:
    """A solved pose (`ok`), or why not: "out_of_reach" (the task error stays) or "joint_limits"."""

    ok: bool
    q: np.ndarray
    position_error_m: float
    normal_error_rad: float
    reason: str = ""


class ArmModel:
    """Pinocchio model and data of the arm, placed in the world by the shoulder transform."""

    def __init__(self, cfg: ArmConfig, shoulder: Transform, config_dir: Path) -> None:
        self.cfg = cfg
        self.model = pin.buildModelFromUrdf(str(config_dir / cfg.urdf))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(cfg.racket_frame)
        self.q_min = self.model.lowerPositionLimit.copy()
        self.q_max = self.model.upperPositionLimit.copy()
        self.dq_max = self.model.velocityLimit.copy()
        self.ddq_max = np.asarray(cfg.acceleration_limit_radps2, float)
        self.q_wait = np.radians(cfg.waiting_deg)
        self.R_ws = shoulder.rotation  # world_from_shoulder
        self.t_ws = np.asarray(shoulder.translation_m, float)

    def racket(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Racket centre [m] and face normal (unit), world frame."""
        pin.framesForwardKinematics(self.model, self.data, q)
        pose = self.data.oMf[self.frame]
        return self.R_ws @ pose.translation + self.t_ws, self.R_ws @ pose.rotation[:, 2]

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 7) racket Jacobian, linear then angular, in world-aligned axes."""
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.frame, pin.LOCAL_WORLD_ALIGNED)
        return np.vstack([self.R_ws @ J[:3], self.R_ws @ J[3:]])

    def within_limits(self, q: np.ndarray) -> bool:
        return bool(np.all(q >= self.q_min - 1e-9) and np.all(q <= self.q_max + 1e-9))

    def _pose_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Racket centre, normal and (6, 7) Jacobian, world frame, from one kinematics pass."""
        pin.computeJointJacobians(self.model, self.data, q)
        pose = pin.updateFramePlacement(self.model, self.data, self.frame)
        J = pin.getFrameJacobian(self.model, self.data, self.frame, pin.LOCAL_WORLD_ALIGNED)
        R = self.R_ws
        return R @ pose.translation + self.t_ws, R @ pose.rotation[:, 2], np.vstack([R @ J[:3], R @ J[3:]])

    def solve(
        self, centre: np.ndarray, normal: np.ndarray, q0: np.ndarray | None = None, slack_m: float = 0.0
    ) -> IkResult:
        """Joint angles putting the racket centre at `centre` with face normal `normal` (world).

        With slack_m > 0 the centre may end up to slack_m from `centre` within the face's plane
        (the ball then meets the face off its centre); the distance along the normal is still exact.
        """
        cfg = self.cfg
        q = (self.q_wait if q0 is None else np.asarray(q0, float)).copy()
        n_des = np.asarray(normal, float) / np.linalg.norm(normal)
        lam2 = cfg.ik_damping**2
        for _ in range(cfg.ik_iterations):
            p, n, J = self._pose_and_jacobian(q)
            e_p = _in_plane_slack(centre - p, n_des, slack_m)
            e_n = cross(n, n_des)  # rotation that turns n onto n_des (small angle)
            if np.linalg.norm(e_p) < cfg.ik_tolerance_m and np.linalg.norm(e_n) < cfg.ik_tolerance_m:
                break
            # the normal only constrains rotations about axes perpendicular to it
            basis = perpendicular_basis(n)
            task = np.vstack([J[:3], basis @ J[3:]])
            err = np.concatenate([e_p, basis @ e_n])
            gram = task @ task.T
            # damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 e, plus a null-space pull
            inv = task.T @ np.linalg.inv(gram + lam2 * np.eye(5))
            # null-space projector (regularised only against singular poses): the pull never fights the task
            null = np.eye(7) - task.T @ np.linalg.solve(gram + 1e-12 * np.eye(5), task)
            dq = inv @ err + cfg.ik_nullspace_gain * null @ (self.q_wait - q)
            q = np.clip(q + dq, self.q_min, self.q_max)
        p, n = self.racket(q)
        pos_err = float(np.linalg.norm(_in_plane_slack(centre - p, n_des, slack_m)))
        ang_err = float(np.arccos(np.clip(n @ n_des, -1.0, 1.0)))
        if pos_err > 10 * cfg.ik_tolerance_m or ang_err > 10 * cfg.ik_tolerance_m:
            at_limit = np.any(np.isclose(q, self.q_min) | np.isclose(q, self.q_max))
            return IkResult(False, q, pos_err, ang_err, "joint_limits" if at_limit else "out_of_reach")
        return IkResult(True, q, pos_err, ang_err)

    def joint_velocity(self, q: np.ndarray, v_racket: np.ndarray) -> np.ndarray:
        """Least-norm joint velocities [rad/s] moving the racket at v_racket [m/s] without turning
        its face normal (the spin about the normal is free)."""
        _, n, J = self._pose_and_jacobian(q)
        task = np.vstack([J[:3], perpendicular_basis(n) @ J[3:]])
        return np.linalg.pinv(task) @ np.concatenate([v_racket, np.zeros(2)])


def _in_plane_slack(e_p: np.ndarray, n: np.ndarray, slack_m: float) -> np.ndarray:
    """The position error with up to slack_m of its component in the plane normal to n forgiven."""
    if slack_m <= 0.0:
        return e_p
    along = (e_p @ n) * n
    in_plane = e_p - along
    size = float(np.linalg.norm(in_plane))
    return along + (in_plane * (1.0 - slack_m / size) if size > slack_m else 0.0)


def perpendicular_basis(n: np.ndarray) -> np.ndarray:
    """(2, 3): two unit vectors perpendicular to the unit vector n (and to each other)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = cross(n, helper)
    a /= np.linalg.norm(a)
    return np.vstack([a, cross(n, a)])
