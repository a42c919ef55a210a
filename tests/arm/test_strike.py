"""Strike trajectories: the racket reaches the commanded pose and velocity at the hit time."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.strike import plan_strike
from ttbot.config import config_dir
from ttbot.errors import PlanningRefusal

CENTRE = np.array([0.45, -1.2, 0.35])
NORMAL = np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])


@pytest.fixture(scope="module")
def arm(cfg) -> ArmModel:
    return ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())


def test_the_racket_reaches_the_commanded_pose_within_5_mm_and_2_degrees_at_the_hit(arm):
    strike = plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.35, CENTRE, NORMAL, 1.5 * NORMAL)
    p, n = arm.racket(strike.at(0.35))
    assert np.linalg.norm(p - CENTRE) < 0.005
    assert np.degrees(np.arccos(np.clip(n @ NORMAL, -1, 1))) < 2.0
    v = arm.jacobian(strike.at(0.35))[:3] @ strike.at(0.35, 1)
    assert v == pytest.approx(1.5 * NORMAL, abs=1e-6)


def test_the_trajectory_is_smooth_within_limits_and_ends_at_rest_in_the_waiting_posture(arm):
    strike = plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.35, CENTRE, NORMAL, 1.5 * NORMAL)
    t = np.linspace(0.0, strike.t_end, 400)
    dq = np.array([strike.at(x, 1) for x in t])
    ddq = np.array([strike.at(x, 2) for x in t])
    assert np.all(np.abs(dq) <= arm.dq_max + 1e-9) and np.all(np.abs(ddq) <= arm.ddq_max + 1e-9)
    assert np.abs(np.diff(dq, axis=0)).max() < 0.5  # continuous velocity at the segment joins
    assert strike.at(strike.t_end) == pytest.approx(arm.q_wait, abs=1e-9)
    assert strike.at(strike.t_end, 1) == pytest.approx(np.zeros(7), abs=1e-9)
    q = strike.sample(t)  # the servo's sampling, segment by segment, is at() at each time
    assert q == pytest.approx(np.array([strike.at(x) for x in t]), abs=1e-12)


def test_replanning_from_the_current_state_mid_stroke_still_arrives(arm):
    first = plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, CENTRE, NORMAL, 1.5 * NORMAL)
    moved = CENTRE + np.array([0.03, 0.0, 0.02])  # the prediction changed
    again = plan_strike(arm, 0.15, first.at(0.15), first.at(0.15, 1), 0.4, moved, NORMAL, 1.5 * NORMAL)
    assert again.at(0.15) == pytest.approx(first.at(0.15))
    assert np.linalg.norm(arm.racket(again.at(0.4))[0] - moved) < 0.005


def test_a_change_mid_stroke_continues_the_paths_acceleration_so_an_unchanged_command_is_the_same_path(arm):
    first = plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, CENTRE, NORMAL, 1.5 * NORMAL)
    state = first.at(0.25), first.at(0.25, 1), first.at(0.25, 2)
    assert np.max(np.abs(state[2])) > 1.0  # mid-stroke the joints accelerate [rad/s^2]
    same = plan_strike(arm, 0.25, state[0], state[1], 0.4, CENTRE, NORMAL, 1.5 * NORMAL, ddq0=state[2])
    t = np.linspace(0.25, 0.4, 16)
    assert same.at(0.25, 2) == pytest.approx(state[2])
    assert np.max(np.abs(same.segments[0].at(t) - first.segments[0].at(t))) < 1e-6
    from_rest = plan_strike(arm, 0.25, state[0], state[1], 0.4, CENTRE, NORMAL, 1.5 * NORMAL)  # from zero acceleration
    step = from_rest.segments[0].at(t, 2) - first.segments[0].at(t, 2)
    assert np.max(np.abs(step)) > 1.0  # a step in acceleration, a different path


@pytest.mark.parametrize(
    ("t_hit", "centre", "speed", "reason"),
    [
        (0.03, CENTRE, 1.5, "too_little_time"),
        (0.4, CENTRE, 6.0, "velocity_limit"),
        (0.12, CENTRE, 1.5, "velocity_limit"),
    ],
)
def test_infeasible_strikes_are_refused_with_a_reason(arm, t_hit, centre, speed, reason):
    with pytest.raises(PlanningRefusal) as err:
        plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), t_hit, centre, NORMAL, speed * NORMAL)
    assert err.value.reason == reason


def test_a_racket_pose_out_of_reach_is_refused(arm):
    with pytest.raises(PlanningRefusal) as err:
        plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.4, np.array([0.3, 0.5, 0.3]), NORMAL, NORMAL)
    assert err.value.reason in ("out_of_reach", "joint_limits")
    assert "racket pose missed by" in err.value.detail


def test_a_stroke_too_hard_for_the_drives_is_refused(arm, monkeypatch):
    monkeypatch.setattr(arm, "ddq_max", arm.ddq_max / 10.0)
    with pytest.raises(PlanningRefusal) as err:
        plan_strike(arm, 0.0, arm.q_wait, np.zeros(7), 0.35, CENTRE, NORMAL, 1.5 * NORMAL)
    assert err.value.reason == "acceleration_limit"


def test_a_joint_hitting_near_the_end_of_its_range_brakes_harder_than_the_others(arm):
    from ttbot.arm.strike import BRAKE_DURATIONS_S, Quintic, _follow_through

    q_hit, dq_hit = arm.q_wait.copy(), np.full(7, 0.5)
    q_hit[3], dq_hit[3] = arm.q_max[3] - 0.09, 3.0  # 0.08 s of braking at 3 rad/s would take it 0.12 rad
    brake = _follow_through(arm, 1.0, q_hit, dq_hit)
    assert brake.ends[3] - 1.0 < BRAKE_DURATIONS_S[0] and brake.ends[0] - 1.0 == pytest.approx(BRAKE_DURATIONS_S[0])
    t = np.linspace(1.0, brake.t1 + 0.05, 400)
    q, dq, ddq = brake.at(t), brake.at(t, 1), brake.at(t, 2)
    assert np.all(q <= arm.q_max + 1e-9) and np.all(q >= arm.q_min - 1e-9)
    assert np.all(np.abs(ddq) <= arm.ddq_max + 1e-6)
    assert brake.at(1.0) == pytest.approx(q_hit) and brake.at(1.0, 1) == pytest.approx(dq_hit)
    assert np.abs(dq[-1]).max() < 1e-9  # every joint at rest at the end, and holding
    one = Quintic.to_rest(1.0, np.full(7, 0.1), q_hit, dq_hit, q_hit + 0.05 * dq_hit)  # equal durations
    common = Quintic.between(1.0, 1.1, q_hit, dq_hit, np.zeros(7), q_hit + 0.05 * dq_hit, np.zeros(7), np.zeros(7))
    assert one.at(t) == pytest.approx(common.at(t)) and one.at(t, 2) == pytest.approx(common.at(t, 2))
