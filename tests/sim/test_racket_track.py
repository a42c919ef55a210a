"""The racket between and past the arm's reported states."""

from __future__ import annotations

import numpy as np
import pytest

from ttbot.sim.racket_track import MAX_INTERPOLATED_GAP_S, Racket, RacketTrack


def racket(t: float, x: float, vx: float, tilt: float = 0.0) -> Racket:
    n = np.array([0.0, np.cos(tilt), np.sin(tilt)])
    return Racket(t, np.array([x, 0.0, 0.0]), n, np.array([vx, 0.0, 0.0]))


def test_between_two_close_states_the_racket_is_interpolated():
    track = RacketTrack()
    track.add(racket(0.000, 0.0, 1.0, tilt=0.0))
    track.add(racket(0.004, 0.010, 3.0, tilt=0.2))
    mid = track.at(0.001)
    assert mid.centre[0] == pytest.approx(0.0025)
    assert mid.velocity[0] == pytest.approx(1.5)
    assert np.linalg.norm(mid.normal) == pytest.approx(1.0)
    assert 0.0 < np.arctan2(mid.normal[2], mid.normal[1]) < 0.2


def test_past_the_newest_state_it_moves_on_at_that_states_velocity():
    track = RacketTrack()
    track.add(racket(0.000, 0.0, 1.0))
    track.add(racket(0.004, 0.010, 3.0))
    later = track.at(0.014)
    assert later.centre[0] == pytest.approx(0.010 + 3.0 * 0.010)
    assert later.velocity[0] == pytest.approx(3.0)


def test_across_a_gap_in_the_reports_the_nearest_state_is_extrapolated():
    track = RacketTrack()
    track.add(racket(0.0, 0.0, 0.0))
    track.add(racket(MAX_INTERPOLATED_GAP_S + 0.1, 0.5, 2.0))
    near_late = track.at(MAX_INTERPOLATED_GAP_S + 0.09)
    assert near_late.centre[0] == pytest.approx(0.5 - 2.0 * 0.01)
    assert track.at(0.01).centre[0] == pytest.approx(0.0)


def test_a_repeated_time_replaces_the_newest_and_an_older_one_is_ignored():
    track = RacketTrack()
    assert track.at(0.0) is None and track.newest_t is None
    track.add(racket(0.004, 0.0, 0.0))
    track.add(racket(0.004, 0.2, 0.0))
    track.add(racket(0.002, 0.9, 0.0))
    assert len(track.states) == 1 and track.newest_t == 0.004
    assert track.at(0.004).centre[0] == pytest.approx(0.2)
