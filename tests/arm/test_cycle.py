"""The servo cycle's time base (app/arm/cycle.py): a cycle stands for whole periods."""

from __future__ import annotations

import pytest

from ttbot.arm.cycle import MAX_GAP_PERIODS, cycle_time

H = 0.004


@pytest.mark.parametrize(
    ("elapsed", "periods"),
    [(0.004, 1), (0.0065, 1), (0.0015, 1), (0.0, 1), (0.0082, 2), (0.0069, 1), (0.0121, 3), (1.0, MAX_GAP_PERIODS)],
)
def test_a_cycle_stands_for_whole_periods_a_late_one_for_its_own(elapsed, periods):
    assert cycle_time(elapsed, H) == pytest.approx(periods * H)
