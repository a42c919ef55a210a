"""Messages of older wire versions, read from recordings made before their topic changed.

Only a recording's reader decodes these (`Decoder(older=True)`); on the live bus a body of an
older version is dropped as "schema_version": an arm must never take a stroke an old fsm
sampled. Each class keeps the fields its version had, so a summary or a replay of an old
session reads what it meant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from ttbot.bus.meaning import JOINT_KNOTS, OPTIONAL_TIME, POSITION, TIMES
from ttbot.bus.messages import Message, Vec3
from ttbot.errors import SchemaError
from ttbot.schema import param

MAX_KNOTS = 5000  # a version-1 arm.command's knots: 20 s at the servo's 250 Hz


@dataclass(frozen=True, kw_only=True)
class ArmTrajectoryV1(Message):
    """arm.command version 1: the fsm's joint stroke, sampled into knots (time, q) for the servo."""

    topic: ClassVar[str] = "arm.command"
    version: ClassVar[int] = 1
    kind: Literal["strike", "recover", "hold"]
    cause: str = ""  # "plan", "correction" or "recovery"
    t_hit: float = param(ge=0.0, meaning=OPTIONAL_TIME)  # hit time [s] (0 when not a strike)
    ball_id: int = param(0, ge=0)
    plan_id: int = param(0, ge=0)
    p_hit: Vec3 = param((0.0, 0.0, 0.0), meaning=POSITION)  # where the strike meets the ball [m]
    times: tuple[float, ...] = param(min_length=1, max_length=MAX_KNOTS, meaning=TIMES)  # knot times [s]
    q: tuple[float, ...] = param(max_length=7 * MAX_KNOTS, meaning=JOINT_KNOTS)  # [rad], 7 per knot, row-major

    def __post_init__(self) -> None:
        if len(self.q) != 7 * len(self.times):
            raise SchemaError("q", f"{7 * len(self.times)} values (7 per knot)", len(self.q))
        if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
            raise SchemaError("times", "increasing knot times", self.times)


OLDER: dict[tuple[str, int], type[Message]] = {(cls.topic, cls.version): cls for cls in (ArmTrajectoryV1,)}
