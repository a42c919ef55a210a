"""The servo cycle's time base: setpoints one SYNC period apart, as a CSP drive plays them.

A drive in cyclic synchronous position mode moves to each setpoint over its interpolation
period (0x60C2, the SYNC period; CiA 402-2, interpolated/cyclic position modes), on its own
clock: a SYNC that reaches it a little early or late does not change how fast it moves, and a
SYNC missed means one period more. So the setpoints must stand for times one period apart
(whole periods after a missed cycle), not for the moments the host's timer happened to run
the cycle: sampled at those, a cycle 1 ms late on a 4 ms period would ask the motor for 25 %
more speed for one period, and the next one for less (measured here: the reported joint
velocities twice as rough at real time as on a slowed clock, and the racket 0.16 m/s off the
planned stroke's velocity at the worst returns).

The servo loop's timer runs on a fixed grid of the monotonic clock (services/transport.py,
EventLoop.every): a cycle run late is still its own slot's, the slots a stall missed are
skipped, and the loop says how late each call runs after its slot (`Node.tick_late_s`), so
the servo samples at its slot's time. The limiter and the simulated drives count the time
between two SYNCs in periods (`cycle_time`), a gap counted as a missed slot only when it is
well over a period (a late cycle is followed by one on time, so gaps a period and a few
milliseconds long are common; two slots in one period never are).
"""

from __future__ import annotations

import math

MAX_GAP_PERIODS = 4  # a longer gap between servo cycles counts as this many periods
LATE_SHARE = 0.75  # a gap up to this share of a period over a whole number of periods is a late cycle


def cycle_time(elapsed_s: float, period_s: float) -> float:
    """The time [s] a servo cycle elapsed_s after the last stands for: whole periods (a late
    cycle is its slot's; at least one, at most MAX_GAP_PERIODS: a long silence is not one big step)."""
    periods = math.floor(elapsed_s / period_s + (1.0 - LATE_SHARE))
    return period_s * min(max(periods, 1), MAX_GAP_PERIODS)
