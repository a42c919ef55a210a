"""Ball detection in one image with OpenCV, and its centre to sub-pixel precision.

Colour threshold (the ball's orange in HSV), a morphological opening against speckle,
contours, gates on area and circularity (lenient: motion blur stretches the ball), then the
centre as the intensity-weighted centroid (image moments) of the blob's own pixels, which is
sub-pixel and, for a blurred ball, the position at mid-exposure. A region of interest around
the predicted pixel is searched first; the full frame when the ball is lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ttbot.schema import param

# a pixel's weight in the centroid, red - blue - 60 (saturated to 0..255), as cv2.transform's row
ORANGE_WEIGHT = np.array([[-1.0, 0.0, 1.0, -60.0]])


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds and gates of the ball detector."""

    hsv_low: tuple[int, int, int] = param((5, 120, 120), ge=0, le=255)  # the ball's orange in OpenCV HSV (H 0-180)
    # upper bound of the ball's colour in OpenCV HSV
    hsv_high: tuple[int, int, int] = param((25, 255, 255), ge=0, le=255)
    min_area_px: float = param(4.0, ge=0.0)  # smallest blob taken for the ball [px^2]
    max_area_px: float = param(2000.0, gt=0.0)  # largest blob taken for the ball [px^2]
    min_circularity: float = param(0.3, ge=0.0, le=1.0)  # 4 pi A / P^2: 1 for a disc
    roi_half_px: int = param(40, ge=8, le=4096)  # half size of the search window around the prediction
    opening_px: int = param(3, ge=1, le=15)  # structuring element of the opening
    coarse_factor: int = param(2, ge=1, le=8)  # a lost ball is searched at 1/factor resolution first (1: full)


@dataclass(frozen=True)
class Detection:
    """A ball in an image: distorted pixel centre (x, y), area [px], circularity."""

    px: np.ndarray
    area: float
    circularity: float


class BallDetector:
    def __init__(self, cfg: DetectorConfig) -> None:
        self.cfg = cfg
        self.kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.opening_px, cfg.opening_px))
        self.hsv_low, self.hsv_high = np.array(cfg.hsv_low, np.uint8), np.array(cfg.hsv_high, np.uint8)

    def detect(
        self, frame: np.ndarray, predicted_px: np.ndarray | None = None, whole_on_miss: bool = True
    ) -> Detection | None:
        """The ball in `frame` (BGR), searched near predicted_px first if given, then in the whole
        frame (unless not `whole_on_miss`: where the ball is is known, and it is not seen there)."""
        if predicted_px is not None:
            x0, y0, x1, y1 = _window(frame, predicted_px, self.cfg.roi_half_px)
            if x1 > x0 and y1 > y0:
                found = self._search(frame[y0:y1, x0:x1], np.array([x0, y0], float), predicted_px)
                if found is not None or not whole_on_miss:
                    return found
            elif not whole_on_miss:
                return None
        f = self.cfg.coarse_factor
        if f == 1:
            return self._search(frame, np.zeros(2), predicted_px)
        # the whole frame at 1/f resolution finds the blob cheaply; its centre is then measured at full resolution
        small = cv2.resize(frame, None, fx=1.0 / f, fy=1.0 / f, interpolation=cv2.INTER_AREA)
        coarse = self._search(small, np.zeros(2), None if predicted_px is None else predicted_px / f, scale=f)
        if coarse is None:
            return None
        return self._refine(frame, coarse, f)

    def _refine(self, frame: np.ndarray, coarse: Detection, f: int) -> Detection | None:
        """The blob found at 1/f resolution, measured in a full-resolution window around it."""
        c = coarse.px * f + (f - 1) / 2.0
        x0, y0, x1, y1 = _window(frame, c, self.cfg.roi_half_px)
        return self._search(frame[y0:y1, x0:x1], np.array([x0, y0], float), c)

    def _search(
        self, image: np.ndarray, offset: np.ndarray, predicted: np.ndarray | None, scale: int = 1
    ) -> Detection | None:
        """The best blob in `image` (pixel offset `offset` in the frame); areas gated at 1/scale^2."""
        cfg = self.cfg
        min_area, max_area = cfg.min_area_px / scale**2, cfg.max_area_px / scale**2
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, self.hsv_low, self.hsv_high)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self.kernel)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        ox, oy = float(offset[0]), float(offset[1])
        px, py = (0.0, 0.0) if predicted is None else (float(predicted[0]), float(predicted[1]))
        best, best_score = None, -math.inf
        for contour in contours:
            area = cv2.contourArea(contour)
            perimeter = cv2.arcLength(contour, True)
            if not min_area <= area <= max_area or perimeter <= 0:
                continue
            circularity = 4.0 * np.pi * area / perimeter**2
            if circularity < cfg.min_circularity:
                continue
            x, y, w, h = cv2.boundingRect(contour)
            x0, y0 = max(x - 2, 0), max(y - 2, 0)
            patch = image[y0 : y + h + 2, x0 : x + w + 2]
            # weight: how orange a pixel is, max(red - blue - 60, 0), in one saturating uint8 pass
            m = cv2.moments(cv2.transform(patch, ORANGE_WEIGHT))
            if m["m00"] <= 0:
                continue
            # the centre in plain floats: numpy's per-call cost on two numbers was a fifth of a search
            cx, cy = x0 + m["m10"] / m["m00"] + ox, y0 + m["m01"] / m["m00"] + oy
            score = circularity * area if predicted is None else -math.hypot(cx - px, cy - py)
            if score > best_score:
                best_score, best = score, (cx, cy, area, circularity)
        if best is None:
            return None
        cx, cy, area, circularity = best
        return Detection(np.array([cx, cy]), float(area), float(circularity))


def _window(frame: np.ndarray, centre: np.ndarray, half: int) -> tuple[int, int, int, int]:
    """x0, y0, x1, y1 (px) of the search window around centre, within the frame (plain floats:
    np.clip on four scalars cost more than the colour threshold of the window)."""
    h, w = frame.shape[:2]
    cx, cy = float(centre[0]), float(centre[1])
    x0, y0 = int(min(max(cx - half, 0.0), w - 1.0)), int(min(max(cy - half, 0.0), h - 1.0))
    x1, y1 = int(min(max(cx + half, 1.0), float(w))), int(min(max(cy + half, 1.0), float(h)))
    return x0, y0, x1, y1
