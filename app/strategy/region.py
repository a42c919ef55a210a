"""The landing region and the competitiveness index Cid (paper section 3).

The region is a convex polygon in the landing frame's (Y, Z) plane holding P_OO, the point
most comfortable for the opponent. A pyramid with apex P_O at height X(P_O) above P_OO
stands on it; h(P) is the height of its surface above P. With the polygon's gauge function
    lambda(P) = max_i ((P - P_OO) . n_i) / ((V_i - P_OO) . n_i)        (n_i: outward normal of edge i)
the surface is h(P) = X(P_O) (1 - lambda(P)), and (paper-notes section 2, reconstructed)
    Cid(P) = F(h(P)),  F(x) = exp(-x / X(P_O))  =>  Cid = exp(lambda - 1),
so Cid = 1/e at P_OO (most cooperative) and 1 on the boundary (most competitive). The points
of index C form the polygon shrunk about P_OO by s = lambda = 1 + ln C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ttbot.errors import PlanningRefusal, SchemaError
from ttbot.schema import param

CID_MIN = math.exp(-1.0)  # Cid at P_OO


@dataclass(frozen=True)
class RegionConfig:
    """Landing region in the landing frame [m]: polygon (Y, Z) vertices, P_OO, apex height."""

    # A, B, C, D (Y, Z) [m]
    vertices_yz_m: tuple[tuple[float, float], ...] = param(
        ((1.9, 0.65), (1.3, 0.4), (1.9, 0.15), (2.4, 0.4)), min_length=3
    )
    comfort_yz_m: tuple[float, float] = param((1.9, 0.4))  # P_OO
    apex_height: float = param(0.6, gt=0.0)  # X(P_O); only relative heights matter

    def __post_init__(self) -> None:
        try:
            LandingRegion.of(self)
        except ValueError as err:
            raise SchemaError("vertices_yz_m", "a convex polygon around comfort_yz_m", str(err)) from None


@dataclass(frozen=True)
class LandingRegion:
    """The polygon (counter-clockwise vertices, (n, 2) array) with P_OO and X(P_O)."""

    vertices: np.ndarray
    p_oo: np.ndarray
    apex_height: float

    @staticmethod
    def of(cfg: RegionConfig) -> LandingRegion:
        v = np.asarray(cfg.vertices_yz_m, float)
        p_oo = np.asarray(cfg.comfort_yz_m, float)
        if _signed_area(v) < 0:
            v = v[::-1].copy()
        edges = np.roll(v, -1, axis=0) - v
        cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        if _signed_area(v) <= 0 or np.any(cross < -1e-12):
            raise ValueError("the vertices do not form a convex polygon")
        region = LandingRegion(v, p_oo, cfg.apex_height)
        if np.any(region._offsets() <= 0):
            raise ValueError("P_OO is not strictly inside the polygon")
        return region

    def _normals(self) -> np.ndarray:
        edges = np.roll(self.vertices, -1, axis=0) - self.vertices
        return np.column_stack([edges[:, 1], -edges[:, 0]])  # outward for counter-clockwise order

    def _offsets(self) -> np.ndarray:
        return np.einsum("ij,ij->i", self.vertices - self.p_oo, self._normals())

    def gauge(self, points_yz: np.ndarray) -> np.ndarray:
        """lambda(P) for points (..., 2): 0 at P_OO, 1 on the boundary, > 1 outside."""
        d = np.asarray(points_yz, float) - self.p_oo
        return np.max((d @ self._normals().T) / self._offsets(), axis=-1)

    def height(self, points_yz: np.ndarray) -> np.ndarray:
        """h(P): the pyramid's height above P (0 on and outside the boundary) [m]."""
        return self.apex_height * np.clip(1.0 - self.gauge(points_yz), 0.0, None)

    def cid(self, points_yz: np.ndarray) -> np.ndarray:
        """Competitiveness index of points inside the region (1/e at P_OO, 1 on the boundary)."""
        return np.exp(-self.height(points_yz) / self.apex_height)

    def contains(self, points_yz: np.ndarray) -> np.ndarray:
        return self.gauge(points_yz) <= 1.0 + 1e-12

    def contour(self, cid: float) -> np.ndarray:
        """Vertices of the contour of index cid: the polygon shrunk about P_OO by 1 + ln(cid)."""
        if not CID_MIN - 1e-12 <= cid <= 1.0 + 1e-12:
            raise PlanningRefusal("cid_out_of_range", f"Cid {cid} is outside [1/e, 1] = [{CID_MIN:.4f}, 1]")
        scale = 1.0 + math.log(min(max(cid, CID_MIN), 1.0))
        return self.p_oo + scale * (self.vertices - self.p_oo)


def _signed_area(v: np.ndarray) -> float:
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
