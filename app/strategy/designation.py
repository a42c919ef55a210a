"""Choosing the landing point: the wanted index per mode, and a point of that index.

The paper's rule (section 3): of the points with the wanted Cid, the one farthest from P_OO;
ties go to the one farthest from the racket's waiting position, then to a seeded draw.
Beyond the paper, two policies: uniformly random along the contour, and the contour point
farthest from where the opponent was last seen. In cooperative mode the target is P_OO.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ttbot.errors import SchemaError
from ttbot.frames import Transform
from ttbot.schema import param
from ttbot.strategy.region import CID_MIN, LandingRegion

Selection = Literal["paper", "random_contour", "far_from_opponent"]


@dataclass(frozen=True)
class CompetitiveConfig:
    """Which index a competitive return aims at: fixed, a repeating sequence, or a uniform draw."""

    index_policy: Literal["fixed", "sequence", "range"] = "fixed"  # "fixed" | "sequence" | "range"
    cid: float = param(0.6065, ge=CID_MIN, le=1.0)  # paper section 5: Y = 1.6 m
    # indices played in turn (index_policy "sequence")
    sequence: tuple[float, ...] = param((0.5134, 0.558, 0.6065, 0.6592), min_length=1, ge=CID_MIN, le=1.0)
    # indices drawn uniformly from (index_policy "range")
    cid_range: tuple[float, float] = param((0.5, 0.9), ge=CID_MIN, le=1.0)

    def __post_init__(self) -> None:
        if self.cid_range[0] > self.cid_range[1]:
            raise SchemaError("cid_range", "[low, high] with low <= high", self.cid_range)


@dataclass(frozen=True)
class DesignationConfig:
    """How a point of the wanted index is chosen."""

    selection: Selection = "paper"  # "paper" | "random_contour" | "far_from_opponent"
    waiting_racket_xy_m: tuple[float, float] = (0.3, -1.45)  # the racket's waiting position, world (x, y) [m]
    tie_tolerance_m: float = param(1e-06, ge=0.0, le=0.1)  # distances closer than this are a tie [m]


@dataclass
class IndexSchedule:
    """The competitiveness index of successive returns in competitive mode."""

    cfg: CompetitiveConfig
    _cycle: itertools.cycle = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._cycle = itertools.cycle(self.cfg.sequence)

    def next(self, rng: np.random.Generator) -> float:
        if self.cfg.index_policy == "fixed":
            return self.cfg.cid
        if self.cfg.index_policy == "sequence":
            return float(next(self._cycle))
        return float(rng.uniform(*self.cfg.cid_range))


def to_world(landing: Transform, yz: np.ndarray) -> np.ndarray:
    """A landing-frame table point (Y, Z) [m] in the world frame (x, y, z) [m]."""
    rotation_t, translation = _world_from(tuple(landing.translation_m), tuple(landing.rpy_deg))
    return np.array([0.0, yz[0], yz[1]]) @ rotation_t + translation  # Transform.to_world's product


@functools.lru_cache(maxsize=8)
def _world_from(translation_m: tuple, rpy_deg: tuple) -> tuple[np.ndarray, np.ndarray]:
    """R^T and t of the landing frame, once a frame: scipy's rotation costs 50 us a call, twice a plan."""
    return Transform(translation_m, rpy_deg).rotation.T, np.asarray(translation_m, float)


def designate(
    region: LandingRegion,
    cid: float,
    cfg: DesignationConfig,
    landing: Transform,
    rng: np.random.Generator,
    opponent_xy: np.ndarray | None = None,
) -> np.ndarray:
    """The landing point (Y, Z) [m] of index cid under the configured selection policy."""
    contour = region.contour(cid)
    if cfg.selection == "random_contour":
        return _uniform_on_polygon(contour, rng)
    if cfg.selection == "far_from_opponent" and opponent_xy is not None:
        # the farthest point of a convex polygon from any point is one of its vertices
        world = np.array([to_world(landing, v)[:2] for v in contour])
        return _farthest(contour, np.linalg.norm(world - opponent_xy, axis=1), cfg.tie_tolerance_m, rng)
    candidates = _ties(contour, np.linalg.norm(contour - region.p_oo, axis=1), cfg.tie_tolerance_m)
    world = np.array([to_world(landing, v)[:2] for v in candidates])
    waiting = np.asarray(cfg.waiting_racket_xy_m)
    return _farthest(candidates, np.linalg.norm(world - waiting, axis=1), cfg.tie_tolerance_m, rng)


def _ties(points: np.ndarray, score: np.ndarray, tol: float) -> np.ndarray:
    return points[score >= score.max() - tol]


def _farthest(points: np.ndarray, score: np.ndarray, tol: float, rng: np.random.Generator) -> np.ndarray:
    tied = _ties(points, score, tol)
    return tied[0].copy() if len(tied) == 1 else tied[rng.integers(len(tied))].copy()


def _uniform_on_polygon(vertices: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    edges = np.roll(vertices, -1, axis=0) - vertices
    lengths = np.linalg.norm(edges, axis=1)
    if lengths.sum() == 0.0:  # Cid = 1/e: the contour is the point P_OO
        return vertices[0].copy()
    s = rng.uniform(0.0, lengths.sum())
    i = int(np.searchsorted(np.cumsum(lengths), s, side="right"))
    i = min(i, len(lengths) - 1)
    start = np.cumsum(lengths)[i] - lengths[i]
    return vertices[i] + edges[i] * (s - start) / lengths[i]
