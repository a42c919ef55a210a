"""Hitting-plane prediction on recorded real flights (tt3d), with a loose bound.

The figures and the targets are in `ttbot bench --case tracking.`.
"""

from __future__ import annotations

import pytest

from app.tracking.evaluation import evaluate_flight, load_flight, summarise


@pytest.fixture(scope="module")
def errors(cfg, shared_data):
    out = []
    for path in sorted((shared_data / "tt3d-trajectories").glob("*.csv")):
        out += evaluate_flight(load_flight(path), cfg.physics, cfg.tracker, -1.2, (0.1, 0.2, 0.3))
    return out


def test_the_prediction_200_ms_ahead_beats_a_fixed_drag_least_squares_fit(errors):
    s = summarise(errors, 0.2)
    assert s["flights"] >= 50
    assert s["position_median_m"] < 0.036  # the plain least-squares fit gets 3.6 cm
    assert s["position_p90_m"] < 0.079  # and 7.9 cm
    assert s["timing_median_s"] < 0.0086  # and 8.6 ms


def test_predictions_get_better_as_the_ball_comes_closer(errors):
    medians = [summarise(errors, h)["position_median_m"] for h in (0.1, 0.2, 0.3)]
    assert medians[0] < medians[1] < medians[2]
