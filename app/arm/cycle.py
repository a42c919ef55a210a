"""The servo cycle's time base: setpoints one SYNC period apart, as a CSP drive plays them.

A drive in cyclic synchronous position mode moves to each setpoint over its interpolation
period (0x60C2, the SYNC period; CiA 402-2, interpolated/cyclic position modes), on its own
clock: a SYNC that reaches it a little early or late does not change how fast it moves, and a
SYNC missed means one period more. So the setpoints must stand for times one period apart
(whole periods after a missed cycle), not for the moments the host's timer happened to run
the cycle: sampled at those, a cycle 1 ms late on a 4 ms period would ask the motor for 25 %
more speed for one period, and the next one for less (measured here: the reported joint
velocities twice as rough at real time as on a slowed clock, and the racket 0.16 m/s off the
planned stroke's velocity at the worst returns). The limiter, the simulated drives and the
servo's sampling all count a cycle so.
"""

from __future__ import annotations

MAX_GAP_PERIODS = 4  # a longer gap between servo cycles counts as this many periods
EPS_S = 1e-9  # [s] what floating point leaves of a time exactly half a period off


def cycle_time(elapsed_s: float, period_s: float) -> float:
    """The time a servo cycle stands for [s]: the time since the last one in whole periods (at
    least one, at most MAX_GAP_PERIODS: a long silence is not one big step)."""
    return period_s * min(max(round(elapsed_s / period_s), 1), MAX_GAP_PERIODS)


class SyncGrid:
    """The times the servo's cycles stand for [s]: each one cycle_time after the last, while that
    is within half a period of the clock. Otherwise (a cycle early after a late one, which would
    push the grid ahead; a silence longer than MAX_GAP_PERIODS) back onto the clock, never less
    than half a period after the last: that one cycle is off the grid, and counted."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.t: float | None = None
        self.off_grid = 0  # cycles that could not stand for whole periods

    def advance(self, now: float) -> float:
        """The time [s] the cycle run at `now` stands for."""
        if self.t is None:
            self.t = now
            return now
        t = self.t + cycle_time(now - self.t, self.period_s)
        half = 0.5 * self.period_s
        if abs(t - now) > half + EPS_S:
            t = max(now, self.t + half)
            self.off_grid += 1
        self.t = t
        return t
