"""Camera calibration from chessboard images (OpenCV), and chessboards rendered for tests.

Intrinsics: cv2.findChessboardCorners, cv2.cornerSubPix, cv2.calibrateCamera (Zhang's method).
Stereo: cv2.stereoCalibrate with the intrinsics fixed gives the pose of the second camera in
the first one's frame. The renderer traces rays (through the lens distortion) from sub-pixel
samples to the board's plane, so a rendered board is what that camera would see, and
calibration can be tested against known ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ttbot.perception.camera import Camera

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-5)
BORDER_PX = 20  # a board with corners this close to the image border may be cut: the view is dropped


def board_points(inner: tuple[int, int], square_m: float) -> np.ndarray:
    """The inner corners of the board in its own plane (z = 0), row by row [m]."""
    cols, rows = inner
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)


def render_board(
    camera: Camera, R_wb: np.ndarray, t_wb: np.ndarray, inner: tuple[int, int], square_m: float, supersample: int = 4
) -> np.ndarray:
    """Grey image of a chessboard (inner corners `inner`, squares square_m) posed world_from_board."""
    w, h = camera.size
    s = supersample
    u, v = np.meshgrid((np.arange(w * s) + 0.5) / s - 0.5, (np.arange(h * s) + 0.5) / s - 0.5)
    rays = camera.normalise(np.column_stack([u.ravel(), v.ravel()]))
    R_cb = camera.R @ R_wb  # board -> camera
    t_cb = camera.R @ t_wb + camera.t
    origin = -R_cb.T @ t_cb  # the camera centre in the board frame
    d = np.column_stack([rays, np.ones(len(rays))]) @ R_cb  # ray directions in the board frame
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -origin[2] / d[:, 2]
    x, y = origin[0] + lam * d[:, 0], origin[1] + lam * d[:, 1]
    cols, rows = inner
    i, j = np.floor(x / square_m) + 1, np.floor(y / square_m) + 1  # squares counted from the outer border
    on_board = (lam > 0) & (i >= 0) & (i <= cols) & (j >= 0) & (j <= rows)
    grey = np.where(on_board, np.where((i + j) % 2 == 0, 230.0, 25.0), 120.0).reshape(h * s, w * s)
    return grey.reshape(h, s, w, s).mean(axis=(1, 3)).astype(np.uint8)  # box filter: each pixel's area


def find_corners(image: np.ndarray, inner: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners, or None; a board touching the image border is not trusted."""
    ok, corners = cv2.findChessboardCorners(image, inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if not ok:
        return None
    h, w = image.shape[:2]
    xy = corners.reshape(-1, 2)
    if np.any(xy < BORDER_PX) or np.any(xy[:, 0] > w - 1 - BORDER_PX) or np.any(xy[:, 1] > h - 1 - BORDER_PX):
        return None
    grid = cv2.cornerSubPix(image, corners, (5, 5), (-1, -1), SUBPIX_CRITERIA).reshape(inner[1], inner[0], 2)
    # a chessboard looks the same turned over or about: number its corners from the image's top
    # left, rows left to right, so that two cameras side by side number the same corners alike
    if grid[0, -1, 0] < grid[0, 0, 0]:
        grid = grid[:, ::-1]
    if grid[-1, 0, 1] < grid[0, 0, 1]:
        grid = grid[::-1]
    return np.ascontiguousarray(grid.reshape(-1, 1, 2))


@dataclass(frozen=True)
class Intrinsics:
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    views: int


def calibrate_intrinsics(images: list[np.ndarray], inner: tuple[int, int], square_m: float) -> Intrinsics:
    """K and distortion from the views where the whole board is found (at least three).

    A view whose own reprojection error is far above the others' (a board found wrongly) is
    dropped and the calibration run again.
    """
    found = [c for c in (find_corners(im, inner) for im in images) if c is not None]
    size = images[0].shape[::-1]
    obj = board_points(inner, square_m)
    for _ in range(3):
        if len(found) < 3:
            raise ValueError(f"the board was found in {len(found)} usable images; calibration needs at least 3")
        # k3 stays 0: a few views cannot tell it from k1 and k2 (it matters for wide-angle lenses)
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            [obj] * len(found), found, size, None, None, flags=cv2.CALIB_FIX_K3
        )
        per_view = np.array(
            [
                np.sqrt(
                    np.mean(
                        np.sum(
                            (cv2.projectPoints(obj, r, t, K, dist)[0].reshape(-1, 2) - c.reshape(-1, 2)) ** 2, axis=-1
                        )
                    )
                )
                for c, r, t in zip(found, rvecs, tvecs, strict=True)
            ]
        )
        keep = per_view <= max(3.0 * float(np.median(per_view)), 0.3)
        if keep.all():
            break
        found = [c for c, k in zip(found, keep, strict=True) if k]
    return Intrinsics(K, dist.reshape(-1)[:5], float(rms), len(found))


@dataclass(frozen=True)
class StereoPose:
    """The second camera in the first one's frame: x_b = R x_a + T [m]."""

    R: np.ndarray
    T: np.ndarray
    rms_px: float
    views: int


def calibrate_stereo(
    images_a: list[np.ndarray],
    images_b: list[np.ndarray],
    inner: tuple[int, int],
    square_m: float,
    a: Intrinsics,
    b: Intrinsics,
) -> StereoPose:
    """Pose of camera b relative to camera a from simultaneous views of one board."""
    pairs = []
    for image_a, image_b in zip(images_a, images_b, strict=True):
        ca, cb = find_corners(image_a, inner), find_corners(image_b, inner)
        if ca is not None and cb is not None:
            pairs.append((ca, cb))
    if len(pairs) < 3:
        raise ValueError(f"both cameras found the board in {len(pairs)} image pairs; stereo needs at least 3")
    obj = [board_points(inner, square_m)] * len(pairs)
    rms, *_, R, T, _, _ = cv2.stereoCalibrate(
        obj,
        [p[0] for p in pairs],
        [p[1] for p in pairs],
        a.K,
        a.dist,
        b.K,
        b.dist,
        images_a[0].shape[::-1],
        flags=cv2.CALIB_FIX_INTRINSIC,
    )
    return StereoPose(R, T.reshape(-1), float(rms), len(pairs))
