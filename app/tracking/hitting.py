"""Where and when the tracked ball crosses the hitting plane y = y_h: the paper's P_rein."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ttbot.physics.prediction import plane_crossing
from ttbot.schema import param
from ttbot.tracking.filter import BallTracker


@dataclass(frozen=True)
class HitPrediction:
    """Predicted crossing: time [s], point [m], velocity [m/s], spin [rad/s], 6x6 cov of (p, v)."""

    t_hit: float
    p_hit: np.ndarray
    v_in: np.ndarray
    w_in: np.ndarray
    covariance: np.ndarray


def predict_hit(tracker: BallTracker, plane_y: float, bounces_allowed: int) -> HitPrediction | None:
    """The crossing of the tracked ball, through the bounces it has still to make; None if none.

    The covariance is the filter's, carried to the crossing by the linearised flight (second
    order in the horizon, the bounce not linearised) and projected on the plane: a position
    error along y is a timing error, p_perp = p - v (p_y - y_h) / v_y.
    """
    if not tracker.active:
        return None
    state = tracker.state
    remaining = max(0, bounces_allowed - tracker.bounces)
    crossing = plane_crossing(state, tracker.physics, plane_y, remaining)
    if crossing is None:
        return None
    phi = tracker.transition(tracker.x, crossing.t - state.t)
    P = (phi @ tracker.P @ phi.T)[0:6, 0:6]
    v = crossing.v
    project = np.eye(6)
    project[0:3, 1] -= v / v[1]  # remove the along-plane-normal component into a timing error
    return HitPrediction(crossing.t, crossing.p, v, crossing.w, project @ P @ project.T)


@dataclass(frozen=True)
class HittingConfig:
    """Where the robot strikes: the hitting plane y = plane_y_m (the paper's P_rein lies there)."""

    plane_y_m: float = param(-1.2, ge=-3.0, le=0.0)  # hitting plane y = y_h [m]: the paper's P_rein is predicted there
    bounces_allowed: int = param(1, ge=0, le=1)  # incoming table bounces before the plane
