"""The real-data evaluation's own measurements, on flights made by the physics model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ttbot.physics.model import BallState
from ttbot.physics.trajectory import Stop, fly
from ttbot.tracking.baseline import PolynomialBaseline
from ttbot.tracking.evaluation import PredictionError, evaluate, evaluate_flight, spin_summary, summarise
from ttbot.tracking.recorded import Recorded

RATE_HZ = 180.0  # the tt3d recordings' frame rate


def recorded(cfg, start: BallState, duration_s: float, spin=None, sigma_m: float = 0.0, seed: int = 0) -> Recorded:
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    p = [start.p] + [fly(start, cfg.physics, Stop(bounces_allowed=2, until_t=t)).state.p for t in times[1:]]
    return Recorded("model.csv", times, np.array(p) + rng.normal(0.0, sigma_m, (len(times), 3)), spin)


TOPSPIN = BallState.of(0.0, [0.1, 1.2, 0.30], [0.0, -7.0, 0.8], [150.0, 0.0, 0.0])  # bounces at y = -0.6
LIGHT = BallState.of(0.0, [0.1, 1.2, 0.30], [0.0, -7.0, 0.8], [60.0, 0.0, 0.0])  # where the lift is still linear


def test_a_model_flight_is_predicted_by_both_and_timed_better_by_the_tracker(cfg):
    flight = recorded(cfg, LIGHT, 0.6, sigma_m=0.002)
    score = evaluate_flight(flight, cfg.physics, cfg.tracker, -1.2, (0.1, 0.2))
    assert score.skipped is None
    by = {(e.predictor, e.horizon_s): e for e in score.errors}
    assert set(by) == {("tracker", 0.1), ("tracker", 0.2), ("baseline", 0.1), ("baseline", 0.2)}
    assert by["tracker", 0.2].position_m < 0.02 and by["tracker", 0.2].timing_s < 0.004
    assert by["tracker", 0.2].timing_s < by["baseline", 0.2].timing_s  # the baseline knows no spin for the bounce
    assert abs(by["tracker", 0.1].late_s) == pytest.approx(by["tracker", 0.1].timing_s)


def test_the_spin_error_compares_the_part_perpendicular_to_the_flight(cfg):
    flight = recorded(cfg, TOPSPIN, 0.6, spin=np.array([150.0, 0.0, 0.0]), sigma_m=0.001)
    errors = evaluate_flight(flight, cfg.physics, cfg.tracker, -1.2, (0.2,)).errors
    e = next(x for x in errors if x.predictor == "tracker")
    assert e.before_bounce
    assert e.spin_angle_deg < 30.0  # the model's own flight shows its topspin's axis
    wrong = recorded(cfg, TOPSPIN, 0.6, spin=np.array([-150.0, 0.0, 0.0]), sigma_m=0.001)
    errors = evaluate_flight(wrong, cfg.physics, cfg.tracker, -1.2, (0.2,)).errors
    e = next(x for x in errors if x.predictor == "tracker")
    assert e.spin_angle_deg > 150.0 and e.spin_relative > 1.0  # a label of the wrong sign is found out


def test_flights_that_bounce_twice_or_never_cross_are_not_scored(cfg):
    short = BallState.of(0.0, [0.0, 0.3, 0.25], [0.0, -3.0, 0.0])  # slow: bounces twice before the plane
    assert evaluate_flight(recorded(cfg, short, 1.0), cfg.physics, cfg.tracker, -1.2, (0.2,)).skipped == "bounces"
    away = BallState.of(0.0, [0.0, -0.5, 0.3], [0.0, 5.0, 1.0])
    assert evaluate_flight(recorded(cfg, away, 0.3), cfg.physics, cfg.tracker, -1.2, (0.2,)).skipped == "no crossing"
    _, skipped = evaluate([recorded(cfg, away, 0.3)], cfg.physics, cfg.tracker, -1.2, (0.2,))
    assert skipped == {"no crossing": 1}


def test_a_horizon_before_enough_samples_is_not_scored(cfg):
    flight = recorded(cfg, TOPSPIN, 0.6)
    late = Recorded(flight.name, flight.t[60:] - flight.t[60], flight.p[60:])  # starts 0.33 s in
    assert all(e.horizon_s != 0.3 for e in evaluate_flight(late, cfg.physics, cfg.tracker, -1.2, (0.3,)).errors)


def _error(predictor, position, timing, rel=None, angle=None) -> PredictionError:
    return PredictionError("a", predictor, 0.2, position, timing, timing, True, rel, angle)


def test_the_summaries_count_misses_as_infinitely_wrong():
    errors = [_error("tracker", 0.01, 0.002), _error("tracker", np.inf, np.inf), _error("baseline", 0.03, 0.01)]
    s = summarise(errors, 0.2)
    assert s["flights"] == 2 and s["missed"] == 1 and s["position_p90_m"] is None
    assert summarise(errors, 0.2, "baseline")["position_median_m"] == pytest.approx(0.03)
    assert summarise(errors, 0.1) == {"flights": 0}
    spins = [_error("tracker", 0.01, 0.0, 0.5, 20.0), _error("tracker", 0.01, 0.0, 1.5, 40.0)]
    assert spin_summary(spins, 0.2) == {"flights": 2, "relative_error_median": 1.0, "angle_error_median_deg": 30.0}


def test_the_baseline_follows_a_flight_without_spin_and_sees_the_bounce(cfg):
    plain = BallState.of(0.0, [0.0, 1.2, 0.3], [0.2, -6.0, 0.5])
    truth = fly(plain, cfg.physics, Stop(plane_y=-1.2, bounces_allowed=1))
    flight = recorded(cfg, plain, 0.45)
    baseline = PolynomialBaseline(cfg.physics)
    for t, z in zip(flight.t, flight.p, strict=True):
        baseline.update(float(t), z)
        if t > truth.state.t - 0.05:
            break
    assert baseline.bounces == 1
    pred = baseline.predict(-1.2, 1)
    assert np.hypot(*(pred.p - truth.state.p)[[0, 2]]) < 0.01 and abs(pred.t - truth.state.t) < 0.002


def test_the_summaries_can_keep_only_the_flights_seen_long_enough_and_say_the_timing_bias():
    errors = [replace(_error("tracker", 0.01, 0.002), samples=40), replace(_error("tracker", 0.05, -0.004), samples=10)]
    assert summarise(errors, 0.2)["late_median_s"] == pytest.approx(-0.001)
    long = summarise(errors, 0.2, min_samples=30)
    assert long["flights"] == 1 and long["position_median_m"] == pytest.approx(0.01)
    assert long["late_median_s"] == pytest.approx(0.002)


def test_each_score_says_how_many_samples_the_predictors_had(cfg):
    errors = evaluate_flight(recorded(cfg, LIGHT, 0.6), cfg.physics, cfg.tracker, -1.2, (0.1, 0.2)).errors
    by = {(e.predictor, e.horizon_s): e.samples for e in errors}
    assert by["tracker", 0.2] == by["baseline", 0.2] < by["tracker", 0.1]
    assert by["tracker", 0.2] > 20
