"""What the arm accepts as a command: the last check before the drives, whatever the sender.

The fsm's planner keeps every stroke within the arm's limits; an arm.command that does not is
not one of its strokes (a bug, or a forged message) and is refused whole, counted by reason,
before it can become a setpoint. The safety limiter still clamps what passes.
"""

from __future__ import annotations

import math

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.bus.messages import ArmCommand

KINDS = ("strike", "recover", "hold")
MAX_AHEAD_S = 2.0  # a command's first knot at most this far ahead of now [s]
MAX_DURATION_S = 10.0
MAX_KNOT_GAP_S = 0.05
SPEED_MARGIN = 1.05  # knot-to-knot joint speed at most this share of the limits
POSITION_MARGIN_RAD = 1e-6


def refusal(cmd: ArmCommand, arm: ArmModel, now: float) -> str:
    """Why `cmd` is refused at time now [s], or "" when it is acceptable."""
    if cmd.kind not in KINDS:
        return "kind"
    times = np.asarray(cmd.times, float)
    q = np.asarray(cmd.q, float).reshape(-1, 7)
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(q)) and math.isfinite(cmd.t_hit)):
        return "not_finite"
    if times[0] > now + MAX_AHEAD_S or times[-1] - times[0] > MAX_DURATION_S:
        return "times"
    if len(times) > 1 and float(np.max(np.diff(times))) > MAX_KNOT_GAP_S:
        return "knot_gap"
    if np.any(q < arm.q_min - POSITION_MARGIN_RAD) or np.any(q > arm.q_max + POSITION_MARGIN_RAD):
        return "joint_range"
    if len(times) > 1:
        speed = np.abs(np.diff(q, axis=0)) / np.diff(times)[:, None]
        if np.any(speed > SPEED_MARGIN * arm.dq_max):
            return "joint_speed"
    if cmd.kind == "strike":
        if cmd.ball_id and not times[0] <= cmd.t_hit <= times[-1]:
            return "t_hit"
        if not all(math.isfinite(v) for v in cmd.p_hit):
            return "not_finite"
    return ""
