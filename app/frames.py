"""Rigid transforms between the world frame and the other frames (cameras, shoulder, landing).

World frame: origin at the centre of the table surface, x across the table, y along it towards
the opponent, z up; the robot stands beyond y = -1.37 m. Each other frame F is configured as
the transform world_from_F: a point p_F in F is p_world = R p_F + t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ttbot.schema import param


@dataclass(frozen=True)
class Transform:
    """world_from_frame: translation [m] and roll-pitch-yaw [deg] (extrinsic x, y, z axes)."""

    translation_m: tuple[float, float, float] = param()  # the frame's origin in the world frame [m]
    # roll, pitch, yaw of world_from_frame [deg] (extrinsic x, y, z)
    rpy_deg: tuple[float, float, float] = param(ge=-360.0, le=360.0)

    @property
    def rotation(self) -> np.ndarray:
        """R (3, 3) of world_from_frame."""
        return Rotation.from_euler("xyz", self.rpy_deg, degrees=True).as_matrix()

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in this frame -> world frame [m]."""
        return np.asarray(points, float) @ self.rotation.T + np.asarray(self.translation_m)

    def from_world(self, points: np.ndarray) -> np.ndarray:
        """Points (..., 3) in the world frame -> this frame [m]."""
        return (np.asarray(points, float) - np.asarray(self.translation_m)) @ self.rotation


@dataclass(frozen=True)
class FramesConfig:
    """The robot's frames as transforms world_from_frame."""

    shoulder: Transform  # the robot's shoulder frame Os
    landing: Transform  # the paper's landing frame Ow2: points [X height, Y along, Z across]
