"""Prediction of the hitting-plane crossing on recorded real flights (tt3d trajectories).

Each file is one flight (CSV Timestamp,X,Y,Z, world frame). Flights towards +y are mirrored
(x -> -x, y -> -y) so every ball flies towards the robot. The measured crossing of y = y_h is
interpolated between the two samples around it. The online tracker runs over the rows in
time order; the prediction it holds `horizon` seconds before the crossing is compared with
the measured one: the distance in the plane and the timing error.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.physics.model import PhysicsParams
from app.tracking.filter import BallTracker, TrackerConfig
from app.tracking.hitting import predict_hit


@dataclass(frozen=True)
class Recorded:
    name: str
    t: np.ndarray  # (n,) s
    p: np.ndarray  # (n, 3) m, flying towards -y


def load_flight(path: Path) -> Recorded:
    with open(path, newline="") as fh:
        rows = np.array([[float(v) for v in r] for r in list(csv.reader(fh))[1:]])
    t, p = rows[:, 0], rows[:, 1:4]
    if p[-1, 1] > p[0, 1]:  # flying towards +y: mirror so that it comes to the robot
        p = p * np.array([-1.0, -1.0, 1.0])
    return Recorded(Path(path).name, t - t[0], p)


def measured_crossing(flight: Recorded, plane_y: float) -> tuple[float, np.ndarray] | None:
    """Time and point where the recorded flight crosses y = plane_y (last crossing)."""
    y = flight.p[:, 1]
    idx = np.flatnonzero((y[:-1] > plane_y) & (y[1:] <= plane_y))
    if idx.size == 0:
        return None
    i = int(idx[-1])
    f = (y[i] - plane_y) / (y[i] - y[i + 1])
    return float(flight.t[i] + f * (flight.t[i + 1] - flight.t[i])), flight.p[i] + f * (flight.p[i + 1] - flight.p[i])


@dataclass(frozen=True)
class PredictionError:
    name: str
    horizon_s: float
    position_m: float
    timing_s: float


def evaluate_flight(
    flight: Recorded, physics: PhysicsParams, cfg: TrackerConfig, plane_y: float, horizons_s: tuple[float, ...]
) -> list[PredictionError]:
    crossing = measured_crossing(flight, plane_y)
    if crossing is None:
        return []
    t_cross, p_cross = crossing
    tracker = BallTracker(physics, cfg)
    out = []
    pending = sorted(horizons_s, reverse=True)
    for t, z in zip(flight.t, flight.p, strict=True):
        while pending and t > t_cross - pending[0]:
            out.append(_score(flight.name, tracker, pending.pop(0), t_cross, p_cross, plane_y))
        tracker.update(float(t), z)
    return [e for e in out if e is not None]


def _score(name, tracker, horizon, t_cross, p_cross, plane_y) -> PredictionError | None:
    pred = predict_hit(tracker, plane_y, bounces_allowed=1)
    if pred is None:
        return PredictionError(name, horizon, float("inf"), float("inf"))
    err = pred.p_hit - p_cross
    return PredictionError(name, horizon, float(np.hypot(err[0], err[2])), abs(pred.t_hit - t_cross))


def summarise(errors: list[PredictionError], horizon_s: float) -> dict:
    e = [x for x in errors if x.horizon_s == horizon_s]
    pos = np.array([x.position_m for x in e])
    tim = np.array([x.timing_s for x in e])

    def finite(x: float) -> float | None:  # a miss counts as infinitely wrong; JSON has no infinity
        return float(x) if np.isfinite(x) else None

    return {
        "flights": len(e),
        "position_median_m": finite(np.median(pos)),
        "position_p90_m": finite(np.percentile(pos, 90, method="nearest")),
        "timing_median_s": finite(np.median(tim)),
        "missed": int(np.sum(~np.isfinite(pos))),
    }
