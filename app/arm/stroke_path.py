"""A planned stroke as the servo follows it: the strike intent and its quintic segments."""

from __future__ import annotations

import numpy as np

from ttbot.arm.strike import Strike
from ttbot.bus.messages import ArmCommand


class PlannedStroke:
    """The stroke the arm planned for one arm.command, sampled at any time (SI, joints in rad)."""

    def __init__(self, cmd: ArmCommand, strike: Strike) -> None:
        self.cmd = cmd
        self.strike = strike
        self.t_start = strike.segments[0].t0  # [s]
        self.t_end = strike.t_end  # [s]
        self.applied_t = 0.0  # when it became the servo's setpoint source [s] (0: not yet)

    def at(self, t: float) -> np.ndarray:
        """The setpoint (7,) [rad] at time t [s]: the start before it begins, the end after it ends."""
        return self.strike.at(min(max(t, self.t_start), self.t_end))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Setpoints (n, 7) [rad] at times t (n,) [s], as at() gives them one by one."""
        t = np.clip(np.atleast_1d(np.asarray(t, float)), self.t_start, self.t_end)
        order = np.argsort(t, kind="stable")  # a time warp may leave them out of order
        out = np.empty((len(t), 7))
        out[order] = self.strike.sample(t[order])
        return out
