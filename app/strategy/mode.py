"""Cooperative or competitive play: the mode a return is planned in."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ttbot.schema import param

Mode = Literal["cooperative", "competitive"]


@dataclass(frozen=True, kw_only=True)
class ModeConfig:
    """Cooperative or competitive play, and how a return's free degree of freedom is chosen."""

    name: Mode  # "cooperative" | "competitive" (config/modes/)
    # how a return's free degree of freedom is chosen
    return_free_dof: Literal["flight_time", "net_clearance"] = "flight_time"
    flight_time_s: float = param(0.6, gt=0.1, le=2.0)  # return flight time to the table [s]
    net_clearance_m: float = param(0.1, ge=0.0, le=1.0)  # margin of the ball over the tape [m]
