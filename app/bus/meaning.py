"""What a message must mean to be let in: the checks at the edge, after its types and bounds.

A message can be well typed and still meaningless: a ball 1e150 m away, a hit time in the
year 10^292, a racket normal (0, 0, 0), a spin no ball has. The decoder drops such a message
and counts it by reason before any node sees it, so a node's logic can take its inputs as
physical. The fields say what they stand for (`param(meaning=...)` in app/bus/messages.py);
the limits come from the config's [limits] table, the arm's joint ranges from its URDF, and
the receiver's clock is an argument (the check is pure). Every string of a message is bounded.

Drop reasons: stale, future (a time outside [now - max_age_s, now + max_lead_s]),
outside_room, too_fast, too_much_spin, not_unit, joint_limits, joint_speed, text_too_long.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Callable
from dataclasses import dataclass, fields, is_dataclass
from typing import Any, get_args, get_origin

from ttbot.errors import SchemaError
from ttbot.schema import param

# what a field stands for (its `meaning`)
TIME = "time"  # a time near now [s]
OPTIONAL_TIME = "optional_time"  # a time near now [s], or 0: not set
SINCE = "since"  # the time something still in force began [s]: any time up to now (0: not set)
TIMES = "times"  # a sequence of times near now [s] (a stroke's knots)
POSITION = "position"  # a point in the room, world frame [m]
VELOCITY = "velocity"  # a ball's (or the racket's) velocity [m/s]
SPIN = "spin"  # a ball's angular velocity [rad/s]
UNIT = "unit"  # a unit vector (the racket's normal)
BALL_STATE = "ball_state"  # p [m], v [m/s], then any spin [rad/s]
JOINT_KNOTS = "joint_knots"  # joint positions [rad], 7 per knot, within the joint limits
JOINT_POSITIONS = "joint_positions"  # measured joint positions [rad]: within the limits, give or take a margin
JOINT_SPEEDS = "joint_speeds"  # measured joint velocities [rad/s]

Drop = tuple[str, str]  # (reason, what was wrong)
Test = Callable[[Any, float | None, float | None], Drop | None]  # (value, earliest, latest time) -> drop


@dataclass(frozen=True)
class EdgeLimits:
    """The [limits] table: what a message's values may be (world frame, SI)."""

    room_min_m: tuple[float, float, float] = (-4.0, -5.0, -1.0)  # the room's box, a few metres around the table
    room_max_m: tuple[float, float, float] = (4.0, 5.0, 4.0)  # the room's box, upper corner, world frame [m]
    max_ball_speed_mps: float = param(40.0, gt=0.0, le=1000.0)  # also bounds the racket's velocity
    # the launcher balls of ../shared/data/spindoe-trajectories reach 2,260 rad/s
    max_spin_radps: float = param(3000.0, gt=0.0, le=1e5)
    unit_tolerance: float = param(0.001, gt=0.0, le=0.5)  # | |n| - 1 | of a unit vector
    max_age_s: float = param(5.0, gt=0.0, le=3600.0)  # a message's times at most this before the receiver's now
    max_lead_s: float = param(5.0, gt=0.0, le=3600.0)  # ... and at most this after it
    max_text_chars: int = param(1024, ge=16, le=1 << 20)  # every string, and every key of a table
    joint_margin_rad: float = param(0.05, ge=0.0, le=1.0)  # measured joints beyond their limits by at most this
    joint_speed_factor: float = param(1.5, ge=1.0, le=10.0)  # measured joint speeds up to this times their limits

    def __post_init__(self) -> None:
        if not all(lo < hi for lo, hi in zip(self.room_min_m, self.room_max_m, strict=True)):
            raise SchemaError("room_max_m", "each value above room_min_m's", self.room_max_m)


@dataclass(frozen=True)
class JointRanges:
    """The arm's joint limits (the URDF's), for arm.command and arm.state."""

    q_min: tuple[float, ...]  # [rad]
    q_max: tuple[float, ...]  # [rad]
    dq_max: tuple[float, ...]  # [rad/s]


