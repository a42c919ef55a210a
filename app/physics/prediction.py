"""Predictions the tracker and the planner ask of the flight model."""

from __future__ import annotations

from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.trajectory import Flight, Stop, fly


def plane_crossing(
    state: BallState, physics: PhysicsParams, plane_y: float, bounces_allowed: int = 1
) -> BallState | None:
    """The ball where and when it crosses y = plane_y [m] after at most `bounces_allowed`
    table bounces (the paper's P_rein at the hitting plane); None if it never gets there
    (net, off the table, a further bounce, time limit)."""
    flight = fly(state, physics, Stop(plane_y=plane_y, bounces_allowed=bounces_allowed))
    return flight.state if flight.end == "plane" else None


def landing(state: BallState, physics: PhysicsParams, through_net: bool = False) -> Flight:
    """Flight of a returned ball up to its first table contact ("landed"), or how it failed.

    through_net: ignore the net, so the point where the ball meets the table's plane is a
    smooth function of the stroke even for one the net would stop (the learning's residuals
    and the law's refinement are defined on that map)."""
    return fly(state, physics, Stop(plane_y=None, bounces_allowed=0, net=not through_net))
