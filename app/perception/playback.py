"""The physics stub's ball shown by emulated machine-vision cameras: before each trigger, what each
camera would see is rendered into the image file the emulator reads for its next frame.

pylon's camera emulator, with `ImageFilename` set to a folder, reads the folder's n-th file
(sorted, modulo their number) for its n-th frame, anew at every frame. So a folder of SLOTS files
per camera, the next one overwritten (atomically: a whole file replaced by rename) before each
trigger, makes the emulator deliver the stub's flight through the real SDK path: trigger, grab,
failed buffers, removal. The ball is drawn where it is at the trigger's time (the newest truth
moved on by its velocity: the truth comes every 5 ms, gravity bends that by 0.1 mm at most).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ttbot.perception.render import Renderer

SLOTS = 4  # files per camera: the emulator reads one while the next is written


class Playback:
    """Each camera's folder of slots and its renderer (state: the newest truth)."""

    def __init__(self, renderers: dict[str, Renderer], folders: dict[str, Path]) -> None:
        self.renderers = renderers
        self.folders = folders
        self.truth: tuple[float, np.ndarray, np.ndarray] | None = None  # (t [s], p [m], v [m/s])
        for name, folder in folders.items():
            folder.mkdir(parents=True, exist_ok=True)
            blank = np.zeros((*renderers[name].camera.size[::-1], 3), np.uint8)
            for slot in range(SLOTS):
                cv2.imwrite(str(self.slot(name, slot)), blank)

    def slot(self, name: str, index: int) -> Path:
        return self.folders[name] / f"slot{index % SLOTS}.bmp"

    def show(self, t: float, p: np.ndarray, v: np.ndarray) -> None:
        """The newest true ball [s, m, m/s]."""
        self.truth = (t, np.asarray(p, float), np.asarray(v, float))

    def render(self, name: str, frame_index: int, t_trigger: float, away: np.ndarray) -> None:
        """Write camera `name`'s view at t_trigger [s] into the file its frame `frame_index` reads
        (the ball at `away` when there is no truth yet)."""
        if self.truth is None:
            p, v = away, np.zeros(3)
        else:
            t, p, v = self.truth
            p = p + v * (t_trigger - t)  # constant velocity over at most one truth period
        path = self.slot(name, frame_index)
        partial = path.parent.with_name(f"{path.parent.name}.part.bmp")  # outside the folder the emulator lists
        cv2.imwrite(str(partial), self.renderers[name].render_live(p, v))
        os.replace(partial, path)
