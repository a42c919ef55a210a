"""The servo's reading of an arm command: exact at the knots, linear between, held at the ends."""

from __future__ import annotations

import numpy as np

from ttbot.arm.knots import Trajectory
from ttbot.bus.messages import ArmCommand


def test_the_setpoint_interpolates_between_knots_and_holds_outside():
    q = np.arange(21, dtype=float).reshape(3, 7)
    traj = Trajectory(ArmCommand(kind="strike", t_hit=1.004, times=(1.0, 1.004, 1.008), q=tuple(q.ravel())))
    assert np.allclose(traj.at(1.004), q[1])
    assert np.allclose(traj.at(1.002), 0.5 * (q[0] + q[1]))
    assert np.allclose(traj.at(0.5), q[0]) and np.allclose(traj.at(2.0), q[2])


def test_sampling_many_times_gives_what_at_gives_one_by_one():
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.002, 0.006, 12))
    traj = Trajectory(ArmCommand(kind="strike", t_hit=0.0, times=tuple(times), q=tuple(rng.normal(size=12 * 7))))
    ts = np.linspace(times[0] - 0.01, times[-1] + 0.01, 57)
    assert np.allclose(traj.sample(ts), [traj.at(t) for t in ts])
