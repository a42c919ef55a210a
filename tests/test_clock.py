"""Simulated time: the wall clock, or the wall clock slowed from a shared epoch."""

from __future__ import annotations

import pytest

from ttbot.clock import Clock


def test_real_time_is_the_wall_clock():
    clock = Clock()
    assert clock.at(1_797_000_000.25) == 1_797_000_000.25
    assert clock.wall_period(0.004) == 0.004


def test_a_slowed_clock_runs_at_its_scale_from_the_epoch():
    clock = Clock(scale=0.5, epoch_s=1_797_000_000.0)
    assert clock.at(1_797_000_000.0) == 1_797_000_000.0
    assert clock.at(1_797_000_010.0) == pytest.approx(1_797_000_005.0)
    assert clock.wall_period(0.004) == pytest.approx(0.008)  # a servo period takes twice as long