class MeaningCheck:
    """msg, now -> None if it means something, else (reason, what was wrong)."""

    def __init__(self, limits: EdgeLimits | None = None, joints: JointRanges | None = None) -> None:
        self.limits = limits or EdgeLimits()
        self.joints = joints
        self._plans: dict[type, tuple[tuple[str, Test], ...]] = {}

    def __call__(self, msg: Any, now: float | None = None) -> Drop | None:
        """Times are checked only with the receiver's `now` [s] (a recording's reader has none)."""
        if now is None:
            return self._check(msg, None, None)
        return self._check(msg, now - self.limits.max_age_s, now + self.limits.max_lead_s)

    def _check(self, obj: Any, earliest: float | None, latest: float | None) -> Drop | None:
        plan = self._plans.get(type(obj))
        if plan is None:
            plan = self._plans[type(obj)] = self._compile(type(obj))
        for name, test in plan:
            bad = test(getattr(obj, name), earliest, latest)
            if bad is not None:
                return bad[0], f"{name}{'' if bad[1].startswith('.') else ': '}{bad[1]}"
        return None

    def _compile(self, cls: type) -> tuple[tuple[str, Test], ...]:
        hints = typing.get_type_hints(cls)
        plan: list[tuple[str, Test]] = []
        for f in fields(cls):
            tp = hints[f.name]
            meaning = f.metadata.get("meaning")
            if meaning is not None:
                plan.append((f.name, self._test(meaning)))
            text = self._text_test(tp)
            if text is not None:
                plan.append((f.name, text))
            if is_dataclass(tp):
                plan.append((f.name, self._nested))
        return tuple(plan)

    def _nested(self, value: Any, earliest: float | None, latest: float | None) -> Drop | None:
        bad = self._check(value, earliest, latest)
        return None if bad is None else (bad[0], "." + bad[1])

    def _text_test(self, tp: Any) -> Test | None:
        n = self.limits.max_text_chars
        origin = get_origin(tp)
        if tp is str:
            return lambda v, _e, _l: None if len(v) <= n else ("text_too_long", f"{len(v)} characters, at most {n}")
        if (origin is tuple and get_args(tp)[0] is str) or origin is dict:  # strings, or a table's keys
            return lambda v, _e, _l: (
                None if max(map(len, v), default=0) <= n else ("text_too_long", f"a string over {n} characters")
            )
        return None

    def _test(self, meaning: str) -> Test:
        lim = self.limits
        if meaning in (TIME, OPTIONAL_TIME):
            return _time_test(lim, meaning == OPTIONAL_TIME)
        if meaning == SINCE:
            return lambda v, _e, latest: (
                None if latest is None or v <= latest else ("future", f"{v!r} s is after now + {lim.max_lead_s} s")
            )
        if meaning == TIMES:
            times = _time_test(lim, False)
            return lambda v, e, latest: times(v[0], e, latest) or times(v[-1], e, latest)
        if meaning == POSITION:
            return _room_test(lim)
        if meaning == VELOCITY:
            return _norm_test("too_fast", lim.max_ball_speed_mps, "m/s")
        if meaning == SPIN:
            return _norm_test("too_much_spin", lim.max_spin_radps, "rad/s")
        if meaning == UNIT:
            low, high = (1.0 - lim.unit_tolerance) ** 2, (1.0 + lim.unit_tolerance) ** 2

            def unit(v: Any, _e: float | None, _l: float | None) -> Drop | None:
                n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
                return None if low <= n2 <= high else ("not_unit", f"|n| = {math.sqrt(n2):.6g}, expected 1")

            return unit
        if meaning == BALL_STATE:
            return _ball_state_test(lim)
        if meaning in (JOINT_KNOTS, JOINT_POSITIONS):
            margin = 0.0 if meaning == JOINT_KNOTS else lim.joint_margin_rad
            return self._joint_test("joint_limits", margin, None)
        if meaning == JOINT_SPEEDS:
            return self._joint_test("joint_speed", 0.0, lim.joint_speed_factor)
        raise ValueError(f"unknown meaning {meaning!r}")

    def _joint_test(self, reason: str, margin: float, speed_factor: float | None) -> Test:
        """Each joint's values (7 per knot, row-major) within its range: positions within the
        limits +- margin [rad], or speeds up to speed_factor times the limit [rad/s]."""
        joints = self.joints
        if joints is None:  # a receiver without the arm's model checks types and bounds only
            return lambda _v, _e, _l: None
        if speed_factor is None:
            ranges = [(lo - margin, hi + margin) for lo, hi in zip(joints.q_min, joints.q_max, strict=True)]
        else:
            ranges = [(-speed_factor * v, speed_factor * v) for v in joints.dq_max]
        n = len(ranges)

        def test(v: Any, _e: float | None, _l: float | None) -> Drop | None:
            if len(v) % n:
                return reason, f"{len(v)} values, not {n} per knot"
            for j, (lo, hi) in enumerate(ranges):
                column = v[j::n]
                if min(column) < lo or max(column) > hi:
                    return reason, f"joint {j + 1} outside [{lo:.4g}, {hi:.4g}]"
            return None

        return test


def _time_test(lim: EdgeLimits, unset_ok: bool) -> Test:
    def test(v: float, earliest: float | None, latest: float | None) -> Drop | None:
        if earliest is None or earliest <= v <= latest or (unset_ok and v == 0.0):
            return None
        if v < earliest:
            return "stale", f"{v!r} s is more than {lim.max_age_s} s before now"
        return "future", f"{v!r} s is more than {lim.max_lead_s} s after now"

    return test


def _room_test(lim: EdgeLimits) -> Test:
    (x0, y0, z0), (x1, y1, z1) = lim.room_min_m, lim.room_max_m

    def test(v: Any, _e: float | None, _l: float | None) -> Drop | None:
        if x0 <= v[0] <= x1 and y0 <= v[1] <= y1 and z0 <= v[2] <= z1:
            return None
        return "outside_room", f"{tuple(v[:3])} is outside the room {lim.room_min_m} .. {lim.room_max_m}"

    return test


def _norm_test(reason: str, largest: float, unit: str) -> Test:
    largest2 = largest * largest

    def test(v: Any, _e: float | None, _l: float | None) -> Drop | None:
        n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]  # products, not **: an overflow is inf, not an error
        return None if n2 <= largest2 else (reason, f"|{tuple(v[:3])}| is over {largest:g} {unit}")

    return test


def _ball_state_test(lim: EdgeLimits) -> Test:
    room, speed = _room_test(lim), _norm_test("too_fast", lim.max_ball_speed_mps, "m/s")
    spin = _norm_test("too_much_spin", lim.max_spin_radps, "rad/s")

    def test(v: Any, _e: float | None, _l: float | None) -> Drop | None:
        if len(v) not in (6, 9):
            return "invalid", f"{len(v)} values, expected p, v (6) or p, v, w (9)"
        return room(v, None, None) or speed(v[3:6], None, None) or (spin(v[6:9], None, None) if len(v) == 9 else None)

    return test
