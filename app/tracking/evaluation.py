"""Prediction of the hitting-plane crossing on recorded real flights, against a fixed baseline.

Each file is one flight (recorded.py; mirrored to fly towards -y). The measured crossing of
y = y_h is interpolated between the two samples around it (the last crossing). A flight whose
recording bounces more often before the plane than the robot allows is not scored (a point
lost, not a prediction). The online tracker and the polynomial baseline (baseline.py) run
over the rows in time order; the prediction each holds `horizon` seconds before the crossing
is compared with the measured one: the distance in the plane (x, z) and the timing error. A
horizon is scored for a flight only if both had at least MIN_HISTORY samples by then.

Where the flight's spin was measured (spindoe), the tracker's spin at a prediction made
before the recorded bounce is compared with it: both taken perpendicular to the tracker's
velocity (the part of the spin the flight shows), the relative error of that vector and the
angle between the two. After the bounce the labelled spin is no longer the ball's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from ttbot.physics.model import PhysicsParams
from ttbot.tracking.baseline import PolynomialBaseline
from ttbot.tracking.contacts import find_contacts
from ttbot.tracking.filter import BallTracker, TrackerConfig
from ttbot.tracking.hitting import predict_hit
from ttbot.tracking.recorded import Recorded

Predictor = Literal["tracker", "baseline"]
MIN_HISTORY = 6  # samples seen before a horizon is scored
MIN_SPIN_RADPS = 20.0  # a measured spin this small shows no direction to compare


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
    predictor: Predictor
    horizon_s: float
    position_m: float  # inf: no prediction (a miss)
    timing_s: float  # |t predicted - t measured|
    late_s: float  # t predicted - t measured
    before_bounce: bool  # the prediction was made before the recorded flight's table contact
    spin_relative: float | None = None  # |w_perp est - w_perp measured| / |w_perp measured|
    spin_angle_deg: float | None = None  # angle between the two
    samples: int = 0  # observations the predictor had seen by then


@dataclass(frozen=True)
class FlightScore:
    errors: list[PredictionError]
    skipped: str | None  # why the flight is not scored (None: it is)


def evaluate_flight(
    flight: Recorded,
    physics: PhysicsParams,
    cfg: TrackerConfig,
    plane_y: float,
    horizons_s: tuple[float, ...],
    bounces_allowed: int = 1,
) -> FlightScore:
    crossing = measured_crossing(flight, plane_y)
    if crossing is None:
        return FlightScore([], "no crossing")
    t_cross = crossing[0]
    contacts = [c.t for c in find_contacts(flight.t, flight.p) if c.t < t_cross]
    if len(contacts) > bounces_allowed:
        return FlightScore([], "bounces")
    t_bounce = contacts[0] if contacts else np.inf
    tracker, baseline = BallTracker(physics, cfg), PolynomialBaseline(physics)
    out: list[PredictionError] = []
    pending = sorted(horizons_s, reverse=True)
    for k, (t, z) in enumerate(zip(flight.t, flight.p, strict=True)):
        while pending and t > t_cross - pending[0]:
            h = pending.pop(0)
            if k >= MIN_HISTORY:
                before = bool(flight.t[k - 1] < t_bounce)
                out += _score(flight, tracker, baseline, h, crossing, plane_y, bounces_allowed, before, k)
        tracker.update(float(t), z)
        baseline.update(float(t), z)
    return FlightScore(out, None)


def _score(flight, tracker, baseline, horizon, crossing, plane_y, bounces_allowed, before, k) -> list[PredictionError]:
    out = []
    pred = predict_hit(tracker, plane_y, bounces_allowed)
    spin = _spin_error(flight, tracker) if before and pred is not None else (None, None)
    out.append(_error(flight.name, "tracker", horizon, pred and (pred.t_hit, pred.p_hit), crossing, before, spin, k))
    base = baseline.predict(plane_y, bounces_allowed)
    out.append(_error(flight.name, "baseline", horizon, base and (base.t, base.p), crossing, before, (None, None), k))
    return out


def _error(name, predictor, horizon, pred, crossing, before, spin, k) -> PredictionError:
    t_cross, p_cross = crossing
    if pred is None:
        return PredictionError(name, predictor, horizon, np.inf, np.inf, np.inf, before, samples=k)
    t_hit, p_hit = pred
    err = p_hit - p_cross
    late = t_hit - t_cross
    position = float(np.hypot(err[0], err[2]))
    return PredictionError(name, predictor, horizon, position, abs(late), late, before, *spin, samples=k)


def _spin_error(flight: Recorded, tracker: BallTracker) -> tuple[float | None, float | None]:
    if flight.spin is None or not tracker.active:
        return None, None
    state = tracker.state
    u = state.v / max(float(np.linalg.norm(state.v)), 1e-9)
    measured = flight.spin - (flight.spin @ u) * u
    estimated = state.w - (state.w @ u) * u
    size = float(np.linalg.norm(measured))
    if size < MIN_SPIN_RADPS:
        return None, None
    rel = float(np.linalg.norm(estimated - measured)) / size
    est = float(np.linalg.norm(estimated))
    angle = float(np.degrees(np.arccos(np.clip(estimated @ measured / (est * size), -1.0, 1.0)))) if est > 0 else 90.0
    return rel, angle


def evaluate(
    flights: list[Recorded],
    physics: PhysicsParams,
    cfg: TrackerConfig,
    plane_y: float,
    horizons_s: tuple[float, ...],
    bounces_allowed: int = 1,
) -> tuple[list[PredictionError], dict[str, int]]:
    """Every flight's errors, and how many flights were not scored, by reason."""
    errors: list[PredictionError] = []
    skipped: dict[str, int] = {}
    for flight in flights:
        score = evaluate_flight(flight, physics, cfg, plane_y, horizons_s, bounces_allowed)
        errors += score.errors
        if score.skipped:
            skipped[score.skipped] = skipped.get(score.skipped, 0) + 1
    return errors, skipped


def _finite(x: float) -> float | None:  # a miss counts as infinitely wrong; JSON has no infinity
    return float(x) if np.isfinite(x) else None


def summarise(
    errors: list[PredictionError], horizon_s: float, predictor: Predictor = "tracker", min_samples: int = 0
) -> dict:
    """Medians and p90 at one horizon, of the flights whose predictor had seen min_samples or more."""
    e = [x for x in errors if x.horizon_s == horizon_s and x.predictor == predictor and x.samples >= min_samples]
    if not e:
        return {"flights": 0}
    pos = np.array([x.position_m for x in e])
    tim = np.array([x.timing_s for x in e])
    late = np.array([x.late_s for x in e if np.isfinite(x.late_s)])
    return {
        "flights": len(e),
        "position_median_m": _finite(np.median(pos)),
        "position_p90_m": _finite(np.percentile(pos, 90, method="nearest")),
        "timing_median_s": _finite(np.median(tim)),
        "late_median_s": _finite(np.median(late)) if late.size else None,  # > 0: predicted after the crossing
        "missed": int(np.sum(~np.isfinite(pos))),
        "before_bounce": sum(x.before_bounce for x in e),
    }


def spin_summary(errors: list[PredictionError], horizon_s: float) -> dict:
    """The spin estimate against the measured spin at one horizon (predictions before the bounce)."""
    e = [x for x in errors if x.horizon_s == horizon_s and x.predictor == "tracker" and x.spin_relative is not None]
    if not e:
        return {"flights": 0}
    return {
        "flights": len(e),
        "relative_error_median": float(np.median([x.spin_relative for x in e])),
        "angle_error_median_deg": float(np.median([x.spin_angle_deg for x in e])),
    }
