"""Strike trajectories: from the current joint state to the hit state, then back to waiting.

Each segment is a quintic polynomial per joint (position, velocity and acceleration given
at both ends: continuous acceleration, the usual minimum-jerk-like profile of robot strokes).
The hit state is the inverse kinematics of the racket command (centre and face normal) and
the joint velocity that gives the racket its velocity. After the hit the arm follows through
(brakes to rest along its motion), then returns to the waiting posture; each takes the
shortest of a few durations that stays within the limits. Every check that fails
is a PlanningRefusal with its reason, never an exception from numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttbot.arm.kinematics import ArmModel
from ttbot.errors import PlanningRefusal

CHECK_SAMPLES = 50  # per segment; the servo's safety layer still clamps what falls between samples
# follow-through: the racket's speed to zero; the last ones, short brakes, for a hit near a joint limit
BRAKE_DURATIONS_S = (0.08, 0.10, 0.12, 0.16, 0.20, 0.24, 0.32, 0.06, 0.05)
RECOVERY_DURATIONS_S = (0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5)
_POWERS = np.arange(6)
# d^order/dt^order of t^k = k!/(k-order)! t^(k-order): the factors and exponents, per order
_DERIVATIVE = [
    (
        np.array([np.prod(np.arange(k - order + 1, k + 1)) if k >= order else 0 for k in _POWERS], float),
        np.clip(_POWERS - order, 0, None),
    )
    for order in range(3)
]


@dataclass(frozen=True)
class Quintic:
    """q(t) = sum c_k (t - t0)^k on [t0, t1], one column per joint; with `ends`, joint j's
    polynomial ends at ends[j] <= t1 (at rest: zero velocity and acceleration there) and holds."""

    t0: float
    t1: float
    c: np.ndarray  # (6, 7)
    ends: np.ndarray | None = None  # (7,) per-joint end times [s]; None: every joint ends at t1

    @staticmethod
    def to_rest(t0: float, durations: np.ndarray, q0: np.ndarray, dq0: np.ndarray, q1: np.ndarray) -> Quintic:
        """Each joint from (q0, dq0, 0) at t0 to rest at q1 in its own duration."""
        zero = np.zeros(len(q0))
        cols = [
            Quintic.between(t0, t0 + d, q0[j : j + 1], dq0[j : j + 1], zero[:1], q1[j : j + 1], zero[:1], zero[:1]).c
            for j, d in enumerate(durations)
        ]
        return Quintic(t0, t0 + float(np.max(durations)), np.hstack(cols), t0 + np.asarray(durations, float))

    @staticmethod
    def between(t0, t1, q0, dq0, ddq0, q1, dq1, ddq1) -> Quintic:
        T = t1 - t0
        if not T > 0.0:
            raise PlanningRefusal("duration", f"a quintic from {t0} to {t1} s has no length")
        A = np.array(
            [
                [1, 0, 0, 0, 0, 0],
                [0, 1, 0, 0, 0, 0],
                [0, 0, 2, 0, 0, 0],
                [1, T, T**2, T**3, T**4, T**5],
                [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
                [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
            ],
            float,
        )
        return Quintic(t0, t1, np.linalg.solve(A, np.vstack([q0, dq0, ddq0, q1, dq1, ddq1])))

    def at(self, t: np.ndarray | float, order: int = 0) -> np.ndarray:
        """Position (order 0), velocity (1) or acceleration (2) at time(s) t [s]."""
        coef, expo = _DERIVATIVE[order]
        if self.ends is None:
            tau = np.clip(np.asarray(t, float) - self.t0, 0.0, self.t1 - self.t0)[..., None]
            return (coef * tau**expo) @ self.c
        tau = np.clip(np.asarray(t, float)[..., None] - self.t0, 0.0, self.ends - self.t0)  # (..., 7)
        return ((coef[:, None] * tau[..., None, :] ** expo[:, None]) * self.c).sum(axis=-2)  # at rest past its end


@dataclass(frozen=True)
class Strike:
    """The stroke (to the hit), the follow-through and the recovery (back to waiting)."""

    segments: tuple[Quintic, ...]  # stroke, follow-through, recovery
    q_hit: np.ndarray
    dq_hit: np.ndarray

    @property
    def t_hit(self) -> float:
        return self.segments[0].t1

    @property
    def t_end(self) -> float:
        return self.segments[-1].t1

    def at(self, t: float, order: int = 0) -> np.ndarray:
        seg = next((s for s in self.segments if t <= s.t1), self.segments[-1])
        return seg.at(t, order)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Joint positions (n, 7) [rad] at increasing times t (n,) [s], each segment evaluated once."""
        q = np.empty((len(t), 7))
        start = 0
        for k, seg in enumerate(self.segments):
            stop = len(t) if k == len(self.segments) - 1 else int(np.searchsorted(t, seg.t1, side="right"))
            if stop > start:
                q[start:stop] = seg.at(t[start:stop])
            start = stop
        return q


