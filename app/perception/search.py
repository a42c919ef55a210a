"""Where to look for the ball in each camera's next frame, and how often to look for a lost one."""

from __future__ import annotations

import numpy as np

from ttbot.perception.camera import Camera


class PixelTrack:
    """Where the ball will be in one camera's next frame: constant pixel velocity from the last two."""

    def __init__(self) -> None:
        self.last: np.ndarray | None = None
        self.velocity = np.zeros(2)

    def predicted(self) -> np.ndarray | None:
        return None if self.last is None else self.last + self.velocity

    def seen(self, px: np.ndarray | None) -> None:
        if px is None:
            self.last, self.velocity = None, np.zeros(2)
            return
        self.velocity = px - self.last if self.last is not None else np.zeros(2)
        self.last = px


class LostSearch:
    """While no camera has the ball, its full-frame search runs on every `every`-th trigger only:
    that search costs about seven searches of the window around a tracked ball (3.4M against 0.44M
    instructions per 640x480 camera, callgrind), and a ball coming into view is found at most
    every - 1 triggers later. While a camera has it, every trigger is searched."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.lost_triggers = 0  # triggers since a camera last had the ball

    def searched(self, tracked: bool) -> bool:
        """Whether this trigger's frames are searched, given whether any camera has the ball."""
        if tracked:
            self.lost_triggers = 0
            return True
        self.lost_triggers += 1
        return self.lost_triggers % self.every == 0


class BallInView:
    """Where the ball is in a camera that lost it while the others kept it: the last triangulated
    point, moved on at the velocity of the last two (constant velocity over a few frames), projected
    into that camera. Inside its frame (or within `margin_px` of it) the window there is searched,
    and only the window: the ball is not in view where it is known to be (at the frame's edge,
    occluded); outside by more (or behind the camera) the frame is not searched at all. A full-frame
    search costs about seven window searches, and a ball out of one camera's view (each pair sees
    one half of the table) was searched for in every frame while the others tracked it."""

    def __init__(self, horizon_s: float, margin_px: float) -> None:
        self.horizon_s = horizon_s  # how long after the last triangulation the guide holds [s]
        self.margin_px = margin_px
        self.t: float | None = None
        self.p = np.zeros(3)  # [m]
        self.v = np.zeros(3)  # [m/s]

    def seen(self, t: float, p: np.ndarray) -> None:
        """A triangulated ball at time t [s], p [m]."""
        if self.t is not None and 0.0 < t - self.t <= self.horizon_s:
            self.v = (p - self.p) / (t - self.t)
        else:
            self.v = np.zeros(3)
        self.t, self.p = t, p

    def recent(self, t: float) -> bool:
        """Whether the ball was triangulated at most the horizon before t [s] (its place is known)."""
        return self.t is not None and 0.0 <= t - self.t <= self.horizon_s

    def pixel(self, camera: Camera, t: float) -> tuple[bool, np.ndarray | None]:
        """(searched, where to look first) for `camera` at time t [s]: (True, None) with no guide
        (a full-frame search), (False, None) for a ball out of its view."""
        if not self.recent(t):
            return True, None
        p = self.p + self.v * (t - self.t)
        if camera.depth(p)[0] <= 0.0:
            return False, None
        px = camera.project(p)[0]
        w, h = camera.size
        m = self.margin_px
        if not (-m <= px[0] <= w + m and -m <= px[1] <= h + m):
            return False, None
        return True, px


HEADING_MIN_SPEED_MPS = 0.5  # a ball in play crosses the table at 3-15 m/s; slower along y, its heading is kept


class PairOfFlight:
    """Which cameras a trigger reads first while a ball is tracked (paper, section 5: CA and CB
    detect the trajectories of the ball from the opponent to the robot, CC and CD those of the
    ball returned by the robot): the incoming pair while the ball flies towards the robot (v_y < 0),
    the return pair while it flies away. An empty pair is every camera. The others are read only
    when the pair sees the ball in too few of its frames (the capture's fallback); while no camera
    has the ball, the lost search reads every camera. A lost ball's next flight is taken as incoming
    until its velocity says otherwise (the next ball is the opponent's)."""

    def __init__(self, cameras: tuple[str, ...], incoming: tuple[str, ...], returning: tuple[str, ...]) -> None:
        self.cameras = tuple(cameras)
        self.incoming = tuple(incoming) or self.cameras
        self.returning = tuple(returning) or self.cameras
        self.towards_robot = True

    def heading(self, v_y: float) -> None:
        """The ball's velocity along the table [m/s] from its last two triangulations."""
        if v_y < -HEADING_MIN_SPEED_MPS:
            self.towards_robot = True
        elif v_y > HEADING_MIN_SPEED_MPS:
            self.towards_robot = False

    def lost(self) -> None:
        self.towards_robot = True

    def first(self) -> tuple[str, ...]:
        return self.incoming if self.towards_robot else self.returning

    def others(self) -> tuple[str, ...]:
        first = self.first()
        return tuple(c for c in self.cameras if c not in first)
