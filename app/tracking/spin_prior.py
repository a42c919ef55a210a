"""The tracker's spin prior of a set-up, chosen on recorded flights of that set-up.

Before its bounce a ball shows its spin only through the lift, and above the saturation's
S_half the lift barely grows with the spin (flight.py): the flight shows the axis, hardly
the size. So the size the filter gives a ball is set by its prior spread sigma_spin0_radps,
and the right spread is the set-up's: a launcher's heavy spins (spindoe, 200 rad/s and
more) want a wide one, a rally between players (tt3d) a narrow one, which keeps the lift's
noise out of the estimate. It is a calibration like the table's: chosen once per set-up on
its recorded flights (the fitting half, never the flights it is judged on), printed as an
overlay by `ttbot calibrate tracker`.

The choice: each candidate spread is scored by the evaluation (evaluation.py) on the flights,
the hitting-plane prediction `horizon_s` before the crossing. The config's spread stays unless
a candidate beats it beyond what a median of so few flights can tell: its median position
error lower than the config's in at least CONFIDENCE of BOOTSTRAP resamplings of the flights
(the same flights for both, a paired bootstrap). Of the candidates that do, the one with the
smallest median wins. (A bare smallest-median rule picked 50 over 100 rad/s on tt3d's fitting
half for 0.9 mm of 19 mm, well within that noise, and was worse on its held-out half.)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ttbot.physics.model import PhysicsParams
from ttbot.tracking.evaluation import evaluate_flight
from ttbot.tracking.filter import TrackerConfig
from ttbot.tracking.recorded import Recorded

CANDIDATES_RADPS = (50.0, 100.0, 200.0, 350.0, 500.0)
HORIZON_S = 0.2  # the horizon the set-up's targets are stated at
MIN_SCORED = 3  # fewer scored flights choose nothing
BOOTSTRAP = 400  # resamplings of the flights
CONFIDENCE = 0.9  # share of them in which a candidate must beat the config's spread


@dataclass(frozen=True)
class SpinPriorChoice:
    """The chosen spread [rad/s], each candidate's median position error [m] (None: none scored)
    and the share of resamplings in which it beat the config's spread."""

    sigma_spin0_radps: float
    medians_m: dict[float, float | None]
    beats_config: dict[float, float]
    flights: int  # flights scored at the horizon

    def tracker(self, base: TrackerConfig) -> TrackerConfig:
        return replace(base, sigma_spin0_radps=self.sigma_spin0_radps)

    def overlay(self) -> str:
        return f"[tracker]\nsigma_spin0_radps = {self.sigma_spin0_radps:g}"


def choose_spin_prior(
    flights: list[Recorded],
    physics: PhysicsParams,
    cfg: TrackerConfig,
    plane_y: float,
    bounces_allowed: int = 1,
    candidates: tuple[float, ...] = CANDIDATES_RADPS,
    horizon_s: float = HORIZON_S,
) -> SpinPriorChoice | None:
    """The spread that predicts the flights best `horizon_s` ahead, the config's unless a
    candidate is better beyond the noise; None if fewer than MIN_SCORED flights are scored."""
    if not candidates:
        raise ValueError("no candidate spin prior")
    spreads = sorted({cfg.sigma_spin0_radps, *candidates})
    errors = {
        s: _errors(flights, physics, replace(cfg, sigma_spin0_radps=s), plane_y, horizon_s, bounces_allowed)
        for s in spreads
    }
    scored = sorted(errors[cfg.sigma_spin0_radps])
    if len(scored) < MIN_SCORED:
        return None
    table = np.array([[errors[s].get(k, np.inf) for k in scored] for s in spreads])  # (spreads, flights)
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(scored), (BOOTSTRAP, len(scored)))
    resampled = np.median(table[:, picks], axis=2)  # (spreads, BOOTSTRAP)
    k0 = spreads.index(cfg.sigma_spin0_radps)
    beats = {s: float(np.mean(resampled[k] < resampled[k0])) for k, s in enumerate(spreads)}
    medians = {s: float(m) if np.isfinite(m := np.median(table[k])) else None for k, s in enumerate(spreads)}
    better = [s for s in spreads if beats[s] >= CONFIDENCE and medians[s] is not None]
    best = min(better, key=lambda s: medians[s]) if better else cfg.sigma_spin0_radps
    return SpinPriorChoice(best, medians, beats, len(scored))


def _errors(flights, physics, cfg, plane_y, horizon_s, bounces_allowed) -> dict[int, float]:
    """Flight index -> the tracker's position error [m] at the horizon (inf: no prediction), of
    the flights scored there (indices, not names: two folders may hold the same file name)."""
    out = {}
    for k, flight in enumerate(flights):
        for e in evaluate_flight(flight, physics, cfg, plane_y, (horizon_s,), bounces_allowed).errors:
            if e.predictor == "tracker":
                out[k] = e.position_m
    return out