def _first_within_limits(arm: ArmModel, make, durations, what: str) -> Quintic:
    last: PlanningRefusal | None = None
    for duration in durations:
        seg = make(duration)
        try:
            _check(arm, seg, what)
            return seg
        except PlanningRefusal as refusal:
            last = refusal
    raise PlanningRefusal(f"{what}_limits", str(last))


def _follow_through(arm: ArmModel, t_hit: float, q_hit: np.ndarray, dq_hit: np.ndarray) -> Quintic:
    """Each joint brakes from its hit velocity to rest over the first of BRAKE_DURATIONS_S that
    keeps it within its limits (a joint near the end of its range brakes harder than the rest)."""
    durations = np.array([_brake_duration(arm, j, float(q_hit[j]), float(dq_hit[j])) for j in range(len(q_hit))])
    return Quintic.to_rest(t_hit, durations, q_hit, dq_hit, q_hit + 0.5 * durations * dq_hit)


def _brake_shape() -> tuple[float, float, float, float]:
    """A brake from (q0, v0) to rest over d, ending 0.5 d v0 on, is q0 + v0 d p(t / d) with one
    quintic p (p(0) = 0, p'(0) = 1, p(1) = 1/2, at rest at 1): min p, max p, max |p'|, max |p''|."""
    zero, s = np.zeros(1), np.linspace(0.0, 1.0, 1001)
    shape = Quintic.between(0.0, 1.0, zero, np.ones(1), zero, np.full(1, 0.5), zero, zero)
    p, dp, ddp = shape.at(s)[:, 0], shape.at(s, 1)[:, 0], shape.at(s, 2)[:, 0]
    return float(p.min()), float(p.max()), float(np.abs(dp).max()), float(np.abs(ddp).max())


BRAKE_SHAPE = _brake_shape()


def _brake_duration(arm: ArmModel, j: int, q0: float, v0: float) -> float:
    p_min, p_max, dp_max, ddp_max = BRAKE_SHAPE
    for d in BRAKE_DURATIONS_S:
        reach = sorted((q0 + v0 * d * p_min, q0 + v0 * d * p_max))
        if (
            reach[0] >= arm.q_min[j] - 1e-9
            and reach[1] <= arm.q_max[j] + 1e-9
            and abs(v0) * dp_max <= arm.dq_max[j] + 1e-9
            and abs(v0) / d * ddp_max <= arm.ddq_max[j] + 1e-9
        ):
            return d
    raise PlanningRefusal("follow_through_limits", f"joint {j + 1} cannot brake from {v0:.2f} rad/s within its limits")


