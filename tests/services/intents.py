"""Strike intents (arm.command) for the arm's tests, and the wait for the arm's motion thread.

A strike intent says what the strategy decided (the ball's centre at the hit, the racket's face
normal and velocity there, the hit time); the arm plans the stroke itself, in its motion thread,
and the servo cycle after the plan is done picks it up (services/arm.py)."""

from __future__ import annotations

import numpy as np

from ttbot.bus.messages import ArmCommand, Message
from ttbot.services.arm import ArmNode

BALL = np.array([0.45, -1.2, 0.35])  # a ball centre the racket reaches from the waiting posture [m]
NORMAL = np.array([0.0, 0.95, 0.3]) / np.linalg.norm([0.0, 0.95, 0.3])  # the racket face's normal at the hit
RADIUS = 0.02  # the ball's radius [m] (the config's physics.ball.radius_m)
SPEED = 1.5  # the racket's speed at the hit, along the normal [m/s]


def strike_intent(
    now: float,
    ahead_s: float = 0.4,
    ball: np.ndarray = BALL,
    ball_id: int = 5,
    intent_id: int = 1,
    plan_id: int = 1,
    **more,
) -> ArmCommand:
    """A strike for ball `ball_id` whose centre is at `ball` ahead_s after now [s]."""
    return ArmCommand(
        kind="strike",
        cause="plan",
        intent_id=intent_id,
        t_hit=now + ahead_s,
        ball_id=ball_id,
        plan_id=plan_id,
        p_hit=tuple(float(v) for v in ball),
        racket_normal=tuple(float(v) for v in NORMAL),
        racket_velocity=tuple(float(v) for v in SPEED * NORMAL),
        **more,
    )


def recover_intent(intent_id: int = 1, **more) -> ArmCommand:
    """Back to the waiting posture."""
    return ArmCommand(kind="recover", cause="recovery", intent_id=intent_id, **more)


def collect(node: ArmNode, t: float) -> list[Message]:
    """The servo cycle at t once the motion thread has planned what it was given: the cycle
    that picks the plans up (a stroke becomes the next one, or the intent is refused)."""
    assert node.motion.wait_idle(), "the motion thread did not finish planning"
    return node.on_tick(t)
