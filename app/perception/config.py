"""The capture process's and the perception chain's settings."""

from __future__ import annotations

from dataclasses import dataclass, field

from ttbot.perception.detect import DetectorConfig
from ttbot.perception.rig import RigConfig
from ttbot.schema import param


@dataclass(frozen=True, kw_only=True)
class CaptureConfig:
    """The capture process."""

    cameras: tuple[str, ...] = param(min_length=2)  # cameras it reads (names in [cameras])
    min_cameras: int = param(2, ge=2, le=16)  # a ball seen by fewer is not triangulated
    lost_search_every: int = param(3, ge=1, le=10)  # no camera has the ball: full-frame search on every Nth trigger
    view_horizon_s: float = param(0.02, ge=0.0, le=1.0)  # a camera that lost the ball looks where others see it [s]
    incoming_cameras: tuple[str, ...]  # read first while the ball flies towards the robot (empty: all)
    return_cameras: tuple[str, ...]  # read first while it flies away, after the robot's hit (empty: all)
    rig: RigConfig = field(default_factory=RigConfig)  # the machine-vision cameras (source "pylon")


@dataclass(frozen=True)
class PerceptionConfig:
    """Detection and triangulation."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    max_residual_px: float = param(2.0, gt=0.0)  # reprojection error above which a point is rejected
    pair_tolerance_s: float = param(0.001, gt=0.0, le=0.1)  # frames of a stereo pair further apart are not paired
