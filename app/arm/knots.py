"""An arm command as the servo follows it: knots (time, q) interpolated linearly between them."""

from __future__ import annotations

import numpy as np

from ttbot.bus.messages import ArmCommand


class Trajectory:
    """An arm.command's knots, one servo period apart, so linear interpolation is exact at the knots."""

    def __init__(self, cmd: ArmCommand) -> None:
        self.cmd = cmd
        self.times = np.asarray(cmd.times, float)  # [s]
        self.q = np.asarray(cmd.q, float).reshape(-1, 7)  # [rad]
        self.applied_t = 0.0  # when it became the servo's setpoint source [s] (0: not yet)

    def at(self, t: float) -> np.ndarray:
        """The setpoint [rad] at time t [s]: the first knot before, the last knot after."""
        k = min(max(int(np.searchsorted(self.times, t)) - 1, 0), len(self.times) - 1)
        if k + 1 >= len(self.times):
            return self.q[-1].copy()
        s = min(max((t - self.times[k]) / (self.times[k + 1] - self.times[k]), 0.0), 1.0)
        return self.q[k] + s * (self.q[k + 1] - self.q[k])

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Setpoints (n, 7) [rad] at times t (n,) [s], as at() gives them one by one."""
        return np.column_stack([np.interp(t, self.times, self.q[:, j]) for j in range(self.q.shape[1])])
