"""A synthetic camera for the simulator: the true ball drawn into each camera's image.

The real detector runs on these frames, so the renderer does what a camera does to a ball:
perspective size, shading (brighter at the centre, a specular highlight), motion blur over
the exposure (the ball drawn at sub-exposure positions and averaged), sensor noise, and a
cluttered static background; optional distractors (bright orange-ish blobs elsewhere).
The ball is drawn with analytic edge coverage so its centroid is sub-pixel exact.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import cv2
import numpy as np

from ttbot.perception.camera import Camera
from ttbot.schema import param

BALL_BGR = np.array([30.0, 140.0, 250.0])  # an orange ball
NOISE_TABLE_PX = 256  # side of the live path's table of noise draws [px]


@dataclass(frozen=True)
class RenderConfig:
    """How synthetic frames look."""

    blur_samples: int = param(8, ge=1, le=64)  # sub-exposure positions averaged for motion blur
    noise_sigma: float = param(3.0, ge=0.0, le=50.0)  # sensor noise [grey levels]
    clutter_shapes: int = param(60, ge=0, le=1000)  # rectangles and circles in the background
    distractors: int = param(0, ge=0, le=10)  # orange-ish blobs that are not the ball
    seed: int = param(5, ge=0)  # the renderer's noise and clutter seed


class Renderer:
    """Frames of one camera; the background is fixed for the camera (seeded)."""

    def __init__(self, camera: Camera, cfg: RenderConfig, ball_radius_m: float, exposure_s: float) -> None:
        self.camera = camera
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed)
        w, h = camera.size
        bg = np.zeros((h, w, 3), np.uint8)
        bg[:] = (60, 70, 60)
        for _ in range(cfg.clutter_shapes):
            # any colour but the ball's orange (that is what distractors are for)
            hsv = np.uint8([[[self.rng.integers(35, 170), self.rng.integers(0, 256), self.rng.integers(20, 220)]]])
            colour = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
            x, y = int(self.rng.integers(0, w)), int(self.rng.integers(0, h))
            if self.rng.random() < 0.5:
                cv2.rectangle(
                    bg,
                    (x, y),
                    (x + int(self.rng.integers(5, w // 6)), y + int(self.rng.integers(5, h // 6))),
                    colour,
                    -1,
                )
            else:
                cv2.circle(bg, (x, y), int(self.rng.integers(3, 40)), colour, -1)
        self.background = cv2.GaussianBlur(bg, (5, 5), 0)
        self.distractors = [
            (float(self.rng.uniform(0, w)), float(self.rng.uniform(0, h)), float(self.rng.uniform(3, 8)))
            for _ in range(cfg.distractors)
        ]

        self._live: np.ndarray | None = None  # render_live's frame buffer
        self._live_background: np.ndarray | None = None
        self._drawn: tuple[int, int, int, int] | None = None  # the patch the ball was drawn in last
        self._noise_table: np.ndarray | None = None  # render_live's noise draws, made at its first frame
        self._noise_place = random.Random(cfg.seed)  # where in the table each patch's noise is read
        # the sub-exposure times [s] around mid-exposure, one row each (the blur's samples)
        self._taus = (((np.arange(cfg.blur_samples) + 0.5) / cfg.blur_samples - 0.5) * exposure_s)[:, None]
        self._f_radius = 0.5 * (camera.K[0, 0] + camera.K[1, 1]) * ball_radius_m  # radius [px] times depth [m]

    def _ball(self, p: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixel centres and radii of the ball at the sub-exposure positions (None: behind the camera)."""
        positions = p + self._taus * v
        depth = self.camera.depth(positions)
        if not depth.min() > 0.0:
            return None
        return self.camera.project(positions), self._f_radius / np.maximum(depth, 1e-3)

    def _noise(self, shape: tuple[int, ...]) -> np.ndarray:
        return self.rng.normal(0.0, self.cfg.noise_sigma, shape).astype(np.float32)

    def _with_distractors(self) -> np.ndarray:
        frame = self.background.astype(np.float32)
        for cx, cy, r in self.distractors:
            self._disc(frame, np.array([[cx, cy]]), np.array([r]), np.array([40.0, 120.0, 200.0]))
        return frame

    def render(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The frame (BGR uint8) of a ball at p [m] at mid-exposure, moving at v [m/s]."""
        frame = self._with_distractors()
        ball = self._ball(p, v)
        if ball is not None:
            self._disc(frame, *ball, BALL_BGR)
        if self.cfg.noise_sigma > 0:
            frame += self._noise(frame.shape)
        return np.clip(frame, 0, 255).astype(np.uint8)

    def render_live(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """`render` at camera rates: the same ball, shading, blur and noise around it, but the rest
        of the frame (background, distractors) carries one frozen draw of the sensor noise, and
        the frame is a buffer reused by the next call (as a camera driver's ring buffer is)."""
        if self._live is None:
            base = self._with_distractors()
            if self.cfg.noise_sigma > 0:
                base += self._noise(base.shape)
            self._live_background = np.clip(base, 0, 255).astype(np.uint8)
            self._live = self._live_background.copy()
        if self._drawn is not None:
            x0, y0, x1, y1 = self._drawn
            self._live[y0:y1, x0:x1] = self._live_background[y0:y1, x0:x1]
            self._drawn = None
        ball = self._ball(p, v)
        if ball is None:
            return self._live
        centres, radii = ball
        h, w = self._live.shape[:2]
        box = _bounds(centres, radii, w, h)
        if box is None:
            return self._live
        x0, y0, x1, y1 = box
        patch = self.background[y0:y1, x0:x1].astype(np.float32)
        _shade(patch, centres - np.array([x0, y0], float), radii, BALL_BGR)
        if self.cfg.noise_sigma > 0:
            patch += self._live_noise(y1 - y0, x1 - x0)
        np.clip(patch, 0.0, 255.0, out=patch)
        self._live[y0:y1, x0:x1] = patch
        self._drawn = box
        return self._live

    def _live_noise(self, rows: int, columns: int) -> np.ndarray:
        """Sensor noise for a patch: a window at a random place of a table of independent draws
        (made once), so each frame's noise is independent of the last at a fraction of a draw's cost."""
        if self._noise_table is None:
            self._noise_table = self._noise((NOISE_TABLE_PX, NOISE_TABLE_PX, 3))
        if rows >= NOISE_TABLE_PX or columns >= NOISE_TABLE_PX:  # a ball close to the lens
            return self._noise((rows, columns, 3))
        i = self._noise_place.randrange(NOISE_TABLE_PX - rows)
        j = self._noise_place.randrange(NOISE_TABLE_PX - columns)
        return self._noise_table[i : i + rows, j : j + columns]

    def _disc(self, frame: np.ndarray, centres: np.ndarray, radii: np.ndarray, colour: np.ndarray) -> None:
        h, w = frame.shape[:2]
        box = _bounds(centres, radii, w, h)
        if box is not None:
            x0, y0, x1, y1 = box
            _shade(frame[y0:y1, x0:x1], centres - np.array([x0, y0], float), radii, colour)


def _bounds(centres: np.ndarray, radii: np.ndarray, w: int, h: int) -> tuple[int, int, int, int] | None:
    """x0, y0, x1, y1 [px] of the patch the discs touch within a w x h frame (None: outside it)."""
    r_max = float(radii.max()) + 2.0
    (cx_lo, cy_lo), (cx_hi, cy_hi) = centres.min(axis=0), centres.max(axis=0)
    x0, y0 = max(math.floor(cx_lo - r_max), 0), max(math.floor(cy_lo - r_max), 0)
    x1, y1 = min(math.ceil(cx_hi + r_max), w), min(math.ceil(cy_hi + r_max), h)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def _shade(patch: np.ndarray, local: np.ndarray, radii: np.ndarray, colour: np.ndarray) -> None:
    """The ball's discs at the sub-exposure centres `local` [px, in the patch] drawn into patch
    (float32 BGR, in place): analytic edge coverage, Lambert-like shading, averaged over the samples.

    Every sample at once, (samples, rows, columns), in float32 and in place: a patch is a few
    hundred pixels, so the cost is the number of array operations, not their size."""
    rows, columns = patch.shape[:2]
    local = local.astype(np.float32)  # OpenCV: pixel centres at integer coordinates
    dx = np.arange(columns, dtype=np.float32)[None, :] - local[:, :1]  # (samples, columns)
    dy = np.arange(rows, dtype=np.float32)[None, :] - local[:, 1:]  # (samples, rows)
    dx *= dx
    dy *= dy
    d2 = dy[:, :, None] + dx[:, None, :]
    r = radii.astype(np.float32)[:, None, None]
    c = np.sqrt(d2)
    np.subtract(r + 0.5, c, out=c)
    np.clip(c, 0.0, 1.0, out=c)  # coverage of each pixel by the disc
    d2 /= -(r * r)
    d2 += 1.0
    np.maximum(d2, 0.0, out=d2)
    np.sqrt(d2, out=d2)  # shading: sqrt(1 - (d / r)^2)
    d2 *= 0.45
    d2 += 0.55
    d2 *= c
    n = 1.0 / len(radii)
    cover = c.sum(axis=0)
    cover *= -n
    cover += 1.0
    shade = d2.sum(axis=0)
    shade *= n
    patch *= cover[..., None]
    patch += shade[..., None] * colour.astype(np.float32)
