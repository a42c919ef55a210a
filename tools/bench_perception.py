"""Benchmark case of perception: one stereo pair at 640 x 480, detected in the ROI, triangulated."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ttbot.perception.camera import Camera
from ttbot.perception.detect import BallDetector
from ttbot.perception.render import Renderer
from ttbot.perception.triangulate import triangulate
from ttbot.settings import Config
from ttbot.tools.bench_case import Case


def _stereo_roi(cfg: Config) -> Callable[[], object]:
    cams = [Camera.of(n, cfg.cameras[n]) for n in ("ca", "cb")]
    p, v = np.array([0.1, 0.3, 0.3]), np.array([0.0, -6.0, 1.0])
    frames = [Renderer(c, cfg.sim.render, cfg.physics.ball.radius_m, 0.001).render(p, v) for c in cams]
    predicted = [c.project(p[None])[0] + 2.0 for c in cams]  # the tracker's prediction, a little off
    det = BallDetector(cfg.perception.detector)

    def one() -> object:
        found = [det.detect(f, q) for f, q in zip(frames, predicted, strict=True)]
        return triangulate(cams, [d.px for d in found], cfg.perception.max_residual_px)

    return one


CASES = [Case("perception.stereo_roi_640", _stereo_roi, target_s=1e-3)]
