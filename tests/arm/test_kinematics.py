"""Arm kinematics with pinocchio: forward model, Jacobian, inverse kinematics, reach."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.config import config_dir


@pytest.fixture(scope="module")
def arm(cfg) -> ArmModel:
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


def test_the_model_has_seven_joints_and_the_shoulder_stands_where_config_puts_it(arm, cfg):
    assert arm.model.nq == 7
    # an arm hanging straight down puts the racket 0.77 m under the shoulder
    p, _ = arm.racket(np.zeros(7))
    assert p == pytest.approx(np.array(cfg.frames.shoulder.translation_m) + np.array([0, 0, -0.77]), abs=1e-9)


def test_the_jacobian_matches_finite_differences_of_the_racket_position(arm):
    q = np.radians([40, -40, 90, 70, 85, 5, 30])
    J = arm.jacobian(q)
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = 1e-6
        numeric = (arm.racket(q + dq)[0] - arm.racket(q - dq)[0]) / 2e-6
        assert J[:3, k] == pytest.approx(numeric, abs=1e-6)


def test_inverse_kinematics_reaches_a_racket_pose_at_the_hitting_plane(arm):
    centre, normal = np.array([0.45, -1.2, 0.35]), np.array([0.0, 0.95, 0.3])
    normal /= np.linalg.norm(normal)
    ik = arm.solve(centre, normal)
    assert ik.ok and arm.within_limits(ik.q)
    p, n = arm.racket(ik.q)
    assert np.linalg.norm(p - centre) < 1e-3 and np.degrees(np.arccos(n @ normal)) < 0.5


def test_a_pose_out_of_reach_is_a_typed_result_not_an_exception(arm):
    ik = arm.solve(np.array([0.3, 0.5, 0.3]), np.array([0.0, 1.0, 0.0]))  # 2 m in front of the shoulder
    assert not ik.ok and ik.reason in ("out_of_reach", "joint_limits") and ik.position_error_m > 0.5


def test_joint_velocities_give_the_racket_velocity_without_turning_its_face(arm):
    q = np.radians([40, -40, 90, 70, 85, 5, 30])
    v = np.array([0.2, 1.5, 0.4])
    dq = arm.joint_velocity(q, v)
    J = arm.jacobian(q)
    n = arm.racket(q)[1]
    assert J[:3] @ dq == pytest.approx(v, abs=1e-9)
    assert np.cross(J[3:] @ dq, n) == pytest.approx(np.zeros(3), abs=1e-9)  # only spins about the normal


def test_a_pose_just_out_of_reach_meets_the_ball_off_the_face_centre_with_slack(arm):
    normal = np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])
    centre = np.array([0.84, -1.2, 0.35])  # 17 mm beyond what the face centre reaches
    assert not arm.solve(centre, normal).ok
    ik = arm.solve(centre, normal, slack_m=0.03)
    assert ik.ok and arm.within_limits(ik.q)
    d = centre - arm.racket(ik.q)[0]
    assert abs(d @ normal) < 1e-3  # the face plane still goes through the contact point
    assert np.linalg.norm(d - (d @ normal) * normal) <= 0.03 + 1e-3  # inside the forgiven circle on the face
