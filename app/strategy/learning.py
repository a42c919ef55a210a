"""Learning-based landing control (paper section 4): features, the estimator, the laws.

The query q is the paper's [P_rein, P_d]: the perceived ball at the hitting plane
(p_x, p_z, v_x, v_y, v_z) and the designated point (x, y), optionally with the tracker's spin
estimate, and the correction dV_out itself. The estimate dP^ is the nominal model's expected
landing residual there. The residual depends on the stroke (a rubber whose restitution falls
with impact speed errs differently for a slower stroke), so records made under compensation
differ from those made without: with use_correction the planner solves dV_out = law(dP^(q(dV_out)))
as a damped fixed point, and the memory tells the strokes apart.

A world that changes during play (a new box of balls, a swapped racket, a rubber that wears) is
followed two ways, both configurable:
- recency: a record's kernel weight halves every half_life_returns newer records (0: never
  forget). Old records stay in SQLite; they only weigh less.
- a level (follow = "level"): a landing bias b (x, y) common to every query, the local level
  model of a random-walk bias observed in white noise (Harvey 1989, ch. 2; its steady-state
  Kalman filter is exponential smoothing, Muth 1960): for each learned return
  b += K (dP - (dP^(q) + b)), the estimate is dP^(q) + b, and the memory learns dP - b (each
  record keeps the level it was learned with, so a restarted process goes on from it and the
  memory is the same function of q after a restart). A step in the world is taken up by the
  level in about 1/K returns while the neighbours of a query are all old; recency alone cannot
  follow a step fast, since the k nearest neighbours of a query stay mostly old records for
  hundreds of returns (a 6 cm step in 2 cm noise, the defaults: after 20 returns 0.6 cm of it
  estimated by the half-life alone and 4.9 cm with the level, after 100 returns 1.8 and 6.0 cm;
  tests/strategy/test_learning.py). The level's cost in a steady world is its own noise,
  sqrt(K / (2 - K)) of the innovations' sigma (K 0.1: 0.23 sigma; on the tuning worlds the
  spread of full compensation 1-2 % wider). `ttbot experiment --changes` measures both.

A return whose landing residual is far from what a confident estimate expects there (more than
outlier_sigmas of the recent innovations' spread, and at least outlier_gate_m) is a stroke that
went wrong (the racket off its plan: a servo cycle missed at the hit), not the world: it is not
learned from (counted), as a Kalman filter gates an innovation beyond its bound. From the
outlier_run-th such return in a row on they are learned all the same: then the world has
changed (a new rubber), and the gate must not lock the memory on the old one.

Control laws (V_out: nominal outgoing velocity, dt_re: the return's flight time to the table):
    none:  no correction
    y:     V'_outy = V_outy - k_vy dP^_y / dt_re                            (paper, first experiment)
    xy:    V_outy and the vertical V_outz corrected together in the ratio k_vy : k_vz (paper,
           second experiment), the step scaled so the nominal model's landing Jacobian J
           cancels dP^_y (the paper tuned the gains by hand; this keeps them right in any world)
    full:  dV = -k_full J^+ dP^  (least squares through J, both table axes)
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ttbot.schema import param
from ttbot.strategy.dwa import DwaEstimator, DwaSettings, Estimate
from ttbot.strategy.memory import Memory, ReturnRecord

Law = Literal["none", "y", "xy", "full"]
Follow = Literal["none", "level"]
BASE_FEATURES = ("p_x", "p_z", "v_x", "v_y", "v_z", "target_x", "target_y")
SPIN_FEATURES = ("w_x", "w_y", "w_z")
CORRECTION_FEATURES = ("dv_x", "dv_y", "dv_z")
ALL_FEATURES = BASE_FEATURES + SPIN_FEATURES + CORRECTION_FEATURES
REFINE_ITERATIONS = 6  # Gauss-Newton refinements of a large correction
REFINE_TOL_M = 1e-4
INNOVATION_WINDOW = 50  # the slip gate's spread is that of the last this many innovations
MIN_INNOVATIONS = 10  # fewer: the gate is outlier_gate_m alone
RAYLEIGH_MEDIAN = 1.1774  # median of |e| for a 2-D normal e with unit sigma per axis


@dataclass(frozen=True)
class LearningConfig:
    """The memory, the estimator and the control law."""

    law: Law = "full"  # "none" | "y" | "xy" | "full"
    k_vy: float = param(1.0, ge=0.0, le=5.0)  # gain of the y law and the V_outy share of xy
    k_vz: float = param(0.5, ge=0.0, le=5.0)  # the vertical share of the xy law
    k_full: float = param(1.0, ge=0.0, le=2.0)  # gain of the full law
    min_confidence: float = param(0.2, ge=0.0, le=1.0)  # below this, no compensation
    use_spin: bool = True  # add the spin estimate the planner used to q (zeros when it plans spinless)
    use_correction: bool = False  # add the correction dV_out to q: the residual depends on the stroke
    memory_file: str = "learning/memory.sqlite"  # SQLite file, relative to paths.data_dir
    estimator_order: int = param(1, ge=0, le=1)  # 0: DWA (paper); 1: locally weighted linear
    bandwidth: Literal["knn", "fixed"] = "knn"  # "knn": factor * k-th neighbour distance; "fixed": fixed_radius
    k_neighbours: int = param(240, ge=1, le=10_000)  # k of the "knn" bandwidth
    bandwidth_factor: float = param(1.5, gt=1.0, le=10.0)  # the "knn" bandwidth is this times the k-th distance
    fixed_radius: float = param(1.5, gt=0.0)  # in standardised units
    fallback: Literal["zero", "global_mean"] = "zero"  # no neighbour in the kernel: "zero" | "global_mean"
    confidence_half: float = param(5.0, gt=0.0)  # effective neighbours at confidence 1/2
    ridge: float = param(0.05, ge=0.0)  # regularisation of the local slopes
    half_life_returns: float = param(500.0, ge=0.0)  # older records weigh less (0: never forget)
    follow: Follow = "level"  # "level": the estimate adds a landing bias tracked on the innovations; "none"
    level_gain: float = param(0.1, gt=0.0, le=1.0)  # K of the level: the share of each innovation it takes up
    max_residual_m: float = param(1.0, gt=0.0, le=2.0)  # a record whose landing residual is larger is not learned from
    outlier_gate_m: float = param(
        0.12, ge=0.0, le=1.0
    )  # a residual this far from a confident estimate is a slip (0: off)
    outlier_sigmas: float = param(5.0, gt=0.0, le=20.0)  # ... and this many sigmas of the recent innovations
    outlier_run: int = param(3, ge=1, le=100)  # this many slips in a row are learned: the world changed
    feature_weights: tuple[float, ...] = param(
        (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0), length=13, ge=0.0
    )  # one per ALL_FEATURES
    feature_floor: tuple[float, ...] = param(
        (0.02, 0.02, 0.1, 0.1, 0.1, 0.05, 0.05, 10.0, 10.0, 10.0, 0.05, 0.05, 0.05), length=13, gt=0.0
    )  # smallest scale of each feature

    def settings(self) -> DwaSettings:
        return DwaSettings(
            order=self.estimator_order,
            bandwidth=self.bandwidth,
            k_neighbours=self.k_neighbours,
            bandwidth_factor=self.bandwidth_factor,
            fixed_radius=self.fixed_radius,
            fallback=self.fallback,
            confidence_half=self.confidence_half,
            ridge=self.ridge,
            half_life=self.half_life_returns,
        )


def features_of(cfg: LearningConfig) -> tuple[str, ...]:
    return BASE_FEATURES + (SPIN_FEATURES if cfg.use_spin else ()) + (CORRECTION_FEATURES if cfg.use_correction else ())


def query(
    p: np.ndarray,
    v: np.ndarray,
    w: np.ndarray,
    target_xy: np.ndarray,
    dv_out: np.ndarray,
    cfg: LearningConfig,
) -> np.ndarray:
    """q for a perceived ball (p, v, w at the hitting plane), a target (world x, y), a correction."""
    q = [p[0], p[2], v[0], v[1], v[2], target_xy[0], target_xy[1]]
    q += list(w) if cfg.use_spin else []
    q += list(dv_out) if cfg.use_correction else []
    return np.array(q, float)


class Learner:
    """The memory and an estimator kept in step with it."""

    def __init__(self, memory: Memory, cfg: LearningConfig) -> None:
        self.memory = memory
        self.cfg = cfg
        self.names = features_of(cfg)
        pick = [ALL_FEATURES.index(name) for name in self.names]
        self._weights = np.array(cfg.feature_weights)[pick]
        self._floor = np.array(cfg.feature_floor)[pick]
        self.outliers = 0  # records not learned from: residuals far off a confident estimate
        self.level = np.zeros(2)  # the landing bias (x, y) common to every query [m]
        self._slips_in_row = 0
        self._innovations: deque[float] = deque(maxlen=INNOVATION_WINDOW)  # |residual - estimate| [m]
        self.rebuild()
        if cfg.follow == "level" and len(memory):
            self.level = memory.column("level_x", "level_y")[-1].copy()

    def rebuild(self) -> None:
        """Re-standardise the features on the whole memory and rebuild the estimator."""
        x = self.memory.column(*self.names)
        spread = x.std(axis=0) if len(x) > 1 else np.zeros(len(self.names))
        with np.errstate(divide="ignore"):
            scale = np.maximum(spread, self._floor) / self._weights  # weight 0: scale inf, ignored
        residuals = self.memory.column("residual_x", "residual_y")
        if self.cfg.follow == "level":  # the memory learns what the level did not take up
            residuals = residuals - self.memory.column("level_x", "level_y")
        self.estimator = DwaEstimator(x, residuals, scale, self.cfg.settings())
        self._built_at = len(self.memory)

    def add(self, record: ReturnRecord) -> bool:
        """Learn from one record; False if it cannot be used (outside the memory's bounds) or is a
        slip (far off a confident estimate, and not one of outlier_run in a row)."""
        if not self.memory.usable(record):
            self.memory.refused += 1
            return False
        q = query(record.p_rein, record.v_rein, record.w_rein, record.target_xy, record.dv_out, self.cfg)
        est = self.estimate(q)
        if self._slip(est, record.residual_xy):
            self.outliers += 1
            return False
        self.memory.add(replace(record, level_xy=self.level.copy()))
        self.estimator.add(q, record.residual_xy - self.level)
        if self.cfg.follow == "level":
            # local level model (Harvey 1989): b <- b + K (dP - (dP^(q) + b)), est.dp holding dP^(q) + b
            self.level = self.level + self.cfg.level_gain * (record.residual_xy - est.dp)
        if len(self.memory) >= 2 * max(self._built_at, 16):  # the spread is worth re-measuring
            self.rebuild()
        return True

    def estimate(self, q: np.ndarray) -> Estimate:
        """The memory's estimate at q plus the level."""
        est = self.estimator.estimate(q)
        if self.cfg.follow != "level":
            return est
        return Estimate(est.dp + self.level, est.confidence, est.neighbours)

    def _slip(self, est: Estimate, residual_xy: np.ndarray) -> bool:
        cfg = self.cfg
        if cfg.outlier_gate_m <= 0.0:
            return False
        if est.confidence < cfg.min_confidence:
            self._slips_in_row = 0
            return False
        innovation = float(np.linalg.norm(residual_xy - est.dp))
        gate = cfg.outlier_gate_m
        if len(self._innovations) >= MIN_INNOVATIONS:  # sigma per axis of a 2-D normal from |e|'s median
            gate = max(gate, cfg.outlier_sigmas * float(np.median(self._innovations)) / RAYLEIGH_MEDIAN)
        self._innovations.append(innovation)
        if innovation <= gate:
            self._slips_in_row = 0
            return False
        self._slips_in_row += 1
        return self._slips_in_row < cfg.outlier_run


def law_matrix(law: Law, dt_re: float, jacobian: np.ndarray, cfg: LearningConfig) -> np.ndarray:
    """The (3, 2) map M of a law: dV_out = M dP^ for an estimated landing residual dP^ (x, y) [m]."""
    m = np.zeros((3, 2))
    if law == "y":
        m[1, 1] = -cfg.k_vy / dt_re
    elif law == "xy":
        direction = np.array([0.0, cfg.k_vy, cfg.k_vz])
        effect = float(jacobian[1] @ direction)  # landing y per unit step along direction
        if abs(effect) >= 1e-9:
            m[:, 1] = -direction / effect
    elif law == "full":
        m = -cfg.k_full * np.linalg.pinv(jacobian)
    return m


class Corrector:
    """dV_out [m/s] that cancels an estimated landing residual dp (x, y) [m], for one return.

    For xy and full, `landing_of(dv)` (the nominal landing point of V_out + dv, None if it
    does not land) lets the step be refined by Gauss-Newton with the same law matrix towards
    the aim (the target minus dp), so a residual of tens of centimetres is cancelled as exactly
    as a small one. Each refinement starts from the last one's answer and where it landed, so
    a fixed point that asks for nearly the same correction again costs one landing, not three.
    """

    def __init__(
        self,
        law: Law,
        dt_re: float,
        jacobian: np.ndarray,
        cfg: LearningConfig,
        landing_of: Callable[[np.ndarray], np.ndarray | None] | None = None,
    ) -> None:
        self.law = law
        self.m = law_matrix(law, dt_re, jacobian, cfg)
        self.landing_of = landing_of if law in ("xy", "full") else None
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # a refined dv and its landing point

    def __call__(self, dp: np.ndarray, aim_xy: np.ndarray | None = None) -> np.ndarray:
        if self.landing_of is None or aim_xy is None:
            return self.m @ dp
        if self._last is None:
            dv = self.m @ dp
            landed = self.landing_of(dv)
        else:
            dv, landed = self._last
        for _ in range(REFINE_ITERATIONS):
            if landed is None:
                return dv
            miss = landed - aim_xy
            if self.law == "xy":
                miss = np.array([0.0, miss[1]])
            if np.max(np.abs(miss)) < REFINE_TOL_M:
                break
            dv = dv + self.m @ miss
            landed = self.landing_of(dv)
        if landed is not None:
            self._last = (dv, landed)
        return dv
