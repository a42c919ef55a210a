"""Camera calibration from chessboard images (OpenCV), and chessboards rendered for tests.

Intrinsics: cv2.findChessboardCorners, cv2.cornerSubPix, cv2.calibrateCamera (Zhang, "A flexible
new technique for camera calibration", PAMI 2000). Stereo: cv2.stereoCalibrate with the
intrinsics fixed gives the pose of the second camera in the first one's frame. World: cv2.solvePnP
on one view of a board laid at a known pose gives a camera's pose in the world (table) frame.
The renderer traces rays (through the lens distortion) from sub-pixel samples to the board's
plane, so a rendered board is what that camera would see, and calibration can be tested against
known ground truth.

The board's frame (board_points, OpenCV's object frame): origin at corner 0, x along the first row
(COLS corners), y along the first column (ROWS corners), z into the printed face; find_corners
says which physical corner is corner 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ttbot.perception.camera import Camera, CameraConfig

SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-5)
SUBPIX_HALF_PX = 11  # cornerSubPix's half window, as OpenCV's calibration sample (a 23 px square)
SUBPIX_SPACING = 0.5  # ... and at most this share of the corners' spacing, so that no neighbour is in it
BORDER_PX = 20  # a board with corners this close to the image border may be cut: the view is dropped
MIN_VIEWS = 3  # calibrateCamera and stereoCalibrate need this many views of the board
# the board's OpenCV frame (x along the rows, y along the columns, z into the face) in its face-up
# frame (x along the first column, y along the first row, z out of the face)
FACE_UP_FROM_BOARD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def board_points(inner: tuple[int, int], square_m: float) -> np.ndarray:
    """The inner corners of the board in its own plane (z = 0), row by row [m]."""
    cols, rows = inner
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)


def render_board(
    camera: Camera, R_wb: np.ndarray, t_wb: np.ndarray, inner: tuple[int, int], square_m: float, supersample: int = 4
) -> np.ndarray:
    """Grey image of a chessboard (inner corners `inner`, squares square_m) posed world_from_board.

    The outer square at corner 0 is dark, as on OpenCV's pattern, and a white margin a square wide
    goes round the squares: seen from the side z points away from, find_corners numbers the
    rendered corners as board_points does."""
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
    on_margin = (lam > 0) & (i >= -1) & (i <= cols + 1) & (j >= -1) & (j <= rows + 1)  # white, a square wide
    squares = np.where(on_board, np.where((i + j) % 2 == 0, 25.0, 230.0), 230.0)
    grey = np.where(on_margin, squares, 120.0).reshape(h * s, w * s)
    return grey.reshape(h, s, w, s).mean(axis=(1, 3)).astype(np.uint8)  # box filter: each pixel's area


def _square_grey(image: np.ndarray, grid: np.ndarray, r: int, c: int) -> float:
    """Mean grey at the centre of the square between corners (r, c) and (r + 1, c + 1)."""
    centre = grid[r : r + 2, c : c + 2].reshape(-1, 2).mean(axis=0)
    return float(cv2.getRectSubPix(image, (3, 3), (float(centre[0]), float(centre[1]))).mean())


def _number_corners(image: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The corner grid (rows, cols, 2) [px] renumbered by find_corners' rule."""
    rows, cols = grid.shape[:2]
    x, y = grid[0, -1] - grid[0, 0], grid[-1, 0] - grid[0, 0]
    if x[0] * y[1] - x[1] * y[0] < 0:  # x to y turns against image x to image y: a mirror numbering
        grid = grid[:, ::-1]
    if (rows + cols) % 2:  # the squares at the two ends differ: the first one is dark
        # each against its neighbour along the row, so that uneven lighting does not decide
        first = _square_grey(image, grid, 0, 0) - _square_grey(image, grid, 0, 1)
        last = _square_grey(image, grid, rows - 2, cols - 2) - _square_grey(image, grid, rows - 2, cols - 3)
        half_turn = first > last
    else:  # a half turn leaves the board as it was: the first row runs more rightwards than downwards
        x = grid[0, -1] - grid[0, 0]
        half_turn = x[0] < x[1]
    return grid[::-1, ::-1] if half_turn else grid