def _check(arm: ArmModel, seg: Quintic, what: str, share: float = 1.0) -> None:
    """The segment within the joint range and within `share` of the speed and acceleration limits."""
    t = np.linspace(seg.t0, seg.t1, CHECK_SAMPLES)
    q, dq, ddq = seg.at(t, 0), seg.at(t, 1), seg.at(t, 2)
    if np.any(q < arm.q_min - 1e-9) or np.any(q > arm.q_max + 1e-9):
        raise PlanningRefusal("joint_limits", f"the {what} leaves the joint range")
    if np.any(np.abs(dq) > share * arm.dq_max + 1e-9):
        raise PlanningRefusal(
            "velocity_limit", f"the {what} needs {np.max(np.abs(dq) / arm.dq_max):.2f}x the joint speed"
        )
    if np.any(np.abs(ddq) > share * arm.ddq_max + 1e-9):
        raise PlanningRefusal(
            "acceleration_limit", f"the {what} needs {np.max(np.abs(ddq) / arm.ddq_max):.2f}x the joint acceleration"
        )


def face_centre(p_ball: np.ndarray, normal: np.ndarray, ball_radius_m: float) -> np.ndarray:
    """The racket centre whose face (the plane through it, normal `normal`) touches a ball centred at p_ball [m]."""
    return np.asarray(p_ball, float) - ball_radius_m * np.asarray(normal, float)


def plan_recovery(arm: ArmModel, t0: float, q0: np.ndarray, dq0: np.ndarray) -> Strike:
    """Back to the waiting posture from (q0, dq0) at t0, the shortest way within the limits."""
    zero = np.zeros(7)
    recovery = _first_within_limits(
        arm,
        lambda d: Quintic.between(t0, t0 + d, q0, dq0, zero, arm.q_wait, zero, zero),
        RECOVERY_DURATIONS_S,
        "recovery",
    )
    return Strike((recovery,), arm.q_wait.copy(), zero)


def plan_strike(
    arm: ArmModel,
    t0: float,
    q0: np.ndarray,
    dq0: np.ndarray,
    t_hit: float,
    centre: np.ndarray,
    normal: np.ndarray,
    velocity: np.ndarray,
    q_seed: np.ndarray | None = None,
    limit_share: float = 1.0,
    ddq0: np.ndarray | None = None,
) -> Strike:
    """A stroke from (q0, dq0, ddq0) at t0 reaching the racket command at t_hit, then the recovery.

    The hit pose's IK starts at the waiting posture (the same branch whatever the arm is doing),
    or at q_seed: a nearby hit pose of the same stroke (a correction), for a few iterations only.
    The stroke keeps within limit_share of the joints' speed and acceleration limits. ddq0 (default
    zero: from rest) is the commanded path's acceleration for a change of a stroke in progress:
    the new path continues it without a step (an unchanged command gives the same path back)."""
    if t_hit - t0 <= 0.05:
        raise PlanningRefusal("too_little_time", f"{(t_hit - t0) * 1000:.0f} ms to the hit")
    ik = arm.solve(centre, normal, q0=q_seed)
    if not ik.ok and arm.cfg.contact_slack_m > 0.0:
        ik = arm.solve(centre, normal, q0=q_seed, slack_m=arm.cfg.contact_slack_m)  # meet the ball off the face centre
    if not ik.ok:
        raise PlanningRefusal(ik.reason, f"racket pose missed by {ik.position_error_m * 1000:.1f} mm")
    dq_hit = arm.joint_velocity(ik.q, velocity)
    if np.any(np.abs(dq_hit) > arm.dq_max):
        raise PlanningRefusal("velocity_limit", "the racket speed at the hit exceeds the joints' speed")
    zero = np.zeros(7)
    stroke = Quintic.between(t0, t_hit, q0, dq0, zero if ddq0 is None else ddq0, ik.q, dq_hit, zero)
    _check(arm, stroke, "stroke", limit_share)
    brake = _follow_through(arm, t_hit, ik.q, dq_hit)
    q_rest = brake.at(brake.t1)
    recovery = _first_within_limits(
        arm,
        lambda d: Quintic.between(brake.t1, brake.t1 + d, q_rest, zero, zero, arm.q_wait, zero, zero),
        RECOVERY_DURATIONS_S,
        "recovery",
    )
    return Strike((stroke, brake, recovery), ik.q, dq_hit)
