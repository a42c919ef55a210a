"""What the arm accepts as a strike intent: the first check, before any planning, whatever the sender.

The wire already keeps every field within its meaning (a position in the room, a unit normal, a
speed under the limits: app/bus/meaning.py); this refuses what no stroke can answer: a hit
already too close to plan a stroke for, or too far ahead. Each refusal is counted by reason
and named in arm.state; the motion planner (app/arm/motion.py) then refuses what the arm
cannot reach or follow, with its own reason.
"""

from __future__ import annotations

import math

from ttbot.bus.messages import ArmCommand

MAX_AHEAD_S = 2.0  # a hit at most this far ahead of now [s]
MIN_AHEAD_S = 0.05  # ... and at least this far: a shorter stroke is none (app/arm/strike.py)


def refusal(cmd: ArmCommand, now: float, lead_s: float) -> str:
    """Why `cmd` is refused at time now [s] (its stroke would start lead_s later), or "" when it is acceptable."""
    if cmd.kind != "strike":
        return ""
    values = (cmd.t_hit, *cmd.p_hit, *cmd.racket_normal, *cmd.racket_velocity)
    if not all(math.isfinite(v) for v in values):
        return "not_finite"
    if cmd.ball_id == 0:
        return "no_ball"
    if cmd.t_hit - (now + lead_s) < MIN_AHEAD_S:
        return "too_late"
    if cmd.t_hit > now + MAX_AHEAD_S:
        return "too_far_ahead"
    return ""