def find_corners(image: np.ndarray, inner: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners of a grey image, row by row (n, 1, 2) [px], or None where the board
    is not found whole or touches the image border.

    Numbering rule: of the numberings OpenCV can return, the one whose row direction turns to its
    column direction as image x turns to image y (clockwise on screen), and of those two (half a
    turn apart) the one whose first square, between corners 0 and COLS + 1, is dark. Why: every
    camera sees the same printed face, so one physical numbering has the same handedness in all
    their images (the other handedness is the board seen from behind); on a board with an even and
    an odd number of squares per side the squares at its two ends differ in colour, so the colour
    picks the same physical corner 0 in every camera, whatever the board's turn in the image, its
    tilt or the side it is seen from. Seen face on with its rows horizontal, corner 0 is the top
    left inner corner if that corner's square is dark, else the bottom right one. A board with
    both counts even or both odd looks the same turned half round: there the first row runs more
    rightwards than downwards in the image, a rule of the image that two cameras can break for a
    board turned near 45 degrees; use a board such as 9x6 for a stereo pair.
    """
    ok, corners = cv2.findChessboardCorners(image, inner, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if not ok:
        return None
    h, w = image.shape[:2]
    xy = corners.reshape(-1, 2)
    if np.any(xy < BORDER_PX) or np.any(xy[:, 0] > w - 1 - BORDER_PX) or np.any(xy[:, 1] > h - 1 - BORDER_PX):
        return None
    grid = xy.reshape(inner[1], inner[0], 2)
    spacing = min(
        np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(), np.linalg.norm(np.diff(grid, axis=1), axis=-1).min()
    )
    # a wider window takes in the neighbouring corners: on rendered boards of 10 to 20 px squares
    # 11 px is 2.3 px RMS off the true corners, half the spacing 0.07 px (5 px: 0.09 px)
    half = int(max(2, min(SUBPIX_HALF_PX, SUBPIX_SPACING * spacing)))
    refined = cv2.cornerSubPix(image, corners, (half, half), (-1, -1), SUBPIX_CRITERIA)
    return np.ascontiguousarray(_number_corners(image, refined.reshape(grid.shape)).reshape(-1, 1, 2))


def reprojection_rms_px(
    points: np.ndarray, corners: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, K: np.ndarray, dist: np.ndarray
) -> float:
    """RMS distance between the corners found (n, 1, 2) and the points (n, 3) projected [px]."""
    projected = cv2.projectPoints(np.asarray(points, float), rvec, tvec, K, dist)[0].reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((projected - corners.reshape(-1, 2)) ** 2, axis=-1))))


@dataclass(frozen=True)
class Intrinsics:
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    per_view_px: tuple[float, ...]  # each view's reprojection RMS, in the order given [px]


def calibrate_intrinsics(
    views: list[np.ndarray], size: tuple[int, int], inner: tuple[int, int], square_m: float
) -> Intrinsics:
    """K and distortion (k1, k2, p1, p2, k3) of a camera of image size (width, height) from
    MIN_VIEWS or more views' corners (find_corners).

    Every view is used and k3 is fitted, as in OpenCV's own calibration: fixing k3 raised the
    shared webcam set's right camera from 1.049 to 1.067 px RMS and changed the rendered cameras'
    fits by under 0.1 px; dropping views far above the median RMS changed nothing with corners
    refined in a window within their spacing, and where it did, it hid wrong corners (a view
    that is far off shows in per_view_px and in the RMS bound instead)."""
    obj = board_points(inner, square_m)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(views), views, size, None, None)
    per_view = tuple(reprojection_rms_px(obj, c, r, t, K, dist) for c, r, t in zip(views, rvecs, tvecs, strict=True))
    return Intrinsics(K, dist.reshape(-1)[:5], float(rms), per_view)


@dataclass(frozen=True)
class StereoPose:
    """The second camera in the first one's frame: x_b = R x_a + T [m]."""

    R: np.ndarray
    T: np.ndarray
    rms_px: float
    views: int


def calibrate_stereo(
    pairs: list[tuple[np.ndarray, np.ndarray]], inner: tuple[int, int], square_m: float, a: Intrinsics, b: Intrinsics
) -> StereoPose:
    """Pose of camera b relative to camera a from MIN_VIEWS or more simultaneous views' corners."""
    obj = [board_points(inner, square_m)] * len(pairs)
    # the image size only seeds intrinsics, which are fixed here
    rms, *_, R, T, _, _ = cv2.stereoCalibrate(
        obj, [p[0] for p in pairs], [p[1] for p in pairs], a.K, a.dist, b.K, b.dist, (0, 0),
        flags=cv2.CALIB_FIX_INTRINSIC,
    )  # fmt: skip
    return StereoPose(R, T.reshape(-1), float(rms), len(pairs))


def board_in_world(origin_m: tuple[float, float, float], rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """world_from_board (4x4) of a board whose corner 0 is at origin_m [m] and whose face-up frame
    (x along the first column, y along the first row, z out of the face) is turned roll, pitch, yaw
    about the world's x, y, z [deg]: 0, 0, 0 lays it face up with its rows along the world's y."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix() @ FACE_UP_FROM_BOARD
    T[:3, 3] = origin_m
    return T


@dataclass(frozen=True)
class WorldPose:
    """A camera's pose in the world from one view of a board at a known pose: x_c = R x_w + t."""

    R: np.ndarray
    t: np.ndarray
    rms_px: float  # reprojection RMS of this pose
    position_m: tuple[float, float, float]  # optical centre, world frame
    look_at_m: tuple[float, float, float]  # the point of the optical axis at the board centre's depth
    roll_deg: float  # the camera's turn from upright about its optical axis, x towards y [deg]
    upright_rms_px: float  # reprojection RMS of the upright pose position_m, look_at_m (CameraConfig's)


def world_pose(
    name: str,
    cfg: CameraConfig,
    K: np.ndarray,
    dist: np.ndarray,
    corners: np.ndarray,
    inner: tuple[int, int],
    square_m: float,
    world_from_board: np.ndarray,
) -> WorldPose:
    """Camera `name`'s pose in the world from the corners of one view of a board posed
    world_from_board (4x4), with its intrinsics K, dist; cfg gives what else CameraConfig holds."""
    points = board_points(inner, square_m) @ world_from_board[:3, :3].T + world_from_board[:3, 3]
    _, rvec, tvec = cv2.solvePnP(points, corners, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    R, t = cv2.Rodrigues(rvec)[0], tvec.reshape(-1)
    centre = -R.T @ t
    depth = float(R[2] @ points.mean(axis=0) + t[2])
    look_at = centre + depth * R[2]
    # the pose CameraConfig holds: Camera.of makes it upright (no roll)
    upright = Camera.of(name, replace(cfg, position_m=tuple(centre), look_at_m=tuple(look_at), calibration_file=""))
    upright = replace(upright, K=K, dist=dist)
    roll = np.degrees(np.arctan2(np.cross(upright.R[0], R[0]) @ R[2], upright.R[0] @ R[0]))
    return WorldPose(
        R,
        t,
        reprojection_rms_px(points, corners, rvec, tvec, K, dist),
        tuple(map(float, centre)),
        tuple(map(float, look_at)),
        float(roll),
        reprojection_rms_px(points, corners, upright.rvec, upright.t, K, dist),
    )
