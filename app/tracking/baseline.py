"""A fixed polynomial baseline for the hitting-plane prediction, to judge the tracker against.

It knows no spin and learns nothing: the positions since the last bounce it has seen get a
least-squares quadratic in time per axis; its value and slope at the newest sample start a
flight with the model's fixed drag, no lift and no spin, through at most one table bounce
(the same table plane and restitution as the tracker's) to the plane. A bounce is seen when
the height stops falling and rises again within BOUNCE_ZONE_M of the ball's contact height.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ttbot.physics.model import BallState, PhysicsParams
from ttbot.physics.prediction import plane_crossing
from ttbot.physics.table import contact_z

BOUNCE_ZONE_M = 0.03  # a low point this close to the contact height is a bounce [m]
MIN_POINTS = 4


class PolynomialBaseline:
    """`update(t, z)` with each observation; `predict(plane_y, bounces_allowed)` the crossing."""

    def __init__(self, physics: PhysicsParams) -> None:
        self.physics = replace(physics, ball=replace(physics.ball, k_m=0.0))
        self.points: list[tuple[float, np.ndarray]] = []
        self.bounces = 0
        self._last: list[tuple[float, np.ndarray]] = []  # the last three observations

    def update(self, t: float, z: np.ndarray) -> None:
        z = np.asarray(z, float)
        self._last = [*self._last[-2:], (t, z)]
        if len(self._last) == 3:
            (_, a), (_, b), (_, c) = self._last
            near = b[2] - contact_z(b[0], b[1], self.physics.table, self.physics.ball) < BOUNCE_ZONE_M
            if a[2] > b[2] and c[2] > b[2] and near:  # b was the lowest: the bounce is behind it
                self.bounces += 1
                self.points = [self._last[2]]
                return
        self.points.append((t, z))

    def state(self) -> BallState | None:
        if len(self.points) < MIN_POINTS:
            return None
        ts = np.array([t for t, _ in self.points])
        zs = np.array([z for _, z in self.points])
        tc = ts - ts[-1]
        coef = np.polyfit(tc, zs, 2)  # (3, 3): per axis a t^2 + b t + c about the newest sample
        return BallState.of(ts[-1], coef[2], coef[1])

    def predict(self, plane_y: float, bounces_allowed: int) -> BallState | None:
        state = self.state()
        if state is None:
            return None
        return plane_crossing(state, self.physics, plane_y, max(0, bounces_allowed - self.bounces))
