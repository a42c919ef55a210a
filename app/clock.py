"""Simulated time: the whole pipeline slowed down by one factor, on a host too slow for real time.

Every service takes its `now` from one clock. In real time (scale 1) it is the wall clock. In a
simulation with scale s < 1, simulated time runs s times as fast as the wall clock from an
epoch all processes share (ROS's /clock and Gazebo's real-time factor do the same job):
    t_sim = epoch + s (t_wall - epoch)
Timers fire every period / s of wall time, and anything stamped by the wall clock (CAN frames,
heartbeats) is converted where it meets simulated time. Each process then has 1/s times the
CPU per simulated second; the physics, the stub's world and every timeout stay in simulated
seconds. Only the simulator's own stand-ins may run slowed: the config refuses a scale other
than 1 with live cameras or real drives.
"""

from __future__ import annotations

from dataclasses import dataclass

from ttbot.schema import param


@dataclass(frozen=True)
class Clock:
    """Simulated time from wall time; scale 1 is real time. The [clock] table: every process
    reads its `now` from it (`ttbot sim --time-scale` and `ttbot up --sim` set it)."""

    scale: float = param(1.0, gt=0.0, le=1.0)  # simulated seconds per wall-clock second (< 1: a slowed simulation)
    epoch_s: float = param(0.0, ge=0.0)  # the wall time [s] at which the two agree (every process shares it)

    def at(self, wall_s: float) -> float:
        """Simulated time [s] at wall time wall_s [s]."""
        return self.epoch_s + (wall_s - self.epoch_s) * self.scale

    def wall_period(self, period_s: float) -> float:
        """The wall-clock length [s] of a simulated period_s [s]."""
        return period_s / self.scale


REAL_TIME = Clock()  # the robot's: simulated time is the wall clock
