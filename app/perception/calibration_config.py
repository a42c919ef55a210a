"""The bounds `ttbot calibrate` holds a camera calibration to: above one, it is refused and nothing is written."""

from __future__ import annotations

from dataclasses import dataclass

from ttbot.schema import param


@dataclass(frozen=True)
class CalibrationConfig:
    """Chessboard calibration of the cameras (intrinsics, a stereo pair's pose, a camera's pose on the table)."""

    max_intrinsic_rms_px: float = param(1.5, gt=0.0)  # intrinsics of a larger reprojection RMS are refused [px]
    max_stereo_rms_px: float = param(1.5, gt=0.0)  # a stereo pose of a larger reprojection RMS is refused [px]
    max_world_rms_px: float = param(2.0, gt=0.0)  # a camera's world pose of a larger reprojection RMS is refused [px]
