"""Frame sources behind one interface: live cameras, recorded videos, the synthetic renderer.

A source yields (timestamp [s], frame BGR) pairs. `open_source` picks the backend from the
camera's `source` setting, like python-can looks up interfaces by name: "sim" for the
renderer (fed with the true ball by the simulator), a device index ("0") or a GStreamer
pipeline (containing "!") for cv2.VideoCapture, anything else a video file. A camera that
cannot be opened is one DeviceError naming it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import cv2
import numpy as np

from ttbot.errors import DeviceError
from ttbot.perception.camera import CameraConfig
from ttbot.perception.render import Renderer


class FrameSource(ABC):
    """One camera's frames."""

    name: str

    @abstractmethod
    def read(self) -> tuple[float, np.ndarray] | None:
        """The next (capture time [s], frame), or None at the end of a recording."""

    def close(self) -> None:  # noqa: B027 - a source with nothing to release keeps this default
        """Release the device or file."""


class VideoSource(FrameSource):
    """cv2.VideoCapture on a device index, a GStreamer pipeline or a video file.

    Live devices are stamped with the capture time OpenCV reports (CAP_PROP_POS_MSEC when the
    driver gives it, else the host clock is the caller's business); files with frame / fps.
    """

    def __init__(self, name: str, cfg: CameraConfig, base_dir: Path | None = None) -> None:
        self.name = name
        spec = cfg.source
        if spec.isdigit():
            self.capture = cv2.VideoCapture(int(spec))
        elif "!" in spec:
            self.capture = cv2.VideoCapture(spec, cv2.CAP_GSTREAMER)
        else:
            path = Path(spec) if Path(spec).is_absolute() or base_dir is None else base_dir / spec
            if not path.exists():
                raise DeviceError(f"camera {name}: video file {path} does not exist")
            self.capture = cv2.VideoCapture(str(path))
        if not self.capture.isOpened():
            raise DeviceError(f"camera {name}: cannot open source {spec!r}")
        self.fps = cfg.fps
        self.index = 0

    def read(self) -> tuple[float, np.ndarray] | None:
        ok, frame = self.capture.read()
        if not ok:
            return None
        stamp_ms = self.capture.get(cv2.CAP_PROP_POS_MSEC)
        t = stamp_ms / 1000.0 if stamp_ms > 0 else self.index / self.fps
        self.index += 1
        return t, frame

    def close(self) -> None:
        self.capture.release()


class SyntheticSource(FrameSource):
    """The renderer: the simulator sets the true ball, `read` draws it at that time (the
    renderer's real-time path: the frame is a buffer reused by the next read)."""

    def __init__(self, name: str, renderer: Renderer) -> None:
        self.name = name
        self.renderer = renderer
        self.truth: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, p, v)

    def show(self, t: float, p: np.ndarray, v: np.ndarray) -> None:
        self.truth = (t, np.asarray(p, float), np.asarray(v, float))

    def read(self) -> tuple[float, np.ndarray] | None:
        if self.truth is None:
            return None
        t, p, v = self.truth
        return t, self.renderer.render_live(p, v)


def open_source(name: str, cfg: CameraConfig, renderer: Renderer | None, base_dir: Path | None = None) -> FrameSource:
    """The frame source the camera's config names."""
    if cfg.source == "sim":
        if renderer is None:
            raise DeviceError(f"camera {name}: source 'sim' needs the simulator's renderer")
        return SyntheticSource(name, renderer)
    return VideoSource(name, cfg, base_dir)
