"""Pinhole cameras with lens distortion (OpenCV's model), placed in the world frame.

A camera is configured by its intrinsics (fx, fy, cx, cy), distortion (k1, k2, p1, p2, k3),
resolution, frame rate, and its pose: the optical centre and the point it looks at (the
image's up is the world's up). A calibration file written by OpenCV (cv2.FileStorage YAML with
camera_matrix and distortion_coefficients, as `ttbot calibrate` writes it) overrides the
intrinsics when given.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from ttbot.errors import ConfigError
from ttbot.schema import param

UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)


@dataclass(frozen=True)
class PylonConfig:
    """A Basler camera through pypylon (source "pylon"): which one, its AOI offsets, format, trigger."""

    serial: str = ""  # the camera's serial number (emulated cameras: 0815-0000, 0815-0001, ...)
    pixel_format: str = "BayerRG8"  # the sensor's output: Mono8, BayerRG8 (and BG, GR, GB), RGB8, BGR8
    offset_x: int = param(0, ge=0, le=8192)  # AOI offset from the sensor's left edge [px] (size: width, height)
    offset_y: int = param(0, ge=0, le=8192)  # AOI offset from the sensor's top edge [px]
    gain_db: float = param(0.0, ge=0.0, le=48.0)  # analogue gain [dB]
    trigger: Literal["software", "hardware", "free"] = "software"  # who starts an exposure ("free": its own rate)
    trigger_line: str = "Line1"  # the input line of a hardware trigger (shared by every camera)
    trigger_activation: Literal["RisingEdge", "FallingEdge"] = "RisingEdge"  # the edge a hardware trigger fires on
    buffers: int = param(8, ge=2, le=256)  # grab buffers the driver fills (a slow host drops frames beyond them)
    image_folder: str = ""  # the emulator only: a folder of images it plays in order ("" for its test pattern)


@dataclass(frozen=True)
class CameraConfig:
    """One camera of a stereo pair."""

    width: int = param(gt=0, le=8192)  # image width [px]
    height: int = param(gt=0, le=8192)  # image height [px]
    fps: float = param(gt=0.0, le=2000.0)  # trigger rate [Hz]
    exposure_s: float = param(gt=0.0, le=0.1)  # shutter time (motion blur in the renderer)
    fx: float = param(gt=0.0)  # focal length along x [px]
    fy: float = param(gt=0.0)  # focal length along y [px]
    cx: float = param()  # principal point x [px]
    cy: float = param()  # principal point y [px]
    distortion: tuple[float, ...] = param(length=5)  # k1, k2, p1, p2, k3
    position_m: tuple[float, float, float] = param()  # optical centre, world frame
    look_at_m: tuple[float, float, float] = param()  # a point on the optical axis, world frame
    calibration_file: str  # OpenCV YAML overriding the intrinsics ("" for none)
    source: str  # "sim" (rendered), "pylon" (a Basler camera), a device index "0", a video file or a pipeline
    device: PylonConfig = field(default_factory=PylonConfig)  # the pylon camera behind source "pylon"


@dataclass(frozen=True)
class Camera:
    """K (3x3), distortion (5), world-to-camera rotation R and translation t, image size."""

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]  # width, height

    @staticmethod
    def of(name: str, cfg: CameraConfig, config_dir: Path | None = None) -> Camera:
        K = np.array([[cfg.fx, 0.0, cfg.cx], [0.0, cfg.fy, cfg.cy], [0.0, 0.0, 1.0]])
        dist = np.asarray(cfg.distortion, float)
        if cfg.calibration_file:
            K, dist = read_calibration(Path(config_dir or ".") / cfg.calibration_file)
        centre, target = np.asarray(cfg.position_m, float), np.asarray(cfg.look_at_m, float)
        z = target - centre
        if np.linalg.norm(z) == 0.0 or np.linalg.norm(np.cross(z, [0.0, 0.0, 1.0])) < 1e-9:
            raise ConfigError(
                name, f"cameras.{name}.look_at_m", "a point off the vertical through the camera", cfg.look_at_m
            )
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])  # image x to the right when looking along z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image y down
        R = np.vstack([x, y, z])  # world -> camera
        return Camera(name, K, dist, R, -R @ centre, (cfg.width, cfg.height))

    @cached_property
    def P(self) -> np.ndarray:
        """3x4 projection of world points to normalised (undistorted) image coordinates."""
        return np.hstack([self.R, self.t[:, None]])

    @cached_property
    def rvec(self) -> np.ndarray:
        """R as OpenCV's rotation vector (made once: projection is on the capture's hot path)."""
        return cv2.Rodrigues(self.R)[0]

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) [m] -> distorted pixel coordinates (n, 2)."""
        px, _ = cv2.projectPoints(np.asarray(points, float).reshape(-1, 1, 3), self.rvec, self.t, self.K, self.dist)
        return px.reshape(-1, 2)

    def depth(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) [m] -> their depth along the optical axis, R[2] . p + t[2] [m] (n,)."""
        return np.asarray(points, float).reshape(-1, 3) @ self.R[2] + self.t[2]

    def normalise(self, pixels: np.ndarray) -> np.ndarray:
        """Distorted pixels (n, 2) -> undistorted normalised coordinates (n, 2)."""
        pts = np.asarray(pixels, float).reshape(-1, 1, 2)
        # iterate to convergence: the default five iterations leave pixels of error at the corners
        return cv2.undistortPoints(pts, self.K, self.dist, None, None, None, UNDISTORT_CRITERIA).reshape(-1, 2)


def read_calibration(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """camera_matrix and distortion_coefficients from an OpenCV FileStorage file."""
    if not path.exists():
        raise ConfigError(str(path), "calibration_file", "an existing OpenCV calibration file", "no such file")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    fs.release()
    if K is None or dist is None or K.shape != (3, 3):
        raise ConfigError(str(path), "calibration_file", "camera_matrix and distortion_coefficients", "missing nodes")
    return K, dist.reshape(-1)[:5]


def write_calibration(path: Path, K: np.ndarray, dist: np.ndarray, size: tuple[int, int], rms_px: float) -> None:
    """Write intrinsics the way OpenCV's calibration samples do (FileStorage YAML)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(size[0]))
    fs.write("image_height", int(size[1]))
    fs.write("camera_matrix", np.asarray(K, float))
    fs.write("distortion_coefficients", np.asarray(dist, float).reshape(1, -1))
    fs.write("avg_reprojection_error", float(rms_px))
    fs.release()
