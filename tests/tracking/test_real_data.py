"""Hitting-plane prediction and the spin estimate on recorded real flights, with loose bounds.

Each set is calibrated on its fitting half (the table; the drag; the tracker's spin prior) and
scored on its held-out half only, as `ttbot bench --case tracking.real_data` does; the figures
are there.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from ttbot.tracking.evaluation import evaluate, spin_summary, summarise
from ttbot.tracking.flight_fit import fit_flights
from ttbot.tracking.recorded import load_set
from ttbot.tracking.spin_prior import choose_spin_prior
from ttbot.tracking.table_fit import apply, calibrate_table

HORIZONS_S = (0.1, 0.2, 0.3)


def _calibrated(cfg, folder):
    """The held-out half's errors with the set-up calibrated on the fitting half, and the spin
    prior chosen there."""
    fitting, held_out = load_set(folder).halves()
    surface = calibrate_table(fitting, cfg.physics.table, cfg.physics.ball.radius_m)
    physics = replace(cfg.physics, table=apply(surface, cfg.physics.table))
    physics = fit_flights(fitting, physics, ("k_d",), use_measured_spins=False).physics(physics)
    prior = choose_spin_prior(fitting, physics, cfg.tracker, -1.2)
    return evaluate(held_out, physics, prior.tracker(cfg.tracker), -1.2, HORIZONS_S)[0], prior


@pytest.fixture(scope="module")
def tt3d_calibrated(cfg, shared_data):
    return _calibrated(cfg, shared_data / "tt3d-trajectories")


@pytest.fixture(scope="module")
def spindoe_calibrated(cfg, shared_data):
    return _calibrated(cfg, shared_data / "spindoe-trajectories")


@pytest.fixture(scope="module")
def tt3d(tt3d_calibrated):
    return tt3d_calibrated[0]


@pytest.fixture(scope="module")
def spindoe(spindoe_calibrated):
    return spindoe_calibrated[0]


@pytest.mark.parametrize("data", ["tt3d", "spindoe"])
def test_the_tracker_beats_the_polynomial_baseline_200_ms_ahead_on_flights_it_was_not_fitted_on(data, request):
    errors = request.getfixturevalue(data)
    tracker, baseline = summarise(errors, 0.2, "tracker"), summarise(errors, 0.2, "baseline")
    assert tracker["flights"] >= 25
    assert tracker["position_median_m"] < 0.9 * baseline["position_median_m"]
    assert tracker["timing_median_s"] < 0.8 * baseline["timing_median_s"]
    assert tracker["position_median_m"] < {"tt3d": 0.04, "spindoe": 0.045}[data]  # bench: 3.2 and 3.7 cm


def test_the_launchers_heavy_spins_get_a_wider_spin_prior_than_the_rally_balls(tt3d_calibrated, spindoe_calibrated):
    """Chosen on each set's fitting half: spindoe's spins (200 rad/s and more) want a wider
    prior than the configured 100 rad/s; tt3d's rallies show no gain from changing it."""
    assert spindoe_calibrated[1].sigma_spin0_radps > tt3d_calibrated[1].sigma_spin0_radps


def test_tt3d_predictions_get_better_as_the_ball_comes_closer(tt3d):
    medians = [summarise(tt3d, h)["position_median_m"] for h in HORIZONS_S]
    assert medians[0] < medians[1] < medians[2]


def test_the_spin_estimate_points_the_way_the_measured_spin_does(spindoe):
    """Perpendicular to the flight, before the bounce: its axis to well within a right angle
    (the labels themselves disagree with their flights' curving by 37 degrees in the median);
    its size the flight barely shows (the lift saturates), so the relative error is near 1."""
    s = spin_summary(spindoe, 0.1)
    assert s["flights"] >= 20
    assert s["angle_error_median_deg"] < 60.0
    assert s["relative_error_median"] < 1.2
