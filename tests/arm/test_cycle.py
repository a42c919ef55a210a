"""The servo cycle's time base (app/arm/cycle.py): whole periods, within half a period of the clock."""

from __future__ import annotations

import numpy as np
import pytest

from app.arm.cycle import MAX_GAP_PERIODS, SyncGrid, cycle_time

H = 0.004


@pytest.mark.parametrize(
    ("elapsed", "periods"),
    [(0.004, 1), (0.0051, 1), (0.0029, 1), (0.0, 1), (0.0062, 2), (0.0121, 3), (1.0, MAX_GAP_PERIODS)],
)
def test_a_cycle_stands_for_whole_periods(elapsed, periods):
    assert cycle_time(elapsed, H) == pytest.approx(periods * H)


def test_jitter_of_the_timer_does_not_reach_the_setpoint_times():
    rng = np.random.default_rng(1)
    ticks = 10.0 + H * np.arange(500) + rng.uniform(0.0, 0.0018, 500)  # a scheduled timer, up to 1.8 ms late
    grid = SyncGrid(H)
    times = np.array([grid.advance(t) for t in ticks])
    assert np.diff(times) == pytest.approx(H)
    assert grid.off_grid == 0


def test_a_missed_cycle_is_whole_periods_and_the_grid_stays_near_the_clock():
    ticks = [0.0, 0.004, 0.008, 0.0205, 0.024, 0.028, 0.0301, 0.036]  # 2 missed; then one 2.2 ms late, one early
    grid = SyncGrid(H)
    times = [grid.advance(t) for t in ticks]
    assert np.diff(times[:5]) == pytest.approx([H, H, 3 * H, H])
    assert all(abs(t - now) <= 0.5 * H + 1e-9 for t, now in zip(times, ticks, strict=True))
    assert np.all(np.diff(times) >= 0.5 * H)


def test_a_long_silence_puts_the_grid_back_on_the_clock():
    grid = SyncGrid(H)
    times = [grid.advance(t) for t in (0.0, 0.004, 0.5, 0.504)]
    assert times[2:] == pytest.approx([0.5, 0.504])
    assert grid.off_grid == 1


def test_a_cycle_early_after_a_late_one_does_not_push_the_grid_ahead():
    ticks = [0.0, 0.004, 0.0105, 0.012, 0.016, 0.020]  # 2.5 ms late, then on time: 1.5 ms after it
    grid = SyncGrid(H)
    times = [grid.advance(t) for t in ticks]
    assert all(abs(t - now) <= 0.5 * H + 1e-9 for t, now in zip(times, ticks, strict=True))
    assert grid.off_grid == 1
    assert np.diff(times[-3:]) == pytest.approx([H, H])
    assert np.all(np.diff(times) >= 0.5 * H)
