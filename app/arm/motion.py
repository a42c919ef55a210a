"""The arm side's motion planning: a strike intent (arm.command) becomes the joint stroke.

The fsm decides which plan to play and sends what the strategy decided (the hit point and time,
the racket's attitude and velocity at the hit, R_h); this turns it into the stroke from the
setpoints in force: the hit pose's IK, the quintic stroke to it, the follow-through and the
recovery (app/arm/strike.py), within `stroke_limit_share` of the joints' speed and acceleration
limits from rest, or within `change_limit_share` for a change of a stroke in progress (the
servo must follow it at once), failing that at the limits themselves: a change refused leaves a
stroke in force that no longer meets the ball (a ball whose hit point moved beyond the reach at
the arm's speed limits, its change needing 0.82x the joint speed, landed 25 cm off). The new
stroke starts `lead_s` after the intent came: planning runs beside the servo cycle (a motion
thread, services/motion.py), never inside its deadline, and the servo takes the new stroke over
from its setpoints at that time (app/arm/servo_correction.py `carry_over`).

One threshold says when the fsm sends a new intent for a newer prediction: the reach of what the
arm follows itself (`reach`: the servo correction's max_move_m and max_shift_s, or restroke_min_*
below which a new stroke is not worth its cost); the arm publishes it in every arm.state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.arm.servo_correction import CorrectedStroke, ServoCorrectionConfig
from ttbot.arm.strike import Strike, face_centre, plan_recovery, plan_strike
from ttbot.arm.stroke_path import PlannedStroke
from ttbot.bus.messages import ArmCommand
from ttbot.errors import PlanningRefusal
from ttbot.schema import param


@dataclass(frozen=True)
class MotionConfig:
    """How the arm turns strike intents into strokes."""

    lead_s: float = param(0.008, ge=0.005, le=0.1)  # a new stroke starts this long after its intent came [s]
    stroke_limit_share: float = param(0.9, gt=0.0, le=1.0)  # a stroke from rest: this share of the speed/accel limits
    change_limit_share: float = param(0.8, gt=0.0, le=1.0)  # a change of a stroke in progress: this share of them
    restroke_min_m: float = param(0.01, ge=0.0, le=0.1)  # smaller hit-point moves are not worth a new stroke [m]
    restroke_min_s: float = param(0.004, ge=0.0, le=0.1)  # ... nor smaller hit-time shifts [s]


@dataclass(frozen=True)
class StartState:
    """Where a new stroke starts: the setpoints in force at t0 (position, rate, acceleration)."""

    t0: float  # [s]
    q: np.ndarray  # (7,) [rad]
    dq: np.ndarray  # (7,) [rad/s]
    ddq: np.ndarray  # (7,) [rad/s^2]
    in_progress: bool  # a stroke is in force: the new one changes it
    q_seed: np.ndarray | None = None  # the hit pose of the stroke in force (the IK starts near it)


def start_from(
    current: CorrectedStroke | None, planned: CorrectedStroke | None, hold: np.ndarray, t0: float
) -> StartState:
    """Where a new stroke starts at t0 [s]: on the setpoints in force then (the planned stroke's
    once it will have begun, else the current one's, the servo's corrections included), or at
    rest at the hold with no stroke."""
    source = planned if planned is not None and t0 >= planned.traj.t_start else current
    if source is None:
        zero = np.zeros(7)
        return StartState(t0, np.asarray(hold, float), zero, zero, in_progress=False)
    q, dq, ddq = source.state_at(t0)
    in_progress = source.strike and t0 < source.traj.cmd.t_hit
    return StartState(t0, q, dq, ddq, in_progress=in_progress, q_seed=source.traj.strike.q_hit if in_progress else None)


def reach(cfg: MotionConfig, servo: ServoCorrectionConfig) -> tuple[float, float]:
    """(hit-point move [m], hit-time shift [s]) the arm follows without a new intent."""
    if servo.enabled:
        return max(cfg.restroke_min_m, servo.max_move_m), max(cfg.restroke_min_s, servo.max_shift_s)
    return cfg.restroke_min_m, cfg.restroke_min_s


def plan_intent(
    arm: ArmModel, cfg: MotionConfig, intent: ArmCommand, start: StartState, ball_radius_m: float
) -> Strike:
    """The stroke for `intent` from `start`; PlanningRefusal with its reason when none fits.

    A strike: the racket's face touches the ball at p_hit at t_hit with R_h's normal and velocity,
    within stroke_limit_share of the limits (change_limit_share for a change of a stroke in
    progress) or, failing that, at the limits. A recovery: back to the waiting posture
    without acceleration at its start (it eases in)."""
    if intent.kind == "recover":
        return plan_recovery(arm, start.t0, start.q, start.dq)
    normal = np.array(intent.racket_normal)
    centre = face_centre(np.array(intent.p_hit), normal, ball_radius_m)
    v = np.array(intent.racket_velocity)

    def strike(limit_share: float) -> Strike:
        return plan_strike(
            arm, start.t0, start.q, start.dq, intent.t_hit, centre, normal, v, start.q_seed, limit_share, start.ddq
        )

    try:
        return strike(cfg.change_limit_share if start.in_progress else cfg.stroke_limit_share)
    except PlanningRefusal as refusal:
        if refusal.reason not in ("velocity_limit", "acceleration_limit"):
            raise
    return strike(1.0)


def stroke_for(
    arm: ArmModel,
    cfg: MotionConfig,
    servo: ServoCorrectionConfig,
    period_s: float,
    ball_radius_m: float,
    intent: ArmCommand,
    start: StartState,
) -> CorrectedStroke:
    """The servo's setpoint source for `intent`: its stroke, ready for the servo's corrections."""
    strike = plan_intent(arm, cfg, intent, start, ball_radius_m)
    return CorrectedStroke(PlannedStroke(intent, strike), arm, servo, period_s)
