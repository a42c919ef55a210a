"""Triangulation of the ball from any number of synchronised views.

Linear triangulation (DLT) in normalised image coordinates: each view adds the rows
x P3 - P1 and y P3 - P2 of A X = 0, solved by SVD; then the reprojection error in pixels.
A view whose residual is too large is dropped (while two or more remain); a point whose
RMS residual stays too large is rejected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ttbot.perception.camera import Camera


@dataclass(frozen=True)
class Triangulated:
    p: np.ndarray  # world point [m]
    residual_px: float  # RMS reprojection error
    cameras: tuple[str, ...]


def dlt(cameras: list[Camera], normalised: list[np.ndarray]) -> np.ndarray:
    """The point X minimising |A X| (|X| = 1), A's rows x P3 - P1 and y P3 - P2 per view."""
    P = np.stack([cam.P for cam in cameras])  # (n, 3, 4)
    xy = np.asarray(normalised, float)  # (n, 2)
    A = (xy[:, :, None] * P[:, 2:3, :] - P[:, 0:2, :]).reshape(-1, 4)
    # OpenCV's SVD of the small matrix: numpy's wrapper cost four times as much (15 against 3.4 us)
    _, _, vt = cv2.SVDecomp(A)
    X = vt[-1]
    return X[:3] / X[3]


def triangulate(cameras: list[Camera], pixels: list[np.ndarray], max_residual_px: float) -> Triangulated | None:
    """The ball from its pixel centres in two or more cameras; None if they disagree."""
    cams, px = list(cameras), [np.asarray(p, float) for p in pixels]
    normalised = [c.normalise(p[None])[0] for c, p in zip(cams, px, strict=True)]  # once: a view's own
    while len(cams) >= 2:
        X = dlt(cams, normalised)
        errors = []
        for c, p in zip(cams, px, strict=True):
            u, v = c.project(X[None])[0].tolist()
            errors.append(math.hypot(u - float(p[0]), v - float(p[1])))
        rms = math.sqrt(sum(e * e for e in errors) / len(errors))
        if rms <= max_residual_px and all(c.depth(X)[0] > 0 for c in cams):
            return Triangulated(X, rms, tuple(c.name for c in cams))
        if len(cams) == 2:
            return None
        worst = errors.index(max(errors))
        for views in (cams, px, normalised):
            views.pop(worst)
    return None


def pair_by_time(stamps: dict[str, list[float]], tolerance_s: float) -> list[dict[str, int]]:
    """Group frames of several cameras whose timestamps agree within tolerance_s.

    stamps: camera -> sorted frame times. Returns, per group, camera -> frame index; the
    first camera's frames are the reference, each other camera contributes its nearest frame.
    """
    names = list(stamps)
    ref = names[0]
    groups = []
    for i, t in enumerate(stamps[ref]):
        group = {ref: i}
        for name in names[1:]:
            times = np.asarray(stamps[name])
            if times.size == 0:
                continue
            j = int(np.argmin(np.abs(times - t)))
            if abs(times[j] - t) <= tolerance_s:
                group[name] = j
        if len(group) >= 2:
            groups.append(group)
    return groups
