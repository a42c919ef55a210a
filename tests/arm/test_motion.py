"""The arm side's planning of strike intents (app/arm/motion.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.motion import StartState, plan_intent
from ttbot.bus.messages import ArmCommand
from ttbot.config import config_dir
from ttbot.errors import PlanningRefusal

BALL = np.array([0.45, -1.2, 0.35])
NORMAL = np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])


def intent(t_hit: float, p_hit=BALL, intent_id: int = 1) -> ArmCommand:
    return ArmCommand(
        kind="strike", cause="plan", intent_id=intent_id, t_hit=t_hit, ball_id=1, plan_id=1, p_hit=tuple(p_hit),
        racket_normal=tuple(NORMAL), racket_velocity=tuple(1.5 * NORMAL),
    )  # fmt: skip


def peak_share(arm: ArmModel, strike, t0: float, t1: float) -> float:
    t = np.linspace(t0, t1, 400)
    stroke = strike.segments[0]  # to the hit
    dq, ddq = stroke.at(t, 1), stroke.at(t, 2)
    return max(float(np.max(np.abs(dq) / arm.dq_max)), float(np.max(np.abs(ddq) / arm.ddq_max)))


def test_a_change_beyond_its_share_of_the_limits_is_planned_at_the_limits_not_refused(cfg):
    """A change refused would leave a stroke that no longer meets the ball: past change_limit_share
    the change is planned at the limits themselves, and only what exceeds those is refused."""
    arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
    zero = np.zeros(7)
    first = plan_intent(arm, cfg.motion, intent(0.5), StartState(0.0, arm.q_wait, zero, zero, False), 0.02)
    t0 = 0.2
    start = StartState(t0, first.at(t0), first.at(t0, 1), first.at(t0, 2), True, first.q_hit)
    moved = intent(0.5, BALL + np.array([0.06, 0.0, 0.0]), 2)
    tight = replace(cfg.motion, change_limit_share=0.05)  # no change fits this share
    change = plan_intent(arm, tight, moved, start, 0.02)
    assert 0.05 < peak_share(arm, change, t0, change.t_hit) <= 1.0 + 1e-6  # at the limits, not beyond
    assert change.at(t0) == pytest.approx(start.q) and change.at(t0, 1) == pytest.approx(start.dq)
    with pytest.raises(PlanningRefusal):  # a change beyond the limits themselves is still refused
        plan_intent(arm, tight, intent(0.23, BALL + np.array([0.25, 0.0, 0.1]), 3), start, 0.02)
